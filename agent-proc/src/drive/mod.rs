//! The agent as a process: the world process and the affect process's answers as the
//! [`Environment`] of the one experiment loop ([`crate::experiment_loop`]), and one
//! `TrialRecordMsg` per trial published to the launcher.
//!
//! # Batches
//! One agent process drives the N agents of its pair as the N slots of one loop; each
//! step of the loop is one request of the step service with a slice of acts (an entry
//! per slot that resets or steps, naming its agent, with that agent's own sequence
//! number) loaned in shared memory and written in place, and one response with the
//! slice of their transitions in the same order, read in place. Resets are entries of
//! the batch like steps, so each agent resets on its own. Views and affect answers stay
//! per agent (`affectrl/ID/K/view`, `affectrl/ID/K/affect`).
//!
//! With `overlap` (`ipc.overlap`, the default) each learner thread splits its agents
//! into two halves, each a client of the step service and a loop of its own, and takes
//! turns between them ([`run_interleaved`]): half A's batch is sent before the thread
//! learns half B's outcomes, so the world steps A meanwhile and its answer is waiting
//! when the thread comes back to A.
//!
//! # Judged steps
//! The world flags the steps that cross a social cell's border (`Transition::crossing`)
//! and publishes their view; the loop asks for the judgement of exactly those steps in a
//! social setting (a, b, c), as it does in-process. The agent then waits for the affect
//! process's `AffectMsg` answering that view (matched by `view_seq`, run, trial and
//! step), whatever the phase of its schedule, so the affect process sees every crossing
//! view in order (the noisy tutor's generator draws per crossing). A live source's
//! answer is waited for up to `affect_timeout`; a deterministic source's (oracle, noisy
//! tutor, replay) as long as the affect process lives, so a busy machine never changes
//! the numbers ([`Patience`]):
//! - `Judgement` → `Judgement::Expressed(dominant)` (in-process: `observe()` gave `Some`),
//! - `Abstain` → `Judgement::NotJudged` (in-process: `observe()` gave `None`),
//! - nothing in time, or no affect process connected → `Judgement::Missing`
//!   (the learner counts it in a critical period: `TrialRecord::missing_affect`).
//!
//! In setting `none` the agent never waits (the learner ignores judgements there).
//! Crossings are rare (≈0.5 % of the steps on the default map), so the wait costs
//! little. Answers arriving after their step (a timeout, or two affect processes during
//! a swap) are dropped as late when they are seen.
//!
//! Every received message is validated (a percept outside [0, 1], an unknown status,
//! another agent's index, a sequence number that does not match): a bad transition ends
//! the run with an error (the world's state is unknown, so no update is made); a bad
//! affect message is counted, logged (rate-limited) and ignored.
//!
//! # Modules
//! - `step_client`: the step service's client ([`StepClient`]: a batch of acts out, a
//!   batch of transitions in);
//! - `affect_inbox`: one agent's affect answers ([`AffectInbox`]), matched, checked and
//!   waited for;
//! - `environment`: the two as the experiment loop's environment ([`IpcEnvironment`]);
//! - `options`: what the process is asked to do ([`DriveOptions`]) and its agents dealt
//!   to learner threads ([`split_groups`]);
//! - `learner_thread`: one learner thread, from opening its ports to its last record;
//!   [`drive`] here runs the threads and adds up what they did.

mod affect_inbox;
mod environment;
mod learner_thread;
mod options;
mod pending_writer;
mod step_client;

pub use affect_inbox::{AffectInbox, Patience, ViewKey, DETERMINISTIC_STALL};
pub use environment::IpcEnvironment;
pub use options::{split_groups, DriveOptions, Group, MAX_LEARNER_THREADS};
pub use step_client::StepClient;

use crate::experiment_loop::LoopError;
use affectrl_ipc::{self as ipc, IpcError, Rejections, Session};
use affectrl_shared::config::Config;
use learner_thread::{drive_group, GroupEnd, LearnerThreads};
use std::sync::atomic::Ordering;

/// Why driving stopped early.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    /// A stop signal arrived.
    #[error("stopped by a signal")]
    Stopped,
    /// The world's process died.
    #[error("the world's process died")]
    WorldGone,
    /// The transport failed (what was being done, and why).
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// No shared memory for `what` (e.g. "a batch of 16 acts").
    #[error("loaning {what}: {source:?}")]
    Loan {
        what: String,
        source: iceoryx2::port::LoanError,
    },
    /// Sending `what` ("a batch of acts", "an act") to the world failed.
    #[error("sending {what}: {source:?}")]
    SendActs {
        what: &'static str,
        source: iceoryx2::port::client::RequestSendError,
    },
    /// Publishing a trial record to the launcher failed.
    #[error("publishing a trial record: {0:?}")]
    PublishRecord(#[source] iceoryx2::port::SendError),
    /// A network output stopped being finite (always [`LoopError::Diverged`]).
    #[error(transparent)]
    Diverged(LoopError<std::convert::Infallible>),
    /// More learner threads than an agent process runs.
    #[error("{0} learner threads asked; an agent process runs at most {MAX_LEARNER_THREADS}")]
    TooManyThreads(u32),
    /// A learner thread panicked.
    #[error("a learner thread panicked")]
    LearnerPanicked,
    /// No world process of `pair` serves the step service.
    #[error("no world-proc {0} is connected to the step service")]
    NoWorld(u32),
    /// Anything else: a message built from the values that are wrong (an answer of the
    /// world that does not fit its act, an affect process that does not answer, flags
    /// that do not fit the config).
    #[error("{0}")]
    Failed(String),
}

/// What the agent did.
#[derive(Debug, Clone, Default)]
pub struct DriveSummary {
    pub runs: u32,
    pub trials: u32,
    pub steps: u64,
    pub crossings: u64,
    /// Steps slowed to `affect.social_step_s` for a live source.
    pub paced_steps: u64,
    pub affect_timeouts: u64,
    pub affect_late: u64,
    pub affect_rejected: u64,
    pub rejections: String,
    pub wall_s: f64,
    /// Heap allocations per step (0 unless the binary counts allocations).
    pub allocations_per_step: f64,
    /// Learner threads the agents ran on.
    pub threads: u32,
    /// Batches in turn over all threads (two per thread of two agents or more with
    /// `overlap`, else one): the clients of the step service.
    pub halves: u32,
    /// What the waits for the world's answers did (all clients).
    pub step_waits: ipc::WaitStats,
    /// What the waits for affect answers did (all agents).
    pub affect_waits: ipc::WaitStats,
}

impl DriveSummary {
    /// Add what one learner thread did (the longest thread's wall time stands for all).
    fn add_thread(&mut self, s: &DriveSummary) {
        self.runs += s.runs;
        self.trials += s.trials;
        self.steps += s.steps;
        self.crossings += s.crossings;
        self.paced_steps += s.paced_steps;
        self.affect_timeouts += s.affect_timeouts;
        self.affect_late += s.affect_late;
        self.wall_s = self.wall_s.max(s.wall_s);
        self.halves += s.halves;
        self.step_waits.add(&s.step_waits);
        self.affect_waits.add(&s.affect_waits);
    }
}

/// Play `options.runs` of `config`'s setting against the world process of the pair of
/// agents `options.agent..options.agent + options.agents` of `session`, on
/// `options.threads` learner threads ([`split_groups`]).
pub fn drive(
    session: &Session,
    config: &Config,
    options: &DriveOptions,
) -> Result<DriveSummary, DriveError> {
    if options.threads > MAX_LEARNER_THREADS {
        return Err(DriveError::TooManyThreads(options.threads));
    }
    let groups = split_groups(
        options.agent,
        options.agents,
        options.threads,
        &options.runs,
    );
    let threads = LearnerThreads::new(groups.len());
    let _holds = crate::hold::Watcher::start_if_study(session, &format!("agent{}", options.agent));
    let results: Vec<Result<GroupEnd, DriveError>> = if groups.len() == 1 {
        vec![drive_group(session, config, options, &groups[0], &threads)]
    } else {
        std::thread::scope(|scope| {
            let handles: Vec<_> = groups
                .iter()
                .map(|g| {
                    let threads = &threads;
                    scope.spawn(move || {
                        let r = drive_group(session, config, options, g, threads);
                        if r.is_err() {
                            threads.abort.store(true, Ordering::Relaxed);
                        }
                        r
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or(Err(DriveError::LearnerPanicked)))
                .collect()
        })
    };
    // The first real failure names what went wrong; a thread stopped because another
    // failed says only "stopped".
    let mut total = DriveSummary {
        threads: groups.len() as u32,
        ..Default::default()
    };
    let mut rejections = Rejections::new(format!("agent-proc {}", options.agent));
    let mut stopped = false;
    let mut first_start = u64::MAX;
    for r in results {
        match r {
            Ok(GroupEnd {
                summary: s,
                rejections: rej,
                allocations_at_start,
            }) => {
                first_start = first_start.min(allocations_at_start);
                total.add_thread(&s);
                rejections.absorb(&rej);
            }
            Err(DriveError::Stopped) => stopped = true,
            Err(e) => return Err(e),
        }
    }
    if stopped {
        return Err(DriveError::Stopped);
    }
    total.affect_rejected = rejections.total();
    total.rejections = rejections.summary();
    // Over the whole process from the first thread's first step: the other threads'
    // setup after it is counted too (a few hundred allocations against every step).
    let allocations = ipc::allocations().saturating_sub(first_start);
    total.allocations_per_step = allocations as f64 / total.steps.max(1) as f64;
    Ok(total)
}
