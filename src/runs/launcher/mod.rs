//! `affectrl run` over IPC: start the process trio (`world-proc` and `agent-proc` per
//! pair, one `affect-proc`), supervise it, and stream the trial records into the results
//! folder. By default one pair serves all N agents, stepping them in batches; `--pairs
//! P` splits the agents over P pairs (P = N is one pair per agent), and `--threads T`
//! splits each agent process's agents over T learner threads.
//!
//! 1. Remove what killed sessions left behind (`ipc::sweep_stale_sessions`).
//! 2. Open the results folder (finished runs are kept and skipped), split the agents
//!    over the pairs (consecutive blocks) and the runs still to do over the pairs: the
//!    i-th goes to pair i mod P, where each free agent of the pair takes the next
//!    (seeds are per run, so any split gives the same numbers).
//! 3. Create the session (its directory, `config.toml`, `session.json`, a lock, and
//!    `config/iceoryx2.toml` for clients and upstream tools), spawn
//!    the children from the directory of the current executable (each dies with the
//!    launcher: PR_SET_PDEATHSIG), and wait until every port is connected; then write
//!    `ready` (clients join after it).
//! 4. Receive `TrialRecordMsg`s (validated: agent, run, trial in order, sequence number)
//!    and append each to trials.csv at once (flushed; synced when a run is complete).
//! 5. End everything cleanly when all agents are done, on SIGINT/SIGTERM (forwarded to
//!    the children as SIGTERM), or when a child dies, with one line naming the child and
//!    its exit status. Then give clients (viewers, notebooks, tools) up to 3 s to leave
//!    and remove the session's shared memory and directory, also if one stayed.

mod children;
mod lifecycle;
mod pairs;
mod records;
mod supervise;

use crate::results::ResultsDir;
use crate::runs::sweep::NoProgress;
use affectrl_ipc as ipc;
use affectrl_shared::config::{Config, Setting};
use anyhow::bail;
use std::path::PathBuf;

pub use affectrl_shared::config::OnAffectExit;
pub use children::{bin_dir, describe_status};
pub use lifecycle::launch_into;

/// The most agents a session gets unless `--agents` says otherwise (docs/ipc.md "Sweeps
/// over the trio" has the timings).
pub const MAX_DEFAULT_AGENTS: u32 = 32;

/// Agents of a session of `runs` runs unless `--agents` says otherwise. With a live
/// source one: a person watches one robot. Otherwise as few rounds of runs as
/// [`MAX_DEFAULT_AGENTS`] allows, with the runs spread evenly over them, so that no round
/// ends with a few agents stepping alone (20 runs: 20 agents in one round, where 16
/// would leave 4 for a second). Every run is seeded from (seed, run) alone, so the
/// agents change how fast a session runs, never its numbers.
pub fn default_agents(config: &Config, runs: u32) -> u32 {
    if config.affect.source.is_live() {
        return 1;
    }
    let runs = runs.max(1);
    runs.div_ceil(runs.div_ceil(MAX_DEFAULT_AGENTS))
}

/// Options of an IPC run. How the processes wait and for how long is the config's
/// `[ipc]` section; the session's config.toml carries it to the child processes.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    pub config: Config,
    pub out: PathBuf,
    /// Agents (runs played at once).
    pub agents: u32,
    /// World/agent process pairs the agents are split over (1: one world process and one
    /// agent process step all agents in batches; `agents`: one pair per agent).
    pub pairs: u32,
    /// Session id (default: a fresh one).
    pub session: Option<String>,
    /// Where the child binaries are (default: next to the current executable, or
    /// `$AFFECTRL_BIN_DIR`).
    pub bin_dir: Option<PathBuf>,
    /// Clients the agents wait for (subscribers to the results besides the launcher)
    /// before their first step; 0 starts at once.
    pub hold_for_clients: u32,
    /// Learner threads of each agent process (its agents split over them).
    pub threads: u32,
    /// Settings whose runs this session plays together, their first `shared_trials`
    /// trials once (`Schedule::shared_trials`; the config's setting leads them); empty:
    /// the config's setting alone.
    pub share: Vec<Setting>,
    pub shared_trials: u32,
}

/// What a finished IPC run did.
#[derive(Debug, Clone)]
pub struct LaunchSummary {
    pub session: String,
    pub agents: u32,
    pub pairs: u32,
    pub runs: usize,
    pub trials: u64,
    pub steps: u64,
    /// From "every port connected" to the last record.
    pub wall_s: f64,
    pub startup_s: f64,
    pub rejected: u64,
    /// Steps the agents played (fewer than `steps` when settings shared trials).
    pub played_steps: u64,
    /// What each waiter of each process did (their reports in the session folder).
    pub waits: Vec<ipc::WaitReport>,
    /// Restarts of a dead affect process (`[supervise]`).
    pub affect_restarts: u32,
    /// Restarts of a world/agent process pair one of whose processes died.
    pub pair_restarts: u32,
    /// Judged steps without affect in the trials of this session (`missing_affect`:
    /// with a live source, the gaps of its restarts among them).
    pub missing_affect: u64,
    /// Trials played again after a restart of a pair (their rows were there already).
    pub replayed: u64,
}

impl LaunchSummary {
    /// Nothing done yet.
    pub(super) fn empty(session: String, agents: u32, pairs: u32) -> LaunchSummary {
        LaunchSummary {
            session,
            agents,
            pairs,
            runs: 0,
            trials: 0,
            steps: 0,
            wall_s: 0.0,
            startup_s: 0.0,
            rejected: 0,
            played_steps: 0,
            waits: Vec::new(),
            affect_restarts: 0,
            pair_restarts: 0,
            missing_affect: 0,
            replayed: 0,
        }
    }

    pub fn steps_per_s(&self) -> f64 {
        self.steps as f64 / self.wall_s.max(1e-9)
    }
}

/// How a session ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ending {
    Finished,
    Interrupted(i32),
    Failed(String),
}

/// Run the experiment of `options.config` over IPC. Returns when the session is over
/// and its shared memory removed.
pub fn launch(options: &LaunchOptions) -> anyhow::Result<LaunchSummary> {
    let config = &options.config;
    config.validate()?;
    let setting = config.experiment.setting;
    // Unfinished runs go on from their checkpoints (written by the agent processes).
    let mut results = ResultsDir::open(&options.out, config, &[setting])?;
    let todo: Vec<u32> = (0..config.experiment.runs)
        .filter(|r| !results.done.contains(&(setting, *r)))
        .collect();
    if todo.is_empty() {
        results.finish(0, 0, 0.0)?;
        return Ok(LaunchSummary::empty(
            options.session.clone().unwrap_or_default(),
            0,
            0,
        ));
    }
    let (ending, summary) = launch_into(options, &mut results, &todo, &mut NoProgress)?;
    match ending {
        Ending::Finished => {
            results.record_waits(&summary.waits);
            results.record_affect_restarts(summary.affect_restarts, summary.missing_affect);
            results.record_pair_restarts(summary.pair_restarts, summary.replayed);
            results.finish(summary.steps, summary.played_steps, summary.wall_s)?;
            Ok(summary)
        }
        Ending::Interrupted(sig) => {
            results.sync()?;
            bail!(
                "interrupted by signal {sig} after {} trials; the finished trials are in {}; rerun the same command to resume",
                summary.trials,
                options.out.display()
            )
        }
        Ending::Failed(line) => {
            results.sync()?;
            bail!(
                "{line}; {} trials finished in this session are in {}; rerun the same command to resume",
                summary.trials,
                options.out.display()
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_agents_spread_a_sessions_runs_evenly_over_the_fewest_rounds() {
        let rounds = |runs: u32| {
            let agents = default_agents(&Config::default(), runs);
            assert!(agents <= MAX_DEFAULT_AGENTS, "{runs} runs: {agents} agents");
            (agents, runs.div_ceil(agents))
        };
        assert_eq!(rounds(1), (1, 1));
        assert_eq!(rounds(20), (20, 1));
        assert_eq!(rounds(32), (32, 1));
        assert_eq!(rounds(33), (17, 2));
        assert_eq!(rounds(200), (29, 7));
        // No round is left with fewer agents than the others by more than one a round.
        for runs in 1..500 {
            let (agents, r) = rounds(runs);
            assert_eq!(r, runs.div_ceil(MAX_DEFAULT_AGENTS), "{runs} runs");
            assert!(
                agents * r - runs < r,
                "{runs} runs: {agents} agents × {r} rounds"
            );
        }
    }
    #[test]
    fn a_live_source_gets_one_agent_by_default() {
        let mut config = Config::default();
        config.affect.source = "camera:0".parse().unwrap();
        assert_eq!(default_agents(&config, 20), 1);
        config.affect.source = "oracle".parse().unwrap();
        assert_eq!(default_agents(&config, 20), 20);
    }
}
