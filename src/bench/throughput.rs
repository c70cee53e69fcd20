//! `affectrl bench throughput`: steps per second of the same experiment in-process (on 1
//! and 2 threads) and over the process trio (for each number of agents, each layout and
//! each wait strategy), in one run on this machine. One table printed, the same numbers
//! written as JSON.
//!
//! Every case runs the same runs and trials of one setting into a fresh results folder
//! under a scratch directory (removed at the end): in-process through the sweep that
//! `affectrl run --in-process --threads T` uses, the trio through the launcher that
//! `affectrl run --agents N --wait W` uses, batched (one world process and one agent
//! process for all N agents, `--pairs 1`) and one pair per agent (`--pairs N`; for N = 1
//! the layouts are the same and only the batched row is run). Steps/s of the trio count from "every port
//! connected" to the last record (the launcher's `wall_s`, as in `meta.json`), so the
//! process start-up is not in it; in-process counts the whole sweep.
//!
//! With `--rounds R` every case is played R times, the cases taking turns (round r
//! starts at the r-th case, so no case is always the first), and a row is the case's
//! median round (its waits, steps/s and ratios), with every round's steps/s beneath:
//! on a machine shared with other work one play of a case can differ 2-3× from the next.

use crate::runs::launcher::{launch, LaunchOptions};
use crate::runs::sweep::NoProgress;
use affectrl_ipc::WaitMode;
use affectrl_shared::config::Setting;
use anyhow::Context;
use serde::Serialize;
use std::path::PathBuf;

/// Options of `affectrl bench throughput`.
#[derive(Debug, Clone)]
pub struct ThroughputOptions {
    pub setting: Setting,
    pub runs: u32,
    pub trials: u32,
    /// In-process thread counts.
    pub threads: Vec<usize>,
    /// Trio sizes (`--agents N`).
    pub agents: Vec<u32>,
    /// Trio wait strategies.
    pub modes: Vec<WaitMode>,
    /// Trio layouts.
    pub layouts: Vec<Layout>,
    /// Times every case is played, in turns (each round in another order); a row
    /// reports the median round.
    pub rounds: u32,
    pub bin_dir: Option<PathBuf>,
}

/// How the trio's agents are spread over world/agent process pairs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Layout {
    /// One world process and one agent process step all agents (`--pairs 1`), in two
    /// halves that take turns (`--overlap true`, the default).
    Batched,
    /// Batched in one batch per step, the learner waiting for the world
    /// (`--overlap false`).
    Serial,
    /// Batched, the agent process learning on two threads (`--threads 2`).
    Threads,
    /// One world/agent process pair per agent (`--pairs N`).
    Pairs,
}

impl Layout {
    pub fn name(self) -> &'static str {
        match self {
            Layout::Batched => "batched",
            Layout::Serial => "serial",
            Layout::Threads => "threads",
            Layout::Pairs => "pairs",
        }
    }
}

impl Default for ThroughputOptions {
    fn default() -> Self {
        ThroughputOptions {
            setting: Setting::B,
            runs: 16,
            trials: 5,
            threads: vec![1, 2],
            agents: vec![1, 2, 4, 8, 16],
            modes: vec![
                WaitMode::Auto,
                WaitMode::Block,
                WaitMode::Spin(1000),
                WaitMode::Poll,
            ],
            layouts: vec![
                Layout::Batched,
                Layout::Serial,
                Layout::Threads,
                Layout::Pairs,
            ],
            rounds: 1,
            bin_dir: None,
        }
    }
}

/// One measured case.
#[derive(Debug, Clone, Serialize)]
pub struct Case {
    /// `in-process` or `trio`.
    pub kind: String,
    /// In-process threads (trio: the learner threads of each agent process).
    pub threads: usize,
    /// Trio agents (in-process: 0).
    pub agents: u32,
    /// Trio world/agent process pairs (in-process: 0).
    pub pairs: u32,
    /// Trio wait strategy (in-process: empty).
    pub wait: String,
    /// Trio: each learner thread's agents in two halves taking turns (`ipc.overlap`).
    pub overlap: bool,
    pub steps: u64,
    pub wall_s: f64,
    pub steps_per_s: f64,
    /// Steps/s of each round, in the order they were played (`steps_per_s`, `steps`
    /// and `wall_s` are the median round's).
    pub rounds: Vec<f64>,
    /// Steps/s over in-process on one thread, and on two threads (if measured).
    pub vs_in_process_1: Option<f64>,
    pub vs_in_process_2: Option<f64>,
    /// `/proc/loadavg` (1, 5, 15 min) when the case ended.
    pub loadavg: String,
    /// Trio: what each waiter of each process did (spun, blocked, crowded, budget).
    pub waits: Vec<affectrl_ipc::WaitReport>,
}

impl Case {
    /// A measured case; the ratios and the load are filled in by `measure`.
    fn measured(
        kind: &str,
        (threads, agents, pairs): (usize, u32, u32),
        wait: String,
        (steps, wall_s, steps_per_s): (u64, f64, f64),
    ) -> Case {
        Case {
            kind: kind.into(),
            threads,
            agents,
            pairs,
            wait,
            overlap: false,
            steps,
            wall_s,
            steps_per_s,
            rounds: vec![steps_per_s],
            vs_in_process_1: None,
            vs_in_process_2: None,
            loadavg: String::new(),
            waits: Vec::new(),
        }
    }
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct ThroughputReport {
    pub host: String,
    pub cpus: usize,
    pub setting: String,
    pub runs: u32,
    pub trials: u32,
    /// Rounds each case was played (its row: the median round).
    pub rounds: u32,
    pub loadavg_start: String,
    pub cases: Vec<Case>,
}

fn loadavg() -> String {
    super::loadavg()
}

/// Run every case; `progress` gets each as it is measured.
pub fn throughput(
    opts: &ThroughputOptions,
    mut progress: impl FnMut(&Case),
) -> anyhow::Result<ThroughputReport> {
    super::in_scratch("throughput", |scratch| {
        measure(opts, scratch, &mut progress)
    })
}

fn measure(
    opts: &ThroughputOptions,
    scratch: &std::path::Path,
    progress: &mut impl FnMut(&Case),
) -> anyhow::Result<ThroughputReport> {
    let config = super::bench_config(opts.setting, opts.runs, opts.trials);
    config.validate()?;
    let loadavg_start = loadavg();
    let plan = plan(opts);
    let rounds = opts.rounds.max(1) as usize;
    let mut played: Vec<Vec<Case>> = vec![Vec::new(); plan.len()];
    for round in 0..rounds {
        // Each round starts at another case, so that no case is always the first
        // after a pause (or always follows the same one).
        for i in (0..plan.len()).map(|i| (i + round) % plan.len()) {
            let out = scratch.join(format!("round-{round}-case-{i}"));
            let case = play(&plan[i], &config, &out, opts)?;
            progress(&case);
            played[i].push(case);
        }
    }
    let mut cases: Vec<Case> = played.into_iter().map(median_case).collect();
    let base = |threads: usize| {
        cases
            .iter()
            .find(|c| c.kind == "in-process" && c.threads == threads)
            .map(|c| c.steps_per_s)
    };
    let base = [base(1), base(2)];
    for c in &mut cases {
        c.vs_in_process_1 = base[0].map(|b| c.steps_per_s / b);
        c.vs_in_process_2 = base[1].map(|b| c.steps_per_s / b);
    }
    // Every case plays the same runs: the same steps, or something differs.
    if let Some(odd) = cases.iter().find(|c| c.steps != cases[0].steps) {
        anyhow::bail!(
            "{} (threads {}, agents {}, pairs {}, wait {}) took {} steps, {} took {}: the cases do not play the same runs",
            odd.kind, odd.threads, odd.agents, odd.pairs, odd.wait, odd.steps, cases[0].kind, cases[0].steps
        );
    }
    Ok(ThroughputReport {
        host: crate::results::hostname(),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        setting: opts.setting.to_string(),
        runs: opts.runs,
        trials: opts.trials,
        rounds: rounds as u32,
        loadavg_start,
        cases,
    })
}

/// One case of the bench: in-process on `threads`, or the trio.
enum CaseSpec {
    InProcess {
        threads: usize,
    },
    Trio {
        agents: u32,
        pairs: u32,
        threads: u32,
        overlap: bool,
        mode: WaitMode,
    },
}

/// The cases of `opts`, in the order of the table.
fn plan(opts: &ThroughputOptions) -> Vec<CaseSpec> {
    let mut plan: Vec<CaseSpec> = opts
        .threads
        .iter()
        .map(|&threads| CaseSpec::InProcess { threads })
        .collect();
    for &agents in &opts.agents {
        for &layout in &opts.layouts {
            let (pairs, threads) = match layout {
                Layout::Serial | Layout::Threads | Layout::Pairs
                    if agents == 1 && opts.layouts.contains(&Layout::Batched) =>
                {
                    continue
                }
                Layout::Batched | Layout::Serial => (1, 1),
                Layout::Threads => (1, 2.min(agents)),
                Layout::Pairs => (agents, 1),
            };
            for &mode in &opts.modes {
                plan.push(CaseSpec::Trio {
                    agents,
                    pairs,
                    threads,
                    overlap: layout != Layout::Serial,
                    mode,
                });
            }
        }
    }
    plan
}

/// Play one case into the fresh folder `out`.
fn play(
    spec: &CaseSpec,
    config: &affectrl_shared::config::Config,
    out: &std::path::Path,
    opts: &ThroughputOptions,
) -> anyhow::Result<Case> {
    let mut case = match *spec {
        CaseSpec::InProcess { threads } => {
            let s = super::in_process_sweep(config, out, threads, &mut NoProgress)?;
            Case::measured(
                "in-process",
                (threads, 0, 0),
                String::new(),
                (s.steps, s.wall_s, s.steps_per_s()),
            )
        }
        CaseSpec::Trio {
            agents,
            pairs,
            threads,
            overlap,
            mode,
        } => {
            let mut c = config.clone();
            c.ipc.wait = mode;
            c.ipc.overlap = overlap;
            let s = launch(&LaunchOptions {
                config: c,
                out: out.to_path_buf(),
                agents,
                pairs,
                session: None,
                bin_dir: opts.bin_dir.clone(),
                hold_for_clients: 0,
                threads,
                share: Vec::new(),
                shared_trials: 0,
            })
            .with_context(|| {
                format!("the trio with {agents} agents in {pairs} pairs on {threads} learner threads, wait {mode}")
            })?;
            let mut case = Case::measured(
                "trio",
                (threads as usize, agents, pairs),
                mode.to_string(),
                (s.steps, s.wall_s, s.steps_per_s()),
            );
            case.overlap = overlap;
            case.waits = s.waits;
            case
        }
    };
    case.loadavg = loadavg();
    Ok(case)
}

/// The round of median steps/s stands for the case (the lower middle one of an even
/// count), carrying every round's steps/s.
fn median_case(mut played: Vec<Case>) -> Case {
    let rounds: Vec<f64> = played.iter().map(|c| c.steps_per_s).collect();
    let mut order: Vec<usize> = (0..played.len()).collect();
    order.sort_by(|&a, &b| rounds[a].total_cmp(&rounds[b]));
    let mut median = played.swap_remove(order[(order.len() - 1) / 2]);
    median.rounds = rounds;
    median
}

/// The table as text.
pub fn throughput_table(r: &ThroughputReport) -> String {
    let mut s = format!(
        "throughput on {} ({} CPUs, load at start {}), setting {}, {} runs × {} trials{}\n",
        r.host,
        r.cpus,
        r.loadavg_start,
        r.setting,
        r.runs,
        r.trials,
        if r.rounds > 1 {
            format!(", each case the median of {} rounds taking turns", r.rounds)
        } else {
            String::new()
        }
    );
    s += &format!(
        "{:<52} {:>10} {:>8} {:>11} {:>9} {:>9}  {}\n",
        "what", "steps", "s", "steps/s", "/ in-1", "/ in-2", "load after"
    );
    let ratio = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    for c in &r.cases {
        let what = match c.kind.as_str() {
            "trio" => format!(
                "trio, {} agents, {}, wait {}",
                c.agents,
                if c.pairs == 1 && !c.overlap && c.agents > 1 {
                    "serial".to_string()
                } else if c.pairs == 1 && c.threads > 1 {
                    format!("batched on {} threads", c.threads)
                } else if c.pairs == 1 {
                    "batched".to_string()
                } else {
                    format!("{} pairs", c.pairs)
                },
                c.wait
            ),
            _ => format!("in-process, {} thread(s)", c.threads),
        };
        s += &format!(
            "{:<52} {:>10} {:>8.2} {:>11.0} {:>9} {:>9}  {}\n",
            what,
            c.steps,
            c.wall_s,
            c.steps_per_s,
            ratio(c.vs_in_process_1),
            ratio(c.vs_in_process_2),
            c.loadavg
        );
        if c.rounds.len() > 1 {
            let each: Vec<String> = c.rounds.iter().map(|v| format!("{v:.0}")).collect();
            s += &format!(
                "    rounds (steps/s, in the order played): {}\n",
                each.join(", ")
            );
        }
        for w in c.waits.iter().filter(|w| w.spun + w.blocked > 0) {
            s += &format!("    {w}\n");
        }
    }
    for (what, value) in default_vs_best(r) {
        s += &format!("{what:<80} {value:>7.2}\n");
    }
    s
}

/// For each trio size and layout run with the default wait and a fixed one: the
/// default's steps/s over the best fixed mode's (`block`, `spin:N`, `poll`) in this run.
pub fn default_vs_best(r: &ThroughputReport) -> Vec<(String, f64)> {
    let default = WaitMode::default().to_string();
    let mut out = Vec::new();
    for c in r
        .cases
        .iter()
        .filter(|c| c.kind == "trio" && c.wait == default)
    {
        let same = |o: &&Case| {
            o.kind == "trio"
                && (o.agents, o.pairs, o.threads, o.overlap)
                    == (c.agents, c.pairs, c.threads, c.overlap)
                && o.wait != default
        };
        let best = r
            .cases
            .iter()
            .filter(same)
            .max_by(|a, b| a.steps_per_s.total_cmp(&b.steps_per_s));
        if let Some(b) = best {
            out.push((
                format!(
                    "trio, {} agents, {} pairs, {} threads: {default} / best fixed mode ({})",
                    c.agents, c.pairs, c.threads, b.wait
                ),
                c.steps_per_s / b.steps_per_s,
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn played(steps_per_s: f64) -> Case {
        Case::measured("trio", (1, 1, 1), "auto".into(), (100, 1.0, steps_per_s))
    }

    #[test]
    fn a_case_of_several_rounds_is_its_median_round_carrying_every_round() {
        let c = median_case(vec![played(300.0), played(100.0), played(200.0)]);
        assert_eq!(c.steps_per_s, 200.0);
        assert_eq!(c.rounds, [300.0, 100.0, 200.0]);
        // An even count: the lower middle round.
        let c = median_case(vec![played(4.0), played(1.0), played(3.0), played(2.0)]);
        assert_eq!(c.steps_per_s, 2.0);
    }
}
