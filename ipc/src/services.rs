//! The services of a session: their names, one builder per service with the limits
//! both sides pass, and the typed port aliases.
//!
//! # Services (`K` is the agent index 0..N; `G` the first agent of a world/agent process pair)
//! | name | pattern | from → to |
//! |---|---|---|
//! | `affectrl/ID/G/step` | request-response `[Act]` → `[Transition]` (one entry per agent of the pair that resets or steps), and an event whose ports only show who is connected | agent → world |
//! | `affectrl/ID/G/step/resp` | event, likewise (the step's wake-ups go through the pair's [`crate::Bell`]) | world → agent |
//! | `affectrl/ID/K/view` | pub-sub `ViewMsg`: the steps crossing a social cell's border | world → affect |
//! | `affectrl/ID/K/watch` | pub-sub `ViewMsg`: every step, while someone subscribes | world → viewers |
//! | `affectrl/ID/affect/wake` | event: a view or control message is waiting | worlds, launcher → affect |
//! | `affectrl/ID/K/affect` | pub-sub `AffectMsg`, and event | affect → agent |
//! | `affectrl/ID/results` | pub-sub `TrialRecordMsg`, and event | agents → launcher |
//! | `affectrl/ID/control` | pub-sub `Control` | launcher, affect → affect, clients |
//!
//! Every process opens every service it uses through the functions here, with
//! `open_or_create` and identical limits, so start order does not matter.

use crate::{err, Result, Session};
use affectrl_shared::messages::{Act, AffectMsg, Control, Transition, TrialRecordMsg, ViewMsg};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

/// The iceoryx2 service type of every port (single-threaded ports, no mutex).
pub type Ipc = ipc::Service;
pub type IoxConfig = iceoryx2::config::Config;
pub type IoxNode = Node<Ipc>;
/// A batch of acts (one per agent of the pair that resets or steps) and the batch of
/// their transitions, in the same order: slice payloads in shared memory.
pub type StepService = request_response::PortFactory<Ipc, [Act], (), [Transition], ()>;
pub type EventService = event::PortFactory<Ipc>;
pub type PubSub<T> = publish_subscribe::PortFactory<Ipc, T, ()>;
pub type Listener = iceoryx2::port::listener::Listener<Ipc>;
pub type Notifier = iceoryx2::port::notifier::Notifier<Ipc>;
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<Ipc, T, ()>;
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>;
pub type Client = iceoryx2::port::client::Client<Ipc, [Act], (), [Transition], ()>;
pub type Server = iceoryx2::port::server::Server<Ipc, [Act], (), [Transition], ()>;

/// Most agents (world/agent pairs) one session can have.
pub const MAX_AGENTS: u32 = 32;
/// Clients of one step service: two per learner thread of an agent process
/// (`agent-proc --threads T`; a thread steps its share of the pair's agents in two
/// halves that take turns, each half a client).
pub const MAX_STEP_CLIENTS: usize = 16;

// ----- names ----------------------------------------------------------------------------

impl Session {
    fn name(&self, tail: &str) -> Result<ServiceName> {
        let s = format!("affectrl/{}/{tail}", self.id());
        ServiceName::new(&s).map_err(err(format!("service name {s}")))
    }

    pub fn step_name(&self, agent: u32) -> Result<ServiceName> {
        self.name(&format!("{agent}/step"))
    }
    pub fn step_resp_name(&self, agent: u32) -> Result<ServiceName> {
        self.name(&format!("{agent}/step/resp"))
    }
    pub fn view_name(&self, agent: u32) -> Result<ServiceName> {
        self.name(&format!("{agent}/view"))
    }
    pub fn watch_name(&self, agent: u32) -> Result<ServiceName> {
        self.name(&format!("{agent}/watch"))
    }
    pub fn affect_name(&self, agent: u32) -> Result<ServiceName> {
        self.name(&format!("{agent}/affect"))
    }
    pub fn wake_name(&self) -> Result<ServiceName> {
        self.name("affect/wake")
    }
    pub fn results_name(&self) -> Result<ServiceName> {
        self.name("results")
    }
    pub fn control_name(&self) -> Result<ServiceName> {
        self.name("control")
    }
}

// ----- services: one builder each, the same limits on every side ------------------------

/// Clients that can read a session at once besides its own processes: a viewer, a
/// recorder and two notebooks on `watch`, `view`, `affect` and `results` (each its own
/// node), plus one spare. The memory this costs is in docs/clients.md.
pub const CLIENT_SLOTS: usize = 5;
/// Samples one subscriber may hold at once, on every publish-subscribe service (iceoryx2's
/// default is 2): a notebook or tool that keeps the last few views or records in a list
/// holds their samples. docs/clients.md states the limit and its memory cost.
pub const MAX_BORROWED_SAMPLES: usize = 32;
/// Nodes of a pair's services: world, agent (a node per learner thread), launcher, the
/// old and the new affect process during a swap, and the clients.
const PAIR_NODES: usize = 4 + MAX_STEP_CLIENTS + CLIENT_SLOTS;
const SESSION_NODES: usize = MAX_AGENTS as usize + 8 + CLIENT_SLOTS;

/// The step service of the pair whose first agent is `agent` (request-response with
/// slice payloads: a batch of acts, a batch of transitions): one world process, one
/// agent process (a client per learner thread), one request in flight per client. Each side sets its longest batch on its port
/// (`initial_max_slice_len`, the pair's agents).
pub fn step_service(node: &IoxNode, s: &Session, agent: u32) -> Result<StepService> {
    node.service_builder(&s.step_name(agent)?)
        .request_response::<[Act], [Transition]>()
        .max_servers(1)
        .max_clients(MAX_STEP_CLIENTS)
        .max_active_requests_per_client(1)
        .max_response_buffer_size(2)
        .max_nodes(PAIR_NODES)
        .open_or_create()
        .map_err(err(format!("opening step service of agent {agent}")))
}

fn event_service(
    node: &IoxNode,
    name: &ServiceName,
    notifiers: usize,
    listeners: usize,
    nodes: usize,
) -> Result<EventService> {
    // Two processes opening a new service at once: the one that finds it half created
    // gets `DoesNotExist` from `open_or_create` (seen with an agent and the affect
    // process starting together); it is there a moment later.
    let mut tries = 0;
    loop {
        match node
            .service_builder(name)
            .event()
            .max_notifiers(notifiers)
            .max_listeners(listeners)
            .max_nodes(nodes)
            .open_or_create()
        {
            Ok(service) => return Ok(service),
            Err(EventOpenOrCreateError::EventOpenError(EventOpenError::DoesNotExist))
                if tries < 100 =>
            {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
            Err(e) => {
                return Err(err(format!("opening event service {}", name.as_str()))(e));
            }
        }
    }
}

/// The step's request event (agent → world): its listener and notifier show that the
/// world and the agent are connected; the wake-ups themselves ring the pair's bell.
pub fn step_request_event(node: &IoxNode, s: &Session, agent: u32) -> Result<EventService> {
    event_service(
        node,
        &s.step_name(agent)?,
        1 + MAX_STEP_CLIENTS,
        2,
        PAIR_NODES,
    )
}

/// The step's response event (world → agent; a listener per learner thread): connection
/// only, as for the request event.
pub fn step_response_event(node: &IoxNode, s: &Session, agent: u32) -> Result<EventService> {
    event_service(
        node,
        &s.step_resp_name(agent)?,
        2,
        1 + MAX_STEP_CLIENTS,
        PAIR_NODES,
    )
}

/// Views of agent `k` for the affect process (the world publishes; the old and the new
/// affect process may both subscribe during a swap; and the clients).
pub fn view_service(node: &IoxNode, s: &Session, agent: u32) -> Result<PubSub<ViewMsg>> {
    let name = s.view_name(agent)?;
    node.service_builder(&name)
        .publish_subscribe::<ViewMsg>()
        .subscriber_max_borrowed_samples(MAX_BORROWED_SAMPLES)
        .max_publishers(2)
        .max_subscribers(2 + CLIENT_SLOTS)
        .max_nodes(PAIR_NODES)
        .subscriber_max_buffer_size(64)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err(format!("opening view service of agent {agent}")))
}

/// Every step of agent `k` for watchers (viewer, recorder): the world publishes only
/// while someone subscribes; no event (watchers poll); a watcher that lags loses the
/// oldest views.
pub fn watch_service(node: &IoxNode, s: &Session, agent: u32) -> Result<PubSub<ViewMsg>> {
    node.service_builder(&s.watch_name(agent)?)
        .publish_subscribe::<ViewMsg>()
        .subscriber_max_borrowed_samples(MAX_BORROWED_SAMPLES)
        .max_publishers(1)
        .max_subscribers(CLIENT_SLOTS)
        .max_nodes(PAIR_NODES)
        .subscriber_max_buffer_size(256)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err(format!("opening watch service of agent {agent}")))
}

/// Wakes the affect process: a view or a control message is waiting.
pub fn wake_event(node: &IoxNode, s: &Session) -> Result<EventService> {
    event_service(
        node,
        &s.wake_name()?,
        MAX_AGENTS as usize + 6,
        4,
        SESSION_NODES,
    )
}

/// Affect samples for agent `k` (published by the old and the new affect process during a
/// swap, plus one; read by the agent and the clients).
pub fn affect_service(node: &IoxNode, s: &Session, agent: u32) -> Result<PubSub<AffectMsg>> {
    node.service_builder(&s.affect_name(agent)?)
        .publish_subscribe::<AffectMsg>()
        .subscriber_max_borrowed_samples(MAX_BORROWED_SAMPLES)
        .max_publishers(3)
        .max_subscribers(1 + CLIENT_SLOTS)
        .max_nodes(PAIR_NODES)
        .subscriber_max_buffer_size(16)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err(format!("opening affect service of agent {agent}")))
}

/// "An affect sample is waiting" (affect → agent `k`).
pub fn affect_event(node: &IoxNode, s: &Session, agent: u32) -> Result<EventService> {
    event_service(node, &s.affect_name(agent)?, 3, 2, PAIR_NODES)
}

/// Subscriber buffer of the results service: the launcher may lag this many records
/// before one is lost (a loss is detected by the record's sequence number).
pub const RESULTS_BUFFER: usize = 1024;

/// Trial records (every agent publishes; the launcher and the clients subscribe).
pub fn results_service(node: &IoxNode, s: &Session) -> Result<PubSub<TrialRecordMsg>> {
    node.service_builder(&s.results_name()?)
        .publish_subscribe::<TrialRecordMsg>()
        .subscriber_max_borrowed_samples(MAX_BORROWED_SAMPLES)
        .max_publishers(MAX_AGENTS as usize + 2)
        .max_subscribers(1 + CLIENT_SLOTS)
        .max_nodes(SESSION_NODES)
        .subscriber_max_buffer_size(RESULTS_BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err("opening results service"))
}

/// "A trial record is waiting" (agents → launcher).
pub fn results_event(node: &IoxNode, s: &Session) -> Result<EventService> {
    event_service(
        node,
        &s.results_name()?,
        MAX_AGENTS as usize + 2,
        2,
        SESSION_NODES,
    )
}

/// Control messages to the affect processes and the clients (`Stop`: the session ends).
pub fn control_service(node: &IoxNode, s: &Session) -> Result<PubSub<Control>> {
    node.service_builder(&s.control_name()?)
        .publish_subscribe::<Control>()
        .subscriber_max_borrowed_samples(MAX_BORROWED_SAMPLES)
        .max_publishers(4)
        .max_subscribers(4 + 2 * CLIENT_SLOTS)
        .max_nodes(SESSION_NODES)
        .subscriber_max_buffer_size(8)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err("opening control service"))
}

// ----- a study with a person in the loop (`affectrl study`) -----------------------------

impl Session {
    pub fn preview_name(&self) -> Result<ServiceName> {
        self.name("affect/preview")
    }
    pub fn hold_name(&self) -> Result<ServiceName> {
        self.name("hold")
    }
    pub fn preview_pace_name(&self) -> Result<ServiceName> {
        self.name("affect/preview-pace")
    }
}

/// A study's pub-sub service whose newest message a late subscriber still gets
/// (history 1; a slow reader loses the oldest).
fn newest_kept<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &IoxNode,
    name: &ServiceName,
    subscribers: usize,
    buffer: usize,
    what: &'static str,
) -> Result<PubSub<T>> {
    node.service_builder(name)
        .publish_subscribe::<T>()
        .max_publishers(2)
        .max_subscribers(subscribers)
        .max_nodes(SESSION_NODES)
        .subscriber_max_buffer_size(buffer)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err(what))
}

/// Annotated, JPEG-encoded camera frames (the affect process publishes while
/// `AFFECTRL_AFFECT_PREVIEW` is set; the gateway and clients subscribe). A slow reader
/// loses the oldest frames.
pub fn preview_service(
    node: &IoxNode,
    s: &Session,
) -> Result<PubSub<affectrl_shared::study_messages::PreviewMsg>> {
    newest_kept(
        node,
        &s.preview_name()?,
        CLIENT_SLOTS,
        2,
        "opening preview service",
    )
}

/// Whether the agents may take their next step (the gateway publishes; every agent
/// process reads the newest, also one that joins late: history 1).
pub fn hold_service(
    node: &IoxNode,
    s: &Session,
) -> Result<PubSub<affectrl_shared::study_messages::HoldMsg>> {
    newest_kept(
        node,
        &s.hold_name()?,
        MAX_AGENTS as usize + CLIENT_SLOTS,
        4,
        "opening hold service",
    )
}

/// How often the affect process need encode a preview (the gateway publishes, the
/// affect process's preview thread reads the newest, also when it starts later:
/// history 1).
pub fn preview_pace_service(
    node: &IoxNode,
    s: &Session,
) -> Result<PubSub<affectrl_shared::study_messages::PreviewPaceMsg>> {
    newest_kept(
        node,
        &s.preview_pace_name()?,
        2 + CLIENT_SLOTS,
        4,
        "opening preview pace service",
    )
}
