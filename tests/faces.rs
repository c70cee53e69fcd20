//! `--affect faces:DIR` through the whole command: the oracle's judgements shown as
//! real face images (a set built by `affect-proc/python/make_face_set.py` from the
//! packages' photos and frames) to the embedded classifier. Same numbers in-process
//! (one or two threads) and over the process trio; the classifier's errors change the
//! numbers against the plain oracle; a bad set is one clear line. Needs the venv
//! (`bash scripts/setup-python.sh`; `AFFECTRL_VENV` if it lives elsewhere).

mod common;
use common::{
    affectrl, assert_clean, no_timeouts, session_id, trials_without_wall, Running, Scratch,
};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn venv_python() -> PathBuf {
    let venv = std::env::var_os("AFFECTRL_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(common::ROOT).join(".venv"));
    let py = venv.join("bin/python");
    assert!(
        py.exists(),
        "no venv at {}: these tests need it; run `bash scripts/setup-python.sh`",
        venv.display()
    );
    py
}

fn face_set(out: &Path, difficulty: f64, per_class: u32) {
    let o = Command::new(venv_python())
        .arg(Path::new(common::ROOT).join("affect-proc/python/make_face_set.py"))
        .arg(out)
        .args(["--difficulty", &difficulty.to_string(), "--per-class"])
        .arg(per_class.to_string())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Setting b with its critical period over trials 2-6: judged steps matter.
fn config(source: &str) -> String {
    format!(
        r#"
[world]
max_steps = 2000
[experiment]
setting = "b"
trials = 8
runs = 4
seed = 11
[social.b]
first = 2
last = 6
magnitude = 2.0
learned = false
[affect]
source = "{source}"
"#
    )
}

fn in_process(config: &Path, out: &Path, threads: &str) -> (bool, String) {
    let o = Command::new(affectrl())
        .args(["run", "--in-process", "--threads", threads, "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn faces_give_the_same_numbers_in_process_and_over_the_trio_and_differ_from_the_oracle() {
    let t = Scratch::new("faces");
    let set = t.path("set");
    // Middle difficulty: most images read as intended, some not.
    face_set(&set, 0.6, 8);
    let cfg = t.config("faces.toml", &config(&format!("faces:{}", set.display())));
    let one = t.path("one-thread");
    let (ok, err) = in_process(&cfg, &one, "1");
    assert!(ok, "{err}");
    let want = trials_without_wall(&one);
    let (ok, err) = in_process(&cfg, &t.path("two-threads"), "2");
    assert!(ok, "{err}");
    assert_eq!(trials_without_wall(&t.path("two-threads")), want, "threads");

    let oracle = t.path("oracle");
    let (ok, err) = in_process(&t.config("oracle.toml", &config("oracle")), &oracle, "1");
    assert!(ok, "{err}");
    assert_ne!(
        trials_without_wall(&oracle),
        want,
        "the classifier's errors change nothing?"
    );

    // Over the trio, two world/agent pairs, recording what the affect process answered.
    let id = session_id("fc");
    let out = t.path("trio");
    let record = t.path("faces.jsonl");
    let (c, o) = (cfg.display().to_string(), out.display().to_string());
    let run = Running::start_with_env(
        &[
            "run",
            "--config",
            &c,
            "--out",
            &o,
            "--session",
            &id,
            "--agents",
            "2",
            "--affect-timeout-ms",
            "20000",
        ],
        false,
        &[("AFFECTRL_AFFECT_RECORD", &record)],
    );
    let (ok, stderr) = run.finish(Duration::from_secs(300));
    assert!(ok, "{stderr}");
    assert_eq!(trials_without_wall(&out), want, "trio:\n{stderr}");
    assert!(no_timeouts(&stderr), "{stderr}");
    assert_clean(&id);
    let recorded = std::fs::read_to_string(&record).unwrap();
    let samples = recorded.lines().skip(1).count();
    assert!(
        samples > 0
            && recorded
                .lines()
                .skip(1)
                .all(|l| l.contains("\"source\":\"faces\"")),
        "{recorded:.400}"
    );

    // The recording replays the same numbers in-process.
    let replay = t.config(
        "replay.toml",
        &config(&format!("replay:{}", record.display())),
    );
    let (ok, err) = in_process(&replay, &t.path("replayed"), "1");
    assert!(ok, "{err}");
    assert_eq!(trials_without_wall(&t.path("replayed")), want, "replay");
}

#[test]
fn a_missing_or_empty_class_folder_is_one_line_on_both_paths() {
    let t = Scratch::new("faces-bad");
    let set = t.path("set");
    for class in ["happy", "neutral"] {
        std::fs::create_dir_all(set.join(class)).unwrap();
        std::fs::write(set.join(class).join("a.png"), b"x").unwrap();
    }
    let cfg = t.config("bad.toml", &config(&format!("faces:{}", set.display())));
    let (ok, err) = in_process(&cfg, &t.path("out"), "1");
    assert!(!ok);
    let line = format!(
        "affect source 'faces:{}': class folder {}",
        set.display(),
        set.join("fear").display()
    );
    assert!(
        err.contains(&line) && err.contains("cannot be read"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");

    std::fs::create_dir_all(set.join("fear")).unwrap();
    let id = session_id("fb");
    let (c, o) = (
        cfg.display().to_string(),
        t.path("trio").display().to_string(),
    );
    let (ok, stderr) = Running::start(
        &["run", "--config", &c, "--out", &o, "--session", &id],
        false,
    )
    .finish(Duration::from_secs(120));
    assert!(!ok, "{stderr}");
    assert!(
        stderr.contains(&format!(
            "class folder {} holds no image files",
            set.join("fear").display()
        )),
        "{stderr}"
    );
    assert_clean(&id);
}
