//! `affectrl`: the one command users type. A thin shell: parse arguments, call the
//! library, print one clear line on error.

use affectrl::results::ResultsDir;
use affectrl::results::TrialRecord;
use affectrl::runs::sweep::{all_jobs, run_sweep, Progress};
use affectrl_shared::config::{Config, Preset, Setting};
use affectrl_shared::{Heading, Map, Pose};
use anyhow::{bail, Context};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Counts heap allocations (one relaxed atomic add each) for `affectrl bench`.
#[global_allocator]
static ALLOCATOR: affectrl_shared::ipc::CountingAlloc = affectrl_shared::ipc::CountingAlloc;

#[derive(Parser)]
#[command(
    name = "affectrl",
    version,
    about = "Social reward from facial expressions for a learning robot (reproduction and beyond)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run an experiment: runs of one social setting, written to a results folder. By
    /// default world, agent and affect run as separate processes over iceoryx2 (see
    /// docs/ipc.md); `--in-process` runs them in this process (same numbers).
    Run(RunArgs),
    /// Print a config (the default, a preset, or a file merged onto its preset) as TOML.
    Config(ConfigArgs),
    /// Look at the world: percepts and the map.
    World {
        #[command(subcommand)]
        command: WorldCommand,
    },
    /// Reproduce the chapter's Figure 6.2: settings none, a, b, c on all cores, then
    /// figures and summary (resumable; Ctrl-C keeps finished runs).
    Reproduce(ReproduceArgs),
    /// Redraw the figures and summary of a results folder (reads config.toml, trials.csv).
    Plot(PlotArgs),
    /// Join the results folders of the shards of one sweep into OUT.
    Merge(MergeArgs),
    /// Start a replacement affect process for a running session (IPC runs): it connects,
    /// then the session's current affect process ends; the agents keep learning through
    /// the gap (missing affect counts as neutral and is counted in trials.csv).
    Affect(AffectArgs),
    /// Measure: `bench latency` (step round trips over iceoryx2 per wait strategy, the
    /// affect latency, the same step in-process, and a Unix-socket baseline).
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// Watch a running session in the terminal (IPC runs): the maze and the agent, the
    /// trial and step, the social period, the newest expression and its intensities.
    /// Read-only; q or Ctrl-C quits.
    View(ViewArgs),
}

#[derive(Args)]
struct ViewArgs {
    /// The session id (`affectrl run --session ID`, or the id `affectrl run` prints).
    #[arg(long)]
    session: String,
    /// The agent (world/agent pair) to watch.
    #[arg(long, default_value_t = 0)]
    agent: u32,
    /// Wait for the session to start instead of failing when it is not running.
    #[arg(long)]
    wait: bool,
    /// Redraws per second.
    #[arg(long, default_value_t = 20)]
    fps: u32,
    /// Print N frames as text to stdout instead of the terminal UI (ends early when the
    /// session ends).
    #[arg(long, value_name = "N")]
    frames: Option<u64>,
    /// Size of the text frames (--frames), COLSxROWS.
    #[arg(long, default_value = "80x24", value_parser = affectrl::view::parse_size)]
    size: (u16, u16),
}

#[derive(Args)]
struct AffectArgs {
    /// The session id (printed by `affectrl run` at the start).
    #[arg(long)]
    session: String,
    /// The new source: oracle, noisy-oracle, replay:FILE, camera[:INDEX], video:FILE,
    /// images:DIR or python:MODULE:FUNCTION (noisy-oracle takes its parameters from the
    /// session's config).
    #[arg(long, default_value = "oracle")]
    source: String,
    /// Record every published sample to this JSONL file.
    #[arg(long)]
    record: Option<PathBuf>,
    /// For python:MODULE:FUNCTION: the frames (camera:0, video:FILE, images:DIR).
    #[arg(long)]
    frames: Option<String>,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// World↔agent step round trip over iceoryx2 for each wait strategy, the affect
    /// publish→receive latency, the same step in-process, and a Unix-domain-socket round
    /// trip of the same bytes; prints one table (µs) and writes it as JSON.
    Latency {
        /// Measured round trips per row.
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Round trips before measuring.
        #[arg(long, default_value_t = 2_000)]
        warmup: usize,
        /// Wait strategies to measure (block, spin:N, poll).
        #[arg(long, value_delimiter = ',', default_value = "block,spin:1000,poll")]
        modes: Vec<affectrl_shared::ipc::WaitMode>,
        /// Affect samples measured.
        #[arg(long, default_value_t = 2_000)]
        affect_samples: usize,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-latency.json")]
        json: PathBuf,
    },
}

#[derive(Args)]
struct ReproduceArgs {
    #[command(flatten)]
    source: ConfigSource,
    /// Runs per setting (experiment.runs is ignored here).
    #[arg(long, default_value_t = affectrl::runs::reproduce::DEFAULT_RUNS)]
    runs: u32,
    /// Trials per run (overrides experiment.trials).
    #[arg(long)]
    trials: Option<u32>,
    /// Base seed (overrides experiment.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Results folder (resumed if it holds results of the same config).
    #[arg(long, default_value = affectrl::runs::reproduce::DEFAULT_OUT)]
    out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Run only the I-th of N disjoint slices of the runs (run k goes to shard k mod N).
    #[arg(long, value_parser = affectrl::results::shard::Shard::parse)]
    shard: Option<affectrl::results::shard::Shard>,
}

#[derive(Args)]
struct PlotArgs {
    /// A results folder.
    dir: PathBuf,
    /// Write figures and summaries here instead of into DIR.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct MergeArgs {
    /// The new merged results folder.
    out: PathBuf,
    /// The shard folders.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
}

#[derive(Args, Clone)]
struct ConfigSource {
    /// A TOML config file; keys it leaves out come from its `preset` (default: calibrated).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Start from a named preset: calibrated (default) or chapter-literal.
    #[arg(long)]
    preset: Option<String>,
}

impl ConfigSource {
    fn load(&self) -> anyhow::Result<Config> {
        match (&self.config, &self.preset) {
            (Some(_), Some(_)) => bail!("--config and --preset cannot be combined: set `preset = \"…\"` inside the config file"),
            (Some(path), None) => Ok(Config::from_file(path)?),
            (None, Some(name)) => Ok(Preset::parse(name)?.config()),
            (None, None) => Ok(Config::default()),
        }
    }
}

#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    source: ConfigSource,
    /// Run world, agent and oracle in this process (fast; identical numbers).
    #[arg(long)]
    in_process: bool,
    /// Social setting: none, a, b or c.
    #[arg(long, value_parser = parse_setting)]
    setting: Option<Setting>,
    /// Number of runs (overrides experiment.runs).
    #[arg(long)]
    runs: Option<u32>,
    /// Trials per run (overrides experiment.trials).
    #[arg(long)]
    trials: Option<u32>,
    /// Base seed (overrides experiment.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// The affect source (overrides affect.source): oracle, noisy-oracle, replay:FILE,
    /// camera[:INDEX], video:FILE, images:DIR, python:MODULE:FUNCTION. Live sources
    /// need a build with Python (`cargo build --release --workspace`).
    #[arg(long)]
    affect: Option<String>,
    /// A map file in the text format (overrides world.map).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Results folder (resumed if it holds results of the same config).
    #[arg(long)]
    out: PathBuf,
    /// Worker threads for in-process runs (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// IPC: world/agent pairs (one affect process serves all); the runs are split over
    /// them (seeds are per run, so the numbers do not change).
    #[arg(long, default_value_t = 1)]
    agents: u32,
    /// IPC: the session id (letters and digits, at most 12; default: a fresh one).
    #[arg(long)]
    session: Option<String>,
    /// IPC: how world and agent wait for each other: block (default), spin, spin:N
    /// (N polls, then block) or poll (busy; needs a core per process).
    #[arg(long, default_value = "block")]
    wait: affectrl_shared::ipc::WaitMode,
    /// IPC: longest wait (ms) for the judgement of a step; then it counts as missing.
    #[arg(long, default_value_t = 2000)]
    affect_timeout_ms: u64,
    /// IPC: longest wait (ms) for every process to connect.
    #[arg(long, default_value_t = 30_000)]
    connect_timeout_ms: u64,
    /// IPC: when the affect process dies: stop (end the session) or continue (the
    /// agents go on with missing affect until `affectrl affect --session ID` connects).
    #[arg(long, default_value = "stop")]
    on_affect_exit: affectrl::runs::launcher::OnAffectExit,
}

#[derive(Args)]
struct ConfigArgs {
    #[command(flatten)]
    source: ConfigSource,
}

#[derive(Subcommand)]
enum WorldCommand {
    /// Print the 24 percept values at a pose as JSON (path, wall, food × 8 points).
    Percept {
        #[arg(long, allow_negative_numbers = true)]
        x: f32,
        #[arg(long, allow_negative_numbers = true)]
        y: f32,
        /// 0 east, 4 north, 8 west, 12 south.
        #[arg(long)]
        heading: u8,
        #[arg(long)]
        map: Option<PathBuf>,
    },
    /// Draw the map, and the agent if a pose is given.
    Show {
        #[arg(long)]
        map: Option<PathBuf>,
        #[arg(long, requires = "y", allow_negative_numbers = true)]
        x: Option<f32>,
        #[arg(long, requires = "x", allow_negative_numbers = true)]
        y: Option<f32>,
        #[arg(long, default_value_t = 8)]
        heading: u8,
    },
}

fn parse_setting(s: &str) -> Result<Setting, String> {
    Setting::parse(s).ok_or_else(|| format!("unknown setting {s:?} (none, a, b or c)"))
}

fn read_map(path: &PathBuf) -> anyhow::Result<String> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading map {}", path.display()))?;
    Map::parse(&text).with_context(|| format!("map {}", path.display()))?;
    Ok(text)
}

fn world_config(map: &Option<PathBuf>) -> anyhow::Result<Config> {
    let mut c = Config::default();
    if let Some(path) = map {
        c.world.map = read_map(path)?;
    }
    Ok(c)
}

fn heading(h: u8) -> anyhow::Result<Heading> {
    Heading::new(h).with_context(|| format!("--heading {h} is not in 0..=15"))
}

struct Bar(indicatif::ProgressBar);
impl Progress for Bar {
    fn run_done(&mut self, done: usize, total: usize, _steps: u64) {
        self.0.set_length(total as u64);
        self.0.set_position(done as u64);
    }
}

fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            // A second Ctrl-C: leave now.
            std::process::exit(130);
        }
        eprintln!("affectrl: stopping; finished runs are kept, rerun the same command to resume");
    })
    .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let mut config = args.source.load()?;
    if let Some(s) = args.setting {
        config.experiment.setting = s;
    }
    if let Some(n) = args.runs {
        config.experiment.runs = n;
    }
    if let Some(n) = args.trials {
        config.experiment.trials = n;
    }
    if let Some(s) = args.seed {
        config.experiment.seed = s;
    }
    if let Some(path) = &args.map {
        config.world.map = read_map(path)?;
    }
    if let Some(source) = &args.affect {
        config.affect.source = source.clone();
    }
    config.validate()?;
    if !args.in_process {
        return run_ipc(args, config);
    }
    let setting = config.experiment.setting;
    let mut results = ResultsDir::open(&args.out, &config, &[setting])?;
    let jobs = all_jobs(&[setting], config.experiment.runs);
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let stop = stop_flag()?;
    let bar = indicatif::ProgressBar::new(jobs.len() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} runs  {elapsed} elapsed, ~{eta} left",
        )
        .expect("valid template"),
    );
    let mut progress = Bar(bar);
    let summary = run_sweep(&config, &jobs, threads, &mut results, &mut progress, &stop)?;
    progress.0.finish_and_clear();
    if stop.load(Ordering::SeqCst) {
        bail!(
            "interrupted after {} runs; rerun the same command to resume {}",
            summary.runs,
            args.out.display()
        );
    }
    let dir = results.path().to_path_buf();
    results.finish(summary.steps, summary.wall_s)?;
    let records = affectrl::results::read_trials(&dir.join(affectrl::results::TRIALS_FILE))?;
    print_summary(&records, config.experiment.trials);
    println!(
        "{} runs, {} steps in {:.2} s: {:.0} steps/s ({} threads) → {}",
        summary.runs,
        summary.steps,
        summary.wall_s,
        summary.steps_per_s(),
        threads,
        dir.display()
    );
    Ok(())
}

/// Mean and median steps of the first 10 and last 20 trials, with censored counts.
fn print_summary(records: &[TrialRecord], trials: u32) {
    let block = |lo: u32, hi: u32| {
        let mut v: Vec<u32> = records
            .iter()
            .filter(|r| (lo..=hi).contains(&r.trial))
            .map(|r| r.steps)
            .collect();
        let censored = records
            .iter()
            .filter(|r| (lo..=hi).contains(&r.trial) && r.censored)
            .count();
        v.sort_unstable();
        let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len().max(1) as f64;
        let median = v.get(v.len() / 2).copied().unwrap_or(0);
        (mean, median, censored)
    };
    let first = block(1, 10.min(trials));
    let last = block(trials.saturating_sub(19).max(1), trials);
    println!(
        "trials 1-10: mean {:.0} median {} censored {}; last 20: mean {:.0} median {} censored {}; ratio {:.2}",
        first.0,
        first.1,
        first.2,
        last.0,
        last.1,
        last.2,
        last.0 / first.0.max(1e-9)
    );
}

/// `affectrl run` without `--in-process`: the process trio over iceoryx2.
fn run_ipc(args: RunArgs, config: Config) -> anyhow::Result<()> {
    use affectrl::runs::launcher::{launch, LaunchOptions};
    use std::time::Duration;
    let trials = config.experiment.trials;
    let options = LaunchOptions {
        config,
        out: args.out.clone(),
        agents: args.agents,
        session: args.session,
        wait: args.wait,
        affect_timeout: Duration::from_millis(args.affect_timeout_ms),
        connect_timeout: Duration::from_millis(args.connect_timeout_ms),
        on_affect_exit: args.on_affect_exit,
        bin_dir: None,
    };
    let summary = launch(&options)?;
    let records = affectrl::results::read_trials(&args.out.join(affectrl::results::TRIALS_FILE))?;
    print_summary(&records, trials);
    println!(
        "{} runs, {} steps in {:.2} s: {:.0} steps/s ({} world/agent pairs over iceoryx2, session {}, startup {:.0} ms) → {}",
        summary.runs,
        summary.steps,
        summary.wall_s,
        summary.steps_per_s(),
        summary.agents,
        summary.session,
        summary.startup_s * 1e3,
        args.out.display()
    );
    Ok(())
}

/// `affectrl affect --session ID --source S`: a replacement affect process.
fn affect(args: AffectArgs) -> anyhow::Result<()> {
    use affect_proc::publish::{publish, PublishEnd, PublishOptions};
    use affectrl_shared::ipc;
    ipc::init_iox_logging();
    ipc::install_stop_handler()?;
    let session = ipc::Session::new(&args.session)?;
    let info = session.read_info()?;
    let config = ipc::load_config(&session, None)?;
    let frames = args
        .frames
        .as_deref()
        .map(affect_proc::FrameSpec::parse)
        .transpose()?;
    let options = PublishOptions {
        source: args.source.clone(),
        agents: info.agents,
        record: args.record,
        retire_others: true,
        follow_launcher: true,
        live: affect_proc::LiveOptions {
            frames,
            realtime: true,
            ..Default::default()
        },
    };
    eprintln!(
        "affectrl: affect source {} takes over session {} ({} agents)",
        args.source, args.session, info.agents
    );
    let (end, s) = publish(&session, &config, &options)?;
    let how = match end {
        PublishEnd::Stopped => "stopped",
        PublishEnd::Retired => "retired by another replacement",
        PublishEnd::SessionGone => "the session ended",
    };
    eprintln!(
        "affectrl affect: {how}; {} views, {} judgements, {} abstentions; {}",
        s.views, s.judgements, s.abstentions, s.rejections
    );
    Ok(())
}

fn bench(command: BenchCommand) -> anyhow::Result<()> {
    match command {
        BenchCommand::Latency {
            steps,
            warmup,
            modes,
            affect_samples,
            json,
        } => {
            let opts = affectrl::bench::LatencyOptions {
                steps,
                warmup,
                modes,
                affect_samples,
                bin_dir: None,
            };
            affectrl_shared::ipc::init_iox_logging();
            let report = affectrl::bench::latency(&opts, |r| {
                eprintln!("measured: {} (p50 {:.2} µs)", r.name, r.p50_us)
            })?;
            print!("{}", affectrl::bench::table(&report));
            std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")
                .with_context(|| format!("writing {}", json.display()))?;
            println!("→ {}", json.display());
            Ok(())
        }
    }
}

fn reproduce(args: ReproduceArgs) -> anyhow::Result<()> {
    let mut config = args.source.load()?;
    config.experiment.runs = args.runs;
    if let Some(n) = args.trials {
        config.experiment.trials = n;
    }
    if let Some(s) = args.seed {
        config.experiment.seed = s;
    }
    let opts = affectrl::runs::reproduce::Options {
        config,
        out: args.out,
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
        shard: args.shard,
        progress: true,
    };
    let stop = stop_flag()?;
    let outcome = affectrl::runs::reproduce::reproduce(&opts, &stop)?;
    print!(
        "{}",
        affectrl::runs::reproduce::outcome_text(&opts, &outcome)
    );
    if let affectrl::runs::reproduce::Outcome::Interrupted { .. } = outcome {
        std::process::exit(130);
    }
    Ok(())
}

fn plot(args: PlotArgs) -> anyhow::Result<()> {
    let out = args.out.unwrap_or_else(|| args.dir.clone());
    let report = affectrl::analysis::report::write_report(&args.dir, &out)?;
    for f in &report.files {
        println!("{}", f.display());
    }
    Ok(())
}

fn merge(args: MergeArgs) -> anyhow::Result<()> {
    let m = affectrl::results::merge::merge(&args.out, &args.dirs)?;
    for (dir, setting, run) in &m.dropped_partial {
        eprintln!(
            "affectrl: left out partial run {run} of setting {setting} in {}",
            dir.display()
        );
    }
    let runs: Vec<String> = m.runs.iter().map(|(s, n)| format!("{s} {n}")).collect();
    println!("merged runs: {} → {}", runs.join(", "), args.out.display());
    if !m.missing.is_empty() {
        eprintln!(
            "affectrl: {} runs of the sweep are in no folder (e.g. run {} of setting {}); merge the missing shards too, or run `affectrl reproduce --out {}` with the same config to complete them",
            m.missing.len(),
            m.missing[0].1,
            m.missing[0].0,
            args.out.display()
        );
    }
    let report = affectrl::analysis::report::write_report(&args.out, &args.out)?;
    println!(
        "report: {} files in {}",
        report.files.len(),
        args.out.display()
    );
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run(args),
        Command::Config(args) => args.source.load().map(|c| print!("{}", c.to_toml())),
        Command::Reproduce(args) => reproduce(args),
        Command::Plot(args) => plot(args),
        Command::Merge(args) => merge(args),
        Command::Affect(args) => affect(args),
        Command::Bench { command } => bench(command),
        Command::View(a) => affectrl::view::run(&affectrl::view::Options {
            session: a.session,
            agent: a.agent,
            wait: a.wait,
            fps: a.fps,
            frames: a.frames,
            size: a.size,
        }),
        Command::World { command } => match command {
            WorldCommand::Percept {
                x,
                y,
                heading: h,
                map,
            } => (|| {
                let c = world_config(&map)?;
                let world = world_proc::World::new(&c.world)?;
                let v = world.percept_at(Pose {
                    x,
                    y,
                    heading: heading(h)?,
                });
                println!("{}", serde_json::to_string(&v.to_vec())?);
                Ok(())
            })(),
            WorldCommand::Show {
                map,
                x,
                y,
                heading: h,
            } => (|| {
                let c = world_config(&map)?;
                let m = c.map()?;
                let pose = match (x, y) {
                    (Some(x), Some(y)) => Some(Pose {
                        x,
                        y,
                        heading: heading(h)?,
                    }),
                    _ => {
                        let (x, y) = m.start().centre(c.world.cell_size);
                        Some(Pose {
                            x,
                            y,
                            heading: heading(c.world.start_heading)?,
                        })
                    }
                };
                print!(
                    "{}",
                    affectrl::view::show::draw(&m, pose, c.world.cell_size)
                );
                Ok(())
            })(),
        },
    };
    if let Err(e) = result {
        eprintln!("affectrl: {e:#}");
        std::process::exit(2);
    }
}
