//! The iceoryx2 (0.10) plumbing every affectrl process shares: the session (its own
//! iceoryx2 prefix and root directory, so sessions side by side never see each other),
//! the service names and one builder per service with the limits both sides pass, the
//! wait strategies, signal handling, peer liveness and the removal of what dead
//! processes leave behind, and two counters the processes report (heap allocations,
//! rejected messages).
//!
//! This crate is for the world, agent and affect processes, the launcher, the viewer and
//! the benchmarks. It is not for the messages themselves or the experiment config (plain
//! data both sides agree on, in `affectrl-shared`), and it decides nothing about the
//! experiment: no dynamics, learning or judging happens here.
//!
//! One file per job:
//!
//! | file | job |
//! |---|---|
//! | `session.rs` | the session folder: ids, the base directory and its ownership checks, the shared-memory name space, nodes, the session's config and its `config/iceoryx2.toml` for upstream tools |
//! | `services.rs` | service names, one builder per service with its limits, the typed port aliases |
//! | `wait.rs` | [`WaitMode`], [`Waiter`], [`wait_for`], [`notify`], [`wait_until`] |
//! | `wait_report.rs` | [`WaitReport`]: what each waiter did, written by each process into the session folder and read by the launcher |
//! | `bell.rs` | [`Bell`]: the step service's futex doorbell (agent ↔ world wake-ups) |
//! | `signals.rs` | the stop handler, [`stop_requested`], [`die_with_parent`], [`monotonic_ns`] |
//! | `discovery.rs` | the sessions under the base directory, their nodes and services ([`list_sessions`], [`list_services`]), read-only |
//! | `cleanup.rs` | peer liveness ([`list_nodes`], [`node_alive`]) and removal ([`remove_session`], [`lock_session`], [`launcher_holds_lock`], [`sweep_stale_sessions`]) |
//! | `alloc.rs` | [`CountingAlloc`], the counting global allocator |
//! | `records_ack.rs` | the launcher's word that its results subscriber is connected to an agent process's record publisher ([`acknowledge_records`], [`records_connected_at`]) |
//! | `rejections.rs` | [`Rejections`], counted and rate-limited rejections of malformed messages |
//!
//! Everything is re-exported here, so users write `use affectrl_ipc as ipc;` and call
//! `ipc::step_service(…)`.

mod alloc;
mod bell;
mod cleanup;
pub mod cli;
mod discovery;
mod error;
mod records_ack;
mod rejections;
mod services;
mod session;
mod signals;
mod view_log;
mod wait;
mod wait_report;

pub use alloc::{allocations, CountingAlloc};
pub use bell::{Bell, Direction};
pub use cleanup::{
    launcher_holds_lock, leftovers, list_nodes, lock_session, node_alive, remove_dead_nodes,
    remove_ended_session, remove_session, sweep_stale_sessions, NodeInfo, Removed,
};
pub use discovery::{list_services, list_sessions, ServiceInfo, SessionListing};
pub use error::{err, IpcError, Result};
pub use records_ack::{acknowledge_records, records_connected_at};
pub use rejections::Rejections;
pub use services::{
    affect_event, affect_service, control_service, results_event, results_service,
    step_request_event, step_response_event, step_service, view_service, wake_event, watch_service,
    Client, EventService, IoxConfig, IoxNode, Ipc, Listener, Notifier, PubSub, Publisher, Server,
    StepService, Subscriber, CLIENT_SLOTS, MAX_AGENTS, MAX_BORROWED_SAMPLES, MAX_STEP_CLIENTS,
    RESULTS_BUFFER,
};
pub use services::{hold_service, preview_pace_service, preview_service};
pub use session::{
    base_dir, check_private_dir, check_session_id, ensure_base_dir, init_iox_logging, load_config,
    new_session_id, process_alive, shm_namespace, Session, SessionInfo, IOX_CONFIG_DIR,
    IOX_CONFIG_FILE, MAX_SESSION_ID, PATH_BUDGET, SHM_DIR,
};
pub use signals::{
    die_with_parent, install_stop_handler, monotonic_ns, request_stop, stop_requested, stop_signal,
};
pub use view_log::{read_latest_views, read_views, write_views, Journal, LatestViews};
pub use wait::{
    notify, wait_for, wait_until, BellSide, WaitEnd, WaitMode, WaitStats, Waiter, Wake,
    AUTO_MAX_SPIN, AUTO_MAX_WAKE_SPIN,
};
pub use wait_report::{merge_wait_reports, read_wait_reports, write_wait_reports, WaitReport};

/// A line for the user on stderr (progress, a done line, a warning they must see, a
/// binary's one-line error), written in one write(2): the processes of a session share
/// the launcher's stderr pipe, and `eprintln!` writes a formatted line in pieces, so
/// their lines interleaved. The one way the workspace's code writes to stderr besides the
/// progress bar; diagnostics go through `tracing` instead ([`cli::init_tracing`]), the
/// command's data to stdout (docs/architecture.md, "Logging").
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut line = format!($($arg)*);
        line.push('\n');
        let _ = std::io::stderr().lock().write_all(line.as_bytes());
    }};
}
