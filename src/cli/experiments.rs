//! `affectrl run` (in-process, or over the process trio) and `affectrl reproduce`.

use super::overrides::ConfigArgs;
use super::ExitStatus;
use crate::progress::Reporter;
use crate::results::shard::Shard;
use crate::results::{read_trials, ResultsDir, TrialRecord, TRIALS_FILE};
use crate::runs::launcher::{default_agents, launch, LaunchOptions};
use crate::runs::reproduce::{self, Outcome, DEFAULT_OUT, DEFAULT_RUNS};
use crate::runs::sweep::{all_jobs, run_sweep};
use affectrl_ipc::cli::IpcArgs;
use affectrl_shared::Config;
use anyhow::{bail, Context};
use clap::Args;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Run world, agent and oracle in this process (fast; identical numbers).
    #[arg(long)]
    pub in_process: bool,
    /// Results folder (resumed if it holds results of the same config).
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads for in-process runs (default: all cores); over the trio, the
    /// learner threads of each agent process (its agents split over them; default 1).
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub ipc: IpcArgs,
    /// IPC: split the `--agents` over this many world/agent process pairs (default 1:
    /// one world process and one agent process step all agents in batches; `--pairs N`
    /// with `--agents N` is one pair per agent, which spreads the learners over cores).
    #[arg(long, value_name = "P")]
    pub pairs: Option<u32>,
    /// IPC: hold the first step until N clients subscribe to the session's results
    /// (`Client.results()` in Python, a `results` subscriber in Rust or `iox2`), so that
    /// none of them misses a step; waits at most --connect-timeout-ms for them.
    #[arg(long, value_name = "N")]
    pub hold_for_clients: Option<u32>,
}

#[derive(Args)]
pub struct ReproduceArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Results folder (resumed if it holds results of the same config).
    #[arg(long, default_value = DEFAULT_OUT)]
    pub out: PathBuf,
    /// Worker threads (default: all cores); with --ipc, the learner threads of each
    /// agent process (default 1).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run only the I-th of N disjoint slices of the runs (run k goes to shard k mod N).
    #[arg(long, value_parser = Shard::parse)]
    pub shard: Option<Shard>,
    /// Run over the process trio (one session per setting; the same trials.csv).
    #[arg(long)]
    pub ipc: bool,
    #[command(flatten)]
    pub ipc_args: IpcArgs,
    /// IPC: split the `--agents` over this many world/agent process pairs (default 1).
    #[arg(long, value_name = "P")]
    pub pairs: Option<u32>,
}

/// Learner threads of each agent process over the trio (`--threads`, default 1).
fn learner_threads(explicit: Option<usize>) -> anyhow::Result<u32> {
    let max = agent_proc::drive::MAX_LEARNER_THREADS;
    match explicit {
        None => Ok(1),
        Some(t) if (1..=max as usize).contains(&t) => Ok(t as u32),
        Some(t) => bail!(
            "--threads {t} must be in 1..={max} over the process trio (learner threads of each agent process)"
        ),
    }
}

fn threads(explicit: Option<usize>) -> usize {
    explicit.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Ctrl-C sets the flag (finished runs are kept); a second Ctrl-C leaves at once.
fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        affectrl_ipc::say!(
            "affectrl: stopping; finished runs are kept, rerun the same command to resume"
        );
    })
    .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

/// The IPC flags given (`--pairs` among them); [`refuse_ipc_flags`] names them where
/// they do not apply.
fn ipc_flags(ipc: &IpcArgs, pairs: Option<u32>, hold: Option<u32>) -> Vec<&'static str> {
    let mut flags = ipc.given();
    if pairs.is_some() {
        flags.push("--pairs");
    }
    if hold.is_some() {
        flags.push("--hold-for-clients");
    }
    flags
}

/// "`--wait, --pairs apply only to TARGET; FIX`", FIX made from "it" or "them".
fn refuse_ipc_flags(
    flags: &[&str],
    target: &str,
    fix: impl Fn(&str) -> String,
) -> anyhow::Result<()> {
    if flags.is_empty() {
        return Ok(());
    }
    let one = flags.len() == 1;
    bail!(
        "{} {} only to {target}; {}",
        flags.join(", "),
        if one { "applies" } else { "apply" },
        fix(if one { "it" } else { "them" })
    )
}

/// `affectrl run`: over the process trio, or in this process with `--in-process`.
pub fn run(args: RunArgs) -> anyhow::Result<ExitStatus> {
    if args.in_process {
        refuse_ipc_flags(
            &ipc_flags(&args.ipc, args.pairs, args.hold_for_clients),
            "the process trio",
            |it| format!("drop {it} or drop --in-process"),
        )?;
    }
    let mut config = args.config.load()?;
    args.ipc.apply_to(&mut config);
    config.validate()?;
    if !args.in_process {
        return run_ipc(args, config);
    }
    let setting = config.experiment.setting;
    let mut results = ResultsDir::open(&args.out, &config, &[setting])?;
    let jobs = all_jobs(&[setting], config.experiment.runs);
    let threads = threads(args.threads);
    let stop = stop_flag()?;
    let resumed = jobs
        .iter()
        .filter(|j| results.done.contains(&(j.setting, j.run)))
        .count();
    let mut progress = Reporter::new(
        true,
        jobs.len() - resumed,
        config.experiment.trials,
        resumed,
    );
    let summary = run_sweep(&config, &jobs, threads, &mut results, &mut progress, &stop)?;
    progress.finish();
    if stop.load(Ordering::SeqCst) {
        bail!(
            "interrupted after {} runs; rerun the same command to resume {}",
            summary.runs,
            args.out.display()
        );
    }
    let dir = results.path().to_path_buf();
    results.finish(summary.steps, summary.played_steps, summary.wall_s)?;
    let records = read_trials(&dir.join(TRIALS_FILE))?;
    println!("{}", summary_line(&records, config.experiment.trials));
    println!(
        "{} runs, {} steps in {:.2} s: {:.0} steps/s ({} threads) → {}",
        summary.runs,
        summary.steps,
        summary.wall_s,
        summary.steps_per_s(),
        threads,
        dir.display()
    );
    Ok(0)
}

/// `affectrl run` without `--in-process`: the process trio over iceoryx2.
fn run_ipc(args: RunArgs, config: Config) -> anyhow::Result<ExitStatus> {
    let trials = config.experiment.trials;
    let agents = args
        .ipc
        .agents
        .unwrap_or_else(|| default_agents(&config, config.experiment.runs));
    let options = LaunchOptions {
        config,
        out: args.out.clone(),
        agents,
        pairs: args.pairs.unwrap_or(1),
        session: args.ipc.session.clone(),
        bin_dir: None,
        hold_for_clients: args.hold_for_clients.unwrap_or(0),
        threads: learner_threads(args.threads)?,
        share: Vec::new(),
        shared_trials: 0,
    };
    let summary = launch(&options)?;
    let records = read_trials(&args.out.join(TRIALS_FILE))?;
    println!("{}", summary_line(&records, trials));
    println!(
        "{} runs, {} steps in {:.2} s: {:.0} steps/s ({} agents in {} world/agent process pairs over iceoryx2, session {}, startup {:.0} ms, {} affect-process restarts, {} pair restarts) → {}",
        summary.runs,
        summary.steps,
        summary.wall_s,
        summary.steps_per_s(),
        summary.agents,
        summary.pairs,
        summary.session,
        summary.startup_s * 1e3,
        summary.affect_restarts,
        summary.pair_restarts,
        args.out.display()
    );
    Ok(0)
}

/// Mean and median steps of the first 10 and last 20 trials, with censored counts.
pub fn summary_line(records: &[TrialRecord], trials: u32) -> String {
    let block = |trials: std::ops::RangeInclusive<u32>| {
        let mut v: Vec<u32> = records
            .iter()
            .filter(|r| trials.contains(&r.trial))
            .map(|r| r.steps)
            .collect();
        let censored = records
            .iter()
            .filter(|r| trials.contains(&r.trial) && r.censored)
            .count();
        v.sort_unstable();
        let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len().max(1) as f64;
        let median = v.get(v.len() / 2).copied().unwrap_or(0);
        (mean, median, censored)
    };
    let (first, last) = crate::analysis::stats::summary_blocks(trials);
    let (first, last) = (block(first), block(last));
    format!(
        "trials 1-10: mean {:.0} median {} censored {}; last 20: mean {:.0} median {} censored {}; ratio {:.2}",
        first.0,
        first.1,
        first.2,
        last.0,
        last.1,
        last.2,
        last.0 / first.0.max(1e-9)
    )
}

/// `affectrl reproduce`: every setting, figures and summary; 130 when interrupted.
pub fn reproduce(args: ReproduceArgs) -> anyhow::Result<ExitStatus> {
    if args.config.setting.is_some() {
        bail!("reproduce runs every setting (none, a, b, c); for one setting use `affectrl run --setting S`");
    }
    if !args.ipc {
        refuse_ipc_flags(
            &ipc_flags(&args.ipc_args, args.pairs, None),
            "`reproduce --ipc`",
            |it| format!("add --ipc or drop {it}"),
        )?;
    }
    let mut config = args.config.load()?;
    config.experiment.runs = args.config.runs.unwrap_or(DEFAULT_RUNS);
    args.ipc_args.apply_to(&mut config);
    config.validate()?;
    let learners = if args.ipc {
        learner_threads(args.threads)?
    } else {
        1
    };
    let ipc = args.ipc.then(|| reproduce::IpcSweep {
        agents: args.ipc_args.agents,
        pairs: args.pairs.unwrap_or(1),
        session: args.ipc_args.session.clone(),
        bin_dir: None,
        threads: learners,
    });
    let opts = reproduce::Options {
        config,
        out: args.out,
        threads: threads(args.threads),
        shard: args.shard,
        progress: true,
        ipc,
    };
    // Over the trio the launcher's own signal handler stops a session (and leaves the
    // stop flag of `affectrl_ipc::stop_requested` set); in-process, Ctrl-C sets this.
    let stop = if opts.ipc.is_some() {
        Arc::new(AtomicBool::new(false))
    } else {
        stop_flag()?
    };
    let outcome = reproduce::reproduce(&opts, &stop)?;
    print!("{}", reproduce::outcome_text(&opts, &outcome));
    Ok(match outcome {
        Outcome::Interrupted { .. } => 130,
        _ => 0,
    })
}
