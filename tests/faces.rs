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

/// 8 trials of at most 1000 steps, every critical period inside them.
const TINY: &str = r#"
[experiment]
trials = 8
[world]
max_steps = 1000
[social.a]
first = 2
last = 4
[social.b]
first = 2
last = 3
[social.c]
first = 3
last = 6
"#;

fn run_ok(args: &[&str]) -> String {
    let o = Command::new(affectrl()).args(args).output().unwrap();
    assert!(
        o.status.success(),
        "affectrl {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The rows of the markdown table that follows `heading` in `md`: intended class →
/// the counts of the read columns (7 expressions and no face).
fn matrix_after(md: &str, heading: &str) -> Vec<(String, Vec<u64>)> {
    let at = md
        .find(heading)
        .unwrap_or_else(|| panic!("no {heading:?} in:\n{md}"));
    md[at..]
        .lines()
        .skip_while(|l| !l.starts_with("| intended"))
        .skip(2)
        .take_while(|l| l.starts_with("| "))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
            let counts = cells[1..cells.len() - 1]
                .iter()
                .map(|c| c.parse().unwrap())
                .collect();
            (cells[0].to_string(), counts)
        })
        .collect()
}

/// What the classifier (with `detector`) reads on every image of `set`, counted by
/// class folder into the columns of a confusion matrix, computed by the venv's Python
/// directly: `affectrl_face.faces.classify_files` and the agent's dominant rule (the
/// unique largest intensity, else neutral; no face its own column).
fn python_set_matrix(set: &Path, detector: &str) -> Vec<(String, Vec<u64>)> {
    let script = r#"
import os, sys
from affectrl_face.faces import classify_files
set_dir, detector = sys.argv[1], sys.argv[2]
for cls in ("happy", "fear", "neutral"):
    d = os.path.join(set_dir, cls)
    files = sorted(os.path.join(d, f) for f in os.listdir(d) if f.endswith(".jpg"))
    readings, _ = classify_files(files, detector=detector)
    counts = [0] * 8
    for face, v in readings:
        if not face:
            counts[7] += 1
            continue
        m = max(v)
        counts[v.index(m) if m > 0 and v.count(m) == 1 else 6] += 1
    print(cls, *counts)
"#;
    let o = Command::new(venv_python())
        .env(
            "PYTHONPATH",
            Path::new(common::ROOT).join("affect-proc/python"),
        )
        .args(["-c", script])
        .arg(set)
        .arg(detector)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| {
            let mut f = l.split_whitespace();
            let cls = f.next().unwrap().to_string();
            (cls, f.map(|n| n.parse().unwrap()).collect())
        })
        .collect()
}

/// faces.csv as (setting, scope, intended) → the 8 read counts in matrix order.
fn faces_csv(dir: &Path) -> std::collections::BTreeMap<(String, String, String), Vec<u64>> {
    const READ: [&str; 8] = [
        "angry", "disgust", "fear", "happy", "sad", "surprise", "neutral", "no face",
    ];
    let text = std::fs::read_to_string(dir.join("faces.csv")).unwrap();
    let mut out = std::collections::BTreeMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 5, "{line}");
        let col = READ
            .iter()
            .position(|r| *r == f[3])
            .unwrap_or_else(|| panic!("read column {:?} in {line}", f[3]));
        let row: &mut Vec<u64> = out
            .entry((f[0].to_string(), f[1].to_string(), f[2].to_string()))
            .or_insert_with(|| vec![0; 8]);
        row[col] += f[4].parse::<u64>().unwrap();
    }
    out
}

#[test]
fn reproduce_with_faces_writes_the_confusion_matrix_and_faces_benefit_plots_it() {
    let t = Scratch::new("faces-reproduce");
    let set = t.path("set");
    face_set(&set, 0.6, 6);
    let cfg = t.config("tiny.toml", TINY);
    let c = cfg.display().to_string();
    let source = format!("faces:{}", set.display());
    let faces = t.path("faces").display().to_string();
    let oracle = t.path("oracle").display().to_string();
    let stdout = run_ok(&[
        "reproduce",
        "--config",
        &c,
        "--runs",
        "2",
        "--affect",
        &source,
        "--out",
        &faces,
    ]);
    assert!(stdout.contains("8 runs (0 resumed from disk)"), "{stdout}");
    let dir = t.path("faces");
    for f in ["trials.csv", "summary.md", "faces.csv", "faces.md"] {
        assert!(dir.join(f).is_file(), "{f} missing: {stdout}");
    }
    let md = std::fs::read_to_string(dir.join("faces.md")).unwrap();
    assert!(
        md.starts_with(&format!(
            "# What the classifier read: `{source}` (face detector `blazeface`)"
        )),
        "{md}"
    );

    // The set, each image once, is what Python reads on it.
    let set_rows = matrix_after(&md, "## The face set, each image once");
    assert_eq!(set_rows, python_set_matrix(&set, "blazeface"), "{md}");
    assert!(md.contains("of 18 images); classified once"), "{md}");

    // The pooled matrices of faces.md are the sums of faces.csv, and each setting's
    // judged steps in its critical period are among all of its judged steps.
    let csv = faces_csv(&dir);
    assert!(!csv.is_empty());
    for ((setting, _, _), counts) in &csv {
        if setting == "none" {
            assert!(
                counts.iter().all(|&n| n == 0),
                "setting none judges nothing: {csv:?}"
            );
        }
    }
    for (scope, heading) in [
        ("all", "## Every judged step (scope `all`)"),
        ("critical", "## Judged steps of the critical period"),
    ] {
        let rows = matrix_after(&md, heading);
        assert!(!rows.is_empty(), "{md}");
        for (intended, counts) in rows {
            let mut sum = vec![0u64; 8];
            for ((_, sc, i), c) in &csv {
                if sc == scope && *i == intended {
                    for (a, b) in sum.iter_mut().zip(c) {
                        *a += b;
                    }
                }
            }
            assert_eq!(counts, sum, "{scope} {intended}:\n{md}");
        }
    }
    let judged_all: u64 = csv
        .iter()
        .filter(|((_, s, _), _)| s == "all")
        .map(|(_, c)| c.iter().sum::<u64>())
        .sum();
    let judged_critical: u64 = csv
        .iter()
        .filter(|((_, s, _), _)| s == "critical")
        .map(|(_, c)| c.iter().sum::<u64>())
        .sum();
    assert!(judged_critical > 0 && judged_critical < judged_all);
    assert!(
        md.contains(&format!(" {judged_all} of them judged (shown a face)")),
        "{md}"
    );
    // Accuracy over all judged steps, as faces-benefit must read it: the dominant
    // reading is the intended expression (a neutral face read as no face counts).
    let correct: u64 = csv
        .iter()
        .filter(|((_, s, _), _)| s == "all")
        .map(|((_, _, i), c)| match i.as_str() {
            "happy" => c[3],
            "fear" => c[2],
            "neutral" => c[6] + c[7],
            other => panic!("intended {other}"),
        })
        .sum();
    let accuracy = correct as f64 / judged_all as f64;
    assert!(accuracy > 0.0 && accuracy < 1.0, "{accuracy}");
    assert!(
        md.contains(&format!(
            "accuracy {accuracy:.3} ({correct} of {judged_all})"
        )),
        "{md}"
    );

    // The same set read with the Haar cascade: recorded in the config, named in
    // faces.md, and its own reading of the set.
    let haar = t.path("haar").display().to_string();
    run_ok(&[
        "reproduce",
        "--config",
        &c,
        "--runs",
        "1",
        "--affect",
        &source,
        "--detector",
        "haar",
        "--out",
        &haar,
    ]);
    let haar_md = std::fs::read_to_string(t.path("haar").join("faces.md")).unwrap();
    assert!(haar_md.contains("(face detector `haar`)"), "{haar_md}");
    assert_eq!(
        matrix_after(&haar_md, "## The face set, each image once"),
        python_set_matrix(&set, "haar")
    );
    let recorded = std::fs::read_to_string(t.path("haar").join("config.toml")).unwrap();
    assert!(recorded.contains("detector = \"haar\""), "{recorded}");

    // faces-benefit: the oracle (accuracy 1) and the faces folder (its accuracy), the
    // three social settings each, the figure.
    run_ok(&["reproduce", "--config", &c, "--runs", "2", "--out", &oracle]);
    let fig = t.path("benefit");
    let stdout = run_ok(&[
        "faces-benefit",
        "--out",
        &fig.display().to_string(),
        &oracle,
        &faces,
    ]);
    assert!(
        stdout.contains(&format!("{oracle}: accuracy 1.000"))
            && stdout.contains(&format!("{faces}: accuracy {accuracy:.3}")),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(fig.join("faces-benefit.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "dir,source,accuracy,setting,during_diff,low,high");
    assert_eq!(lines.len(), 1 + 2 * 3, "{csv}");
    for l in &lines[1..] {
        let f: Vec<&str> = l.split(',').collect();
        let want = if f[0] == oracle { 1.0 } else { accuracy };
        assert!(
            (f[2].parse::<f64>().unwrap() - want).abs() < 1e-4,
            "{l} (want {want})"
        );
        assert!(["a", "b", "c"].contains(&f[3]), "{l}");
        let (m, lo, hi): (f64, f64, f64) = (
            f[4].parse().unwrap(),
            f[5].parse().unwrap(),
            f[6].parse().unwrap(),
        );
        assert!(lo <= m && m <= hi, "{l}");
    }
    for f in ["faces-benefit.png", "faces-benefit.svg"] {
        assert!(
            std::fs::metadata(fig.join(f)).unwrap().len() > 1000,
            "{f} is empty"
        );
    }
    // A folder of another source is one clear line.
    let o = Command::new(affectrl())
        .args(["faces-benefit", "--out"])
        .arg(t.path("bad"))
        .arg(t.path("nonexistent"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("nonexistent"), "{err}");
}
