//! What the launcher removes and what it refuses, on real files and real sessions:
//! the stale-session sweep leaves alone every `/dev/shm` file that is not provably a dead
//! segment of a session under our own base (other programs' files, the live sessions of
//! another base, segments still mapped by a process), and nothing starts in a base
//! directory, session directory or segment that another user owns or may write to.

mod common;
use affectrl_ipc as ipc;
use common::{as_other_user, other_user_uid, rows, wait_for, Running, Scratch};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// A short trio run (setting b, 2 trials) under the default base: its start sweeps.
const CFG_SHORT: &str = r#"
[world]
max_steps = 500
[experiment]
setting = "b"
trials = 2
runs = 1
seed = 5
"#;

/// Long enough to stay alive while another session sweeps.
const CFG_LONG: &str = r#"
[world]
max_steps = 3000
[experiment]
setting = "none"
trials = 400
runs = 1
seed = 3
"#;

/// A fake iceoryx2-shaped segment name (40 hex digits, then `_digits.kind`).
fn segment_name(prefix: &str, n: u32) -> String {
    format!("{prefix}0354a209029e7d094a819e2d4030ea331e6caaf0_{n}.data")
}

fn shm(name: &str) -> PathBuf {
    Path::new(ipc::SHM_DIR).join(name)
}

fn touch(path: &Path) {
    std::fs::write(path, b"decoy").unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).unwrap();
}

/// A short folder directly in /tmp (session roots must stay short), removed on drop.
struct ShortDir(PathBuf);

impl ShortDir {
    fn new(tag: &str) -> ShortDir {
        let p = PathBuf::from(format!("/tmp/afr{tag}{}", std::process::id() % 100_000));
        let _ = std::fs::remove_dir_all(&p);
        ShortDir(p)
    }
}

impl Drop for ShortDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Run `affectrl ARGS` to the end with extra environment; (success, stderr).
fn affectrl_with(args: &[&str], env: &[(&str, &Path)]) -> (bool, String) {
    common::ensure_children();
    let o = Command::new(common::affectrl())
        .args(args)
        .envs(env.iter().map(|(k, v)| (*k, *v)))
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

/// Files in /dev/shm whose names start with `prefix`.
fn shm_with_prefix(prefix: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(ipc::SHM_DIR)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .collect();
    v.sort();
    v
}

/// Keep a file mapped (as a live process maps a segment) until dropped.
struct Mapped {
    addr: *mut libc::c_void,
    len: usize,
}

impl Mapped {
    fn new(path: &Path) -> Mapped {
        use std::os::unix::io::AsRawFd;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .unwrap();
        let len = 5;
        // SAFETY: maps a file we opened; unmapped in Drop. The fd may close after mmap.
        let addr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        assert_ne!(addr, libc::MAP_FAILED, "mmap {}", path.display());
        Mapped { addr, len }
    }
}

impl Drop for Mapped {
    fn drop(&mut self) {
        // SAFETY: unmaps what `new` mapped.
        unsafe {
            libc::munmap(self.addr, self.len);
        }
    }
}

#[test]
fn the_sweep_removes_only_dead_segments_of_our_own_base() {
    let t = Scratch::new("sweep");
    let pid = std::process::id() % 100_000;
    // The sweeping session's own base, so no other test's sweep can take our decoys.
    let base_dir = ShortDir::new("a");
    let base = base_dir.0.clone();
    std::fs::create_dir(&base).unwrap();
    std::fs::set_permissions(&base, std::fs::Permissions::from_mode(0o700)).unwrap();
    let ns = ipc::shm_namespace(&base);

    // Decoys: names the old sweep took for orphaned sessions.
    let decoys: Vec<PathBuf> = [
        format!("arfoo{pid}"),
        format!("aria2_{pid}"),
        segment_name(&format!("arold{pid}_"), 1),
        // Our tag, another base's hash.
        segment_name(
            &format!("{}x{pid}_", ipc::shm_namespace(Path::new("/elsewhere"))),
            2,
        ),
        // Our name space, not the shape of a segment.
        format!("{ns}nn{pid}_notasegment"),
    ]
    .iter()
    .map(|n| shm(n))
    .collect();
    for d in &decoys {
        touch(d);
    }
    // Our name space and shape, no session directory: one still mapped by a process
    // (this test), one dead.
    let mapped = shm(&segment_name(&format!("{ns}mp{pid}_"), 3));
    let dead = shm(&segment_name(&format!("{ns}dd{pid}_"), 4));
    touch(&mapped);
    touch(&dead);
    let keep_mapped = Mapped::new(&mapped);

    // A live session under a second base (another AFFECTRL_IPC_DIR).
    let other_dir = ShortDir::new("b");
    let other_base = other_dir.0.clone();
    let config_long = t.config("long.toml", CFG_LONG);
    let other_out = t.path("other");
    let other_id = format!("ob{pid}");
    let other = Running::start_with_env(
        &[
            "run",
            "--config",
            &config_long.display().to_string(),
            "--out",
            &other_out.display().to_string(),
            "--session",
            &other_id,
        ],
        false,
        &[("AFFECTRL_IPC_DIR", &other_base)],
    );
    wait_for(
        "a trial of the other base's session",
        Duration::from_secs(60),
        || rows(&other_out) >= 1,
    );
    let other_prefix = format!("{}{other_id}_", ipc::shm_namespace(&other_base));
    let other_segments = shm_with_prefix(&other_prefix);
    assert!(
        other_segments.len() > 5,
        "the other session has no segments under {other_prefix}"
    );

    // A trio run under our base sweeps before it starts.
    let config = t.config("short.toml", CFG_SHORT);
    let (ok, stderr) = affectrl_with(
        &[
            "run",
            "--config",
            &config.display().to_string(),
            "--out",
            &t.path("short").display().to_string(),
        ],
        &[("AFFECTRL_IPC_DIR", &base)],
    );
    assert!(ok, "{stderr}");

    for d in &decoys {
        assert!(d.exists(), "the sweep removed {}:\n{stderr}", d.display());
    }
    assert!(
        mapped.exists(),
        "the sweep removed a mapped segment:\n{stderr}"
    );
    for s in &other_segments {
        assert!(
            s.exists(),
            "the sweep removed {} of a live session under another base:\n{stderr}",
            s.display()
        );
    }
    // The sweep does remove what is provably ours and dead, and says so.
    assert!(!dead.exists(), "the dead segment is still there:\n{stderr}");
    assert!(
        stderr.contains(&format!(
            "removed stale session dd{pid} (0 dead nodes, 1 shared-memory files)"
        )),
        "{stderr}"
    );
    assert!(!stderr.contains(&format!("session mp{pid}")), "{stderr}");

    // The other session was not disturbed: it goes on, and cleans up after itself.
    let at_sweep = rows(&other_out);
    wait_for(
        "the other session to go on",
        Duration::from_secs(60),
        || rows(&other_out) > at_sweep,
    );
    common::kill(other.child.id() as i32, libc::SIGINT);
    let (_, other_stderr) = other.finish(Duration::from_secs(60));
    assert!(shm_with_prefix(&other_prefix).is_empty(), "{other_stderr}");

    drop(keep_mapped);
    for f in decoys.iter().chain([&mapped]) {
        let _ = std::fs::remove_file(f);
    }
}

/// The one error line of a refused start, checked to name `needle` and the way out.
fn refused(stderr: &str, needle: &str) {
    let errors: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("affectrl:"))
        .collect();
    assert_eq!(errors.len(), 1, "expected one error line:\n{stderr}");
    assert!(errors[0].contains(needle), "{stderr}");
}

#[test]
fn a_base_or_session_that_another_user_prepared_is_refused() {
    let other_uid = other_user_uid();
    let t = Scratch::new("foreign");
    let config = t.config("short.toml", CFG_SHORT);
    let config = config.display().to_string();
    let out = t.path("out").display().to_string();
    let run = ["run", "--config", &config, "--out", &out];

    // 1. The other user created the base directory first, mode 0777.
    let theirs = ShortDir::new("t");
    let base = theirs.0.clone();
    let o = as_other_user(&["mkdir", "-m", "0777", &base.display().to_string()]);
    assert!(o.status.success(), "{o:?}");
    let (ok, stderr) = affectrl_with(&run, &[("AFFECTRL_IPC_DIR", &base)]);
    assert!(!ok, "a base directory of another user was used:\n{stderr}");
    refused(&stderr, &format!("is owned by uid {other_uid}, not by you"));
    assert!(stderr.contains("AFFECTRL_IPC_DIR"), "{stderr}");
    assert_eq!(
        std::fs::read_dir(&base).unwrap().count(),
        0,
        "something was put into the foreign base"
    );

    // 2. The same through the default location ($XDG_RUNTIME_DIR/affectrl).
    let runtime_dir = ShortDir::new("r");
    let runtime = runtime_dir.0.clone();
    std::fs::create_dir(&runtime).unwrap();
    std::fs::set_permissions(&runtime, std::fs::Permissions::from_mode(0o777)).unwrap();
    let o = as_other_user(&[
        "mkdir",
        "-m",
        "0777",
        &runtime.join("affectrl").display().to_string(),
    ]);
    assert!(o.status.success(), "{o:?}");
    let (ok, stderr) = affectrl_with(&run, &[("XDG_RUNTIME_DIR", &runtime)]);
    assert!(!ok, "{stderr}");
    refused(&stderr, "not by you");

    // 3. Our own base, but writable by everyone.
    let open_dir = ShortDir::new("o");
    let open_base = open_dir.0.clone();
    std::fs::create_dir(&open_base).unwrap();
    std::fs::set_permissions(&open_base, std::fs::Permissions::from_mode(0o777)).unwrap();
    let (ok, stderr) = affectrl_with(&run, &[("AFFECTRL_IPC_DIR", &open_base)]);
    assert!(!ok, "{stderr}");
    refused(&stderr, "writable by others (mode 777)");

    // 4. Our private base, but the other user prepared the session directory of a
    //    predictable id.
    let mine_dir = ShortDir::new("m");
    let mine = mine_dir.0.clone();
    std::fs::create_dir(&mine).unwrap();
    std::fs::set_permissions(&mine, std::fs::Permissions::from_mode(0o755)).unwrap();
    let id = format!("pre{}", std::process::id() % 100_000);
    std::fs::create_dir(mine.join(&id)).unwrap();
    std::os::unix::fs::chown(mine.join(&id), Some(other_uid), None).unwrap();
    let with_id = ["run", "--config", &config, "--out", &out, "--session", &id];
    let (ok, stderr) = affectrl_with(&with_id, &[("AFFECTRL_IPC_DIR", &mine)]);
    assert!(!ok, "{stderr}");
    refused(&stderr, &format!("session {id} directory"));
    std::fs::remove_dir(mine.join(&id)).unwrap();

    // 5. ... or a shared-memory segment of that session.
    let prefix = format!("{}{id}_", ipc::shm_namespace(&mine));
    let planted = shm(&segment_name(&prefix, 9));
    touch(&planted);
    std::os::unix::fs::chown(&planted, Some(other_uid), None).unwrap();
    let (ok, stderr) = affectrl_with(&with_id, &[("AFFECTRL_IPC_DIR", &mine)]);
    let _ = std::fs::remove_file(&planted);
    assert!(!ok, "{stderr}");
    refused(&stderr, "shared-memory file");
    refused(&stderr, &format!("owned by uid {other_uid}"));

    // A private base of ours works (and the same run then passes).
    let (ok, stderr) = affectrl_with(&with_id, &[("AFFECTRL_IPC_DIR", &mine)]);
    assert!(ok, "{stderr}");
}
