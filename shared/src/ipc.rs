//! What every process of a session agrees on about iceoryx2 (0.10): the session (its own
//! iceoryx2 prefix and root directory, so sessions side by side never see each other),
//! the service names, one builder per service with the limits both sides pass, the wait
//! strategies, signal handling, peer liveness and the removal of what dead processes
//! leave behind.
//!
//! # Layout of a session `ID` (letters and digits, at most 12)
//! - `BASE/ID/`: the session directory, mode 0700, holding `config.toml` (the experiment
//!   config every process reads), `session.json` ([`SessionInfo`]), `launcher.lock` (held
//!   by a running launcher) and `iox/`, the iceoryx2 root. `BASE` ([`base_dir`]) is the
//!   user's own: `AFFECTRL_IPC_DIR`, else `$XDG_RUNTIME_DIR/affectrl`, else
//!   `/tmp/affectrl-UID`; it must be owned by the current user and not writable by
//!   others, or nothing starts ([`ensure_base_dir`]).
//! - `/dev/shm/afrHHHHHH_ID_*`: iceoryx2's shared-memory segments. `HHHHHH` is a hash of
//!   `BASE`, so the segments of sessions under another base (another user, another
//!   `AFFECTRL_IPC_DIR`) are in another name space, and no other software names files
//!   `afr` + six base-36 digits + `_` + id + `_`. Cleanup touches only this name space
//!   ([`sweep_stale_sessions`]).
//!
//! # Services (`K` is the agent index 0..N)
//! | name | pattern | from → to |
//! |---|---|---|
//! | `affectrl/ID/K/step` | request-response `Act` → `Transition`, and event "request ready" | agent → world |
//! | `affectrl/ID/K/step/resp` | event "response ready" | world → agent |
//! | `affectrl/ID/K/view` | pub-sub `ViewMsg`: the steps crossing a social cell's border | world → affect |
//! | `affectrl/ID/K/watch` | pub-sub `ViewMsg`: every step, while someone subscribes | world → viewers |
//! | `affectrl/ID/affect/wake` | event: a view or control message is waiting | worlds, launcher → affect |
//! | `affectrl/ID/K/affect` | pub-sub `AffectMsg`, and event | affect → agent |
//! | `affectrl/ID/results` | pub-sub `TrialRecordMsg`, and event | agents → launcher |
//! | `affectrl/ID/control` | pub-sub `Control` | launcher, affect → affect |
//!
//! Every process opens every service it uses through the functions here, with
//! `open_or_create` and identical limits, so start order does not matter.

use crate::messages::{Act, AffectMsg, Control, Transition, TrialRecordMsg, ViewMsg};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use std::fmt::Debug;
use std::path::{Path as StdPath, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;

/// The iceoryx2 service type of every port (single-threaded ports, no mutex).
pub type Ipc = ipc::Service;
pub type IoxConfig = iceoryx2::config::Config;
pub type IoxNode = Node<Ipc>;
pub type StepService = request_response::PortFactory<Ipc, Act, (), Transition, ()>;
pub type EventService = event::PortFactory<Ipc>;
pub type PubSub<T> = publish_subscribe::PortFactory<Ipc, T, ()>;
pub type Listener = iceoryx2::port::listener::Listener<Ipc>;
pub type Notifier = iceoryx2::port::notifier::Notifier<Ipc>;
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<Ipc, T, ()>;
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>;
pub type Client = iceoryx2::port::client::Client<Ipc, Act, (), Transition, ()>;
pub type Server = iceoryx2::port::server::Server<Ipc, Act, (), Transition, ()>;

/// Most agents (world/agent pairs) one session can have.
pub const MAX_AGENTS: u32 = 32;
/// Longest session id: keeps root + prefix within iceoryx2's socket-path budget
/// ([`PATH_BUDGET`]).
pub const MAX_SESSION_ID: usize = 12;

/// An IPC failure, with what was being done.
#[derive(Debug, Error)]
#[error("{0}")]
pub struct IpcError(pub String);

pub type Result<T> = std::result::Result<T, IpcError>;

/// `map_err` helper: "what: error". Allocates only when there is an error (it is on
/// the per-step path with a `&'static str`).
pub fn err<E: Debug, W: Into<String>>(what: W) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError(format!("{}: {e:?}", what.into()))
}

/// One session: its id, its directory and its iceoryx2 config.
#[derive(Debug, Clone)]
pub struct Session {
    id: String,
    dir: PathBuf,
    prefix: String,
    config: IoxConfig,
}

/// What the launcher writes to `session.json` for the processes it does not start
/// itself (e.g. `affectrl affect --session ID`).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionInfo {
    pub agents: u32,
    pub launcher_pid: u32,
}

impl SessionInfo {
    pub fn to_json(&self) -> String {
        format!(
            "{{\"agents\": {}, \"launcher_pid\": {}}}\n",
            self.agents, self.launcher_pid
        )
    }

    /// Parse what `to_json` wrote (a flat object of integers).
    pub fn from_json(text: &str) -> Option<SessionInfo> {
        let field = |name: &str| -> Option<u32> {
            let key = format!("\"{name}\":");
            let at = text.find(&key)? + key.len();
            let rest = text[at..].trim_start();
            let end = rest
                .find(|c: char| !c.is_ascii_digit())
                .unwrap_or(rest.len());
            rest[..end].parse().ok()
        };
        Some(SessionInfo {
            agents: field("agents")?,
            launcher_pid: field("launcher_pid")?,
        })
    }
}

/// Is `id` a valid session id (1..=12 ASCII letters or digits)?
pub fn check_session_id(id: &str) -> Result<()> {
    if id.is_empty() || id.len() > MAX_SESSION_ID || !id.bytes().all(|b| b.is_ascii_alphanumeric())
    {
        return Err(IpcError(format!(
            "session id {id:?} must be 1 to {MAX_SESSION_ID} ASCII letters or digits"
        )));
    }
    Ok(())
}

/// A fresh session id: 8 base-36 digits from the clock and the process id.
pub fn new_session_id() -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let mut x = crate::seed::splitmix64(t ^ (u64::from(std::process::id()) << 40));
    const DIGITS: &[u8] = b"0123456789abcdefghijklmnopqrstuvwxyz";
    (0..8)
        .map(|_| {
            let d = DIGITS[(x % 36) as usize] as char;
            x /= 36;
            d
        })
        .collect()
}

/// The directory holding this user's session directories: `AFFECTRL_IPC_DIR`, else
/// `$XDG_RUNTIME_DIR/affectrl` (when that keeps the iceoryx2 paths short enough), else
/// `/tmp/affectrl-UID`. Never a folder shared between users.
pub fn base_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("AFFECTRL_IPC_DIR") {
        return PathBuf::from(dir);
    }
    if let Some(run) = std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        let dir = PathBuf::from(run).join("affectrl");
        if path_budget_ok(&dir) {
            return dir;
        }
    }
    // SAFETY: geteuid has no preconditions.
    PathBuf::from(format!("/tmp/affectrl-{}", unsafe { libc::geteuid() }))
}

/// Does a session of the longest id fit iceoryx2's socket-path budget under `base`?
fn path_budget_ok(base: &StdPath) -> bool {
    let root = base.join("x".repeat(MAX_SESSION_ID)).join("iox/");
    // The session prefix is the name space, the id and '_'.
    let prefix = namespace_len() + MAX_SESSION_ID + 1;
    root.as_os_str().len() + prefix <= PATH_BUDGET
}

/// root + prefix must stay at most this long: iceoryx2 0.10 appends a 30-digit id and
/// `.event` to them for a socket path of at most 108 bytes (measured here: 72 works,
/// 74 fails with `ResourceCreationFailed` when the first listener is created).
pub const PATH_BUDGET: usize = 72;

fn namespace_len() -> usize {
    NAMESPACE_TAG.len() + NAMESPACE_HASH_DIGITS + 1
}

const NAMESPACE_TAG: &str = "afr";
const NAMESPACE_HASH_DIGITS: usize = 6;

/// `afrHHHHHH_`: the start of every shared-memory file of the sessions under `base`.
/// `HHHHHH` are six base-36 digits of a hash (FNV-1a) of the base path, so two bases
/// never share a name space (up to a 1 in 2·10⁹ collision).
pub fn shm_namespace(base: &StdPath) -> String {
    use std::os::unix::ffi::OsStrExt;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in base.as_os_str().as_bytes() {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    const DIGITS: &[u8] = b"0123456789abcdefghijklmnopqrstuvwxyz";
    let mut out = String::from(NAMESPACE_TAG);
    for _ in 0..NAMESPACE_HASH_DIGITS {
        out.push(DIGITS[(h % 36) as usize] as char);
        h /= 36;
    }
    out.push('_');
    out
}

/// Refuse a directory that another user could change: it must be a real directory (not
/// a link) owned by the current user and writable by nobody else.
pub fn check_private_dir(dir: &StdPath, what: &str) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let meta = std::fs::symlink_metadata(dir)
        .map_err(|e| IpcError(format!("{what} {}: {e}", dir.display())))?;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let fix = "remove it, or set AFFECTRL_IPC_DIR to a directory of your own (mode 0700)";
    if !meta.file_type().is_dir() {
        return Err(IpcError(format!(
            "{what} {} is not a directory (a link or a file); {fix}",
            dir.display()
        )));
    }
    if meta.uid() != me {
        return Err(IpcError(format!(
            "{what} {} is owned by uid {}, not by you (uid {me}); {fix}",
            dir.display(),
            meta.uid()
        )));
    }
    if meta.mode() & 0o022 != 0 {
        return Err(IpcError(format!(
            "{what} {} is writable by others (mode {:o}); {fix}",
            dir.display(),
            meta.mode() & 0o7777
        )));
    }
    Ok(())
}

/// The base directory, created 0700 when missing, and refused when another user owns
/// it or may write to it (they could replace what we put there).
pub fn ensure_base_dir() -> Result<PathBuf> {
    use std::os::unix::fs::DirBuilderExt;
    let base = base_dir();
    if std::fs::symlink_metadata(&base).is_err() {
        if let Some(parent) = base.parent() {
            std::fs::create_dir_all(parent)
                .map_err(err(format!("creating {}", parent.display())))?;
        }
        match std::fs::DirBuilder::new().mode(0o700).create(&base) {
            Ok(()) => {}
            // Another process of ours may have created it meanwhile; checked below.
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => {
                return Err(IpcError(format!(
                    "creating the IPC base directory {}: {e}",
                    base.display()
                )))
            }
        }
    }
    check_private_dir(&base, "the IPC base directory")?;
    Ok(base)
}

/// Where iceoryx2 keeps its shared-memory segments.
pub const SHM_DIR: &str = "/dev/shm";

impl Session {
    /// The session `id` (not created on disk until [`Session::create_dir`]).
    pub fn new(id: &str) -> Result<Session> {
        check_session_id(id)?;
        let base = base_dir();
        let dir = base.join(id);
        let root = format!("{}/iox/", dir.display());
        let prefix = format!("{}{id}_", shm_namespace(&base));
        if root.len() + prefix.len() > PATH_BUDGET {
            return Err(IpcError(format!(
                "session root {root} is too long for iceoryx2's socket paths (root + prefix must be at most {PATH_BUDGET} bytes; set AFFECTRL_IPC_DIR to a shorter directory)"
            )));
        }
        let mut config = IoxConfig::default();
        config.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(err(format!("session prefix {prefix}")))?;
        config.global.set_root_path(
            &Path::new(root.as_bytes()).map_err(err(format!("session root {root}")))?,
        );
        config.global.creation_timeout = Duration::from_millis(500);
        Ok(Session {
            id: id.to_string(),
            dir,
            prefix,
            config,
        })
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn dir(&self) -> &StdPath {
        &self.dir
    }

    pub fn iox_config(&self) -> &IoxConfig {
        &self.config
    }

    /// `afrHHHHHH_ID_`: every shared-memory file of the session starts with it.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn config_file(&self) -> PathBuf {
        self.dir.join("config.toml")
    }

    pub fn info_file(&self) -> PathBuf {
        self.dir.join("session.json")
    }

    pub fn lock_file(&self) -> PathBuf {
        self.dir.join("launcher.lock")
    }

    /// Create the session directory (0700) in the checked base directory. An existing
    /// one must be ours and private, and no shared-memory file of the session may belong
    /// to another user (they could have prepared segments for our processes to open).
    pub fn create_dir(&self) -> Result<()> {
        use std::os::unix::fs::DirBuilderExt;
        ensure_base_dir()?;
        match std::fs::DirBuilder::new().mode(0o700).create(&self.dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(IpcError(format!("creating {}: {e}", self.dir.display()))),
        }
        self.check_owned()
    }

    /// Refuse a session whose directory, base directory or shared-memory files another
    /// user owns or may write to. Every process calls it before it opens a node.
    pub fn check_owned(&self) -> Result<()> {
        use std::os::unix::fs::MetadataExt;
        check_private_dir(&base_dir(), "the IPC base directory")?;
        if std::fs::symlink_metadata(&self.dir).is_ok() {
            check_private_dir(&self.dir, &format!("session {} directory", self.id))?;
        }
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        for f in shm_files(&self.prefix) {
            if let Ok(meta) = std::fs::symlink_metadata(&f) {
                if meta.uid() != me || !meta.file_type().is_file() {
                    return Err(IpcError(format!(
                        "session {}: shared-memory file {} is owned by uid {}, not by you (uid {me}); remove it or use another session id",
                        self.id,
                        f.display(),
                        meta.uid()
                    )));
                }
            }
        }
        Ok(())
    }

    pub fn read_info(&self) -> Result<SessionInfo> {
        let path = self.info_file();
        let text = std::fs::read_to_string(&path).map_err(|e| {
            IpcError(format!(
                "session {}: cannot read {} ({e}); is the session running?",
                self.id,
                path.display()
            ))
        })?;
        SessionInfo::from_json(&text)
            .ok_or_else(|| IpcError(format!("{}: not a session file", path.display())))
    }

    /// A node of this session, named `name` (e.g. `world0`), with iceoryx2's own signal
    /// handling off: every process installs [`install_stop_handler`] instead.
    pub fn node(&self, name: &str) -> Result<IoxNode> {
        self.check_owned()?;
        NodeBuilder::new()
            .name(&NodeName::new(name).map_err(err(format!("node name {name}")))?)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(err(format!("session {}: creating node {name}", self.id)))
    }

    fn name(&self, tail: &str) -> Result<ServiceName> {
        let s = format!("affectrl/{}/{tail}", self.id);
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

/// The experiment config of a process: `path` if given, else the session's
/// `config.toml` (written by the launcher).
pub fn load_config(session: &Session, path: Option<&StdPath>) -> Result<crate::Config> {
    let path = path.map_or_else(|| session.config_file(), StdPath::to_path_buf);
    crate::Config::from_file(&path).map_err(|e| IpcError(e.to_string()))
}

/// iceoryx2's own log: errors only, unless `IOX2_LOG_LEVEL` says otherwise (its warnings
/// print whole builder dumps).
pub fn init_iox_logging() {
    set_log_level_from_env_or(LogLevel::Error);
}

// ----- services: one builder each, the same limits on every side ------------------------

const PAIR_NODES: usize = 8;
const SESSION_NODES: usize = MAX_AGENTS as usize + 8;

/// The step service of agent `k` (request-response): one world, one agent, one request in
/// flight.
pub fn step_service(node: &IoxNode, s: &Session, agent: u32) -> Result<StepService> {
    node.service_builder(&s.step_name(agent)?)
        .request_response::<Act, Transition>()
        .max_servers(1)
        .max_clients(1)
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
    node.service_builder(name)
        .event()
        .max_notifiers(notifiers)
        .max_listeners(listeners)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(err(format!("opening event service {}", name.as_str())))
}

/// "A request is waiting" (agent → world).
pub fn step_request_event(node: &IoxNode, s: &Session, agent: u32) -> Result<EventService> {
    event_service(node, &s.step_name(agent)?, 2, 2, PAIR_NODES)
}

/// "A response is waiting" (world → agent).
pub fn step_response_event(node: &IoxNode, s: &Session, agent: u32) -> Result<EventService> {
    event_service(node, &s.step_resp_name(agent)?, 2, 2, PAIR_NODES)
}

/// Views of agent `k` for the affect process (the world publishes; the old and the new
/// affect process may both subscribe during a swap; one more for a recorder or viewer).
pub fn view_service(node: &IoxNode, s: &Session, agent: u32) -> Result<PubSub<ViewMsg>> {
    let name = s.view_name(agent)?;
    node.service_builder(&name)
        .publish_subscribe::<ViewMsg>()
        .max_publishers(2)
        .max_subscribers(4)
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
        .max_publishers(1)
        .max_subscribers(4)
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

/// Affect samples for agent `k` (old and new affect process during a swap, plus a tool).
pub fn affect_service(node: &IoxNode, s: &Session, agent: u32) -> Result<PubSub<AffectMsg>> {
    node.service_builder(&s.affect_name(agent)?)
        .publish_subscribe::<AffectMsg>()
        .max_publishers(3)
        .max_subscribers(2)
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

/// Trial records (every agent publishes; the launcher subscribes).
pub fn results_service(node: &IoxNode, s: &Session) -> Result<PubSub<TrialRecordMsg>> {
    node.service_builder(&s.results_name()?)
        .publish_subscribe::<TrialRecordMsg>()
        .max_publishers(MAX_AGENTS as usize + 2)
        .max_subscribers(2)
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

/// Control messages to the affect processes.
pub fn control_service(node: &IoxNode, s: &Session) -> Result<PubSub<Control>> {
    node.service_builder(&s.control_name()?)
        .publish_subscribe::<Control>()
        .max_publishers(4)
        .max_subscribers(6)
        .max_nodes(SESSION_NODES)
        .subscriber_max_buffer_size(8)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err("opening control service"))
}

// ----- waiting ---------------------------------------------------------------------------

/// How a process waits for its peer's next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WaitMode {
    /// Block in `Listener::timed_wait` (no CPU while waiting; the default).
    #[default]
    Block,
    /// Poll this many times, then block. After a successful spin the notification is left
    /// pending ("lazy drain"), which makes the peer's next notify nearly free.
    Spin(u32),
    /// Poll without blocking (a core per process, latency measurements only).
    Poll,
}

impl FromStr for WaitMode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "block" => Ok(WaitMode::Block),
            "poll" => Ok(WaitMode::Poll),
            "spin" => Ok(WaitMode::Spin(1000)),
            _ => match s.strip_prefix("spin:").map(str::parse::<u32>) {
                Some(Ok(n)) if n > 0 => Ok(WaitMode::Spin(n)),
                _ => Err(format!(
                    "wait mode {s:?}: expected block, spin, spin:N (N > 0 tries) or poll"
                )),
            },
        }
    }
}

impl std::fmt::Display for WaitMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WaitMode::Block => f.write_str("block"),
            WaitMode::Spin(n) => write!(f, "spin:{n}"),
            WaitMode::Poll => f.write_str("poll"),
        }
    }
}

/// Why a wait ended without the awaited message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitEnd {
    /// `slice` passed without a message (check the peer and the stop flag, then retry).
    Slice,
    /// A stop signal arrived.
    Stopped,
}

/// Wait for `poll` to yield a value: the receive side of the protocol "data first, then
/// notify". `poll` is called before every wait; the listener is only waited on when it
/// returned `None`. Returns `Err(WaitEnd)` after one `slice` without data or on a stop
/// signal. Allocates nothing.
pub fn wait_for<T>(
    mode: WaitMode,
    listener: &Listener,
    slice: Duration,
    mut poll: impl FnMut() -> Result<Option<T>>,
) -> Result<std::result::Result<T, WaitEnd>> {
    if let Some(v) = poll()? {
        return Ok(Ok(v));
    }
    match mode {
        WaitMode::Poll => {
            let start = Instant::now();
            let mut n = 0u32;
            loop {
                if let Some(v) = poll()? {
                    return Ok(Ok(v));
                }
                n = n.wrapping_add(1);
                if n.is_multiple_of(1024) {
                    if stop_requested() {
                        return Ok(Err(WaitEnd::Stopped));
                    }
                    if start.elapsed() >= slice {
                        return Ok(Err(WaitEnd::Slice));
                    }
                }
                core::hint::spin_loop();
            }
        }
        WaitMode::Spin(tries) => {
            for i in 0..tries {
                // Yield now and then: with more runnable processes than cores the peer
                // may need this core to answer.
                if i % 8 == 7 {
                    std::thread::yield_now();
                } else {
                    core::hint::spin_loop();
                }
                if let Some(v) = poll()? {
                    return Ok(Ok(v));
                }
            }
            block(listener, slice, poll)
        }
        WaitMode::Block => block(listener, slice, poll),
    }
}

fn block<T>(
    listener: &Listener,
    slice: Duration,
    mut poll: impl FnMut() -> Result<Option<T>>,
) -> Result<std::result::Result<T, WaitEnd>> {
    let deadline = Instant::now() + slice;
    loop {
        if stop_requested() {
            return Ok(Err(WaitEnd::Stopped));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(Err(WaitEnd::Slice));
        }
        match listener.timed_wait(|_| {}, left) {
            Ok(_) => {}
            // A signal interrupted the wait: the loop checks the stop flag.
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(IpcError(format!("waiting on a listener: {e:?}"))),
        }
        if let Some(v) = poll()? {
            return Ok(Ok(v));
        }
    }
}

/// Notify, mapping the error.
pub fn notify(notifier: &Notifier) -> Result<()> {
    notifier
        .notify()
        .map(|_| ())
        .map_err(err("notifying a listener"))
}

/// Wait until `ready()` holds, polling every 2 ms, for at most `timeout`.
pub fn wait_until(timeout: Duration, what: &str, mut ready: impl FnMut() -> bool) -> Result<()> {
    let deadline = Instant::now() + timeout;
    while !ready() {
        if stop_requested() {
            return Err(IpcError(format!("stopped while waiting for {what}")));
        }
        if Instant::now() >= deadline {
            return Err(IpcError(format!(
                "{what} did not happen within {timeout:?}"
            )));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

// ----- signals ---------------------------------------------------------------------------

static STOP: AtomicBool = AtomicBool::new(false);
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_stop_signal(sig: libc::c_int) {
    STOP_SIGNAL.store(sig, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
}

/// Make SIGINT, SIGTERM and SIGHUP set the stop flag instead of killing the process.
/// Installed without `SA_RESTART`, so a blocked wait returns at once (iceoryx2 reports
/// `InterruptSignal`) and the loop sees the flag.
pub fn install_stop_handler() -> Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: a plain sigaction with a handler that only stores to atomics.
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_stop_signal as extern "C" fn(libc::c_int) as usize;
            action.sa_flags = 0;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(IpcError(format!(
                "installing the handler of signal {sig}: {}",
                std::io::Error::last_os_error()
            )));
        }
    }
    Ok(())
}

/// Has a stop signal arrived (or [`request_stop`] been called)?
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// The signal that set the stop flag (0 if none did).
pub fn stop_signal() -> i32 {
    STOP_SIGNAL.load(Ordering::Relaxed)
}

/// Set the stop flag from code.
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// CLOCK_MONOTONIC in nanoseconds: comparable between the processes of one machine.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Ask the kernel to send SIGTERM to this process when its parent dies (the launcher
/// was killed), so no child outlives its session.
pub fn die_with_parent() {
    // SAFETY: prctl(PR_SET_PDEATHSIG) takes a signal number and changes nothing else.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
}

// ----- peers and cleanup -------------------------------------------------------------------

/// A node of a session as `Node::list` sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    pub name: String,
    pub pid: i32,
    pub alive: bool,
}

/// Every node of the session (allocates; ~0.1-0.7 ms: call it on timeouts, never per step).
pub fn list_nodes(config: &IoxConfig) -> Result<Vec<NodeInfo>> {
    let mut out = Vec::new();
    Node::<Ipc>::list(config, |state| {
        let info = match &state {
            NodeState::Alive(v) => v.details().as_ref().map(|d| NodeInfo {
                name: d.name().as_str().to_string(),
                pid: d.process_id().value(),
                alive: true,
            }),
            NodeState::Dead(v) => Some(v.details().as_ref().map_or(
                NodeInfo {
                    name: String::new(),
                    pid: 0,
                    alive: false,
                },
                |d| NodeInfo {
                    name: d.name().as_str().to_string(),
                    pid: d.process_id().value(),
                    alive: false,
                },
            )),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => None,
        };
        out.extend(info);
        CallbackProgression::Continue
    })
    .map_err(err("listing the nodes of the session"))?;
    Ok(out)
}

/// Is a node named `name` alive in the session?
pub fn node_alive(config: &IoxConfig, name: &str) -> bool {
    let mut alive = false;
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Alive(v) = &state {
            if v.details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == name)
            {
                alive = true;
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    alive
}

/// Remove what dead nodes of the session left behind; returns how many were removed.
pub fn remove_dead_nodes(config: &IoxConfig) -> usize {
    let mut removed = 0;
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Dead(v) = state {
            if v.try_remove_stale_resources().is_ok() {
                removed += 1;
            }
        }
        CallbackProgression::Continue
    });
    removed
}

/// The session's files in `/dev/shm` and in its directory (empty after a clean end).
pub fn leftovers(session: &Session) -> Vec<PathBuf> {
    let mut out = shm_files(session.prefix());
    if session.dir.exists() {
        out.push(session.dir.clone());
    }
    out
}

fn shm_files(prefix: &str) -> Vec<PathBuf> {
    std::fs::read_dir(SHM_DIR)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
}

/// What [`remove_session`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Removed {
    pub dead_nodes: usize,
    pub shm_files: usize,
}

/// Remove a session that no process uses any more: the stale resources of its dead
/// nodes, its `/dev/shm` files ([`Session::prefix`]) (iceoryx2 never removes its `global_mgmt` file)
/// and its directory. Refuses (and removes nothing) while a node is alive, or when
/// another user owns the session's directory or files ([`Session::check_owned`]).
pub fn remove_session(session: &Session) -> Result<Removed> {
    // Never remove what another user owns or could have changed.
    session.check_owned()?;
    let mut removed = Removed::default();
    if session.dir.join("iox").exists() {
        let nodes = list_nodes(&session.config).unwrap_or_default();
        if let Some(n) = nodes.iter().find(|n| n.alive) {
            return Err(IpcError(format!(
                "session {} is in use: node {} (pid {}) is alive",
                session.id, n.name, n.pid
            )));
        }
        removed.dead_nodes = remove_dead_nodes(&session.config);
    }
    for f in shm_files(session.prefix()) {
        if std::fs::remove_file(&f).is_ok() {
            removed.shm_files += 1;
        }
    }
    if session.dir.exists() {
        std::fs::remove_dir_all(&session.dir)
            .map_err(err(format!("removing {}", session.dir.display())))?;
    }
    Ok(removed)
}

/// Hold `launcher.lock` of a session while the returned file is open.
pub fn lock_session(session: &Session) -> Result<std::fs::File> {
    use std::os::unix::io::AsRawFd;
    let path = session.lock_file();
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(err(format!("opening {}", path.display())))?;
    // SAFETY: flock on a file descriptor we own.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc != 0 {
        return Err(IpcError(format!(
            "session {} is held by another launcher",
            session.id
        )));
    }
    Ok(file)
}

fn lock_is_held(session: &Session) -> bool {
    use std::os::unix::io::AsRawFd;
    let Ok(file) = std::fs::File::open(session.lock_file()) else {
        return false;
    };
    // SAFETY: flock on a file descriptor we own; released when `file` closes.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) };
    rc != 0
}

/// Remove every session under [`base_dir`] that no process uses (no live node, no
/// launcher holding its lock): what a SIGKILL left behind. Also removes orphaned
/// shared-memory files: those in this base's own name space ([`shm_namespace`]) whose
/// session directory is gone, that the current user owns and that no process has
/// mapped or open. Nothing else in `/dev/shm` is touched. Returns (session id, what was
/// removed).
pub fn sweep_stale_sessions() -> Vec<(String, Removed)> {
    let mut out = Vec::new();
    let base = base_dir();
    // A base that is not ours is not swept (and nothing will start in it).
    if check_private_dir(&base, "the IPC base directory").is_err() {
        return out;
    }
    if let Ok(dir) = std::fs::read_dir(&base) {
        for entry in dir.filter_map(|e| e.ok()) {
            let id = entry.file_name().to_string_lossy().to_string();
            let Ok(session) = Session::new(&id) else {
                continue;
            };
            if session.check_owned().is_err() || lock_is_held(&session) {
                continue;
            }
            // A session younger than 10 s without a launcher may be starting up by hand.
            let young = entry
                .metadata()
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_some_and(|age| age < Duration::from_secs(10));
            let nodes = list_nodes(&session.config).unwrap_or_default();
            if nodes.iter().any(|n| n.alive) || (young && !session.lock_file().exists()) {
                continue;
            }
            if let Ok(r) = remove_session(&session) {
                out.push((id, r));
            }
        }
    }
    let namespace = shm_namespace(&base);
    let candidates: Vec<(String, PathBuf)> = shm_files(&namespace)
        .into_iter()
        .filter_map(|f| {
            let id = orphan_session_id(&f, &namespace)?;
            (!base.join(&id).exists() && owned_regular_file(&f)).then_some((id, f))
        })
        .collect();
    if candidates.is_empty() {
        return out;
    }
    let in_use = shm_files_in_use();
    let mut orphans: std::collections::BTreeMap<String, usize> = Default::default();
    for (id, f) in candidates {
        if in_use.contains(&f) {
            continue;
        }
        if std::fs::remove_file(&f).is_ok() {
            *orphans.entry(id).or_default() += 1;
        }
    }
    for (id, n) in orphans {
        out.push((
            id,
            Removed {
                dead_nodes: 0,
                shm_files: n,
            },
        ));
    }
    out
}

/// The session id of a file named `NAMESPACE` + id + `_` + iceoryx2's own name, or None
/// when the name is not of that shape.
fn orphan_session_id(file: &StdPath, namespace: &str) -> Option<String> {
    let name = file.file_name()?.to_str()?;
    let rest = name.strip_prefix(namespace)?;
    let (id, tail) = rest.split_once('_')?;
    check_session_id(id).ok()?;
    // iceoryx2 0.10 names a segment `<prefix><40 hex digits>_<digits…>.<kind>`
    // (`.data`, `.dynamic`, `.connection`, `.event_mgmt`, `.global_mgmt`, …).
    let (hash, rest) = (tail.get(..40)?, tail.get(40..)?);
    let hash_ok = hash.bytes().all(|b| b.is_ascii_hexdigit());
    let rest_ok = rest.starts_with('_')
        && rest.contains('.')
        && rest
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.');
    (hash_ok && rest_ok).then(|| id.to_string())
}

fn owned_regular_file(file: &StdPath) -> bool {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    std::fs::symlink_metadata(file).is_ok_and(|m| m.file_type().is_file() && m.uid() == me)
}

/// Every `/dev/shm` file some process has mapped or open, read from `/proc/*/maps` and
/// `/proc/*/fd` (processes we may not inspect are other users': they cannot map our
/// 0600 segments unless they are root).
fn shm_files_in_use() -> std::collections::HashSet<PathBuf> {
    let mut used = std::collections::HashSet::new();
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return used;
    };
    for p in procs.filter_map(|e| e.ok()) {
        if !p
            .file_name()
            .to_string_lossy()
            .bytes()
            .all(|b| b.is_ascii_digit())
        {
            continue;
        }
        if let Ok(maps) = std::fs::read_to_string(p.path().join("maps")) {
            for line in maps.lines() {
                if let Some(at) = line.find("/dev/shm/") {
                    let path = line[at..].trim_end_matches(" (deleted)");
                    used.insert(PathBuf::from(path));
                }
            }
        }
        if let Ok(fds) = std::fs::read_dir(p.path().join("fd")) {
            for fd in fds.filter_map(|e| e.ok()) {
                if let Ok(target) = std::fs::read_link(fd.path()) {
                    if target.starts_with(SHM_DIR) {
                        used.insert(target);
                    }
                }
            }
        }
    }
    used
}

// ----- allocation counting ---------------------------------------------------------------

static ALLOCATIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The system allocator, counting allocations: a binary declares
/// `#[global_allocator] static A: CountingAlloc = CountingAlloc;` and reports
/// [`allocations`] per step (one relaxed atomic add per allocation).
pub struct CountingAlloc;

// SAFETY: forwards to the system allocator unchanged.
unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

/// Heap allocations so far (0 unless the binary uses [`CountingAlloc`]).
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

// ----- rejections ------------------------------------------------------------------------

/// Counted, rate-limited rejections of malformed messages: the first few are logged at
/// once, then at most one line a second with the number held back.
#[derive(Debug)]
pub struct Rejections {
    who: String,
    counts: Vec<(&'static str, u64)>,
    total: u64,
    logged: u64,
    last_log: Option<Instant>,
    held_back: u64,
}

impl Rejections {
    pub fn new(who: impl Into<String>) -> Rejections {
        Rejections {
            who: who.into(),
            counts: Vec::with_capacity(8),
            total: 0,
            logged: 0,
            last_log: None,
            held_back: 0,
        }
    }

    /// Count one rejected message of kind `what` (e.g. "view"); `why` is only formatted
    /// when the line is logged.
    pub fn reject(&mut self, what: &'static str, why: impl FnOnce() -> String) {
        self.total += 1;
        match self.counts.iter_mut().find(|(w, _)| *w == what) {
            Some((_, n)) => *n += 1,
            None => self.counts.push((what, 1)),
        }
        let now = Instant::now();
        let log = self.logged < 5
            || self
                .last_log
                .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1));
        if log {
            let held = if self.held_back > 0 {
                format!(" ({} more since the last line)", self.held_back)
            } else {
                String::new()
            };
            eprintln!("{}: rejected {what}: {}{held}", self.who, why());
            self.logged += 1;
            self.last_log = Some(now);
            self.held_back = 0;
        } else {
            self.held_back += 1;
        }
    }

    pub fn total(&self) -> u64 {
        self.total
    }

    pub fn count(&self, what: &str) -> u64 {
        self.counts
            .iter()
            .find(|(w, _)| *w == what)
            .map_or(0, |(_, n)| *n)
    }

    /// "rejected 3 messages (view 2, affect 1)", or "rejected 0 messages".
    pub fn summary(&self) -> String {
        if self.total == 0 {
            return "rejected 0 messages".into();
        }
        let parts: Vec<String> = self
            .counts
            .iter()
            .map(|(w, n)| format!("{w} {n}"))
            .collect();
        format!("rejected {} messages ({})", self.total, parts.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn session_ids_and_paths() {
        assert!(check_session_id("abc123").is_ok());
        assert!(check_session_id("").is_err());
        assert!(check_session_id("a_b").is_err());
        assert!(check_session_id("abcdefghijklm").is_err());
        let id = new_session_id();
        assert_eq!(id.len(), 8);
        assert!(check_session_id(&id).is_ok());
        let s = Session::new("t1").unwrap();
        assert_eq!(s.prefix(), format!("{}t1_", shm_namespace(&base_dir())));
        assert_eq!(s.step_name(3).unwrap().as_str(), "affectrl/t1/3/step");
    }

    #[test]
    fn only_our_name_space_and_iceoryx2_names_are_orphan_candidates() {
        let ns = shm_namespace(StdPath::new("/tmp/affectrl-0"));
        assert_eq!(ns.len(), namespace_len());
        assert!(ns.starts_with("afr") && ns.ends_with('_'));
        assert_ne!(ns, shm_namespace(StdPath::new("/tmp/affectrl-1")));
        let id = |name: &str| orphan_session_id(StdPath::new(&format!("/dev/shm/{name}")), &ns);
        // What the old sweep took for sessions: other programs' files.
        assert_eq!(id("arfoo"), None);
        assert_eq!(id("aria2_x"), None);
        assert_eq!(id("arabc_1234.data"), None);
        // Our name space, but not the shape of a session's segment.
        assert_eq!(id(&format!("{ns}abc")), None);
        assert_eq!(id(&format!("{ns}abc_")), None);
        assert_eq!(id(&format!("{ns}a-b_x")), None);
        assert_eq!(id(&format!("{ns}abc_x y")), None);
        assert_eq!(id(&format!("{ns}abcdefghijklm_x")), None);
        assert_eq!(id(&format!("{ns}abc12_1ab3.dynamic")), None);
        let hash = "112437a14a36c452eeea7e2aefc2af954fc5a3f2";
        assert_eq!(
            id(&format!("{ns}abc12_{hash}_1584.dynamic")),
            Some("abc12".into())
        );
        assert_eq!(
            id(&format!("{ns}abc12_{hash}_node.0_10_0.global_mgmt")),
            Some("abc12".into())
        );
        assert_eq!(id(&format!("{ns}abc12_{hash}_1584")), None);
    }

    #[test]
    fn a_base_directory_others_may_change_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("affectrl-private-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        assert!(check_private_dir(&dir, "base").is_ok());
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_private_dir(&dir, "base").unwrap_err().to_string();
        assert!(e.contains("writable by others (mode 777)"), "{e}");
        assert!(e.contains("AFFECTRL_IPC_DIR"), "{e}");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let link = dir.with_extension("link");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(&dir, &link).unwrap();
        let e = check_private_dir(&link, "base").unwrap_err().to_string();
        assert!(e.contains("not a directory"), "{e}");
        std::fs::remove_file(&link).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn wait_modes_parse() {
        assert_eq!("block".parse::<WaitMode>().unwrap(), WaitMode::Block);
        assert_eq!("spin".parse::<WaitMode>().unwrap(), WaitMode::Spin(1000));
        assert_eq!("spin:50".parse::<WaitMode>().unwrap(), WaitMode::Spin(50));
        assert_eq!("poll".parse::<WaitMode>().unwrap(), WaitMode::Poll);
        assert!("spin:0".parse::<WaitMode>().is_err());
        assert!("fast".parse::<WaitMode>().is_err());
        for m in [WaitMode::Block, WaitMode::Spin(7), WaitMode::Poll] {
            assert_eq!(m.to_string().parse::<WaitMode>().unwrap(), m);
        }
    }

    #[test]
    fn session_info_round_trips() {
        let i = SessionInfo {
            agents: 4,
            launcher_pid: 1234,
        };
        assert_eq!(SessionInfo::from_json(&i.to_json()), Some(i));
        assert_eq!(SessionInfo::from_json("{}"), None);
    }

    #[test]
    fn rejections_count_by_kind() {
        let mut r = Rejections::new("test");
        for _ in 0..20 {
            r.reject("view", || "bad".into());
        }
        r.reject("affect", || "bad".into());
        assert_eq!(r.total(), 21);
        assert_eq!(r.count("view"), 20);
        assert_eq!(r.summary(), "rejected 21 messages (view 20, affect 1)");
    }
}
