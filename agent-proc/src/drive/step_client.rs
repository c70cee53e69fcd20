//! The agent side of a pair's step service: one batch of acts sent in place in shared
//! memory, one batch of transitions read back in place and checked.

use super::DriveError;
use affectrl_ipc::{
    self as ipc, Client, EventService, IoxNode, Ipc, IpcError, Listener, Notifier, Session,
    StepService, WaitEnd, WaitMode, Waiter,
};
use affectrl_shared::messages::{Act, Transition, STATUS_OK};
use iceoryx2::prelude::PortFactory;
use std::time::{Duration, Instant};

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
            .map_err(|source| DriveError::Loan {
                what: format!("a batch of {n} acts"),
                source,
            })?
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
        let pending = request.send().map_err(|source| DriveError::SendActs {
            what: "a batch of acts",
            source,
        })?;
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
            .map_err(|source| DriveError::Loan {
                what: "an act".into(),
                source,
            })?
            .write_from_fn(|_| act)
            .send()
            .map_err(|source| DriveError::SendActs {
                what: "an act",
                source,
            })?;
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
            return Err(DriveError::NoWorld(self.pair));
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
