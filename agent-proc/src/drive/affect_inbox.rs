//! The affect side of the agent: the answers of the affect process to the views of
//! judged steps, matched to the view they answer, checked, and waited for as long as the
//! source's [`Patience`] allows.

use super::DriveError;
use crate::agent::Judgement;
use affectrl_ipc::{
    self as ipc, IoxNode, IpcError, Listener, PubSub, Rejections, Session, Subscriber, WaitEnd,
    WaitMode, Waiter,
};
use affectrl_shared::messages::{AffectKind, AffectMsg, SourceKind};
use iceoryx2::prelude::PortFactory;
use std::time::{Duration, Instant};

/// What the agent expects an answer for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewKey {
    pub view_seq: u64,
    pub run: u32,
    pub trial: u32,
    pub step: u32,
}

/// The checks on received affect messages.
struct InboxState {
    agent: u32,
    subscriber: Subscriber<AffectMsg>,
    rejections: Rejections,
    late: u64,
}

impl InboxState {
    /// Take every waiting message; return the answer to `want` if one is among them.
    fn drain(&mut self, want: ViewKey) -> Result<Option<AffectMsg>, IpcError> {
        let mut found = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(ipc::err("receiving affect"))?
        {
            let m: AffectMsg = *sample;
            drop(sample);
            if let Err(why) = m.validate() {
                let vs = m.view_seq;
                self.rejections
                    .reject("affect", || format!("view_seq {vs}: {why}"));
                continue;
            }
            if m.agent != self.agent {
                let (a, me) = (m.agent, self.agent);
                self.rejections
                    .reject("affect", || format!("for agent {a}, this is agent {me}"));
                continue;
            }
            if m.view_seq > want.view_seq {
                let (vs, w) = (m.view_seq, want.view_seq);
                self.rejections.reject("affect", || {
                    format!("view_seq {vs} answers a view not yet published (latest {w})")
                });
                continue;
            }
            if m.view_seq < want.view_seq || found.is_some() {
                self.late += 1;
                continue;
            }
            if (m.run, m.trial, m.step) != (want.run, want.trial, want.step) {
                let (r, t, s) = (m.run, m.trial, m.step);
                self.rejections.reject("affect", || {
                    format!(
                        "view_seq {} names run {r} trial {t} step {s}; the view was run {} trial {} step {}",
                        want.view_seq, want.run, want.trial, want.step
                    )
                });
                continue;
            }
            found = Some(m);
        }
        Ok(found)
    }
}

/// How long the agent waits for the answer to a judged step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Patience {
    /// A live source: up to this long, then the judgement is missing.
    Live(Duration),
    /// A deterministic source: while the affect process lives; an error after this
    /// long without an answer from a live process.
    Deterministic(Duration),
}

/// How long a live affect process may leave a deterministic source's view unanswered
/// before the run fails (it answers in microseconds; this is a hung process).
pub const DETERMINISTIC_STALL: Duration = Duration::from_secs(60);

/// The affect side of the agent: receives the `AffectMsg`s for this agent.
pub struct AffectInbox {
    service: PubSub<AffectMsg>,
    listener: Listener,
    waiter: Waiter,
    state: InboxState,
    /// Crossing steps that got no answer in time (or found no affect process).
    pub timeouts: u64,
    /// Source kind of the last accepted judgement.
    pub last_source: Option<SourceKind>,
    /// The last view a judgement was asked for.
    last_want: Option<ViewKey>,
    /// The launcher restarts a dead affect process (`[supervise]`): a deterministic
    /// source's view waits for the restarted one, which answers it.
    pub supervised: bool,
}

impl AffectInbox {
    pub fn open(
        node: &IoxNode,
        session: &Session,
        agent: u32,
        wait: WaitMode,
    ) -> Result<AffectInbox, IpcError> {
        let service = ipc::affect_service(node, session, agent)?;
        let event = ipc::affect_event(node, session, agent)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(ipc::err("creating the affect subscriber"))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(ipc::err("creating the affect listener"))?;
        Ok(AffectInbox {
            service,
            listener,
            waiter: Waiter::new(wait),
            state: InboxState {
                agent,
                subscriber,
                rejections: Rejections::new(format!("agent-proc {agent}")),
                late: 0,
            },
            timeouts: 0,
            last_source: None,
            last_want: None,
            supervised: false,
        })
    }

    /// Look at what is left in the inbox after the last judged step (at the end of the
    /// agent's runs): every message that arrived is validated and counted, so nothing
    /// received goes unseen (answers to earlier views count as late).
    pub fn drain_remaining(&mut self) -> Result<(), IpcError> {
        let want = self.last_want.unwrap_or(ViewKey {
            view_seq: 0,
            run: 0,
            trial: 0,
            step: 0,
        });
        if self.state.drain(want)?.is_some() {
            // A second answer to the last view.
            self.state.late += 1;
        }
        Ok(())
    }

    /// Affect processes connected (publishers on this agent's affect service).
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    pub fn rejections(&self) -> &Rejections {
        &self.state.rejections
    }

    /// What the wait for affect answers did.
    pub fn wait_stats(&self) -> ipc::WaitStats {
        self.waiter.stats()
    }

    /// Answers that arrived after their step was done.
    pub fn late(&self) -> u64 {
        self.state.late
    }

    /// The judgement of the view `want`. A live source's answer is waited for up to
    /// `Patience::Live(timeout)` (a person may not react; then it is missing). A
    /// deterministic source (oracle, noisy tutor, replay) answers every view, so its
    /// answer is waited for as long as an affect process is alive — however busy the
    /// machine, it never turns into "missing" — and only a dead (or absent) affect
    /// process makes it missing. An affect process alive but silent for
    /// `Patience::Deterministic(stall)` is an error, not a silent change of numbers.
    pub fn judgement(
        &mut self,
        node: &IoxNode,
        want: ViewKey,
        patience: Patience,
    ) -> Result<Judgement, DriveError> {
        self.last_want = Some(want);
        let started = Instant::now();
        let mut last_cleanup = started;
        let limit = match patience {
            Patience::Live(t) | Patience::Deterministic(t) => t,
        };
        let waits_for_restart = self.supervised && matches!(patience, Patience::Deterministic(_));
        loop {
            if self.publishers() == 0 && waits_for_restart {
                if let Some(m) = self.state.drain(want)? {
                    return Ok(self.accept(&m));
                }
                if started.elapsed() >= limit {
                    return Err(DriveError::Failed(format!(
                        "no affect process answered view {} (run {} trial {} step {}) within {:?}; the launcher did not restart it",
                        want.view_seq, want.run, want.trial, want.step, limit
                    )));
                }
            } else if self.publishers() == 0 {
                // No affect process (killed and cleaned up, or not yet started): neutral.
                if let Some(m) = self.state.drain(want)? {
                    return Ok(self.accept(&m));
                }
                self.timeouts += 1;
                return Ok(Judgement::Missing);
            }
            let waited = started.elapsed();
            if waited >= limit {
                // A dead affect process counts as a publisher until someone cleans up:
                // do it, so the next crossings do not wait for it.
                node.try_cleanup_dead_nodes();
                match patience {
                    Patience::Live(_) => {
                        self.timeouts += 1;
                        return Ok(Judgement::Missing);
                    }
                    Patience::Deterministic(_) if self.publishers() > 0 => {
                        return Err(DriveError::Failed(format!(
                            "the affect process is alive but did not answer view {} (run {} trial {} step {}) within {:?}; a deterministic source must answer every view",
                            want.view_seq, want.run, want.trial, want.step, limit
                        )));
                    }
                    Patience::Deterministic(_) => continue,
                }
            }
            let slice = (limit - waited).min(Duration::from_millis(100));
            let state = &mut self.state;
            let got = ipc::wait_for(&mut self.waiter, &self.listener, slice, || {
                state.drain(want)
            })?;
            match got {
                Ok(m) => return Ok(self.accept(&m)),
                Err(WaitEnd::Stopped) => return Err(DriveError::Stopped),
                Err(WaitEnd::Slice) => {
                    // Waited long: maybe the affect process died; let iceoryx2 remove it
                    // so `publishers()` tells (≈0.3 ms a call: at most every 200 ms).
                    if last_cleanup.elapsed() >= Duration::from_millis(200) {
                        node.try_cleanup_dead_nodes();
                        last_cleanup = Instant::now();
                    }
                }
            }
        }
    }

    /// The judgement of `want` if its answer is in the inbox now (every message that
    /// came is checked as [`AffectInbox::judgement`] does); `None` when it is not, or
    /// when no affect process is connected (then [`AffectInbox::judgement`] decides).
    pub fn try_judgement(&mut self, want: ViewKey) -> Result<Option<Judgement>, DriveError> {
        self.last_want = Some(want);
        if self.publishers() == 0 {
            return Ok(None);
        }
        Ok(self.state.drain(want)?.map(|m| self.accept(&m)))
    }

    fn accept(&mut self, m: &AffectMsg) -> Judgement {
        match AffectKind::from_u8(m.kind) {
            Some(AffectKind::Judgement) => {
                self.last_source = SourceKind::from_u8(m.affect.source);
                Judgement::Expressed(m.affect.dominant())
            }
            _ => Judgement::NotJudged,
        }
    }
}
