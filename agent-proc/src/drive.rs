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

use crate::agent::Judgement;
use crate::experiment_loop::{
    run_interleaved, Environment, ExperimentLoop, LoopError, PausedRun, SlotAct, StepOutcome,
    TrialDone,
};
use affectrl_ipc::{
    self as ipc, Client, EventService, IoxNode, Ipc, IpcError, Listener, Notifier, PubSub,
    Publisher, Rejections, Session, StepService, Subscriber, WaitEnd, WaitMode, Waiter,
};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::messages::{
    Act, ActKind, AffectKind, AffectMsg, SourceKind, Transition, TrialRecordMsg, ViewMsg,
    LINEAGE_SHARED, LINEAGE_WHOLE, RECORD_DONE, RECORD_TRIAL, STATUS_OK,
};
use iceoryx2::prelude::PortFactory;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Why driving stopped early.
#[derive(Debug)]
pub enum DriveError {
    /// A stop signal arrived.
    Stopped,
    /// The world's process died.
    WorldGone,
    /// The transport failed (what was being done, and why).
    Ipc(IpcError),
    /// Anything else, with a message naming it.
    Failed(String),
}

impl std::fmt::Display for DriveError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DriveError::Stopped => f.write_str("stopped by a signal"),
            DriveError::WorldGone => f.write_str("the world's process died"),
            DriveError::Ipc(e) => e.fmt(f),
            DriveError::Failed(m) => f.write_str(m),
        }
    }
}

impl From<IpcError> for DriveError {
    fn from(e: IpcError) -> Self {
        DriveError::Ipc(e)
    }
}

/// The agent side of a pair's step service: send a batch of acts (one per agent that
/// resets or steps), wait for the batch of their transitions.
pub struct StepClient<'n> {
    node: &'n IoxNode,
    session: Session,
    /// The pair's first agent (names the step service and the world's node).
    pair: u32,
    /// The first agent this client steps and their number (the pair's agents, or one
    /// learner thread's share of them).
    first: u32,
    count: u32,
    service: StepService,
    request_event: EventService,
    client: Client,
    // Kept so that the world sees this agent connected; the wake-ups go through `bell`.
    _requests: Notifier,
    _responses: Listener,
    bell: ipc::Bell,
    waiter: Waiter,
    /// The next `Act::seq` of each agent of the pair.
    next_seq: Vec<u64>,
    /// The batch sent and not yet answered.
    pending: Option<PendingBatch>,
    /// When the last answer was received (CLOCK_MONOTONIC ns; 0 before the first): the
    /// next act reports the time since as this agent's service time.
    answered_ns: u64,
    /// After this long without an answer, check that the world is alive.
    pub idle_check: Duration,
}

impl<'n> StepClient<'n> {
    /// Open the step services of the pair of agents `first..first + count` on `node`.
    pub fn open(
        node: &'n IoxNode,
        session: &Session,
        first: u32,
        count: u32,
        wait: WaitMode,
    ) -> Result<StepClient<'n>, IpcError> {
        StepClient::open_in(node, session, first, first, count, wait)
    }

    /// Open the step services of the pair whose first agent is `pair`, to step its
    /// agents `first..first + count` (one learner thread's share).
    pub fn open_in(
        node: &'n IoxNode,
        session: &Session,
        pair: u32,
        first: u32,
        count: u32,
        wait: WaitMode,
    ) -> Result<StepClient<'n>, IpcError> {
        let count = count.max(1);
        let service = ipc::step_service(node, session, pair)?;
        let request_event = ipc::step_request_event(node, session, pair)?;
        let resp_event = ipc::step_response_event(node, session, pair)?;
        let client = service
            .client_builder()
            .initial_max_slice_len(count as usize)
            .create()
            .map_err(ipc::err("creating the step client"))?;
        let requests = request_event
            .notifier_builder()
            .create()
            .map_err(ipc::err("creating the request notifier"))?;
        let responses = resp_event
            .listener_builder()
            .create()
            .map_err(ipc::err("creating the response listener"))?;
        Ok(StepClient {
            node,
            session: session.clone(),
            pair,
            first,
            count,
            service,
            request_event,
            client,
            _requests: requests,
            _responses: responses,
            bell: ipc::Bell::open(session, pair)?,
            waiter: Waiter::new(wait),
            next_seq: vec![1; count as usize],
            pending: None,
            answered_ns: 0,
            idle_check: Duration::from_secs(1),
        })
    }

    /// What the wait for the world's answers did.
    pub fn wait_stats(&self) -> ipc::WaitStats {
        self.waiter.stats()
    }

    /// Are the world's server and its request listener there?
    pub fn world_connected(&self) -> bool {
        self.service.dynamic_config().number_of_servers() > 0
            && self.request_event.dynamic_config().number_of_listeners() > 0
    }

    /// Send one act for the pair's first agent and wait for its answer (checked like
    /// every entry of [`StepClient::batch`]).
    pub fn request(&mut self, act: Act) -> Result<Transition, DriveError> {
        let mut answer = Transition::default();
        self.batch(
            1,
            |_| (0, act),
            |_, t| {
                answer = *t;
                Ok(())
            },
        )?;
        Ok(answer)
    }

    /// One batch of `n` acts: [`StepClient::send`] then [`StepClient::receive`].
    pub fn batch(
        &mut self,
        n: usize,
        act: impl FnMut(usize) -> (usize, Act),
        answer: impl FnMut(usize, &Transition) -> Result<(), DriveError>,
    ) -> Result<(), DriveError> {
        self.send(n, act)?;
        self.receive(answer)
    }

    /// Send a batch of `n` acts and wake the world: `act(i)` gives entry i's slot of the
    /// pair and its act (its `seq`, `agent` and `t_send_ns` are set here). Its answer is
    /// [`StepClient::receive`]'s; one batch is in flight at a time. Allocates nothing.
    pub fn send(
        &mut self,
        n: usize,
        mut act: impl FnMut(usize) -> (usize, Act),
    ) -> Result<(), DriveError> {
        if self.pending.is_some() {
            return Err(DriveError::Failed(
                "a batch of acts was sent before the last one was answered".into(),
            ));
        }
        let t_send_ns = ipc::monotonic_ns();
        let service_ns = if self.answered_ns == 0 {
            0
        } else {
            t_send_ns
                .saturating_sub(self.answered_ns)
                .min(u64::from(u32::MAX)) as u32
        };
        let (first, count) = (self.first, self.count as usize);
        let next_seq = &mut self.next_seq;
        let mut bad_slot = None;
        let request = self
            .client
            .loan_slice_uninit(n)
            .map_err(|e| DriveError::Failed(format!("loaning a batch of {n} acts: {e:?}")))?
            .write_from_fn(|i| {
                let (slot, mut a) = act(i);
                if slot >= count {
                    bad_slot = Some(slot);
                    return a;
                }
                a.seq = next_seq[slot];
                next_seq[slot] += 1;
                a.agent = first + slot as u32;
                a.t_send_ns = t_send_ns;
                a.service_ns = service_ns;
                a
            });
        if let Some(slot) = bad_slot {
            return Err(DriveError::Failed(format!(
                "slot {slot} is not one of this pair's {count} agents"
            )));
        }
        let pending = request
            .send()
            .map_err(|e| DriveError::Failed(format!("sending a batch of acts: {e:?}")))?;
        self.ring_world(&pending)?;
        self.pending = Some(pending);
        Ok(())
    }

    /// Wait for the answer to the batch [`StepClient::send`] sent: each answer is checked
    /// (same seq and agent, status OK, every field valid) and handed to
    /// `answer(i, transition)`, read in place from shared memory. Allocates nothing.
    pub fn receive(
        &mut self,
        mut answer: impl FnMut(usize, &Transition) -> Result<(), DriveError>,
    ) -> Result<(), DriveError> {
        let Some(pending) = self.pending.take() else {
            return Err(DriveError::Failed(
                "waited for an answer with no batch of acts sent".into(),
            ));
        };
        let answers = self.wait_answer(&pending)?;
        self.answered_ns = ipc::monotonic_ns();
        let sent: &[Act] = pending.payload();
        let got: &[Transition] = answers.payload();
        if let Some(t) = got.first() {
            self.waiter.note_peer_service(t.service_ns);
        }
        if got.len() != sent.len() {
            return Err(DriveError::Failed(format!(
                "world answered a batch of {} acts with {} transitions",
                sent.len(),
                got.len()
            )));
        }
        for (i, (a, t)) in sent.iter().zip(got).enumerate() {
            if t.seq != a.seq || t.agent != a.agent {
                return Err(DriveError::Failed(format!(
                    "world answered seq {} agent {} to act seq {} of agent {}",
                    t.seq, t.agent, a.seq, a.agent
                )));
            }
            if t.status != STATUS_OK {
                return Err(DriveError::Failed(format!(
                    "world-proc {} rejected act seq {} of agent {} (see its log)",
                    self.pair, a.seq, a.agent
                )));
            }
            t.validate().map_err(|why| {
                DriveError::Failed(format!(
                    "bad transition for act seq {} of agent {}: {why}",
                    a.seq, a.agent
                ))
            })?;
            answer(i, t)?;
        }
        Ok(())
    }

    /// Send `act` exactly as given, as a batch of one, and wait for whatever answer
    /// comes (no checks; for tests that inject bad acts).
    pub fn round_trip(&mut self, act: Act) -> Result<Transition, DriveError> {
        let pending = self
            .client
            .loan_slice_uninit(1)
            .map_err(|e| DriveError::Failed(format!("loaning an act: {e:?}")))?
            .write_from_fn(|_| act)
            .send()
            .map_err(|e| DriveError::Failed(format!("sending an act: {e:?}")))?;
        self.ring_world(&pending)?;
        let answer = self.wait_answer(&pending)?;
        let t = answer.payload().first().copied().ok_or_else(|| {
            DriveError::Failed("world answered an act with an empty batch".into())
        })?;
        if let Some(slot) = act.agent.checked_sub(self.first) {
            if let Some(seq) = self.next_seq.get_mut(slot as usize) {
                *seq = (*seq).max(act.seq + 1);
            }
        }
        Ok(t)
    }

    /// Wake the world for a sent batch.
    fn ring_world(&mut self, pending: &PendingBatch) -> Result<(), DriveError> {
        if pending.number_of_server_connections() == 0 {
            return Err(DriveError::Failed(format!(
                "no world-proc {} is connected to the step service",
                self.pair
            )));
        }
        let world_asleep = self.bell.ring(ipc::Direction::Request);
        self.waiter.note_ring(world_asleep);
        Ok(())
    }

    /// Wait for the answer to a sent batch.
    fn wait_answer(&mut self, pending: &PendingBatch) -> Result<AnswerBatch, DriveError> {
        let slice = Duration::from_millis(100).min(self.idle_check);
        let mut waited = Instant::now();
        let wake = ipc::BellSide(&self.bell, ipc::Direction::Response);
        loop {
            let got = ipc::wait_for(&mut self.waiter, &wake, slice, || {
                pending
                    .receive()
                    .map_err(ipc::err("receiving a batch of transitions"))
            })?;
            match got {
                Ok(t) => return Ok(t),
                Err(WaitEnd::Stopped) => return Err(DriveError::Stopped),
                Err(WaitEnd::Slice) => {
                    if waited.elapsed() >= self.idle_check {
                        let world = format!("world{}", self.pair);
                        if !ipc::node_alive(self.session.iox_config(), &world) {
                            self.node.try_cleanup_dead_nodes();
                            return Err(DriveError::WorldGone);
                        }
                        waited = Instant::now();
                    }
                }
            }
        }
    }
}

type PendingBatch = iceoryx2::pending_response::PendingResponse<Ipc, [Act], (), [Transition], ()>;
type AnswerBatch = iceoryx2::response::Response<Ipc, [Transition], ()>;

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

/// Where one slot (one agent of the pair) is in its trial, as the world was told.
#[derive(Debug, Clone, Copy, Default)]
struct SlotTrial {
    run: u32,
    trial: u32,
    step: u32,
    social_on: u8,
}

/// The world process and the affect process's answers for the agents of one pair, over
/// iceoryx2: the environment of the experiment loop (one slot per agent). Each loop
/// step is one batch (one request of N acts, one response of N transitions); a slot's
/// judgement is its own agent's affect answer.
pub struct IpcEnvironment<'a, 'n> {
    pub client: &'a mut StepClient<'n>,
    /// One inbox per slot (agent `first + slot`).
    pub inboxes: &'a mut [AffectInbox],
    pub node: &'n IoxNode,
    slots: Vec<SlotTrial>,
    /// The slots in the current batch, in entry order (made once: no allocation).
    entries: Vec<usize>,
    pub affect_timeout: Duration,
    /// Pace of a step in a social cell during a critical period with a live source.
    pub social_step: Duration,
    /// The configured source (`affect.source`) is live: pace from the first step on,
    /// not only once a live sample has arrived.
    pub live_configured: bool,
    /// A social setting: the world publishes the views of crossing steps and the loop
    /// asks for their judgement (in setting none nothing is published or judged).
    pub wants_views: bool,
    /// Which copy of the run's affect source judges the views (`Act::lineage`).
    pub lineage: u8,
    pub crossings: u64,
    /// Steps slowed to `social_step` for a live source.
    pub paced_steps: u64,
    /// Set when another learner thread of the process failed: stop at the next step.
    abort: Option<&'a AtomicBool>,
    /// When the current batch was sent (a paced step lasts `social_step` from it).
    sent_at: Instant,
}

impl<'a, 'n> IpcEnvironment<'a, 'n> {
    pub fn new(
        client: &'a mut StepClient<'n>,
        inboxes: &'a mut [AffectInbox],
        node: &'n IoxNode,
        affect_timeout: Duration,
        social_step: Duration,
        live_configured: bool,
        wants_views: bool,
    ) -> IpcEnvironment<'a, 'n> {
        let n = inboxes.len();
        IpcEnvironment {
            client,
            inboxes,
            node,
            slots: vec![SlotTrial::default(); n],
            entries: Vec::with_capacity(n),
            affect_timeout,
            social_step,
            live_configured,
            wants_views,
            lineage: LINEAGE_WHOLE,
            crossings: 0,
            paced_steps: 0,
            abort: None,
            sent_at: Instant::now(),
        }
    }

    /// Stop (as by a signal) at the next step once `abort` is set.
    pub fn with_abort(mut self, abort: &'a AtomicBool) -> IpcEnvironment<'a, 'n> {
        self.abort = Some(abort);
        self
    }

    fn live(&self, slot: usize) -> bool {
        self.live_configured
            || self.inboxes[slot]
                .last_source
                .is_some_and(SourceKind::is_live)
    }
}

impl Environment for IpcEnvironment<'_, '_> {
    type Error = DriveError;

    fn submit(&mut self, acts: &[SlotAct]) -> Result<(), DriveError> {
        if ipc::stop_requested() || self.abort.is_some_and(|a| a.load(Ordering::Relaxed)) {
            return Err(DriveError::Stopped);
        }
        // A study's pause: between two steps.
        crate::hold::wait_while_held().map_err(|_| DriveError::Stopped)?;
        self.entries.clear();
        for (k, act) in acts.iter().enumerate() {
            let slot = &mut self.slots[k];
            match *act {
                SlotAct::Idle => continue,
                SlotAct::Reset(start) => {
                    *slot = SlotTrial {
                        run: start.run,
                        trial: start.trial,
                        step: 0,
                        social_on: u8::from(start.social_on),
                    };
                }
                SlotAct::Step(_) => slot.step += 1,
            }
            self.entries.push(k);
        }
        if self.entries.is_empty() {
            return Ok(());
        }
        self.sent_at = Instant::now();
        let (entries, slots) = (&self.entries, &self.slots);
        let wants_views = u8::from(self.wants_views);
        let lineage = self.lineage;
        self.client.send(entries.len(), |i| {
            let k = entries[i];
            let s = slots[k];
            let (kind, action) = match acts[k] {
                SlotAct::Step(a) => (ActKind::Step, a as u8),
                _ => (ActKind::Reset, 0),
            };
            (
                k,
                Act {
                    run: s.run,
                    trial: s.trial,
                    step: s.step,
                    kind: kind as u8,
                    action,
                    social_on: s.social_on,
                    wants_views,
                    lineage,
                    ..Default::default()
                },
            )
        })
    }

    fn step(&mut self, _acts: &[SlotAct], outcomes: &mut [StepOutcome]) -> Result<(), DriveError> {
        if self.entries.is_empty() {
            return Ok(());
        }
        let (entries, slots) = (&self.entries, &self.slots);
        let mut pace = false;
        let inboxes = &*self.inboxes;
        let live_configured = self.live_configured;
        let wants_views = self.wants_views;
        let mut paced = 0u64;
        self.client.receive(|i, t| {
            let k = entries[i];
            let s = slots[k];
            if (t.run, t.trial, t.step) != (s.run, s.trial, s.step) {
                return Err(DriveError::Failed(format!(
                    "world answered step {} of run {} trial {} of agent {} with run {} trial {} step {}",
                    s.step, s.run, s.trial, t.agent, t.run, t.trial, t.step
                )));
            }
            if t.crossing == 1 && wants_views && t.view_seq == 0 {
                return Err(DriveError::Failed(format!(
                    "world flagged step {} of agent {} as crossing but published no view",
                    s.step, t.agent
                )));
            }
            // A live source: the world slows while the agent is in a social cell
            // during a critical period, so a person can react (docs/model.md §10 "Live
            // sources"). One paced agent paces its whole batch.
            if s.step > 0
                && s.social_on == 1
                && t.in_social == 1
                && (live_configured || inboxes[k].last_source.is_some_and(SourceKind::is_live))
            {
                paced += 1;
                pace = true;
            }
            outcomes[k] = StepOutcome {
                percept: t.percept,
                pose: t.pose,
                reward: t.reward,
                food: t.food == 1,
                capped: t.capped == 1,
                step: t.step,
                crossing: t.crossing == 1,
                in_social: t.in_social == 1,
                view_seq: t.view_seq,
            };
            Ok(())
        })?;
        self.paced_steps += paced;
        if pace {
            let left = self.social_step.saturating_sub(self.sent_at.elapsed());
            if !left.is_zero() {
                std::thread::sleep(left);
            }
        }
        Ok(())
    }

    fn judge(&mut self, slot: usize, view: &ViewMsg) -> Result<Judgement, DriveError> {
        self.crossings += 1;
        let want = ViewKey {
            view_seq: view.view.seq,
            run: view.run,
            trial: view.view.trial,
            step: view.view.step,
        };
        let patience = if self.live(slot) {
            Patience::Live(self.affect_timeout)
        } else {
            Patience::Deterministic(DETERMINISTIC_STALL.max(self.affect_timeout))
        };
        self.inboxes[slot].judgement(self.node, want, patience)
    }
}

/// Options of the agent process.
#[derive(Debug, Clone)]
pub struct DriveOptions {
    /// The pair's first agent (names its services and nodes).
    pub agent: u32,
    /// The pair's agents, `agent..agent + agents`: the slots of its experiment loop.
    pub agents: u32,
    /// The runs the pair plays; each free slot takes the next.
    pub runs: Vec<u32>,
    pub wait: WaitMode,
    /// Longest wait for the answer to a crossing view.
    pub affect_timeout: Duration,
    /// Longest wait for the world, the launcher and the affect process at the start.
    pub connect_timeout: Duration,
    /// Start even if no launcher subscribes to the results (records are then lost).
    pub without_results: bool,
    /// Subscribers to the results besides the launcher to wait for before the first
    /// step (clients that must not miss one); 0 starts at once.
    pub hold_for_clients: u32,
    /// Learner threads: the pair's agents are split into this many groups (at most one
    /// per agent), each stepped and learned on its own thread with its own node and
    /// step client, against the pair's one world process.
    pub threads: u32,
    /// Each learner thread steps its agents in two halves that take turns, so that the
    /// world steps one half while the thread learns the other (a group of one agent
    /// has one half).
    pub overlap: bool,
    /// Settings that play the same runs (each of `runs` in every one): their first
    /// `shared_trials` trials are played once, in the config's setting (the lead), and
    /// recorded under each; then each setting plays the rest from a copy of the learner
    /// (`PausedRun::fork`). Empty: the config's setting alone.
    pub share: Vec<Setting>,
    pub shared_trials: u32,
}

/// The most learner threads an agent process runs (clients of one step service).
pub const MAX_LEARNER_THREADS: u32 = ipc::MAX_STEP_CLIENTS as u32 / 2;

/// One learner thread's share of a pair: agents `first..first + count` and the runs
/// they play.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Group {
    pub first: u32,
    pub count: u32,
    pub runs: Vec<u32>,
}

/// Split agents `first..first + count` into `threads` contiguous groups of near-equal
/// size (at most one per agent), and deal `runs` to them in order, each group taking
/// as many in turn as it has agents, so that the groups finish together.
pub fn split_groups(first: u32, count: u32, threads: u32, runs: &[u32]) -> Vec<Group> {
    let count = count.max(1);
    let threads = threads.clamp(1, count);
    let mut groups = Vec::with_capacity(threads as usize);
    let mut next = first;
    for t in 0..threads {
        let size = count / threads + u32::from(t < count % threads);
        groups.push(Group {
            first: next,
            count: size,
            runs: Vec::new(),
        });
        next += size;
    }
    let mut dealt = runs.iter().copied();
    'deal: loop {
        for g in groups.iter_mut() {
            for _ in 0..g.count {
                match dealt.next() {
                    Some(r) => g.runs.push(r),
                    None => break 'deal,
                }
            }
        }
    }
    groups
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

fn setting_index(s: Setting) -> u8 {
    Setting::ALL.iter().position(|x| *x == s).unwrap_or(0) as u8
}

/// What the learner threads share: how many are still playing (the last one tells the
/// world to quit) and whether one failed (the others stop).
struct Shared {
    playing: AtomicUsize,
    abort: AtomicBool,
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
        return Err(DriveError::Failed(format!(
            "{} learner threads asked; an agent process runs at most {MAX_LEARNER_THREADS}",
            options.threads
        )));
    }
    let groups = split_groups(
        options.agent,
        options.agents,
        options.threads,
        &options.runs,
    );
    let shared = Shared {
        playing: AtomicUsize::new(groups.len()),
        abort: AtomicBool::new(false),
    };
    let _holds = crate::hold::Watcher::start_if_study(session, &format!("agent{}", options.agent));
    let results: Vec<Result<GroupEnd, DriveError>> = if groups.len() == 1 {
        vec![drive_group(session, config, options, &groups[0], &shared)]
    } else {
        std::thread::scope(|scope| {
            let handles: Vec<_> = groups
                .iter()
                .map(|g| {
                    let shared = &shared;
                    scope.spawn(move || {
                        let r = drive_group(session, config, options, g, shared);
                        if r.is_err() {
                            shared.abort.store(true, Ordering::Relaxed);
                        }
                        r
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(DriveError::Failed("a learner thread panicked".into()))
                    })
                })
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
                total.runs += s.runs;
                total.trials += s.trials;
                total.steps += s.steps;
                total.crossings += s.crossings;
                total.paced_steps += s.paced_steps;
                total.affect_timeouts += s.affect_timeouts;
                total.affect_late += s.affect_late;
                total.wall_s = total.wall_s.max(s.wall_s);
                total.halves += s.halves;
                total.step_waits.add(&s.step_waits);
                total.affect_waits.add(&s.affect_waits);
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

/// [`ipc::wait_until`], a stop signal meaning [`DriveError::Stopped`].
fn wait_for_peer(
    timeout: Duration,
    what: &str,
    ready: impl FnMut() -> bool,
) -> Result<(), DriveError> {
    ipc::wait_until(timeout, what, ready).map_err(|e| {
        if e.is_stop() || ipc::stop_requested() {
            DriveError::Stopped
        } else {
            DriveError::Ipc(e)
        }
    })
}

/// What one learner thread did.
struct GroupEnd {
    summary: DriveSummary,
    rejections: Rejections,
    /// `ipc::allocations()` before its first step.
    allocations_at_start: u64,
}

/// One learner thread: play `group.runs` with agents `group.first..` of the pair.
fn drive_group(
    session: &Session,
    config: &Config,
    options: &DriveOptions,
    group: &Group,
    shared: &Shared,
) -> Result<GroupEnd, DriveError> {
    let pair = options.agent;
    let first = group.first;
    let count = group.count.max(1);
    let setting = config.experiment.setting;
    let social = setting != Setting::None;
    // Every thread's node has the pair's agent name: the world watches that name.
    let node_owned = session.node(&format!("agent{pair}"))?;
    let node = &node_owned;
    // Two halves taking turns (run_interleaved): one's batch is in the world while the
    // thread learns the other's.
    let halves = split_groups(
        first,
        count,
        if options.overlap { 2 } else { 1 },
        &group.runs,
    );
    let mut clients = halves
        .iter()
        .map(|h| StepClient::open_in(node, session, pair, h.first, h.count, options.wait))
        .collect::<Result<Vec<_>, _>>()?;
    let mut inboxes = (first..first + count)
        .map(|k| {
            AffectInbox::open(node, session, k, options.wait).map(|mut inbox| {
                inbox.supervised = config.supervise.max_restarts > 0;
                inbox
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let results = ipc::results_service(node, session)?;
    let results_event = ipc::results_event(node, session)?;
    let records: Publisher<TrialRecordMsg> = results
        .publisher_builder()
        .create()
        .map_err(ipc::err("creating the results publisher"))?;
    let records_notifier = results_event
        .notifier_builder()
        .create()
        .map_err(ipc::err("creating the results notifier"))?;
    let views = (first..first + count)
        .map(|k| ipc::view_service(node, session, k))
        .collect::<Result<Vec<_>, _>>()?;

    // Wait for the peers: the world, the launcher, and (social settings) the affect process.
    wait_for_peer(
        options.connect_timeout,
        &format!("world-proc {pair} to connect"),
        // The halves' clients share the one step service: one of them can tell.
        || clients[0].world_connected(),
    )?;
    if !options.without_results {
        wait_for_peer(
            options.connect_timeout,
            "the launcher to subscribe to the results",
            || {
                results.dynamic_config().number_of_subscribers() > 0
                    && results_event.dynamic_config().number_of_listeners() > 0
            },
        )?;
    }
    if options.hold_for_clients > 0 {
        let want = options.hold_for_clients as usize + usize::from(!options.without_results);
        if first == pair {
            affectrl_ipc::say!(
                "agent-proc {pair}: holding the first step until {} clients subscribe to the results",
                options.hold_for_clients
            );
        }
        wait_for_peer(
            options.connect_timeout,
            &format!(
                "{} clients to subscribe to the results (--hold-for-clients)",
                options.hold_for_clients
            ),
            || results.dynamic_config().number_of_subscribers() >= want,
        )?;
    }
    if social {
        let ok = ipc::wait_until(options.connect_timeout, "an affect process", || {
            inboxes.iter().all(|i| i.publishers() > 0)
                && views
                    .iter()
                    .all(|v| v.dynamic_config().number_of_subscribers() > 0)
        });
        if ipc::stop_requested() {
            return Err(DriveError::Stopped);
        }
        if ok.is_err() {
            affectrl_ipc::say!(
                "agent-proc {pair}: no affect process connected within {:?}; judged steps count as missing until one does",
                options.connect_timeout
            );
        }
    }

    let started = Instant::now();
    let mut summary = DriveSummary::default();
    // Per agent of the pair: its records' sequence numbers and its steps so far.
    let mut record_seq = vec![0u64; count as usize];
    let mut total_steps = vec![0u64; count as usize];
    let social_step = Duration::from_secs_f64(config.affect.social_step_s);
    let live_configured = config.affect.source.is_live();
    let allocations_at_start = ipc::allocations();
    let publish = |m: TrialRecordMsg| -> Result<(), DriveError> {
        records
            .send_copy(m)
            .map_err(|e| DriveError::Failed(format!("publishing a trial record: {e:?}")))?;
        ipc::notify(&records_notifier)?;
        Ok(())
    };
    let mut envs = Vec::with_capacity(halves.len());
    let mut rest: &mut [AffectInbox] = &mut inboxes;
    for (client, h) in clients.iter_mut().zip(&halves) {
        let (mine, others) = std::mem::take(&mut rest).split_at_mut(h.count as usize);
        rest = others;
        envs.push(
            IpcEnvironment::new(
                client,
                mine,
                node,
                options.affect_timeout,
                social_step,
                live_configured,
                social,
            )
            .with_abort(&shared.abort),
        );
    }
    let mut runs_done = 0u32;
    summary.halves = halves.len() as u32;
    let sharing = options.share.len() > 1 && options.shared_trials > 0;
    // Phase 1 (sharing): the lead plays the shared trials of every run, recorded under
    // each shared setting; the runs pause after them. Then each setting plays the rest.
    let mut phases: Vec<(Setting, u8)> = Vec::new();
    if sharing {
        phases.push((setting, LINEAGE_SHARED));
        phases.extend(options.share.iter().map(|&s| (s, s.rest_lineage())));
    } else {
        phases.push((setting, LINEAGE_WHOLE));
    }
    let mut paused: Vec<Vec<PausedRun>> = halves.iter().map(|_| Vec::new()).collect();
    let mut result = Ok(());
    for (i, &(phase_setting, lineage)) in phases.iter().enumerate() {
        let first_of_shared = sharing && i == 0;
        let mut loops: Vec<ExperimentLoop> = halves
            .iter()
            .zip(&paused)
            .map(|(h, p)| {
                let lp = if sharing && i > 0 {
                    let forks = p.iter().map(|r| r.fork(config, phase_setting)).collect();
                    ExperimentLoop::resuming(config, phase_setting, forks, h.count as usize)
                } else {
                    ExperimentLoop::new(config, phase_setting, &h.runs, h.count as usize)
                };
                let lp = lp.with_first_agent(h.first);
                if first_of_shared {
                    lp.pausing_after(options.shared_trials)
                } else {
                    lp
                }
            })
            .collect();
        for env in envs.iter_mut() {
            env.wants_views = phase_setting != Setting::None;
            env.lineage = lineage;
        }
        let record_settings: &[Setting] = if first_of_shared {
            &options.share
        } else {
            std::slice::from_ref(&phases[i].0)
        };
        result = run_interleaved(&mut loops, &mut envs, |half, done: &TrialDone| {
            let k = (halves[half].first - first) as usize + done.slot;
            total_steps[k] += u64::from(done.outcome.steps);
            for &record_setting in record_settings {
                record_seq[k] += 1;
                publish(TrialRecordMsg {
                    seq: record_seq[k],
                    wall_s: done.wall_s,
                    total_steps: total_steps[k],
                    agent: first + k as u32,
                    run: done.run,
                    trial: done.trial,
                    steps: done.outcome.steps,
                    social_steps: done.outcome.social_steps,
                    missing_affect: done.outcome.missing_affect,
                    kind: RECORD_TRIAL,
                    setting: setting_index(record_setting),
                    censored: u8::from(done.outcome.censored),
                    _pad: [0; 5],
                })?;
                summary.trials += 1;
                runs_done += u32::from(done.trial == config.experiment.trials);
            }
            Ok(())
        });
        if result.is_err() {
            break;
        }
        if first_of_shared {
            for (p, lp) in paused.iter_mut().zip(loops.iter_mut()) {
                *p = lp.take_paused();
            }
        }
    }
    summary.crossings = envs.iter().map(|e| e.crossings).sum();
    summary.paced_steps = envs.iter().map(|e| e.paced_steps).sum();
    drop(envs);
    match result {
        Ok(()) => {}
        Err(LoopError::Env(e)) => return Err(e),
        Err(e @ LoopError::Diverged { .. }) => return Err(DriveError::Failed(e.to_string())),
    }
    summary.runs = runs_done;
    for inbox in &mut inboxes {
        inbox.drain_remaining()?;
    }
    summary.steps = total_steps.iter().sum();
    summary.wall_s = started.elapsed().as_secs_f64();
    for k in 0..count as usize {
        record_seq[k] += 1;
        publish(TrialRecordMsg {
            seq: record_seq[k],
            total_steps: total_steps[k],
            agent: first + k as u32,
            kind: RECORD_DONE,
            setting: setting_index(setting),
            wall_s: summary.wall_s,
            ..Default::default()
        })?;
    }
    // The world ends with its agents: the last learner thread to finish says so.
    if shared.playing.fetch_sub(1, Ordering::AcqRel) == 1 {
        clients[0].request(Act {
            kind: ActKind::Quit as u8,
            ..Default::default()
        })?;
    }
    for c in &clients {
        summary.step_waits.add(&c.wait_stats());
    }
    let mut rejections = Rejections::new(format!("agent-proc {pair}"));
    for inbox in &inboxes {
        summary.affect_waits.add(&inbox.wait_stats());
        summary.affect_timeouts += inbox.timeouts;
        summary.affect_late += inbox.late();
        rejections.absorb(inbox.rejections());
    }
    Ok(GroupEnd {
        summary,
        rejections,
        allocations_at_start,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(groups: &[Group]) -> Vec<(u32, u32, Vec<u32>)> {
        groups
            .iter()
            .map(|g| (g.first, g.count, g.runs.clone()))
            .collect()
    }

    #[test]
    fn the_agents_split_into_contiguous_groups_and_the_runs_follow_their_sizes() {
        let runs: Vec<u32> = (0..7).collect();
        // One thread: everything as before.
        assert_eq!(
            shape(&split_groups(4, 3, 1, &runs)),
            vec![(4, 3, runs.clone())]
        );
        // Three agents on two threads: 2 + 1 agents, runs dealt 2 : 1.
        assert_eq!(
            shape(&split_groups(0, 3, 2, &runs)),
            vec![(0, 2, vec![0, 1, 3, 4, 6]), (2, 1, vec![2, 5])]
        );
        // More threads than agents: one per agent.
        let g = split_groups(8, 2, 5, &[1, 2, 3]);
        assert_eq!(shape(&g), vec![(8, 1, vec![1, 3]), (9, 1, vec![2])]);
        // Fewer runs than agents: every run is played once, some groups get none.
        let g = split_groups(0, 4, 2, &[5]);
        assert_eq!(shape(&g), vec![(0, 2, vec![5]), (2, 2, vec![])]);
    }
}
