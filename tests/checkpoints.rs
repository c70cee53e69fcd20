//! Checkpoints within a run, in-process (`affectrl run --in-process`, real files): an
//! experiment SIGKILLed in the middle of its runs and rerun goes on from each run's
//! last checkpoint, redoes at most `checkpoint.every_trials` trials of a run, and ends
//! with the rows of an uninterrupted run (the noisy tutor, whose generator and delay
//! queue the checkpoint must bring back through the views it saw); a checkpoint that
//! was changed on disk is refused in one line and its run starts again from its first
//! trial; a finished experiment leaves no checkpoint.

mod common;
use common::{affectrl, kill, rows, run_in_process, trials_without_wall, Running, Scratch};
use std::path::Path;
use std::time::{Duration, Instant};

const EVERY: u32 = 7;

/// Long runs (the first trials take thousands of steps) judged by the noisy tutor.
const CFG: &str = r#"
[world]
max_steps = 3000
[experiment]
setting = "b"
trials = 300
runs = 2
seed = 41
[social.b]
first = 3
last = 250
magnitude = 0.5
[affect]
source = "noisy-oracle"
delay_steps = 3
miss_probability = 0.2
error_probability = 0.2
[checkpoint]
every_trials = 7
"#;

/// (setting, run) → trials done, from the checkpoint files' headers.
fn checkpoints(out: &Path) -> Vec<(String, u32)> {
    let Ok(entries) = std::fs::read_dir(out.join("checkpoints")) else {
        return Vec::new();
    };
    let mut found = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(stem) = name.strip_suffix(".ckpt") else {
            continue;
        };
        let bytes = std::fs::read(e.path()).unwrap();
        let text = String::from_utf8_lossy(&bytes[..200.min(bytes.len())]).into_owned();
        let line = text.lines().nth(3).unwrap().to_string();
        let trials: u32 = line.rsplit(' ').next().unwrap().parse().unwrap();
        found.push((stem.to_string(), trials));
    }
    found.sort();
    found
}

/// Rows of each run in trials.csv: ("b-0", 17), …
fn rows_per_run(out: &Path) -> Vec<(String, u32)> {
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    let mut per: std::collections::BTreeMap<String, u32> = Default::default();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() > 2 {
            *per.entry(format!("{}-{}", f[0], f[1])).or_default() += 1;
        }
    }
    per.into_iter().collect()
}

/// Start `affectrl ARGS` and SIGKILL it once `at_least` rows are on disk.
fn start_and_kill(args: &[&str], out: &Path, at_least: usize) {
    let run = Running::start(args, false);
    let deadline = Instant::now() + Duration::from_secs(180);
    while rows(out) < at_least {
        assert!(Instant::now() < deadline, "no rows:\n{}", run.stderr());
        std::thread::sleep(Duration::from_millis(2));
    }
    kill(run.child.id() as i32, libc::SIGKILL);
    let _ = run.finish(Duration::from_secs(10));
}

/// Start the experiment in-process and SIGKILL it once `at_least` rows are on disk.
fn kill_in_process(config: &Path, out: &Path, at_least: usize) {
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let args = [
        "run",
        "--in-process",
        "--threads",
        "1",
        "--config",
        &c,
        "--out",
        &o,
    ];
    start_and_kill(&args, out, at_least);
}

/// The trials each unfinished run redoes from its checkpoint (all of them when it has
/// none), checked to be at most `EVERY` a run; their sum.
fn trials_to_redo(written: &[(String, u32)], saved: &[(String, u32)]) -> u32 {
    let mut redone = 0;
    for (run, trials) in written {
        if *trials == 300 {
            continue;
        }
        let from = saved.iter().find(|c| &c.0 == run).map_or(0, |c| c.1);
        assert!(
            trials - from <= EVERY,
            "run {run}: {trials} rows, checkpoint after {from}: more than {EVERY} to redo"
        );
        redone += trials - from;
    }
    redone
}

fn rerun(config: &Path, out: &Path) -> String {
    let o = std::process::Command::new(affectrl())
        .args(["run", "--in-process", "--threads", "1", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "the rerun failed:\n{stderr}");
    stderr
}

#[test]
fn a_killed_run_goes_on_from_its_checkpoint_to_the_rows_of_an_uninterrupted_run() {
    let t = Scratch::new("checkpoint-resume");
    let config = t.config("c.toml", CFG);
    let reference = t.path("reference");
    run_in_process(&config, &reference);
    assert!(
        !reference.join("checkpoints").exists(),
        "a finished experiment keeps its checkpoints"
    );

    let out = t.path("killed");
    kill_in_process(&config, &out, 40);
    let written = rows_per_run(&out);
    let saved = checkpoints(&out);
    assert!(
        written.iter().map(|r| r.1).sum::<u32>() < 600,
        "the experiment ended before the kill"
    );
    assert!(!saved.is_empty(), "no checkpoint after {written:?}");
    // Each unfinished run goes on from its checkpoint: the trials redone are those
    // after it, at most EVERY.
    let redone = trials_to_redo(&written, &saved);
    let stderr = rerun(&config, &out);
    assert!(!stderr.contains("refused"), "{stderr}");
    assert_eq!(
        trials_without_wall(&out),
        trials_without_wall(&reference),
        "the rows differ from the uninterrupted run's"
    );
    assert!(!out.join("checkpoints").exists());
    eprintln!(
        "checkpoints: killed at {written:?} with checkpoints {saved:?}; {redone} trials redone (at most {EVERY} a run); rows equal"
    );
}

#[test]
fn a_changed_checkpoint_is_refused_in_one_line_and_its_run_starts_again() {
    let t = Scratch::new("checkpoint-refused");
    let config = t.config("c.toml", CFG);
    let reference = t.path("reference");
    run_in_process(&config, &reference);
    let out = t.path("killed");
    kill_in_process(&config, &out, 40);
    let saved = checkpoints(&out);
    assert!(!saved.is_empty(), "no checkpoint");
    let file = out.join("checkpoints").join(format!("{}.ckpt", saved[0].0));
    let mut bytes = std::fs::read(&file).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x40;
    std::fs::write(&file, bytes).unwrap();
    let stderr = rerun(&config, &out);
    let refused: Vec<&str> = stderr.lines().filter(|l| l.contains("refused")).collect();
    assert_eq!(refused.len(), 1, "{stderr}");
    assert!(
        refused[0].contains("checksum") && refused[0].contains("starts again from its first trial"),
        "{stderr}"
    );
    assert_eq!(trials_without_wall(&out), trials_without_wall(&reference));
}

/// The same over the process trio (2 agents in one pair, the noisy tutor in the affect
/// process): the agent process writes each run's checkpoints, the launcher takes each
/// once its trial's row is on disk; the launcher SIGKILLed (its children end with it)
/// and the command rerun goes on from each run's last checkpoint, redoes at most
/// EVERY trials a run, and ends with the rows of an uninterrupted in-process run.
#[test]
fn a_killed_run_over_the_trio_goes_on_from_its_checkpoints_to_the_rows_of_an_in_process_run() {
    common::ensure_children();
    let t = Scratch::new("checkpoint-trio");
    let config = t.config("c.toml", CFG);
    let reference = t.path("reference");
    run_in_process(&config, &reference);
    let out = t.path("killed");
    let id = common::session_id("ck");
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let args = [
        "run",
        "--config",
        &c,
        "--out",
        &o,
        "--session",
        &id,
        "--agents",
        "2",
    ];
    start_and_kill(&args, &out, 40);
    // Its children end with it (SIGTERM on the launcher's death).
    std::thread::sleep(Duration::from_millis(500));
    let written = rows_per_run(&out);
    let saved = checkpoints(&out);
    assert!(
        written.iter().map(|r| r.1).sum::<u32>() < 600,
        "the experiment ended before the kill"
    );
    assert!(!saved.is_empty(), "no checkpoint after {written:?}");
    let redone = trials_to_redo(&written, &saved);
    let (ok, stderr) = Running::start(&args, false).finish(Duration::from_secs(300));
    assert!(ok, "the rerun failed:\n{stderr}");
    assert!(!stderr.contains("refused"), "{stderr}");
    // The rerun played what the checkpoints did not hold, no more.
    let played: u32 = stderr
        .lines()
        .filter_map(|l| l.split_once(": done: ")?.1.split(" runs, ").nth(1))
        .filter_map(|rest| rest.split(' ').next()?.parse::<u32>().ok())
        .sum();
    let kept: u32 = saved.iter().map(|c| c.1).sum::<u32>()
        + written
            .iter()
            .filter(|r| r.1 == 300)
            .map(|r| r.1)
            .sum::<u32>();
    assert_eq!(played, 600 - kept, "{stderr}");
    assert_eq!(
        trials_without_wall(&out),
        trials_without_wall(&reference),
        "the rows differ from the uninterrupted in-process run's"
    );
    assert!(!out.join("checkpoints").exists());
    common::assert_clean(&id);
    eprintln!(
        "checkpoints over the trio: killed at {written:?} with checkpoints {saved:?}; {redone} trials redone (at most {EVERY} a run); the rerun played {played} trials; rows equal"
    );
}
