//! Helpers shared by the integration tests that start real processes.
// Each test file uses only some of these.
#![allow(dead_code)]

use affectrl_ipc::{self as ipc, Session};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// The repository root (the root package's manifest directory).
pub const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The `affectrl` binary under test.
pub fn affectrl() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_affectrl"))
}

/// The venv's interpreter, if the venv exists.
pub fn venv_python_if_any() -> Option<PathBuf> {
    let py = Path::new(ROOT).join(".venv/bin/python");
    py.exists().then_some(py)
}

/// Make sure the binaries the launcher and the study start (world-proc, agent-proc,
/// affect-proc, affectrl-gateway, next to `affectrl`) are built and current, once per
/// test binary, with the profile of `affectrl`. It runs the test build of scripts/test.sh
/// (`cargo test --workspace --all-features --no-run`; the default features when no
/// Python to embed is known), which builds those binaries (each package has an
/// integration test of its binary): under scripts/test.sh that build has just been
/// made, so this compiles nothing, and a test run alone builds what the suite would.
/// (A `cargo build` of the binaries alone resolves features without the
/// dev-dependencies, and so compiles another copy of part of the tree.)
pub fn ensure_children() {
    static BUILT: OnceLock<()> = OnceLock::new();
    BUILT.get_or_init(|| {
        let release = affectrl().components().any(|c| c.as_os_str() == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(ROOT)
            .args(["test", "--workspace", "--no-run"]);
        // The live sources are opt-in (affect-proc's `python` feature): on when a Python
        // to build against is known, as `scripts/test.sh` builds with the venv's.
        if std::env::var_os("PYO3_PYTHON").is_some() {
            cmd.arg("--all-features");
        } else if let Some(py) = venv_python_if_any() {
            cmd.env("PYO3_PYTHON", py);
            cmd.arg("--all-features");
        }
        if release {
            cmd.arg("--release");
        }
        let status = cmd
            .status()
            .expect("running cargo test --no-run for the child binaries");
        assert!(status.success(), "building the child binaries failed");
    });
}

/// A scratch directory, removed when the test passes.
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Scratch {
        let dir = std::env::temp_dir()
            .join("affectrl-ipc-tests")
            .join(format!("{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    pub fn path(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }

    pub fn config(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).unwrap();
        p
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A session id unique to this test and process (letters and digits, ≤ 12).
pub fn session_id(tag: &str) -> String {
    format!("t{tag}{}", std::process::id() % 100_000)
}

/// Nothing of the session is left in /dev/shm or its directory.
pub fn assert_clean(id: &str) {
    let left = ipc::leftovers(&Session::new(id).unwrap());
    assert!(left.is_empty(), "session {id} left {left:?}");
}

/// trials.csv without the wall-time column.
pub fn trials_without_wall(out: &Path) -> String {
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    text.lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string() + "\n")
        .collect()
}

pub fn rows(out: &Path) -> usize {
    std::fs::read_to_string(out.join("trials.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

pub fn run_in_process(config: &Path, out: &Path) {
    run_in_process_with(config, out, &[]);
}

/// `affectrl run --in-process --threads 1 --config CONFIG --out OUT` with `extra`
/// arguments (a setting, a replayed recording, …); panics with its stderr if it fails.
#[allow(dead_code)]
pub fn run_in_process_with(config: &Path, out: &Path, extra: &[&str]) {
    let o = Command::new(affectrl())
        .args(["run", "--in-process", "--threads", "1", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "in-process run {extra:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A running `affectrl …` with its stderr collected.
pub struct Running {
    pub child: Child,
    stderr: Arc<Mutex<String>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Running {
    pub fn start(args: &[&str], own_group: bool) -> Running {
        Running::start_with_env(args, own_group, &[])
    }

    /// [`Running::start`] with extra environment variables.
    pub fn start_with_env(args: &[&str], own_group: bool, env: &[(&str, &Path)]) -> Running {
        ensure_children();
        let mut cmd = Command::new(affectrl());
        cmd.envs(env.iter().map(|(k, v)| (*k, *v)));
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        if own_group {
            use std::os::unix::process::CommandExt;
            cmd.process_group(0);
        }
        let mut child = cmd.spawn().unwrap();
        let mut pipe = child.stderr.take().unwrap();
        let stderr = Arc::new(Mutex::new(String::new()));
        let sink = stderr.clone();
        let reader = std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = pipe.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        Running {
            child,
            stderr,
            reader: Some(reader),
        }
    }

    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    /// Wait for the exit (at most `timeout`); returns (success, stderr).
    pub fn finish(mut self, timeout: Duration) -> (bool, String) {
        let deadline = Instant::now() + timeout;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() >= deadline {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!(
                    "affectrl did not finish within {timeout:?}:\n{}",
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        (
            status.success(),
            format!("{}[affectrl {status}]", self.stderr()),
        )
    }

    /// Stop the launcher's child `comm` (SIGSTOP) until the guard drops (SIGCONT): the
    /// session holds still while a test looks into it, however fast it runs. Its node
    /// stays alive, so no peer takes it for dead.
    pub fn pause(&self, comm: &str) -> Paused {
        let pid = self.child_pid(comm);
        kill(pid, libc::SIGSTOP);
        Paused(pid)
    }

    /// The pid of the launcher's child `comm` (panics naming the children if none).
    pub fn child_pid(&self, comm: &str) -> i32 {
        let (pid, _) = self
            .children()
            .into_iter()
            .find(|(_, c)| c == comm)
            .unwrap_or_else(|| panic!("no {comm} among {:?}", self.children()));
        pid
    }

    /// The children of the launcher: (pid, command name).
    pub fn children(&self) -> Vec<(i32, String)> {
        children_of(self.child.id())
    }
}

/// The children of process `pid`: (pid, command name as /proc names it).
#[allow(dead_code)]
pub fn children_of(pid: u32) -> Vec<(i32, String)> {
    let list =
        std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).unwrap_or_default();
    list.split_whitespace()
        .filter_map(|p| p.parse::<i32>().ok())
        .map(|p| {
            let comm = std::fs::read_to_string(format!("/proc/{p}/comm")).unwrap_or_default();
            (p, comm.trim().to_string())
        })
        .collect()
}

/// Replay run 0 of setting a of a study's results folder `res` in-process from its
/// affect recording into `out`; panics with the command's stderr if it fails.
#[allow(dead_code)]
pub fn replay_study_run(res: &Path, out: &Path) {
    let record = format!("replay:{}", res.join("affect/a-run00.jsonl").display());
    run_in_process_with(
        &res.join("config.toml"),
        out,
        &["--setting", "a", "--runs", "1", "--affect", &record],
    );
}

/// A child stopped by [`Running::pause`]; continued when dropped.
pub struct Paused(i32);

impl Drop for Paused {
    fn drop(&mut self) {
        kill(self.0, libc::SIGCONT);
    }
}

/// No agent waited in vain for a judgement.
pub fn no_timeouts(stderr: &str) -> bool {
    !stderr
        .lines()
        .any(|l| l.contains(" timed out") && !l.contains(" judged steps, 0 timed out"))
}

pub fn wait_for(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !ok() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

pub fn kill(pid: i32, sig: i32) {
    // SAFETY: kill(2).
    unsafe {
        libc::kill(pid, sig);
    }
}

/// The second OS user of the isolation tests.
pub const OTHER_USER: &str = "affectrl-other";

/// The uid of [`OTHER_USER`], created (a system user without a home) when missing.
/// These tests need root and `useradd` (scripts/test.sh installs `passwd`): without
/// them they fail with a line saying so rather than pass without testing anything.
pub fn other_user_uid() -> u32 {
    // SAFETY: geteuid has no preconditions.
    assert_eq!(
        unsafe { libc::geteuid() },
        0,
        "this test needs root (it creates and acts as a second OS user); run it as root"
    );
    let id = |flag: &str| {
        Command::new("id")
            .args([flag, OTHER_USER])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .and_then(|o| {
                String::from_utf8_lossy(&o.stdout)
                    .trim()
                    .parse::<u32>()
                    .ok()
            })
    };
    if id("-u").is_none() {
        let status = Command::new("useradd")
            .args([
                "--system",
                "--no-create-home",
                "--shell",
                "/usr/sbin/nologin",
                OTHER_USER,
            ])
            .status();
        assert!(
            status.is_ok_and(|s| s.success()),
            "useradd {OTHER_USER} failed (Debian: apt-get install passwd)"
        );
    }
    id("-u").expect("the other user exists")
}

/// Run `cmd` as [`OTHER_USER`] (through runuser).
pub fn as_other_user(args: &[&str]) -> std::process::Output {
    other_user_uid();
    Command::new("runuser")
        .args(["-u", OTHER_USER, "--"])
        .args(args)
        .current_dir("/")
        .output()
        .expect("running runuser")
}
