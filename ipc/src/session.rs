//! The session folder: ids, the base directory and its ownership checks, the
//! shared-memory name space, the session's nodes and config.
//!
//! # Layout of a session `ID` (letters and digits, at most 12)
//! - `BASE/ID/`: the session directory, mode 0700, holding `config.toml` (the experiment
//!   config every process reads), `session.json` ([`SessionInfo`]), `launcher.lock` (held
//!   by a running launcher), `ready` (written once every process is connected: clients
//!   join after it), `config/iceoryx2.toml` (the session's iceoryx2 config, where
//!   upstream tools such as `iox2` and the Python bindings find it when run from the
//!   session folder) and `iox/`, the iceoryx2 root. `BASE` ([`base_dir`]) is the
//!   user's own: `AFFECTRL_IPC_DIR`, else `$XDG_RUNTIME_DIR/affectrl`, else
//!   `/tmp/affectrl-UID`; it must be owned by the current user and not writable by
//!   others, or nothing starts ([`ensure_base_dir`]).
//! - `/dev/shm/afrHHHHHH_ID_*`: iceoryx2's shared-memory segments. `HHHHHH` is a hash of
//!   `BASE`, so the segments of sessions under another base (another user, another
//!   `AFFECTRL_IPC_DIR`) are in another name space, and no other software names files
//!   `afr` + six base-36 digits + `_` + id + `_`. Cleanup touches only this name space
//!   ([`sweep_stale_sessions`](crate::sweep_stale_sessions)).

use crate::{err, IoxConfig, IoxNode, Ipc, IpcError, Result};
use iceoryx2::prelude::*;
use std::path::{Path as StdPath, PathBuf};
use std::time::Duration;

/// Longest session id: keeps root + prefix within iceoryx2's socket-path budget
/// ([`PATH_BUDGET`]).
pub const MAX_SESSION_ID: usize = 12;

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
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionInfo {
    pub agents: u32,
    pub launcher_pid: u32,
}

impl SessionInfo {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("two integers serialise") + "\n"
    }

    /// Parse what `to_json` wrote.
    pub fn from_json(text: &str) -> Option<SessionInfo> {
        serde_json::from_str(text).ok()
    }
}

/// Is `id` a valid session id (1..=12 ASCII letters or digits)?
pub fn check_session_id(id: &str) -> Result<()> {
    if id.is_empty() || id.len() > MAX_SESSION_ID || !id.bytes().all(|b| b.is_ascii_alphanumeric())
    {
        return Err(IpcError::Invalid(format!(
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
    let mut x = affectrl_shared::seed::splitmix64(t ^ (u64::from(std::process::id()) << 40));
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

pub(crate) fn namespace_len() -> usize {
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
    let meta =
        std::fs::symlink_metadata(dir).map_err(|e| IpcError::io(what.to_string(), dir, e))?;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let fix = "remove it, or set AFFECTRL_IPC_DIR to a directory of your own (mode 0700)";
    if !meta.file_type().is_dir() {
        return Err(IpcError::Invalid(format!(
            "{what} {} is not a directory (a link or a file); {fix}",
            dir.display()
        )));
    }
    if meta.uid() != me {
        return Err(IpcError::Invalid(format!(
            "{what} {} is owned by uid {}, not by you (uid {me}); {fix}",
            dir.display(),
            meta.uid()
        )));
    }
    if meta.mode() & 0o022 != 0 {
        return Err(IpcError::Invalid(format!(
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
            Err(e) => return Err(IpcError::io("creating the IPC base directory", &base, e)),
        }
    }
    check_private_dir(&base, "the IPC base directory")?;
    Ok(base)
}

/// The folder (in the session folder) and name of the iceoryx2 config file, as upstream
/// iceoryx2 0.10 looks for it relative to the working directory.
pub const IOX_CONFIG_DIR: &str = "config";
pub const IOX_CONFIG_FILE: &str = "iceoryx2.toml";

/// Is process `pid` alive (signal 0 reaches it, or it exists under another user)?
pub fn process_alive(pid: u32) -> bool {
    let Ok(pid) = i32::try_from(pid) else {
        return false;
    };
    if pid <= 0 {
        return false;
    }
    // SAFETY: kill with signal 0 only checks that the process exists.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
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
            return Err(IpcError::Invalid(format!(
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

    /// The session's files in /dev/shm (its iceoryx2 segments and the step bells).
    pub fn shm_files(&self) -> Vec<PathBuf> {
        shm_files(&self.prefix)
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

    /// `BASE/ID/ready`: written by the launcher once every process of the session is
    /// connected. Clients join only after it exists: the launcher and the agents count
    /// subscribers to see whether their peers are there, so a client subscribing earlier
    /// could be taken for one.
    pub fn ready_file(&self) -> PathBuf {
        self.dir.join("ready")
    }

    /// `BASE/ID/config/iceoryx2.toml`: the session's iceoryx2 config (prefix, root and
    /// every default) where upstream tools look for one, `./config/iceoryx2.toml`: run
    /// `iox2` from the session folder and it sees this session.
    pub fn iox_config_file(&self) -> PathBuf {
        self.dir.join(IOX_CONFIG_DIR).join(IOX_CONFIG_FILE)
    }

    /// The session's iceoryx2 config as TOML, in the format iceoryx2 0.10 reads
    /// (`Config::from_file`).
    pub fn iox_config_toml(&self) -> Result<String> {
        toml::to_string(&self.config).map_err(err("writing the iceoryx2 config as TOML"))
    }

    /// Write [`Session::iox_config_file`] (the launcher does, after creating the folder).
    pub fn write_iox_config(&self) -> Result<()> {
        use std::os::unix::fs::DirBuilderExt;
        let dir = self.dir.join(IOX_CONFIG_DIR);
        match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(IpcError::io("creating", &dir, e)),
        }
        let path = self.iox_config_file();
        std::fs::write(&path, self.iox_config_toml()?)
            .map_err(|e| IpcError::io("writing", &path, e))
    }

    /// Is the session running: `session.json` names a launcher that holds the lock?
    pub fn is_running(&self) -> bool {
        crate::launcher_holds_lock(self)
            && self
                .read_info()
                .is_ok_and(|i| process_alive(i.launcher_pid))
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
            Err(e) => return Err(IpcError::io("creating", &self.dir, e)),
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
                    return Err(IpcError::Invalid(format!(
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
            IpcError::Invalid(format!(
                "session {}: cannot read {} ({e}); is the session running?",
                self.id,
                path.display()
            ))
        })?;
        SessionInfo::from_json(&text)
            .ok_or_else(|| IpcError::Invalid(format!("{}: not a session file", path.display())))
    }

    /// A node of this session, named `name` (e.g. `world0`), with iceoryx2's own signal
    /// handling off: every process installs [`install_stop_handler`](crate::install_stop_handler) instead.
    pub fn node(&self, name: &str) -> Result<IoxNode> {
        self.check_owned()?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(name).map_err(err(format!("node name {name}")))?)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(err(format!("session {}: creating node {name}", self.id)))?;
        tracing::debug!(
            "session {}: node {name} created (pid {})",
            self.id,
            std::process::id()
        );
        Ok(node)
    }
}

/// The experiment config of a process: `path` if given, else the session's
/// `config.toml` (written by the launcher).
pub fn load_config(session: &Session, path: Option<&StdPath>) -> Result<affectrl_shared::Config> {
    let path = path.map_or_else(|| session.config_file(), StdPath::to_path_buf);
    tracing::debug!(
        "session {}: reading the config {}",
        session.id(),
        path.display()
    );
    Ok(affectrl_shared::Config::from_file(&path)?)
}

/// iceoryx2's own log: errors only, unless `IOX2_LOG_LEVEL` says otherwise (its warnings
/// print whole builder dumps).
pub fn init_iox_logging() {
    set_log_level_from_env_or(LogLevel::Error);
}

pub(crate) fn shm_files(prefix: &str) -> Vec<PathBuf> {
    std::fs::read_dir(SHM_DIR)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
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
    fn the_written_iceoryx2_config_reads_back_as_the_sessions_own() {
        use iceoryx2::prelude::FilePath;
        let id = format!("cf{}", std::process::id() % 1_000_000);
        let s = Session::new(&id).unwrap();
        s.create_dir().unwrap();
        s.write_iox_config().unwrap();
        let path = s.iox_config_file();
        assert!(path.ends_with(format!("{id}/config/iceoryx2.toml")));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains(&format!("prefix = \"{}\"", s.prefix())),
            "{text}"
        );
        let file = FilePath::new(path.to_str().unwrap().as_bytes()).unwrap();
        let read = IoxConfig::from_file(&file).unwrap();
        assert_eq!(&read, s.iox_config());
        std::fs::remove_dir_all(s.dir()).unwrap();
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
}
