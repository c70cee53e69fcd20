//! What a user (or a tool) can find out about the sessions under the base directory
//! without joining one: the session folders, whether each is running, its agents, its
//! nodes and its services as iceoryx2 lists them. `affectrl session list` prints this.
//! Reading only: nothing here creates a node, a service or a file.

use crate::cleanup::{list_nodes, NodeInfo};
use crate::{base_dir, err, IoxConfig, Ipc, Result, Session};
use iceoryx2::prelude::*;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;

/// One service of a session as iceoryx2's `Service::list` sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceInfo {
    pub name: String,
    /// `publish-subscribe`, `event`, `request-response` or `blackboard`.
    pub pattern: &'static str,
    /// The payload's type name (pub-sub: `affectrl::ViewMsg`; request-response: the
    /// request's), if the pattern has one.
    pub payload: Option<String>,
    /// Most subscribers (pub-sub) or listeners (event) or clients (request-response).
    pub max_readers: usize,
    /// Nodes that have the service open.
    pub nodes: usize,
}

/// Every service of a session (allocates; for tools, never per step).
pub fn list_services(config: &IoxConfig) -> Result<Vec<ServiceInfo>> {
    let mut out = Vec::new();
    <Ipc as iceoryx2::service::Service>::list(config, |details| {
        let s = &details.static_details;
        let (pattern, payload, max_readers) = match s.messaging_pattern() {
            MessagingPattern::PublishSubscribe(p) => (
                "publish-subscribe",
                Some(p.message_type_details().payload.type_name().to_string()),
                p.max_subscribers(),
            ),
            MessagingPattern::Event(e) => ("event", None, e.max_listeners()),
            MessagingPattern::RequestResponse(r) => (
                "request-response",
                Some(
                    r.request_message_type_details()
                        .payload
                        .type_name()
                        .to_string(),
                ),
                r.max_clients(),
            ),
            _ => ("blackboard", None, 0),
        };
        out.push(ServiceInfo {
            name: s.name().as_str().to_string(),
            pattern,
            payload,
            max_readers,
            nodes: details
                .dynamic_details
                .as_ref()
                .map_or(0, |d| d.nodes.len()),
        });
        CallbackProgression::Continue
    })
    .map_err(err("listing the services of the session"))?;
    out.sort_by(|a, b| (&a.name, a.pattern).cmp(&(&b.name, b.pattern)));
    Ok(out)
}

/// One session folder under the base directory.
#[derive(Debug, Clone)]
pub struct SessionListing {
    pub session: Session,
    /// A launcher holds the session's lock and `session.json` names it.
    pub running: bool,
    pub agents: Option<u32>,
    pub launcher_pid: Option<u32>,
    pub nodes: Vec<NodeInfo>,
    pub services: Vec<ServiceInfo>,
    /// The session's files in `/dev/shm`: how many, their sizes, and the memory they
    /// hold (allocated blocks: segments are sparse until written).
    pub shm_files: usize,
    pub shm_bytes: u64,
    pub shm_resident_bytes: u64,
}

/// Every session folder under [`base_dir`] (sorted by id), with what iceoryx2 lists in it.
/// Folders that are not sessions (bad ids) are skipped.
pub fn list_sessions() -> Vec<SessionListing> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir(base_dir()) else {
        return out;
    };
    let mut ids: Vec<String> = dir
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    ids.sort();
    for id in ids {
        let Ok(session) = Session::new(&id) else {
            continue;
        };
        if session.check_owned().is_err() {
            continue;
        }
        let info = session.read_info().ok();
        let has_root = session.dir().join("iox").exists();
        let nodes = if has_root {
            list_nodes(session.iox_config()).unwrap_or_default()
        } else {
            Vec::new()
        };
        let services = if has_root {
            list_services(session.iox_config()).unwrap_or_default()
        } else {
            Vec::new()
        };
        use std::os::unix::fs::MetadataExt;
        let files = crate::session::shm_files(session.prefix());
        let metas: Vec<std::fs::Metadata> = files
            .iter()
            .filter_map(|f| std::fs::symlink_metadata(f).ok())
            .collect();
        out.push(SessionListing {
            shm_files: metas.len(),
            shm_bytes: metas.iter().map(|m| m.len()).sum(),
            shm_resident_bytes: metas.iter().map(|m| m.blocks() * 512).sum(),
            running: session.is_running(),
            agents: info.as_ref().map(|i| i.agents),
            launcher_pid: info.as_ref().map(|i| i.launcher_pid),
            session,
            nodes,
            services,
        });
    }
    out
}
