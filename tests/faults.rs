//! Faults a person would otherwise have to notice, with real processes over real
//! iceoryx2 and real file systems (tmpfs mounts: these tests need root, as the CI has):
//! - every process of the project ends on SIGTERM: the launcher, each of its three
//!   children, a replacement affect process and a viewer;
//! - results on a disk that fills in the middle of a run, in-process and over the trio
//!   with 4 agents: one line naming trials.csv and "no space left", no torn row, nothing
//!   left running, no shared memory left; once space is freed the same command resumes
//!   to the numbers of an uninterrupted run;
//! - a read-only results folder, a results folder that disappears under a running
//!   experiment, and trials.csv cut in the middle of a row are each one line, and the
//!   torn row is redone, never read as data.

mod common;
use common::{
    affectrl, assert_clean, ensure_children, kill, run_in_process, session_id, trials_without_wall,
    wait_for, Running, Scratch,
};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// A run of a few seconds over the trio (long enough to signal its processes).
const CFG_LONG: &str = r#"
[world]
max_steps = 3000
[experiment]
setting = "a"
trials = 400
runs = 2
seed = 31
[social.a]
first = 1
last = 400
magnitude = 0.5
learned = false
"#;

/// Many short trials: 4 runs × 60 rows fill more than the one 4 KiB page of trials.csv
/// that is left when the disk is filled up after its first rows. No checkpoints: the
/// write that meets the full disk is a row of trials.csv (a checkpoint's would be the
/// same line naming its file).
const CFG_MANY: &str = r#"
[checkpoint]
every_trials = 0
[world]
max_steps = 400
[experiment]
setting = "a"
trials = 60
runs = 4
seed = 32
[social.a]
first = 5
last = 40
magnitude = 0.5
learned = false
"#;

/// Is `pid` gone (or a zombie waiting to be reaped)?
fn gone(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(stat) => stat
            .rfind(')')
            .and_then(|i| stat[i + 2..].chars().next())
            .is_some_and(|s| s == 'Z' || s == 'X'),
    }
}

fn wait_gone(pid: i32, what: &str, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while !gone(pid) {
        if Instant::now() >= deadline {
            kill(pid, libc::SIGKILL);
            panic!("{what} (pid {pid}) still runs {timeout:?} after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `affectrl run --config CONFIG --out OUT [--session ID] EXTRA…` in the background
/// (an `--in-process` run has no session).
fn start_run(config: &Path, out: &Path, id: &str, extra: &[&str]) -> Running {
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let mut args = vec!["run", "--config", &c, "--out", &o];
    if !extra.contains(&"--in-process") {
        args.extend(["--session", id]);
    }
    args.extend_from_slice(extra);
    Running::start(&args, false)
}

/// SIGTERM the launcher's child `comm` mid-run: it ends, and the launcher ends the
/// session cleanly with one line (naming it, or the peer that stopped because it left).
fn sigterm_child(comm: &str) {
    let t = Scratch::new(&format!("term-{comm}"));
    let config = t.config("long.toml", CFG_LONG);
    let out = t.path("ipc");
    let id = session_id(&format!("tm{}", &comm[..2]));
    let run = start_run(&config, &out, &id, &[]);
    wait_for("a finished trial", Duration::from_secs(60), || {
        common::rows(&out) >= 1
    });
    let pid = run.child_pid(comm);
    kill(pid, libc::SIGTERM);
    let (ok, stderr) = run.finish(Duration::from_secs(30));
    assert!(gone(pid), "{comm} still runs:\n{stderr}");
    assert!(!ok, "the launcher must report the end of {comm}:\n{stderr}");
    assert!(
        stderr.contains("stopping the session"),
        "no line about the end of {comm}:\n{stderr}"
    );
    assert_clean(&id);
}

#[test]
fn every_process_ends_on_sigterm() {
    ensure_children();
    for comm in ["world-proc", "agent-proc", "affect-proc"] {
        sigterm_child(comm);
    }
    let t = Scratch::new("term-all");
    let config = t.config("long.toml", CFG_LONG);
    let out = t.path("ipc");
    let id = session_id("tmall");
    let run = start_run(&config, &out, &id, &[]);
    wait_for("a finished trial", Duration::from_secs(60), || {
        common::rows(&out) >= 1
    });
    // A viewer (text mode) and a replacement affect process join the session.
    let bin = affectrl();
    let mut viewer = Command::new(&bin)
        .args([
            "view",
            "--session",
            &id,
            "--frames",
            "1000000",
            "--fps",
            "5",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut viewer_waiting = Command::new(&bin)
        .args(["view", "--session", "tnone", "--wait", "--frames", "100"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut replacement = Command::new(&bin)
        .args(["affect", "--session", &id, "--affect", "oracle"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(1));
    for (what, child) in [
        ("affectrl view", &mut viewer),
        ("affectrl view --wait", &mut viewer_waiting),
        ("affectrl affect", &mut replacement),
    ] {
        assert!(
            child.try_wait().unwrap().is_none(),
            "{what} ended before its SIGTERM"
        );
        kill(child.id() as i32, libc::SIGTERM);
        let deadline = Instant::now() + Duration::from_secs(10);
        while child.try_wait().unwrap().is_none() {
            if Instant::now() >= deadline {
                let _ = child.kill();
                panic!("{what} still runs 10 s after SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let children: Vec<i32> = run.children().into_iter().map(|(p, _)| p).collect();
    // The replacement retired the first affect process: world-proc and agent-proc.
    assert!(children.len() >= 2, "{:?}", run.children());
    kill(run.child.id() as i32, libc::SIGTERM);
    let (ok, stderr) = run.finish(Duration::from_secs(30));
    assert!(
        !ok && stderr.contains("interrupted by signal 15"),
        "{stderr}"
    );
    for pid in children {
        wait_gone(pid, "a child of the launcher", Duration::from_secs(5));
    }
    assert_clean(&id);
}

// ----- disks --------------------------------------------------------------------------

/// A tmpfs mounted for one test, unmounted when dropped.
struct Mount(PathBuf);

impl Mount {
    fn tmpfs(at: PathBuf, size: &str) -> Mount {
        // SAFETY: geteuid has no preconditions.
        assert_eq!(
            unsafe { libc::geteuid() },
            0,
            "the disk tests mount tmpfs file systems and need root; run them as root"
        );
        std::fs::create_dir_all(&at).unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&at)
            .status()
            .expect("running mount")
            .success();
        assert!(ok, "mount -t tmpfs at {} failed", at.display());
        Mount(at)
    }

    fn remount(&self, opts: &str) {
        let ok = Command::new("mount")
            .args(["-o", &format!("remount,{opts}")])
            .arg(&self.0)
            .status()
            .unwrap()
            .success();
        assert!(ok, "remount {opts}");
    }

    /// Fill the file system up with `fill` (written until "no space left").
    fn fill(&self) -> PathBuf {
        use std::io::Write;
        let path = self.0.join("fill");
        let mut f = std::fs::File::create(&path).unwrap();
        let block = [0u8; 4096];
        loop {
            if let Err(e) = f.write_all(&block) {
                assert_eq!(e.raw_os_error(), Some(libc::ENOSPC), "{e}");
                break;
            }
        }
        path
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Every line of trials.csv is whole: it ends with a line end and each row has 8
/// fields.
fn assert_no_torn_row(out: &Path) {
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    assert!(text.ends_with('\n'), "a torn last row:\n{text}");
    for (i, line) in text.lines().enumerate() {
        assert_eq!(line.split(',').count(), 8, "line {}: {line:?}", i + 1);
    }
}

/// The disk fills after the first rows: one line naming trials.csv and "no space
/// left", no torn row, nothing running; after freeing space the rerun ends with the
/// reference numbers.
fn full_disk(tag: &str, extra: &[&str], ipc: bool) {
    let t = Scratch::new(&format!("full-{tag}"));
    let config = t.config("many.toml", CFG_MANY);
    let reference = t.path("reference");
    run_in_process(&config, &reference);
    let disk = Mount::tmpfs(t.path("disk"), "256k");
    let out = disk.0.join("out");
    let id = session_id(&format!("fd{tag}"));
    let mut args = extra.to_vec();
    if ipc {
        args.extend(["--affect-timeout-ms", "20000"]);
    } else {
        args.extend(["--in-process", "--threads", "1"]);
    }
    let run = start_run(&config, &out, &id, &args);
    wait_for("two rows", Duration::from_secs(60), || {
        common::rows(&out) >= 2
    });
    let children: Vec<i32> = run.children().into_iter().map(|(p, _)| p).collect();
    let fill = disk.fill();
    let (ok, stderr) = run.finish(Duration::from_secs(120));
    assert!(!ok, "the run must fail on a full disk:\n{stderr}");
    let lines: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("no space left on device"))
        .collect();
    assert_eq!(lines.len(), 1, "one line about the full disk:\n{stderr}");
    assert!(
        lines[0].contains("trials.csv"),
        "the line names trials.csv:\n{stderr}"
    );
    eprintln!("{tag}: {}", lines[0]);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_no_torn_row(&out);
    let rows_then = common::rows(&out);
    assert!(rows_then < 240, "the disk filled only after the end");
    for pid in children {
        wait_gone(pid, "a child of the launcher", Duration::from_secs(5));
    }
    assert_clean(&id);
    // Space freed: the same command resumes to the reference numbers.
    std::fs::remove_file(fill).unwrap();
    let run = start_run(&config, &out, &id, &args);
    let (ok, stderr) = run.finish(Duration::from_secs(120));
    assert!(ok, "the resume after freeing space:\n{stderr}");
    assert_eq!(trials_without_wall(&out), trials_without_wall(&reference));
    assert_clean(&id);
    eprintln!("{tag}: the disk filled after {rows_then} of 240 rows; resumed to the reference");
}

#[test]
fn a_disk_that_fills_mid_run_is_one_line_and_resumes_in_process() {
    ensure_children();
    full_disk("in", &[], false);
}

#[test]
fn a_disk_that_fills_mid_run_is_one_line_and_resumes_over_the_trio_with_4_agents() {
    ensure_children();
    full_disk("ipc", &["--agents", "4"], true);
}

/// The error line of a failed `affectrl run` (exit status 2).
fn one_error_line(stderr: &str) -> String {
    let lines: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("affectrl: ") && !l.contains("removed stale session"))
        .collect();
    assert!(!lines.is_empty(), "no error line:\n{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    lines.last().unwrap().to_string()
}

#[test]
fn a_read_only_folder_a_vanished_folder_and_a_torn_row_are_each_one_line() {
    ensure_children();
    let t = Scratch::new("bad-disks");
    let config = t.config("many.toml", CFG_MANY);
    let reference = t.path("reference");
    run_in_process(&config, &reference);

    // Read-only: a folder with a finished run, on a file system remounted read-only.
    let disk = Mount::tmpfs(t.path("ro"), "1m");
    let out = disk.0.join("out");
    let run = start_run(&config, &out, "x", &["--in-process", "--threads", "1"]);
    wait_for("a finished run", Duration::from_secs(60), || {
        common::rows(&out) >= 61
    });
    kill(run.child.id() as i32, libc::SIGKILL);
    let _ = run.finish(Duration::from_secs(10));
    disk.remount("ro");
    let run = start_run(&config, &out, "x", &["--in-process", "--threads", "1"]);
    let (ok, stderr) = run.finish(Duration::from_secs(60));
    assert!(!ok);
    let line = one_error_line(&stderr);
    assert!(
        line.contains("read-only file system") && line.contains(&out.display().to_string()),
        "{line}"
    );
    eprintln!("read-only: {line}");
    disk.remount("rw");
    let run = start_run(&config, &out, "x", &["--in-process", "--threads", "1"]);
    let (ok, stderr) = run.finish(Duration::from_secs(60));
    assert!(ok, "{stderr}");
    assert_eq!(trials_without_wall(&out), trials_without_wall(&reference));

    // Vanished: the results folder is removed under a running experiment (over the trio).
    let out = t.path("vanishing");
    let id = session_id("van");
    let run = start_run(&config, &out, &id, &["--affect-timeout-ms", "20000"]);
    wait_for("two rows", Duration::from_secs(60), || {
        common::rows(&out) >= 2
    });
    std::fs::remove_dir_all(&out).unwrap();
    let (ok, stderr) = run.finish(Duration::from_secs(60));
    assert!(
        !ok,
        "rows written into a removed folder are lost:\n{stderr}"
    );
    let line = one_error_line(&stderr);
    assert!(
        line.contains("trials.csv") && line.contains("results folder is gone"),
        "{line}"
    );
    eprintln!("vanished: {line}");
    assert_clean(&id);

    // Torn: trials.csv cut in the middle of the last row of run 1 by a crash. The cut
    // row still parses (its wall time "123.4" of "123.456789"), so read as data it
    // would complete run 1 with a row that never was; it is dropped and run 1 redone.
    let out = t.path("torn");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::copy(reference.join("config.toml"), out.join("config.toml")).unwrap();
    let whole = std::fs::read_to_string(reference.join("trials.csv")).unwrap();
    let lines: Vec<&str> = whole.lines().collect();
    let last_of_run_1 = lines[120];
    assert!(last_of_run_1.starts_with("a,1,60,"), "{last_of_run_1}");
    let (fields, _wall) = last_of_run_1.rsplit_once(',').unwrap();
    let cut = format!("{fields},123.4");
    std::fs::write(
        out.join("trials.csv"),
        lines[..120].join("\n") + "\n" + &cut,
    )
    .unwrap();
    let run = start_run(&config, &out, "x", &["--in-process", "--threads", "1"]);
    let (ok, stderr) = run.finish(Duration::from_secs(60));
    assert!(ok, "{stderr}");
    let torn_lines: Vec<&str> = stderr.lines().filter(|l| l.contains("torn")).collect();
    assert_eq!(torn_lines.len(), 1, "{stderr}");
    assert!(
        torn_lines[0].contains("line 121") && torn_lines[0].contains(&cut),
        "{stderr}"
    );
    eprintln!("torn: {}", torn_lines[0]);
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    assert!(
        !text.contains(",123.4"),
        "the torn row was read as data:\n{text}"
    );
    assert_eq!(trials_without_wall(&out), trials_without_wall(&reference));
}
