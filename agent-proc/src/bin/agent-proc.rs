//! `agent-proc`: the learning agents of one world/agent process pair, over iceoryx2. A
//! thin shell over `agent_proc::drive`.

use affectrl_ipc as ipc;
use affectrl_ipc::cli::IpcArgs;
use affectrl_shared::config::Setting;
use affectrl_shared::run_list::RunList;
use agent_proc::checkpoint::CheckpointFiles;
use agent_proc::drive::{self, DriveError, DriveOptions};
use clap::Parser;
use std::path::PathBuf;
use std::time::Duration;

#[global_allocator]
static ALLOCATOR: ipc::CountingAlloc = ipc::CountingAlloc;

/// Learn in the worlds of one world/agent process pair of a session (docs/model.md §5-§9).
///
/// Plays the given runs of the config's setting with agents K..K+N (`--agent K --agents
/// N`, one slot of the experiment loop each; a free slot takes the next run) against
/// `world-proc --agent K --agents N` of the same session, one batch of acts per step
/// (`affectrl/ID/K/step`), takes the affect process's judgements of the steps that
/// cross a social cell's border (`affectrl/ID/J/affect` of each agent J), and publishes
/// one record per finished trial to the launcher (`affectrl/ID/results`). Normally
/// started by `affectrl run`.
///
/// Exit status: 0 when all runs are done, 1 when stopped by a signal (SIGTERM, SIGINT)
/// before that, 3 when the world's process died, 2 on an error.
#[derive(Parser)]
#[command(name = "agent-proc", version)]
struct Args {
    #[command(flatten)]
    ipc: IpcArgs,
    /// The first agent of this pair (0..N); `--agents` says how many (default 1).
    #[arg(long, default_value_t = 0)]
    agent: u32,
    /// Experiment config (default: the session's config.toml, written by the launcher).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The runs to play, e.g. `0,2,4`, `0-99` or `1-99:2` (every second run from 1 to
    /// 99); default: all runs of the config.
    #[arg(long)]
    runs: Option<RunList>,
    /// Start without a launcher subscribed to the results (the records are lost).
    #[arg(long)]
    without_results: bool,
    /// Hold the first step until N clients subscribe to the session's results besides
    /// the launcher (at most ipc.connect_timeout_ms).
    #[arg(long, value_name = "N", default_value_t = 0)]
    hold_for_clients: u32,
    /// Learner threads: the agents are split into T groups, each stepped and learned on
    /// its own thread (at most one per agent; the numbers do not change).
    #[arg(long, value_name = "T", default_value_t = 1)]
    threads: u32,
    /// Settings that play the same runs (e.g. `none,a,b`): their first
    /// `--shared-trials` trials are played once in the config's setting and recorded
    /// under each, then each setting plays the rest from a copy of the learner.
    #[arg(long, value_delimiter = ',', requires = "shared_trials")]
    share: Vec<Setting>,
    /// Trials the `--share` settings play once (they must be the same run there).
    #[arg(long, value_name = "N", default_value_t = 0)]
    shared_trials: u32,
    /// With `--share`, for a restarted pair: play these runs of SETTING whole, each from
    /// its checkpoint (else its first trial), sharing no trials; repeated, the settings
    /// play one after the other in the order given (e.g. `--alone none:3,5 --alone a:5`).
    #[arg(long, value_name = "SETTING:RUNS", requires = "share", value_parser = parse_alone)]
    alone: Vec<(Setting, Vec<u32>)>,
    /// The results folder's checkpoint folder: each run goes on from its checkpoint
    /// there (`SETTING-RUN.ckpt`), and every `--checkpoint-every` trials its state is
    /// written there as a pending checkpoint (`SETTING-RUN.TRIAL.pending`) that the
    /// launcher takes once trials.csv holds that trial (in the trials `--share`
    /// settings share, one for each of them).
    #[arg(long, value_name = "DIR", requires_all = ["checkpoint_every", "checkpoint_config", "checkpoint_version"])]
    checkpoints: Option<PathBuf>,
    #[arg(long, value_name = "K")]
    checkpoint_every: Option<u32>,
    /// The fingerprint of the results folder's config (hexadecimal).
    #[arg(long, value_name = "HEX")]
    checkpoint_config: Option<String>,
    /// The version the checkpoints are written by and for.
    #[arg(long, value_name = "VERSION")]
    checkpoint_version: Option<String>,
}

/// `SETTING:RUNS` of `--alone`.
fn parse_alone(text: &str) -> Result<(Setting, Vec<u32>), String> {
    let (setting, runs) = text
        .split_once(':')
        .ok_or_else(|| format!("{text:?} is not SETTING:RUNS (e.g. a:0-9)"))?;
    let setting = Setting::parse(setting)
        .ok_or_else(|| format!("{setting:?} is not a setting (none, a, b or c)"))?;
    let runs: RunList = runs.parse().map_err(|e| format!("{e}"))?;
    Ok((setting, runs.0))
}

fn main() {
    affectrl_ipc::cli::steady_heap();
    affectrl_ipc::cli::init_tracing();
    let args = Args::parse();
    ipc::init_iox_logging();
    let name = format!("agent-proc {}", args.agent);
    let mut session_for_report = None;
    let mut args_wait = None;
    let result = (|| -> Result<drive::DriveSummary, DriveError> {
        let (session, config) = args.ipc.open_session(args.config.as_deref())?;
        session_for_report = Some(session.clone());
        args_wait = Some(config.ipc.wait);
        let runs = args
            .runs
            .clone()
            .map(|r| r.0)
            .unwrap_or_else(|| (0..config.experiment.runs).collect());
        let options = DriveOptions {
            agent: args.agent,
            agents: args.ipc.agents.unwrap_or(1),
            runs,
            wait: config.ipc.wait,
            affect_timeout: Duration::from_millis(config.ipc.affect_timeout_ms),
            connect_timeout: Duration::from_millis(config.ipc.connect_timeout_ms),
            without_results: args.without_results,
            hold_for_clients: args.hold_for_clients,
            threads: args.threads,
            overlap: config.ipc.overlap,
            share: args.share.clone(),
            shared_trials: args.shared_trials,
            alone: args.alone.clone(),
            checkpoints: match &args.checkpoints {
                None => None,
                Some(dir) => Some(CheckpointFiles {
                    dir: dir.clone(),
                    every: args.checkpoint_every.unwrap_or(0),
                    config: u64::from_str_radix(
                        args.checkpoint_config.as_deref().unwrap_or(""),
                        16,
                    )
                    .map_err(|_| {
                        DriveError::Failed(format!(
                            "--checkpoint-config {:?} is not a hexadecimal number",
                            args.checkpoint_config.as_deref().unwrap_or("")
                        ))
                    })?,
                    version: args.checkpoint_version.clone().unwrap_or_default(),
                }),
            },
        };
        if !options.share.is_empty() {
            let shared = agent_proc::Schedule::shared_trials(&config, &options.share);
            if !options.share.contains(&config.experiment.setting)
                || options.shared_trials > shared
                || options.shared_trials >= config.experiment.trials
            {
                return Err(DriveError::Failed(format!(
                    "--share {:?} --shared-trials {}: the settings share {shared} trials of {} and must include the config's setting {}",
                    options.share, options.shared_trials, config.experiment.trials, config.experiment.setting
                )));
            }
        }
        drive::drive(&session, &config, &options)
    })();
    match result {
        Ok(s) => {
            let wait = args_wait.unwrap_or_default();
            let reports = [
                ipc::WaitReport::new(&name, "step answers", wait, s.step_waits),
                ipc::WaitReport::new(&name, "affect", wait, s.affect_waits),
            ];
            if let Some(session) = &session_for_report {
                // The launcher reads it for meta.json; a session folder that is gone (a
                // hand-run process) loses only the report.
                if let Err(e) = ipc::write_wait_reports(session, &name, &reports) {
                    affectrl_ipc::say!("{name}: {e}");
                }
            }
            affectrl_ipc::say!(
                "{name}: done: {} runs, {} trials, {} steps in {:.2} s ({:.0} steps/s, {} learner threads, {} batches in turn); {} judged steps, {} timed out, {} late; {} paced steps; {}; {:.2} heap allocations per step; wait for the world ({wait}): {}; for affect: {}",
                s.runs,
                s.trials,
                s.steps,
                s.wall_s,
                s.steps as f64 / s.wall_s.max(1e-9),
                s.threads,
                s.halves,
                s.crossings,
                s.affect_timeouts,
                s.affect_late,
                s.paced_steps,
                s.rejections,
                s.allocations_per_step,
                s.step_waits,
                s.affect_waits
            );
        }
        Err(DriveError::Stopped) => {
            affectrl_ipc::say!("{name}: stopped by a signal");
            std::process::exit(1);
        }
        Err(DriveError::WorldGone) => {
            affectrl_ipc::say!("{name}: world-proc {} died; stopping", args.agent);
            std::process::exit(3);
        }
        Err(e) => {
            affectrl_ipc::say!("{name}: {e}");
            std::process::exit(2);
        }
    }
}
