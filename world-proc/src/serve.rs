//! The world as a process: serve the `Act`s of the agents of one world/agent process
//! pair over iceoryx2 (request-response `affectrl/ID/G/step` with slice payloads, one
//! batch of acts → one batch of transitions per step of the agent's loop, woken through
//! the pair's `ipc::Bell`), and publish a `ViewMsg` to the affect process for every step that
//! crosses a social cell's border (`affectrl/ID/K/view` of that step's agent K, waking it
//! through `affectrl/ID/affect/wake` once per batch). While a watcher (a viewer, a
//! recorder) subscribes to `affectrl/ID/K/watch`, every step of agent K goes there too
//! (no event; the watcher polls, the newest few are kept).
//!
//! [`StepHandler`] is the transport-free part for one agent (validate an act, step its
//! `World`, build the answer and the view); [`serve`] runs one per agent of the pair
//! over iceoryx2 and [`serve_uds`] one over a Unix-domain socket (the latency baseline
//! of `affectrl bench latency`).
//!
//! Every act is checked before it touches a world: an unknown kind, an action out of
//! range, an agent this process does not serve, a sequence number other than that
//! agent's next one, a step of a trial that was not started or is over, or a step
//! number that does not follow: such an act is answered with `STATUS_REJECTED`,
//! counted and logged (rate-limited), and the world is left as it was. A batch longer
//! than the pair's agents is answered with one rejected entry.

use crate::world::World;
use affectrl_ipc::{self as ipc, IpcError, Rejections, Session, WaitEnd, WaitMode, Waiter};
use affectrl_shared::config::Config;
use affectrl_shared::messages::{
    Act, ActKind, PoseMsg, Transition, View, ViewMsg, STATUS_OK, STATUS_REJECTED,
};
use affectrl_shared::Action;
use iceoryx2::prelude::PortFactory;
use std::time::{Duration, Instant};

/// Validates acts and steps the world; knows nothing of the transport.
pub struct StepHandler {
    world: World,
    agent: u32,
    /// The next accepted `Act::seq`.
    next_seq: u64,
    run: u32,
    trial: u32,
    /// A trial is running (reset seen, not yet at food or the cap).
    in_trial: bool,
    view_seq: u64,
    pub steps: u64,
    pub views: u64,
    pub rejections: Rejections,
}

/// What one act produced.
pub struct Handled {
    pub answer: Transition,
    /// A view for the affect process (crossing steps only).
    pub view: Option<ViewMsg>,
    /// A view of every step, for watchers (`View::seq` counts the world's steps).
    pub watch: Option<ViewMsg>,
    pub quit: bool,
}

impl StepHandler {
    pub fn new(config: &Config, agent: u32) -> Result<StepHandler, IpcError> {
        let world = World::new(&config.world)?;
        Ok(StepHandler {
            world,
            agent,
            next_seq: 1,
            run: 0,
            trial: 0,
            in_trial: false,
            view_seq: 0,
            steps: 0,
            views: 0,
            rejections: Rejections::new(format!("world-proc {agent}")),
        })
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    fn reject(&mut self, act: &Act, why: String) -> Handled {
        let (seq, agent, trial) = (act.seq, act.agent, act.trial);
        self.rejections.reject("act", || {
            format!("seq {seq} agent {agent} trial {trial}: {why}")
        });
        Handled {
            answer: Transition {
                seq: act.seq,
                t_send_ns: act.t_send_ns,
                agent: self.agent,
                status: STATUS_REJECTED,
                pose: PoseMsg::from(self.world.pose()),
                ..Default::default()
            },
            view: None,
            watch: None,
            quit: false,
        }
    }

    /// Validate and carry out one act. Allocates nothing unless it logs a rejection.
    pub fn handle(&mut self, act: &Act) -> Handled {
        let kind = match act.validate() {
            Ok(k) => k,
            Err(why) => return self.reject(act, why),
        };
        if act.agent != self.agent {
            return self.reject(act, format!("this world serves agent {}", self.agent));
        }
        if act.seq != self.next_seq {
            return self.reject(act, format!("sequence number, expected {}", self.next_seq));
        }
        let mut answer = Transition {
            seq: act.seq,
            t_send_ns: act.t_send_ns,
            agent: self.agent,
            status: STATUS_OK,
            ..Default::default()
        };
        match kind {
            ActKind::Quit => {
                self.next_seq += 1;
                answer.run = self.run;
                answer.trial = self.trial;
                answer.pose = PoseMsg::from(self.world.pose());
                answer.percept = self.world.percept();
                Handled {
                    answer,
                    view: None,
                    watch: None,
                    quit: true,
                }
            }
            ActKind::Reset => {
                if act.step != 0 {
                    return self.reject(act, format!("reset with step {} (must be 0)", act.step));
                }
                self.next_seq += 1;
                self.run = act.run;
                self.trial = act.trial;
                self.in_trial = true;
                answer.percept = self.world.reset();
                answer.run = self.run;
                answer.trial = self.trial;
                answer.pose = PoseMsg::from(self.world.pose());
                answer.in_social = u8::from(self.world.in_social());
                Handled {
                    answer,
                    view: None,
                    watch: None,
                    quit: false,
                }
            }
            ActKind::Step => {
                if !self.in_trial {
                    return self.reject(act, "step outside a trial (reset first)".into());
                }
                if act.trial != self.trial || act.run != self.run {
                    return self.reject(
                        act,
                        format!(
                            "run {} trial {} is not the current run {} trial {}",
                            act.run, act.trial, self.run, self.trial
                        ),
                    );
                }
                let expected = self.world.steps() + 1;
                if act.step != expected {
                    return self.reject(act, format!("step {}, expected {expected}", act.step));
                }
                self.next_seq += 1;
                let action = Action::ALL[usize::from(act.action)];
                let out = self.world.step(action);
                self.steps += 1;
                let crossing = out.crossing;
                answer.run = self.run;
                answer.trial = self.trial;
                answer.step = out.step;
                answer.percept = out.percept;
                answer.reward = out.reward;
                answer.pose = PoseMsg::from(out.after);
                answer.food = u8::from(out.food);
                answer.capped = u8::from(out.capped);
                answer.crossing = u8::from(crossing);
                answer.in_social = u8::from(out.in_social);
                answer.moved = u8::from(out.moved);
                if out.ends_trial() {
                    self.in_trial = false;
                }
                let watch = ViewMsg {
                    view: View {
                        seq: self.steps,
                        agent: self.agent,
                        trial: self.trial,
                        step: out.step,
                        action: act.action,
                        food: u8::from(out.food),
                        social_on: act.social_on,
                        _pad: 0,
                        before: PoseMsg::from(out.before),
                        after: PoseMsg::from(out.after),
                    },
                    run: self.run,
                    crossing: u8::from(crossing),
                    lineage: act.lineage,
                    _pad: [0; 2],
                };
                // Only an agent in a social setting has its crossings judged: in
                // setting none nobody asks, so nothing is published or judged.
                let view = (crossing && act.wants_views == 1).then(|| {
                    self.view_seq += 1;
                    self.views += 1;
                    answer.view_seq = self.view_seq;
                    ViewMsg {
                        view: View {
                            seq: self.view_seq,
                            ..watch.view
                        },
                        ..watch
                    }
                });
                Handled {
                    answer,
                    view,
                    watch: Some(watch),
                    quit: false,
                }
            }
        }
    }
}

/// Options of the world process.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The first agent of the pair (names its services and nodes).
    pub agent: u32,
    /// The agents served, `agent..agent + agents` (one world each).
    pub agents: u32,
    pub wait: WaitMode,
    /// After this long without an act, check that the agent is still alive.
    pub idle_check: Duration,
    /// The views this process publishes are numbered from `view_seq_base + 1` (a
    /// restarted pair's world numbers after its predecessor's, so the affect process
    /// takes its views as new ones).
    pub view_seq_base: u64,
}

/// How serving ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeEnd {
    /// The agent sent `Quit`.
    Quit,
    /// A stop signal arrived.
    Stopped,
    /// The agent's node died (its resources were cleaned up).
    AgentGone,
}

/// What serving did, over every agent of the pair.
#[derive(Debug)]
pub struct Served {
    pub end: ServeEnd,
    pub steps: u64,
    pub views: u64,
    /// Every rejected act (of every agent's world, and batches too long).
    pub rejections: Rejections,
    /// Heap allocations made while serving (0 unless the binary counts them).
    pub allocations: u64,
    /// What the wait for the agent's acts did.
    pub waits: ipc::WaitStats,
}

/// Serve agents `options.agent..options.agent + options.agents` of `session` until their
/// agent process quits, dies, or a signal arrives.
pub fn serve(
    session: &Session,
    config: &Config,
    options: &ServeOptions,
) -> Result<Served, IpcError> {
    let first = options.agent;
    let count = options.agents.max(1);
    let mut handlers = (first..first + count)
        .map(|k| {
            StepHandler::new(config, k).map(|mut h| {
                h.view_seq = options.view_seq_base;
                h
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut batch_rejections = Rejections::new(format!("world-proc {first}"));
    let node = session.node(&format!("world{first}"))?;
    let step = ipc::step_service(&node, session, first)?;
    let req_event = ipc::step_request_event(&node, session, first)?;
    let resp_event = ipc::step_response_event(&node, session, first)?;
    let wake = ipc::wake_event(&node, session)?;
    let server = step
        .server_builder()
        .initial_max_slice_len(count as usize)
        .create()
        .map_err(ipc::err("creating the step server"))?;
    let _requests = req_event
        .listener_builder()
        .create()
        .map_err(ipc::err("creating the request listener"))?;
    let _responses = resp_event
        .notifier_builder()
        .create()
        .map_err(ipc::err("creating the response notifier"))?;
    let wake_notifier = wake
        .notifier_builder()
        .create()
        .map_err(ipc::err("creating the wake notifier"))?;
    // The wake-ups of the step itself go through the pair's bell; the event ports above
    // stay so that peers see this world connected.
    let bell = ipc::Bell::open(session, first)?;
    // With a supervised affect process, each view is noted before it is published, so
    // a restarted affect process reads one its dead predecessor never did.
    let latest_views = if config.supervise.max_restarts > 0 {
        Some(ipc::LatestViews::open(session)?)
    } else {
        None
    };
    let mut view_pubs = Vec::with_capacity(count as usize);
    let mut watches = Vec::with_capacity(count as usize);
    for k in first..first + count {
        let views = ipc::view_service(&node, session, k)?;
        view_pubs.push(
            views
                .publisher_builder()
                .create()
                .map_err(ipc::err(format!(
                    "creating the view publisher of agent {k}"
                )))?,
        );
        let watch = ipc::watch_service(&node, session, k)?;
        let watch_pub = watch
            .publisher_builder()
            .create()
            .map_err(ipc::err(format!(
                "creating the watch publisher of agent {k}"
            )))?;
        watches.push((watch, watch_pub));
    }
    // The watch view of each agent's step in the current batch (sent after the answer).
    let mut watched: Vec<Option<ViewMsg>> = vec![None; count as usize];

    let agent_name = format!("agent{first}");
    let slice = Duration::from_millis(100).min(options.idle_check);
    let mut idle_since = Instant::now();
    let mut served_any = false;
    let mut allocations_at_first = None;
    let mut waiter = Waiter::new(options.wait);
    let end = loop {
        let got = ipc::wait_for(
            &mut waiter,
            &ipc::BellSide(&bell, ipc::Direction::Request),
            slice,
            || {
                server
                    .receive()
                    .map_err(ipc::err("receiving a batch of acts"))
            },
        )?;
        match got {
            Ok(request) => {
                let received_ns = ipc::monotonic_ns();
                served_any = true;
                allocations_at_first.get_or_insert_with(ipc::allocations);
                let acts: &[Act] = request.payload();
                if let Some(first_act) = acts.first() {
                    waiter.note_peer_service(first_act.service_ns);
                }
                let mut quit = false;
                let mut views_sent = false;
                let mut failed = None;
                let response = if acts.len() > count as usize {
                    let n = acts.len();
                    batch_rejections.reject("act", || {
                        format!("a batch of {n} acts; this world serves {count} agents")
                    });
                    let answer = Transition {
                        seq: acts[0].seq,
                        t_send_ns: acts[0].t_send_ns,
                        agent: first,
                        status: STATUS_REJECTED,
                        ..Default::default()
                    };
                    request
                        .loan_slice_uninit(1)
                        .map_err(ipc::err("loaning an answer"))?
                        .write_from_fn(|_| answer)
                } else {
                    request
                        .loan_slice_uninit(acts.len())
                        .map_err(ipc::err("loaning a batch of answers"))?
                        .write_from_fn(|i| {
                            let act = &acts[i];
                            // An agent this process does not serve goes to the first
                            // world, which rejects it (its agent index differs).
                            let k = act
                                .agent
                                .checked_sub(first)
                                .filter(|k| *k < count)
                                .unwrap_or(0) as usize;
                            let done = handlers[k].handle(act);
                            if let Some(v) = done.view {
                                if let Some(Err(e)) = latest_views.as_ref().map(|l| l.write(&v)) {
                                    failed = Some(e);
                                }
                                if let Err(e) = view_pubs[k].send_copy(v) {
                                    failed = Some(ipc::err("publishing a view")(e));
                                }
                                views_sent = true;
                            }
                            if done.watch.is_some() {
                                watched[k] = done.watch;
                            }
                            quit |= done.quit;
                            done.answer
                        })
                };
                if let Some(e) = failed {
                    return Err(e);
                }
                if views_sent {
                    ipc::notify(&wake_notifier)?;
                }
                let mut response = response;
                let service_ns = ipc::monotonic_ns().saturating_sub(received_ns);
                let service_ns = service_ns.min(u64::from(u32::MAX)) as u32;
                for t in response.payload_mut() {
                    t.service_ns = service_ns;
                }
                response
                    .send()
                    .map_err(ipc::err("answering a batch of acts"))?;
                drop(request);
                let agent_asleep = bell.ring(ipc::Direction::Response);
                waiter.note_ring(agent_asleep);
                // Every step for watchers, after the answer (off the agent's round trip),
                // and only while one subscribes (a 10 ns check otherwise).
                for (w, (watch, watch_pub)) in watched.iter_mut().zip(&watches) {
                    if let Some(v) = w.take() {
                        if watch.dynamic_config().number_of_subscribers() > 0 {
                            watch_pub
                                .send_copy(v)
                                .map_err(ipc::err("publishing a watch view"))?;
                        }
                    }
                }
                idle_since = Instant::now();
                if quit {
                    break ServeEnd::Quit;
                }
            }
            Err(WaitEnd::Stopped) => break ServeEnd::Stopped,
            Err(WaitEnd::Slice) => {
                if served_any
                    && idle_since.elapsed() >= options.idle_check
                    && !ipc::node_alive(session.iox_config(), &agent_name)
                {
                    node.try_cleanup_dead_nodes();
                    break ServeEnd::AgentGone;
                }
                if idle_since.elapsed() >= options.idle_check {
                    idle_since = Instant::now();
                }
            }
        }
    };
    let allocations = ipc::allocations() - allocations_at_first.unwrap_or_else(ipc::allocations);
    for h in &handlers {
        batch_rejections.absorb(&h.rejections);
    }
    Ok(Served {
        end,
        steps: handlers.iter().map(|h| h.steps).sum(),
        views: handlers.iter().map(|h| h.views).sum(),
        rejections: batch_rejections,
        allocations,
        waits: waiter.stats(),
    })
}

/// `size_of::<Act>()`: the request on the Unix-socket baseline.
pub const ACT_BYTES: usize = std::mem::size_of::<Act>();
/// `size_of::<Transition>()`: the answer on the Unix-socket baseline.
pub const TRANSITION_BYTES: usize = std::mem::size_of::<Transition>();

/// An act from its in-memory bytes (the Unix-socket baseline sends the same bytes
/// iceoryx2 shares).
pub fn act_from_bytes(bytes: &[u8; ACT_BYTES]) -> Act {
    // SAFETY: `Act` is `repr(C)` with integer fields and explicit padding only, so every
    // bit pattern of its size is a valid `Act`; `read_unaligned` copes with alignment.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<Act>()) }
}

/// The bytes of a transition (no implicit padding: every byte is initialised).
pub fn transition_bytes(t: &Transition) -> &[u8] {
    // SAFETY: `Transition` is `repr(C)` plain data without implicit padding.
    unsafe { std::slice::from_raw_parts((t as *const Transition).cast::<u8>(), TRANSITION_BYTES) }
}

/// The bytes of an act (no implicit padding).
pub fn act_bytes(a: &Act) -> &[u8] {
    // SAFETY: `Act` is `repr(C)` plain data without implicit padding.
    unsafe { std::slice::from_raw_parts((a as *const Act).cast::<u8>(), ACT_BYTES) }
}

/// A transition from its bytes.
pub fn transition_from_bytes(bytes: &[u8; TRANSITION_BYTES]) -> Transition {
    // SAFETY: `Transition` is `repr(C)` with integer and float fields only; any bit
    // pattern is a valid value (and is validated before use).
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<Transition>()) }
}

/// Serve one connection on a Unix-domain stream socket at `path`: read an `Act`'s bytes,
/// answer with a `Transition`'s bytes, until `Quit` or the peer closes. The latency
/// baseline of `affectrl bench latency` (the same handler as over iceoryx2).
pub fn serve_uds(
    config: &Config,
    agent: u32,
    path: &std::path::Path,
) -> Result<StepHandler, IpcError> {
    use std::io::{Read, Write};
    let mut handler = StepHandler::new(config, agent)?;
    let _ = std::fs::remove_file(path);
    let listener = std::os::unix::net::UnixListener::bind(path)
        .map_err(ipc::err(format!("binding {}", path.display())))?;
    let (mut stream, _) = listener
        .accept()
        .map_err(ipc::err("accepting on the Unix socket"))?;
    let mut buf = [0u8; ACT_BYTES];
    loop {
        if stream.read_exact(&mut buf).is_err() {
            break;
        }
        let act = act_from_bytes(&buf);
        let done = handler.handle(&act);
        stream
            .write_all(transition_bytes(&done.answer))
            .map_err(ipc::err("writing to the Unix socket"))?;
        if done.quit {
            break;
        }
    }
    let _ = std::fs::remove_file(path);
    Ok(handler)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn act(seq: u64, kind: ActKind, trial: u32, step: u32, action: u8) -> Act {
        Act {
            seq,
            agent: 0,
            trial,
            step,
            kind: kind as u8,
            action,
            ..Default::default()
        }
    }

    #[test]
    fn bad_acts_are_rejected_and_leave_the_world_alone() {
        let mut h = StepHandler::new(&Config::default(), 0).unwrap();
        // a step before any reset
        assert_eq!(
            h.handle(&act(1, ActKind::Step, 1, 1, 0)).answer.status,
            STATUS_REJECTED
        );
        let r = h.handle(&act(1, ActKind::Reset, 1, 0, 0));
        assert_eq!(r.answer.status, STATUS_OK);
        let pose = h.world().pose();
        for bad in [
            act(2, ActKind::Step, 1, 1, 7), // action out of range
            act(3, ActKind::Step, 1, 1, 0), // wrong sequence number
            act(2, ActKind::Step, 2, 1, 0), // wrong trial
            act(2, ActKind::Step, 1, 5, 0), // wrong step
            Act {
                agent: 4,
                ..act(2, ActKind::Step, 1, 1, 0)
            }, // unknown agent
            Act {
                kind: 9,
                ..act(2, ActKind::Step, 1, 1, 0)
            }, // unknown kind
        ] {
            assert_eq!(h.handle(&bad).answer.status, STATUS_REJECTED, "{bad:?}");
            assert_eq!(h.world().pose(), pose);
        }
        assert_eq!(h.rejections.total(), 7);
        let ok = h.handle(&act(2, ActKind::Step, 1, 1, 0));
        assert_eq!(ok.answer.status, STATUS_OK);
        assert_eq!(ok.answer.step, 1);
        assert!(ok.answer.validate().is_ok());
    }

    #[test]
    fn bytes_round_trip() {
        let a = act(5, ActKind::Step, 2, 3, 4);
        let b: [u8; ACT_BYTES] = act_bytes(&a).try_into().unwrap();
        assert_eq!(act_from_bytes(&b), a);
        let t = Transition {
            seq: 9,
            reward: 10.0,
            ..Default::default()
        };
        let b: [u8; TRANSITION_BYTES] = transition_bytes(&t).try_into().unwrap();
        assert_eq!(transition_from_bytes(&b), t);
    }
}
