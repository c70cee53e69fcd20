//! `affectrl bench latency` (here), `affectrl bench throughput` ([`throughput`]),
//! `affectrl bench faces` ([`faces`]), `affectrl bench numba` ([`numba`]) and `affectrl
//! bench study` ([`study`], over the [`webdriver`] client).
//!
//! `bench latency`: the world↔agent step round trip over iceoryx2 for each wait
//! strategy, the affect process's publish→receive latency, the same step in-process, and
//! a Unix-domain-socket round trip of the same bytes as the baseline, in one run on this
//! machine. One table printed, the same numbers written as JSON.
//!
//! Every IPC number is measured against a real child process (`world-proc`,
//! `affect-proc`) started from the directory of the current executable; this process
//! plays the agent with the same `StepClient` the agent process uses. Heap allocations
//! are counted in this process (the `affectrl` binary counts them: `ipc::CountingAlloc`).

pub mod faces;
pub mod numba;
pub mod procfs;
pub mod soak;
pub mod stats;
pub mod study;
pub mod throughput;
pub mod webdriver;
pub mod ws_page;

use crate::results::ResultsDir;
use crate::runs::sweep::{all_jobs, run_sweep, Progress, SweepSummary};
use affectrl_ipc::{self as ipc, Session, SessionInfo, WaitMode};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::messages::{Act, ActKind, AffectMsg, PoseMsg, Transition, View, ViewMsg};
use affectrl_shared::Action;
use agent_proc::drive::StepClient;
use anyhow::{bail, Context};
use iceoryx2::prelude::PortFactory;
use serde::Serialize;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// Options of `affectrl bench latency`.
#[derive(Debug, Clone)]
pub struct LatencyOptions {
    /// Measured round trips per row.
    pub steps: usize,
    /// Round trips before measuring.
    pub warmup: usize,
    /// The iceoryx2 wait strategies to measure (both sides use the same).
    pub modes: Vec<WaitMode>,
    /// The wait strategies of the affect hops (affect-proc and this process).
    pub affect_modes: Vec<WaitMode>,
    /// Affect samples measured.
    pub affect_samples: usize,
    pub bin_dir: Option<PathBuf>,
}

impl Default for LatencyOptions {
    fn default() -> Self {
        LatencyOptions {
            steps: 20_000,
            warmup: 2_000,
            modes: vec![
                WaitMode::Auto,
                WaitMode::Block,
                WaitMode::Spin(1000),
                WaitMode::Poll,
            ],
            affect_modes: vec![WaitMode::Auto, WaitMode::Block],
            affect_samples: 2_000,
            bin_dir: None,
        }
    }
}

/// One row of the table, microseconds.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub name: String,
    pub n: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
    /// Heap allocations in this process per measured operation, where counted.
    pub allocs_per_op: Option<f64>,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub host: String,
    pub cpus: usize,
    pub loadavg: String,
    pub act_bytes: usize,
    pub transition_bytes: usize,
    pub rows: Vec<Row>,
    /// The ratios the rows give: the waits against each other and the baselines.
    pub ratios: Vec<Ratio>,
}

/// The name of the rows whose agent side works between messages.
const AGENT_WORK_ROW: &str = "step round trip with agent work";

/// One ratio of two rows' figures.
#[derive(Debug, Clone, Serialize)]
pub struct Ratio {
    pub what: String,
    pub value: f64,
}

/// The ratios the rows allow: the `auto` wait's step round trip
/// against busy polling and against the Unix socket, and the judged step (view → affect
/// → answer) with `auto` against the busy-poll step round trip.
pub fn ratios(rows: &[Row]) -> Vec<Ratio> {
    let p50 = |prefix: &str| {
        rows.iter()
            .find(|r| r.name.starts_with(prefix))
            .map(|r| r.p50_us)
    };
    let auto = p50("step round trip, iceoryx2, wait auto");
    let poll = p50("step round trip, iceoryx2, wait poll");
    let uds = p50("step round trip, Unix-domain socket");
    let judged = p50("view → affect-proc (oracle) → answer, wait auto");
    let mut out = Vec::new();
    let mut add = |what: &str, a: Option<f64>, b: Option<f64>| {
        if let (Some(a), Some(b)) = (a, b) {
            out.push(Ratio {
                what: what.into(),
                value: a / b,
            });
        }
    };
    add("step round trip p50: wait auto / wait poll", auto, poll);
    add("step round trip p50: wait auto / Unix socket", auto, uds);
    add(
        "judged step p50 (view → affect → answer, auto) / step round trip p50 (poll)",
        judged,
        poll,
    );
    out.extend(agent_work_ratios(rows));
    out
}

/// With an agent's work between messages: the `auto` wait against the best fixed mode,
/// by the p50, the mean (what a run pays per step) and the p99.
fn agent_work_ratios(rows: &[Row]) -> Vec<Ratio> {
    let mut out = Vec::new();
    let working: Vec<&Row> = rows
        .iter()
        .filter(|r| r.name.starts_with(AGENT_WORK_ROW))
        .collect();
    let auto_working = working.iter().find(|r| r.name.ends_with("wait auto"));
    if let Some(a) = auto_working {
        for (what, get) in [
            ("p50", (|r: &Row| r.p50_us) as fn(&Row) -> f64),
            ("mean", |r: &Row| r.mean_us),
            ("p99", |r: &Row| r.p99_us),
        ] {
            let best = working
                .iter()
                .filter(|r| !r.name.ends_with("wait auto"))
                .map(|r| get(r))
                .fold(f64::INFINITY, f64::min);
            if best.is_finite() {
                out.push(Ratio {
                    what: format!(
                        "step round trip with agent work {what}: wait auto / best fixed mode"
                    ),
                    value: get(a) / best,
                });
            }
        }
    }
    out
}

fn row(name: impl Into<String>, mut ns: Vec<u64>, allocs: Option<f64>) -> Row {
    ns.sort_unstable();
    let n = ns.len();
    let at = |q: f64| ns[(((n as f64) - 1.0) * q).round() as usize] as f64 / 1e3;
    let mean = ns.iter().map(|&v| v as f64).sum::<f64>() / n.max(1) as f64 / 1e3;
    Row {
        name: name.into(),
        n,
        p50_us: at(0.5),
        p99_us: at(0.99),
        p999_us: at(0.999),
        max_us: ns.last().map_or(0.0, |&v| v as f64 / 1e3),
        mean_us: mean,
        allocs_per_op: allocs,
    }
}

/// The table as text.
pub fn table(report: &Report) -> String {
    let mut s = format!(
        "latency on {} ({} CPUs, load {}), Act {} B → Transition {} B, µs\n",
        report.host, report.cpus, report.loadavg, report.act_bytes, report.transition_bytes
    );
    s += &format!(
        "{:<52} {:>7} {:>9} {:>9} {:>9} {:>10} {:>9} {:>11}\n",
        "what", "n", "p50", "p99", "p99.9", "max", "mean", "allocs/op"
    );
    for r in &report.rows {
        s += &format!(
            "{:<52} {:>7} {:>9.2} {:>9.2} {:>9.2} {:>10.1} {:>9.2} {:>11}\n",
            r.name,
            r.n,
            r.p50_us,
            r.p99_us,
            r.p999_us,
            r.max_us,
            r.mean_us,
            r.allocs_per_op
                .map_or("-".to_string(), |a| format!("{a:.2}"))
        );
    }
    for r in &report.ratios {
        s += &format!("{:<80} {:>7.2}×\n", r.what, r.value);
    }
    s
}

/// A reproducible action sequence (the world's work per step does not depend on it much).
struct ActionSequence(u64);
impl ActionSequence {
    fn next(&mut self) -> Action {
        self.0 = affectrl_shared::seed::splitmix64(self.0);
        Action::ALL[(self.0 % 5) as usize]
    }
}

struct Bench {
    session: Session,
    children: Vec<Child>,
}

impl Bench {
    fn new(config: &Config, agents: u32) -> anyhow::Result<Bench> {
        let session = Session::new(&format!("b{}", &ipc::new_session_id()[..7]))?;
        session.create_dir()?;
        std::fs::write(session.config_file(), config.to_toml())?;
        std::fs::write(
            session.info_file(),
            SessionInfo {
                agents,
                launcher_pid: std::process::id(),
            }
            .to_json(),
        )?;
        Ok(Bench {
            session,
            children: Vec::new(),
        })
    }

    fn spawn(&mut self, bin: &Path, args: &[&str]) -> anyhow::Result<()> {
        let child = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        self.children.push(child);
        Ok(())
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        for c in &mut self.children {
            // SAFETY: kill(2) on our own child.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
        }
        for c in &mut self.children {
            let _ = c.wait();
        }
        let _ = ipc::remove_session(&self.session);
    }
}

fn step_act(trial: u32, step: u32, action: Action) -> Act {
    Act {
        trial,
        step,
        kind: if step == 0 {
            ActKind::Reset
        } else {
            ActKind::Step
        } as u8,
        action: action as u8,
        ..Default::default()
    }
}

/// Drive `n` steps through `do_step` (resetting at the end of each trial), doing `work`
/// of busy computation between steps as an agent learns between its messages (not
/// timed: the latencies are of `do_step` alone).
fn drive_steps(
    n: usize,
    work: Duration,
    mut do_step: impl FnMut(Act) -> anyhow::Result<Transition>,
) -> anyhow::Result<(Vec<u64>, u64)> {
    let mut actions = ActionSequence(7);
    let mut lat = Vec::with_capacity(n);
    let mut trial = 1;
    let mut step = 0;
    do_step(step_act(trial, 0, Action::Forward))?;
    let allocs_before = ipc::allocations();
    while lat.len() < n {
        step += 1;
        let act = step_act(trial, step, actions.next());
        let t0 = Instant::now();
        let t = do_step(act)?;
        lat.push(t0.elapsed().as_nanos() as u64);
        busy_work(work);
        if t.food == 1 || t.capped == 1 {
            trial += 1;
            step = 0;
            do_step(step_act(trial, 0, Action::Forward))?;
        }
    }
    Ok((lat, ipc::allocations() - allocs_before))
}

/// Spin for `work` (an agent's learning between two messages).
fn busy_work(work: Duration) {
    if work.is_zero() {
        return;
    }
    let start = Instant::now();
    while start.elapsed() < work {
        core::hint::spin_loop();
    }
}

/// The step round trip over iceoryx2 with `mode` on both sides; with `work`, the agent
/// side spins that long between its messages, as a learning agent does.
fn iox_round_trip(
    bins: &Path,
    config: &Config,
    mode: WaitMode,
    work: Duration,
    opts: &LatencyOptions,
) -> anyhow::Result<Row> {
    let mut bench = Bench::new(config, 1)?;
    let id = bench.session.id().to_string();
    let mode_s = mode.to_string();
    bench.spawn(
        &bins.join("world-proc"),
        &["--session", &id, "--agent", "0", "--wait", &mode_s],
    )?;
    let node = bench.session.node("agent0")?;
    let mut client = StepClient::open(&node, &bench.session, 0, 1, mode)?;
    ipc::wait_until(Duration::from_secs(10), "world-proc to connect", || {
        client.world_connected()
    })?;
    let mut request = |a: Act| client.request(a).map_err(|e| anyhow::anyhow!("{e}"));
    drive_steps(opts.warmup, work, &mut request)?;
    let (lat, allocs) = drive_steps(opts.steps, work, &mut request)?;
    let _ = client.request(Act {
        kind: ActKind::Quit as u8,
        ..Default::default()
    });
    let n = lat.len();
    let name = if work.is_zero() {
        format!("step round trip, iceoryx2, wait {mode}")
    } else {
        format!(
            "{AGENT_WORK_ROW} {:.1} µs, wait {mode}",
            work.as_secs_f64() * 1e6
        )
    };
    Ok(row(name, lat, Some(allocs as f64 / n as f64)))
}

fn uds_round_trip(bins: &Path, config: &Config, opts: &LatencyOptions) -> anyhow::Result<Row> {
    use world_proc::serve::{act_bytes, transition_from_bytes, TRANSITION_BYTES};
    let mut bench = Bench::new(config, 1)?;
    let path = bench.session.dir().join("uds.sock");
    let id = bench.session.id().to_string();
    let path_s = path.display().to_string();
    bench.spawn(
        &bins.join("world-proc"),
        &["--session", &id, "--uds", &path_s],
    )?;
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut stream = loop {
        match std::os::unix::net::UnixStream::connect(&path) {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => bail!("connecting to {}: {e}", path.display()),
        }
    };
    let mut seq = 0u64;
    let mut buf = [0u8; TRANSITION_BYTES];
    let mut request = |mut a: Act| -> anyhow::Result<Transition> {
        seq += 1;
        a.seq = seq;
        stream.write_all(act_bytes(&a))?;
        stream.read_exact(&mut buf)?;
        let t = transition_from_bytes(&buf);
        if t.status != 0 || t.seq != seq {
            bail!("world-proc rejected act {seq} over the Unix socket");
        }
        Ok(t)
    };
    drive_steps(opts.warmup, Duration::ZERO, &mut request)?;
    let (lat, allocs) = drive_steps(opts.steps, Duration::ZERO, &mut request)?;
    let mut quit = Act {
        kind: ActKind::Quit as u8,
        ..Default::default()
    };
    seq += 1;
    quit.seq = seq;
    let _ = stream.write_all(act_bytes(&quit));
    let n = lat.len();
    Ok(row(
        "step round trip, Unix-domain socket (baseline)",
        lat,
        Some(allocs as f64 / n as f64),
    ))
}

fn in_process(config: &Config, opts: &LatencyOptions) -> anyhow::Result<Vec<Row>> {
    use world_proc::serve::StepHandler;
    let mut handler = StepHandler::new(config, 0)?;
    let mut seq = 0u64;
    let mut request = |mut a: Act| -> anyhow::Result<Transition> {
        seq += 1;
        a.seq = seq;
        Ok(handler.handle(&a).answer)
    };
    drive_steps(opts.warmup, Duration::ZERO, &mut request)?;
    let (lat, allocs) = drive_steps(opts.steps, Duration::ZERO, &mut request)?;
    let n = lat.len();
    let handled = row(
        "same step in-process (StepHandler::handle)",
        lat,
        Some(allocs as f64 / n as f64),
    );
    // The whole in-process loop step (select + world step + judge + learn), through
    // the one experiment loop; runs follow each other until the steps are done.
    let mut env = crate::runs::experiment::LocalEnvironment::new(config, 1)?;
    let runs: Vec<u32> = (0..10_000).collect();
    let mut lp = agent_proc::ExperimentLoop::new(config, config.experiment.setting, &runs, 1);
    let mut lat = Vec::with_capacity(opts.steps);
    let allocs_before = ipc::allocations();
    let mut sink = |_: &agent_proc::TrialDone| Ok(());
    for i in 0..opts.warmup + opts.steps {
        let t0 = Instant::now();
        lp.step(&mut env, &mut sink)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if i >= opts.warmup {
            lat.push(t0.elapsed().as_nanos() as u64);
        }
    }
    let allocs = ipc::allocations() - allocs_before;
    Ok(vec![
        handled,
        row(
            "in-process loop step (select + step + judge + learn)",
            lat,
            Some(allocs as f64 / (opts.warmup + opts.steps) as f64),
        ),
    ])
}

fn affect_latency(
    bins: &Path,
    config: &Config,
    mode: WaitMode,
    opts: &LatencyOptions,
) -> anyhow::Result<Vec<Row>> {
    let mut bench = Bench::new(config, 1)?;
    let id = bench.session.id().to_string();
    let mode_s = mode.to_string();
    bench.spawn(
        &bins.join("affect-proc"),
        &[
            "--session",
            &id,
            "--agents",
            "1",
            "--affect",
            "oracle",
            "--wait",
            &mode_s,
        ],
    )?;
    let s = &bench.session;
    let node = s.node("world0")?;
    let views = ipc::view_service(&node, s, 0)?;
    let view_pub = views
        .publisher_builder()
        .create()
        .map_err(ipc::err("view publisher"))?;
    let wake = ipc::wake_event(&node, s)?
        .notifier_builder()
        .create()
        .map_err(ipc::err("wake notifier"))?;
    let affect = ipc::affect_service(&node, s, 0)?;
    let affect_sub = affect
        .subscriber_builder()
        .create()
        .map_err(ipc::err("affect subscriber"))?;
    let affect_listener = ipc::affect_event(&node, s, 0)?
        .listener_builder()
        .create()
        .map_err(ipc::err("affect listener"))?;
    ipc::wait_until(Duration::from_secs(10), "affect-proc to connect", || {
        views.dynamic_config().number_of_subscribers() > 0
            && affect.dynamic_config().number_of_publishers() > 0
    })?;
    let pose = |x: f32, y: f32| PoseMsg {
        x,
        y,
        heading: 12,
        _pad: [0; 3],
    };
    let mut round = Vec::with_capacity(opts.affect_samples);
    let mut one_way = Vec::with_capacity(opts.affect_samples);
    let warm = opts.affect_samples / 10;
    let mut waiter = ipc::Waiter::new(mode);
    for i in 0..(warm + opts.affect_samples) as u64 {
        let t0 = Instant::now();
        view_pub
            .send_copy(ViewMsg {
                view: View {
                    seq: i + 1,
                    agent: 0,
                    trial: 1,
                    step: i as u32 + 1,
                    before: pose(90.0, 78.0),
                    after: pose(90.0, 81.0),
                    ..Default::default()
                },
                run: 0,
                crossing: 1,
                lineage: 0,
                _pad: [0; 2],
            })
            .map_err(ipc::err("publishing a view"))?;
        ipc::notify(&wake)?;
        let got = ipc::wait_for(
            &mut waiter,
            &affect_listener,
            Duration::from_secs(5),
            || {
                let now = ipc::monotonic_ns();
                Ok(affect_sub
                    .receive()
                    .map_err(ipc::err("receiving affect"))?
                    .map(|m| (*m, now)))
            },
        )?;
        let (m, received_ns): (AffectMsg, u64) = match got {
            Ok(v) => v,
            Err(e) => bail!("no answer from affect-proc to view {}: {e:?}", i + 1),
        };
        if i >= warm as u64 {
            round.push(t0.elapsed().as_nanos() as u64);
            one_way.push(received_ns.saturating_sub(m.t_publish_ns));
        }
    }
    Ok(vec![
        row(
            format!("affect publish → agent receive, wait {mode}"),
            one_way,
            None,
        ),
        row(
            format!("view → affect-proc (oracle) → answer, wait {mode}"),
            round,
            None,
        ),
    ])
}

/// Run `f` in a fresh scratch directory `affectrl-bench-NAME-PID` under the temp
/// directory, removed afterwards whatever `f` returned.
pub(crate) fn in_scratch<T>(
    name: &str,
    f: impl FnOnce(&Path) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    let scratch =
        std::env::temp_dir().join(format!("affectrl-bench-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&scratch).with_context(|| format!("creating {}", scratch.display()))?;
    let result = f(&scratch);
    let _ = std::fs::remove_dir_all(&scratch);
    result
}

/// The default config with a bench's setting, runs and trials; not yet validated, so
/// that a bench can change more first.
pub(crate) fn bench_config(setting: Setting, runs: u32, trials: u32) -> Config {
    let mut config = Config::default();
    config.experiment.setting = setting;
    config.experiment.runs = runs;
    config.experiment.trials = trials;
    config
}

/// `config`'s runs of its setting in-process on `threads` threads, into a new results
/// folder `out`: what `affectrl run --in-process` plays.
pub(crate) fn in_process_sweep(
    config: &Config,
    out: &Path,
    threads: usize,
    progress: &mut dyn Progress,
) -> anyhow::Result<SweepSummary> {
    let setting = config.experiment.setting;
    let mut results = ResultsDir::open(out, config, &[setting])?;
    let jobs = all_jobs(&[setting], config.experiment.runs);
    let summary = run_sweep(
        config,
        &jobs,
        threads,
        &mut results,
        progress,
        &AtomicBool::new(false),
    )?;
    results.finish(summary.steps, summary.played_steps, summary.wall_s)?;
    Ok(summary)
}

pub(crate) fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

/// Run every measurement; `progress` gets each row as it is measured.
pub fn latency(opts: &LatencyOptions, mut progress: impl FnMut(&Row)) -> anyhow::Result<Report> {
    let bins = crate::runs::launcher::bin_dir(opts.bin_dir.as_deref())?;
    ipc::install_stop_handler()?;
    let config = Config::default();
    let mut rows = Vec::new();
    let mut push = |r: Row, rows: &mut Vec<Row>| {
        progress(&r);
        rows.push(r);
    };
    for r in in_process(&config, opts)? {
        push(r, &mut rows);
    }
    push(uds_round_trip(&bins, &config, opts)?, &mut rows);
    for &mode in &opts.modes {
        push(
            iox_round_trip(&bins, &config, mode, Duration::ZERO, opts)?,
            &mut rows,
        );
    }
    // An agent learns between its messages: the loop step less the world's step, as
    // measured above. A peer that answers at once hides what a wait does in a run.
    let mean = |prefix: &str| {
        rows.iter()
            .find(|r: &&Row| r.name.starts_with(prefix))
            .map_or(0.0, |r| r.mean_us)
    };
    let learn_us = (mean("in-process loop step") - mean("same step in-process")).max(0.5);
    let work = Duration::from_secs_f64(learn_us / 1e6);
    for &mode in &opts.modes {
        push(iox_round_trip(&bins, &config, mode, work, opts)?, &mut rows);
    }
    for &mode in &opts.affect_modes {
        for r in affect_latency(&bins, &config, mode, opts)? {
            push(r, &mut rows);
        }
    }
    Ok(Report {
        host: crate::results::hostname(),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        loadavg: loadavg(),
        act_bytes: std::mem::size_of::<Act>(),
        transition_bytes: std::mem::size_of::<Transition>(),
        ratios: ratios(&rows),
        rows,
    })
}
