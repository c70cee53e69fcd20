//! The viewer's side of the session: find the session, join it as one more subscriber
//! once the experiment's own processes are connected, drain what arrived without
//! blocking, and let go of every port the moment the session (or the agent) ends.
//!
//! Nothing here waits on an experiment process or makes one wait:
//! - the viewer only *opens* services (never creates one), and only after
//!   `session.json` names a live launcher, so it never creates a session directory that
//!   a starting launcher would take for a stale one;
//! - it subscribes to the agent's every-step views (`affectrl/ID/K/watch`, which the
//!   world fills only while someone subscribes) and to its affect
//!   (`affectrl/ID/K/affect`) only after the world, the affect process and the agent
//!   have connected their own ports, because the launcher and the agent count
//!   subscribers to tell whether their peers are there;
//! - every receive is non-blocking; the buffers overflow safely (the publisher
//!   overwrites the oldest sample), and the viewer keeps only the newest sample;
//! - it leaves at `Control::Stop`, at the agent's last trial record, or when the
//!   launcher is gone, dropping its node at once so the launcher can remove the session.

use super::screen::{Screen, Status, TrialDone, WorldInfo};
use affectrl_ipc::{
    self as ipc, launcher_holds_lock, process_alive, IoxNode, IpcError, PubSub, Session,
    SessionInfo, Subscriber,
};
use affectrl_shared::config::ConfigError;
use affectrl_shared::messages::{
    AffectKind, AffectMsg, Control, ControlKind, TrialRecordMsg, ViewMsg, RECORD_DONE,
};
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::ReceiveError;
use iceoryx2::prelude::{IceoryxSend, PortFactory, ServiceName, ZeroCopySend};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use std::fmt::Debug;
use std::time::{Duration, Instant};

/// Why the feed failed (or, for [`FeedError::Failed`], waits): the text the screen shows.
#[derive(Debug, thiserror::Error)]
pub enum FeedError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The session's config has no map the viewer can draw.
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("opening {name}: {source:?}")]
    Open {
        name: String,
        source: PublishSubscribeOpenError,
    },
    /// Subscribing to `what` ("the steps of agent 0") failed.
    #[error("subscribing to {what}: {source:?}")]
    Subscribe {
        what: String,
        source: SubscriberCreateError,
    },
    /// Receiving `what` ("a view", "control") failed.
    #[error("receiving {what}: {source:?}")]
    Receive {
        what: &'static str,
        source: ReceiveError,
    },
    /// A message built from the values that are wrong: the session is not running, has
    /// no such agent, or a service has no free subscriber slot.
    #[error("{0}")]
    Failed(String),
}

/// `map_err` for a receive of `what`.
fn receiving(what: &'static str) -> impl FnOnce(ReceiveError) -> FeedError {
    move |source| FeedError::Receive { what, source }
}

/// How often the viewer looks for a session that is not running yet.
const LOOK_EVERY: Duration = Duration::from_millis(200);
/// How often it checks that the launcher is still there.
const CHECK_EVERY: Duration = Duration::from_millis(500);
/// Most samples drained from one subscriber per poll (the newest is what counts).
const DRAIN_MAX: usize = 4096;

/// The services the viewer opened so far (while joining).
#[derive(Default)]
struct Services {
    watch: Option<PubSub<ViewMsg>>,
    affect: Option<PubSub<AffectMsg>>,
    control: Option<PubSub<Control>>,
    results: Option<PubSub<TrialRecordMsg>>,
}

/// The viewer's ports once it is live.
struct Ports {
    view: Subscriber<ViewMsg>,
    /// `None` if the affect service had no free subscriber slot (another viewer).
    affect: Option<Subscriber<AffectMsg>>,
    /// `None` if the control service had no free subscriber slot.
    control: Option<Subscriber<Control>>,
    /// `None` if the results service had no free subscriber slot (another viewer).
    results: Option<Subscriber<TrialRecordMsg>>,
}

enum Phase {
    /// No running session yet.
    Absent { last_look: Option<Instant> },
    /// A node in the session; waiting for the experiment's ports.
    Joining {
        node: IoxNode,
        services: Services,
        since: Instant,
        last_error: Option<FeedError>,
    },
    Live {
        // Field order is drop order: the ports before their node.
        ports: Box<Ports>,
        _services: Services,
        _node: IoxNode,
    },
    /// Over: no node, no port.
    Done,
}

/// One agent's live feed from a session.
pub struct Feed {
    session: Session,
    agent: u32,
    info: Option<SessionInfo>,
    phase: Phase,
    last_check: Instant,
    /// (when, view seq) at the start of the current rate window.
    rate_mark: Option<(Instant, u64)>,
}

/// Open an existing pub-sub service without changing or checking its limits; `None` if
/// it does not exist (yet).
fn open<T: Debug + ZeroCopySend + IceoryxSend + 'static>(
    node: &IoxNode,
    name: &ServiceName,
) -> Result<Option<PubSub<T>>, FeedError> {
    match node.service_builder(name).publish_subscribe::<T>().open() {
        Ok(s) => Ok(Some(s)),
        Err(PublishSubscribeOpenError::DoesNotExist) => Ok(None),
        Err(source) => Err(FeedError::Open {
            name: name.as_str().to_string(),
            source,
        }),
    }
}

impl Feed {
    /// The feed of agent `agent` of session `session` (nothing is opened yet).
    pub fn new(session: &str, agent: u32) -> Result<Feed, IpcError> {
        Ok(Feed {
            session: Session::new(session)?,
            agent,
            info: None,
            phase: Phase::Absent { last_look: None },
            last_check: Instant::now(),
            rate_mark: None,
        })
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Holds a node in the session (joining or live).
    pub fn attached(&self) -> bool {
        matches!(self.phase, Phase::Joining { .. } | Phase::Live { .. })
    }

    /// Let go of every port and the node; the screen says `why`.
    pub fn end(&mut self, screen: &mut Screen, status: Status) {
        self.phase = Phase::Done;
        screen.status = status;
    }

    /// Everything that can be done now without blocking: look for the session, join it,
    /// drain the newest samples into `screen`, notice the end.
    pub fn poll(&mut self, screen: &mut Screen, now: Instant) {
        let result = match &self.phase {
            Phase::Absent { .. } => self.look(screen, now),
            Phase::Joining { .. } => self.join(screen, now),
            Phase::Live { .. } => self.drain(screen, now),
            Phase::Done => Ok(()),
        };
        if let Err(why) = result {
            self.end(screen, Status::Failed(why.to_string()));
        }
    }

    /// Is the session running? Reads `session.json` and checks its launcher.
    fn running(&self) -> Result<SessionInfo, FeedError> {
        let id = self.session.id();
        if !self.session.info_file().exists() {
            return Err(FeedError::Failed(format!(
                "session {id} is not running ({} does not exist)",
                self.session.info_file().display()
            )));
        }
        let info = self.session.read_info()?;
        // A live pid alone could be a reused one: the launcher also holds its lock.
        if !process_alive(info.launcher_pid) || !launcher_holds_lock(&self.session) {
            return Err(FeedError::Failed(format!(
                "session {id} is not running (its launcher, pid {}, is gone)",
                info.launcher_pid
            )));
        }
        Ok(info)
    }

    fn look(&mut self, screen: &mut Screen, now: Instant) -> Result<(), FeedError> {
        let Phase::Absent { last_look } = &mut self.phase else {
            return Ok(());
        };
        if last_look.is_some_and(|t| now.duration_since(t) < LOOK_EVERY) {
            return Ok(());
        }
        *last_look = Some(now);
        let info = match self.running() {
            Ok(info) => info,
            Err(why) => {
                screen.status = Status::Waiting(why.to_string());
                return Ok(());
            }
        };
        if self.agent >= info.agents {
            return Err(FeedError::Failed(format!(
                "session {} has {} agent{} (--agent 0..{}), not agent {}",
                self.session.id(),
                info.agents,
                if info.agents == 1 { "" } else { "s" },
                info.agents - 1,
                self.agent
            )));
        }
        let config = ipc::load_config(&self.session, None)?;
        screen.world = Some(WorldInfo::from_config(&config)?);
        self.info = Some(info);
        let node = self.session.node("viewer")?;
        self.phase = Phase::Joining {
            node,
            services: Services::default(),
            since: now,
            last_error: None,
        };
        self.last_check = now;
        screen.status = Status::Connecting("waiting for the session's processes".into());
        self.join(screen, now)
    }

    /// The launcher is gone or the session removed: the reason.
    fn gone(&mut self, now: Instant) -> Option<String> {
        if now.duration_since(self.last_check) < CHECK_EVERY {
            return None;
        }
        self.last_check = now;
        let info = self.info.as_ref()?;
        if !self.session.info_file().exists() {
            return Some("the session was removed".into());
        }
        (!process_alive(info.launcher_pid) || !launcher_holds_lock(&self.session))
            .then(|| format!("the launcher (pid {}) is gone", info.launcher_pid))
    }

    fn join(&mut self, screen: &mut Screen, now: Instant) -> Result<(), FeedError> {
        if let Some(why) = self.gone(now) {
            self.end(screen, Status::Ended(why));
            return Ok(());
        }
        let (agent, session) = (self.agent, &self.session);
        let Phase::Joining {
            node,
            services,
            since,
            last_error,
        } = &mut self.phase
        else {
            return Ok(());
        };
        // Open what exists; remember a failure and give up only if it persists.
        let mut opened = || -> Result<(), FeedError> {
            if services.watch.is_none() {
                services.watch = open(node, &session.watch_name(agent)?)?;
            }
            if services.affect.is_none() {
                services.affect = open(node, &session.affect_name(agent)?)?;
            }
            if services.control.is_none() {
                services.control = open(node, &session.control_name()?)?;
            }
            if services.results.is_none() {
                services.results = open(node, &session.results_name()?)?;
            }
            Ok(())
        };
        if let Err(e) = opened() {
            if now.duration_since(*since) > Duration::from_secs(5) {
                return Err(e);
            }
            *last_error = Some(e);
            return Ok(());
        }
        // Join only once the experiment's own ports are there: the launcher and the
        // agent count subscribers to see whether the affect process and the agent are.
        let missing = match (&services.watch, &services.affect) {
            (None, _) => Some(format!("world-proc {agent}")),
            (_, None) => Some("affect-proc".to_string()),
            (Some(v), Some(a)) => {
                let (v, a) = (v.dynamic_config(), a.dynamic_config());
                if v.number_of_publishers() == 0 {
                    Some(format!("world-proc {agent}"))
                } else if a.number_of_publishers() == 0 {
                    Some("affect-proc".to_string())
                } else if a.number_of_subscribers() == 0 {
                    Some(format!("agent-proc {agent}"))
                } else {
                    None
                }
            }
        };
        if let Some(who) = missing {
            let mut text = format!("waiting for {who} to connect");
            if let Some(e) = last_error {
                text.push_str(&format!(" ({e})"));
            }
            screen.status = Status::Connecting(text);
            return Ok(());
        }
        let watch_service = services.watch.as_ref().expect("checked");
        let affect_service = services.affect.as_ref().expect("checked");
        let full = |what: &str, limit: usize| {
            FeedError::Failed(format!(
                "the {what} service of agent {agent} has no free subscriber slot (at most {limit}; another viewer or recorder holds one); raise max_subscribers in ipc::{what}_service"
            ))
        };
        let view = watch_service
            .subscriber_builder()
            .buffer_size(8)
            .create()
            .map_err(|e| match e {
                iceoryx2::port::subscriber::SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                    full("watch", watch_service.static_config().max_subscribers())
                }
                source => FeedError::Subscribe {
                    what: format!("the steps of agent {agent}"),
                    source,
                },
            })?;
        // Without a free slot (another viewer holds it) the viewer goes on without the
        // expression and says why.
        let affect = match affect_service.subscriber_builder().buffer_size(8).create() {
            Ok(s) => Some(s),
            Err(
                iceoryx2::port::subscriber::SubscriberCreateError::ExceedsMaxSupportedSubscribers,
            ) => {
                screen.affect_unavailable = Some(
                    full("affect", affect_service.static_config().max_subscribers()).to_string(),
                );
                None
            }
            Err(source) => {
                return Err(FeedError::Subscribe {
                    what: format!("the affect of agent {agent}"),
                    source,
                })
            }
        };
        // Optional: the end of the session and the finished trials.
        let control = services
            .control
            .as_ref()
            .and_then(|s| s.subscriber_builder().buffer_size(8).create().ok());
        let results = services
            .results
            .as_ref()
            .and_then(|s| s.subscriber_builder().buffer_size(64).create().ok());
        let ports = Box::new(Ports {
            view,
            affect,
            control,
            results,
        });
        let Phase::Joining { node, services, .. } = std::mem::replace(&mut self.phase, Phase::Done)
        else {
            unreachable!("matched above");
        };
        self.phase = Phase::Live {
            ports,
            _services: services,
            _node: node,
        };
        screen.status = Status::Live;
        Ok(())
    }

    fn drain(&mut self, screen: &mut Screen, now: Instant) -> Result<(), FeedError> {
        let agent = self.agent;
        let Phase::Live { ports, .. } = &mut self.phase else {
            return Ok(());
        };
        let world = screen.world.as_ref();
        let (trials, max_steps) = world.map_or((u32::MAX, u32::MAX), |w| (w.trials, w.max_steps));
        let mut ended: Option<String> = None;

        if let Some(control) = &ports.control {
            for _ in 0..DRAIN_MAX {
                let Some(s) = control.receive().map_err(receiving("control"))? else {
                    break;
                };
                if ControlKind::from_u8(s.kind) == Some(ControlKind::Stop) {
                    ended = Some("stopped by the launcher".into());
                }
            }
        }
        if let Some(results) = &ports.results {
            for _ in 0..DRAIN_MAX {
                let Some(s) = results.receive().map_err(receiving("a record"))? else {
                    break;
                };
                let m: TrialRecordMsg = *s;
                drop(s);
                if m.agent != agent {
                    continue;
                }
                if m.validate(trials, max_steps).is_err() {
                    screen.rejected += 1;
                } else if m.kind == RECORD_DONE {
                    ended.get_or_insert_with(|| format!("agent {agent} finished its runs"));
                } else {
                    screen.last_trial = Some(TrialDone {
                        run: m.run,
                        trial: m.trial,
                        steps: m.steps,
                        censored: m.censored == 1,
                    });
                }
            }
        }
        let mut newest: Option<ViewMsg> = None;
        for _ in 0..DRAIN_MAX {
            let Some(s) = ports.view.receive().map_err(receiving("a view"))? else {
                break;
            };
            let m: ViewMsg = *s;
            drop(s);
            if m.validate().is_err() || m.view.agent != agent {
                screen.rejected += 1;
                continue;
            }
            screen.views += 1;
            if newest.is_none_or(|n| m.view.seq > n.view.seq) {
                newest = Some(m);
            }
        }
        if let Some(m) = newest {
            screen.view = Some((m, now));
        }
        for _ in 0..DRAIN_MAX {
            let Some(affect) = &ports.affect else {
                break;
            };
            let Some(s) = affect.receive().map_err(receiving("affect"))? else {
                break;
            };
            let m: AffectMsg = *s;
            drop(s);
            match m.validate() {
                Ok(_) if m.agent != agent => screen.rejected += 1,
                Ok(AffectKind::Judgement) => {
                    screen.judgements += 1;
                    screen.abstained = false;
                    screen.affect = Some((m, now));
                }
                Ok(AffectKind::Abstain) => {
                    screen.abstentions += 1;
                    screen.abstained = true;
                }
                Err(_) => screen.rejected += 1,
            }
        }
        // Steps per second over windows of at least a second.
        if let Some((m, _)) = &screen.view {
            match self.rate_mark {
                None => self.rate_mark = Some((now, m.view.seq)),
                Some((t, seq)) if now.duration_since(t) >= Duration::from_secs(1) => {
                    let dt = now.duration_since(t).as_secs_f64();
                    screen.step_rate = Some(m.view.seq.saturating_sub(seq) as f64 / dt);
                    self.rate_mark = Some((now, m.view.seq));
                }
                Some(_) => {}
            }
        }
        if ended.is_none() {
            ended = self.gone(now);
        }
        if let Some(why) = ended {
            self.end(screen, Status::Ended(why));
        }
        Ok(())
    }
}
