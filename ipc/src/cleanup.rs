//! Peer liveness and cleanup: the nodes of a session and whether they live, the session's
//! lock, and the removal of what dead processes left behind (their nodes' resources,
//! their shared-memory files, whole stale sessions).

use crate::session::shm_files;
use crate::{
    base_dir, check_private_dir, check_session_id, err, shm_namespace, IoxConfig, Ipc, IpcError,
    Result, Session, SHM_DIR,
};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use std::path::{Path as StdPath, PathBuf};
use std::time::Duration;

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
    if session.dir().exists() {
        out.push(session.dir().to_path_buf());
    }
    out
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
    if session.dir().join("iox").exists() {
        let nodes = list_nodes(session.iox_config()).unwrap_or_default();
        if let Some(n) = nodes.iter().find(|n| n.alive) {
            return Err(IpcError::Invalid(format!(
                "session {} is in use: node {} (pid {}) is alive",
                session.id(),
                n.name,
                n.pid
            )));
        }
        removed.dead_nodes = remove_dead_nodes(session.iox_config());
    }
    remove_files(session, &mut removed)?;
    tracing::debug!("session {}: removed ({removed:?})", session.id());
    Ok(removed)
}

/// [`remove_session`] for the launcher at the very end of its session, after its own
/// processes have ended and clients had their grace: nodes still alive (clients that
/// did not leave: a notebook, a tool) do not keep the session. Its files are unlinked;
/// a client's mappings stay valid until it drops them, and the Python client never
/// creates a port or node in a session that is not running, so nothing comes back.
/// Returns what was removed and the nodes that were still alive.
pub fn remove_ended_session(session: &Session) -> Result<(Removed, Vec<NodeInfo>)> {
    session.check_owned()?;
    let mut removed = Removed::default();
    let mut stayed = Vec::new();
    if session.dir().join("iox").exists() {
        stayed = list_nodes(session.iox_config())
            .unwrap_or_default()
            .into_iter()
            .filter(|n| n.alive && n.pid != std::process::id() as i32)
            .collect();
        removed.dead_nodes = remove_dead_nodes(session.iox_config());
    }
    remove_files(session, &mut removed)?;
    tracing::debug!(
        "session {}: removed at its end ({removed:?}, {} nodes still alive)",
        session.id(),
        stayed.len()
    );
    Ok((removed, stayed))
}

/// The last step of both removals: the session's `/dev/shm` files and its directory.
fn remove_files(session: &Session, removed: &mut Removed) -> Result<()> {
    for f in shm_files(session.prefix()) {
        if std::fs::remove_file(&f).is_ok() {
            removed.shm_files += 1;
        }
    }
    if session.dir().exists() {
        std::fs::remove_dir_all(session.dir())
            .map_err(err(format!("removing {}", session.dir().display())))?;
    }
    Ok(())
}

/// Hold `launcher.lock` of a session while the returned file is open.
///
/// A new lock file appears already locked: it is made and locked under a name of its
/// own and then linked into place. Created in place, it existed unlocked for a moment,
/// and another launcher's [`sweep_stale_sessions`] took the young session for one a
/// killed launcher had left and removed it while it started (seen once in the test
/// suite: "creating BASE/ID/config: No such file or directory").
pub fn lock_session(session: &Session) -> Result<std::fs::File> {
    let path = session.lock_file();
    let staged = session
        .dir()
        .join(format!("launcher.lock.{}", std::process::id()));
    let fresh = std::fs::OpenOptions::new()
        .create_new(true)
        .write(true)
        .open(&staged)
        .map_err(err(format!("creating {}", staged.display())))?;
    let placed = fresh.try_lock().is_ok() && std::fs::hard_link(&staged, &path).is_ok();
    let _ = std::fs::remove_file(&staged);
    if placed {
        return Ok(fresh);
    }
    drop(fresh);
    // A lock file was there already (a session id used again): lock it in place.
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(err(format!("opening {}", path.display())))?;
    if file.try_lock().is_err() {
        return Err(IpcError::Invalid(format!(
            "session {} is held by another launcher",
            session.id()
        )));
    }
    Ok(file)
}

/// Does a launcher hold the session's `launcher.lock`? (It holds it exclusively for its
/// whole life; probing with a non-blocking shared lock never makes it wait.)
pub fn launcher_holds_lock(session: &Session) -> bool {
    let Ok(file) = std::fs::File::open(session.lock_file()) else {
        return false;
    };
    // Released when `file` closes.
    file.try_lock_shared().is_err()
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
            if session.check_owned().is_err() || launcher_holds_lock(&session) {
                tracing::debug!("sweep: session {id} is another user's or its launcher's; kept");
                continue;
            }
            // A session younger than 10 s without a launcher may be starting up by hand.
            let young = entry
                .metadata()
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_some_and(|age| age < Duration::from_secs(10));
            let nodes = list_nodes(session.iox_config()).unwrap_or_default();
            if nodes.iter().any(|n| n.alive) || (young && !session.lock_file().exists()) {
                tracing::debug!("sweep: session {id} has a live node or is starting; kept");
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::namespace_len;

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
    fn the_launcher_lock_is_exclusive_and_seen_while_held() {
        let id = format!("lk{}", std::process::id() % 1_000_000);
        let session = Session::new(&id).unwrap();
        session.create_dir().unwrap();
        assert!(!launcher_holds_lock(&session));
        let held = lock_session(&session).unwrap();
        assert!(launcher_holds_lock(&session));
        let e = lock_session(&session).unwrap_err().to_string();
        assert_eq!(e, format!("session {id} is held by another launcher"));
        drop(held);
        assert!(!launcher_holds_lock(&session));
        // A lock file left behind is taken in place, and no staging file stays.
        let again = lock_session(&session).unwrap();
        assert!(launcher_holds_lock(&session));
        drop(again);
        let names: Vec<String> = std::fs::read_dir(session.dir())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["launcher.lock"]);
        remove_session(&session).unwrap();
    }

    #[test]
    fn a_starting_session_is_never_seen_with_an_unlocked_lock_file() {
        use std::os::unix::fs::MetadataExt;
        // A sweeper watching while launchers start sessions: every time it sees the
        // lock file, the lock is held (before, the file existed unlocked for a moment).
        let id = format!("lw{}", std::process::id() % 1_000_000);
        let session = Session::new(&id).unwrap();
        let done = std::sync::atomic::AtomicBool::new(false);
        let unlocked_seen = std::thread::scope(|scope| {
            let watcher = scope.spawn(|| {
                let mut seen = 0;
                while !done.load(std::sync::atomic::Ordering::Relaxed) {
                    let Ok(file) = std::fs::File::open(session.lock_file()) else {
                        continue;
                    };
                    // Unlocked, and still the session's lock file (not one unlinked
                    // by the loop below before its lock was dropped).
                    if file.try_lock_shared().is_ok()
                        && file.metadata().is_ok_and(|m| m.nlink() > 0)
                    {
                        seen += 1;
                    }
                }
                seen
            });
            // The watcher's probe can also make a launcher's lock fail: counted too.
            let mut refused = 0;
            for _ in 0..2000 {
                let _ = session.create_dir();
                match lock_session(&session) {
                    Ok(held) => {
                        let _ = std::fs::remove_file(session.lock_file());
                        drop(held);
                    }
                    Err(_) => {
                        refused += 1;
                        let _ = std::fs::remove_file(session.lock_file());
                    }
                }
            }
            done.store(true, std::sync::atomic::Ordering::Relaxed);
            (watcher.join().unwrap(), refused)
        });
        remove_session(&session).unwrap();
        assert_eq!(unlocked_seen, (0, 0), "(seen unlocked, locks refused)");
    }
}
