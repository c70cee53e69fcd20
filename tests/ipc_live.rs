//! The process trio with a LIVE affect source (docs/model.md §10 "Live sources"): `affectrl run
//! --affect images:DIR` on happy stills and `--affect video:FILE` on a face-free video,
//! with the real classifier in the venv (`bash scripts/setup-python.sh`; these tests
//! fail, saying so, without it). Test images come from the installed packages
//! (`affectrl_face.testdata`), linked into a scratch folder, never copied into the repo.
//!
//! The affect process records what it answered (`AFFECTRL_AFFECT_RECORD`), so the test
//! sees the expression behind every judged step: happy (+magnitude) or no face (0).

mod common;
use common::{affectrl, ensure_children};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The venv, found as the affect process finds it (`$AFFECTRL_VENV`, else the
/// repository's `.venv`).
fn venv() -> affect_proc::live::Venv {
    affect_proc::live::find_venv(None)
        .unwrap_or_else(|e| panic!("the live trio tests need the venv: {e}"))
}

fn venv_python() -> PathBuf {
    venv().python
}

/// The path of a test file shipped in an installed package.
fn testdata(name: &str) -> PathBuf {
    let o = Command::new(venv_python())
        .env("PYTHONPATH", Path::new(ROOT).join("affect-proc/python"))
        .args([
            "-c",
            &format!("from affectrl_face import testdata; print(testdata.path({name:?}))"),
        ])
        .output()
        .expect("running the venv's python");
    assert!(
        o.status.success(),
        "test file {name} not found in the venv (run `bash scripts/setup-python.sh`): {}",
        String::from_utf8_lossy(&o.stderr)
    );
    PathBuf::from(String::from_utf8(o.stdout).unwrap().trim())
}

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Scratch {
        let dir = std::env::temp_dir()
            .join("affectrl-ipc-live-tests")
            .join(format!("{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Setting b, the critical period over all three trials, fast live steps.
const CFG: &str = r#"
[world]
max_steps = 300
[experiment]
setting = "b"
trials = 3
runs = 1
seed = 11
[social.b]
first = 1
last = 3
magnitude = 2.0
learned = false
[affect]
social_step_s = 0.05
"#;

struct LiveRun {
    stderr: String,
    /// (trial, social_steps, missing_affect) per row of trials.csv.
    trials: Vec<(u32, u32, u32)>,
    /// The samples the affect process answered judged views with.
    samples: Vec<serde_json::Value>,
    took: Duration,
}

fn run_live(dir: &Path, affect: &str, session: &str) -> LiveRun {
    ensure_children();
    let config = dir.join("cfg.toml");
    std::fs::write(&config, CFG).unwrap();
    let out = dir.join("out");
    let record = dir.join("affect.jsonl");
    let started = Instant::now();
    let o = Command::new(affectrl())
        .args(["run", "--setting", "b", "--runs", "1", "--affect", affect])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .args(["--session", session])
        .env("AFFECTRL_VENV", venv().dir)
        .env("AFFECTRL_AFFECT_RECORD", &record)
        .output()
        .unwrap();
    let took = started.elapsed();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        o.status.success(),
        "affectrl run --affect {affect} failed:\n{stderr}"
    );
    let csv = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (ct, cs, cm) = (col("trial"), col("social_steps"), col("missing_affect"));
    let trials = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[ct].parse().unwrap(),
                f[cs].parse().unwrap(),
                f[cm].parse().unwrap(),
            )
        })
        .collect();
    let samples = std::fs::read_to_string(&record)
        .unwrap_or_default()
        .lines()
        .skip(1)
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    LiveRun {
        stderr,
        trials,
        samples,
        took,
    }
}

fn agent_line(stderr: &str) -> &str {
    stderr
        .lines()
        .find(|l| l.starts_with("agent-proc 0: done:"))
        .unwrap_or_else(|| panic!("no agent-proc summary line:\n{stderr}"))
}

fn check_common(r: &LiveRun, what: &str) -> u32 {
    assert_eq!(
        r.trials.len(),
        3,
        "{what}: 3 trials expected:\n{}",
        r.stderr
    );
    let agent = agent_line(&r.stderr);
    assert!(
        agent.contains(" 0 timed out, 0 late"),
        "{what}: judged steps timed out: {agent}"
    );
    let missing: u32 = r.trials.iter().map(|t| t.2).sum();
    assert_eq!(missing, 0, "{what}: missing affect: {:?}", r.trials);
    let social: u32 = r.trials.iter().map(|t| t.1).sum();
    assert!(
        social > 0,
        "{what}: no social reward on judged steps in the critical period: {:?}\n{}",
        r.trials,
        r.stderr
    );
    assert_eq!(
        r.samples.len() as u32,
        social,
        "{what}: every judged step of the critical period was answered by a sample"
    );
    assert!(
        r.stderr.contains("first frame classified after"),
        "{what}: {}",
        r.stderr
    );
    eprintln!(
        "{what}: {:?} (trial, social_steps, missing) in {:.1} s; {agent}",
        r.trials,
        r.took.as_secs_f64()
    );
    social
}

#[test]
fn happy_stills_give_the_positive_social_reward_over_the_trio() {
    let t = Scratch::new("happy");
    let images = t.0.join("happy");
    std::fs::create_dir_all(&images).unwrap();
    for name in ["single_face.jpg", "astronaut.png"] {
        std::os::unix::fs::symlink(testdata(name), images.join(name)).unwrap();
    }
    let spec = format!("images:{}", images.display());
    let r = run_live(&t.0, &spec, &format!("lh{}", std::process::id() % 100_000));
    check_common(&r, "happy stills");
    for s in &r.samples {
        let v: Vec<f64> = s["intensities"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        // Order: angry, disgust, fear, happy, sad, surprise, neutral.
        let happy = v[3];
        assert!(
            s["face"] == 1 && v.iter().all(|x| *x <= happy) && happy > 0.5,
            "a judged step did not read happy (so no +2): {s}"
        );
    }
    // Paced: the agent spent social_step_s (0.05 s) on each step it took in a social
    // cell, so the run took at least that long, and not much more.
    let agent = agent_line(&r.stderr);
    let paced: u32 = agent
        .split_once(" late; ")
        .and_then(|(_, rest)| rest.split_once(" paced steps"))
        .and_then(|(n, _)| n.parse().ok())
        .unwrap_or_else(|| panic!("no paced steps count: {agent}"));
    assert!(paced > 0, "no step was paced: {agent}");
    let at_least = Duration::from_secs_f64(0.05 * f64::from(paced));
    assert!(
        r.took >= at_least && r.took < Duration::from_secs(60),
        "took {:?} for {paced} paced steps (at least {at_least:?}): {agent}",
        r.took
    );
}

#[test]
fn a_face_free_video_gives_neutral_judgements_over_the_trio() {
    let t = Scratch::new("noface");
    let spec = format!("video:{}", testdata("no_face.mp4").display());
    let r = run_live(&t.0, &spec, &format!("ln{}", std::process::id() % 100_000));
    check_common(&r, "no-face video");
    for s in &r.samples {
        assert!(
            s["face"] == 0
                && s["intensities"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .all(|x| x.as_f64() == Some(0.0)),
            "a judged step of the face-free video saw a face (not neutral, reward != 0): {s}"
        );
    }
}

/// trials.csv's rows, sorted, without `missing_affect` and `wall_s` (a replay misses
/// no judged step).
fn rows_without_missing(out: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (missing, wall) = (col("missing_affect"), col("wall_s"));
    let mut rows: Vec<String> = lines
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != missing && *i != wall)
                .map(|(_, v)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    rows.sort();
    rows
}

/// `affectrl run` with a live source (the rehearsal video of smiling and fearful
/// faces) recording its affect (`AFFECTRL_AFFECT_RECORD`): the agent process is
/// SIGKILLed where the run's last checkpoint is behind its last row, the pair restarts
/// from that checkpoint, the rows after it are dropped and played again with new
/// frames, and the recording is cut back as those trials come again, so an in-process
/// `replay:` of it gives the run's trials.
#[test]
fn a_killed_pair_leaves_a_recording_that_replays_the_run() {
    use common::{kill, wait_for, Running};
    const K: u32 = 3;
    let t = Scratch::new("pair-record");
    let video = t.0.join("faces.mp4");
    affectrl::study::rehearsal::make_faces_video(&video, 300).unwrap();
    let trials = 24;
    let mut config = affectrl_shared::config::Config::default();
    config.experiment.setting = affectrl_shared::config::Setting::A;
    config.experiment.runs = 1;
    config.experiment.trials = trials;
    config.world.max_steps = 600;
    config.social.a.first = 2;
    config.social.a.last = trials - 1;
    config.affect.social_step_s = 0.01;
    config.checkpoint.every_trials = K;
    config.validate().unwrap();
    let cfg = t.0.join("exp.toml");
    std::fs::write(&cfg, config.to_toml()).unwrap();
    let (out, record) = (t.0.join("out"), t.0.join("affect.jsonl"));
    let spec = format!("video:{}", video.display());
    let session = format!("lk{}", std::process::id() % 100_000);
    let venv = venv().dir;
    let mut running = Running::start_with_env(
        &[
            "run",
            "--affect",
            &spec,
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--session",
            &session,
        ],
        true,
        &[
            ("AFFECTRL_VENV", venv.as_path()),
            ("AFFECTRL_AFFECT_RECORD", record.as_path()),
        ],
    );
    // In the critical period, past a checkpoint; the world held (SIGSTOP) while the
    // test reads how far the run is, the agent process killed where the last
    // checkpoint is behind the last row (trials after it to play again).
    wait_for("four trials", Duration::from_secs(180), || {
        if let Ok(Some(status)) = running.child.try_wait() {
            panic!("the run ended ({status}): {}", running.stderr());
        }
        common::rows(&out) >= 4
    });
    let (agent, behind) = loop {
        let world = running.child_pid("world-proc");
        kill(world, libc::SIGSTOP);
        // The records sent before the stop are in trials.csv by then.
        std::thread::sleep(Duration::from_millis(500));
        let r = common::rows(&out) as u32;
        // The trials after the checkpoint have answers recorded (their judged views are
        // few: the robot seldom crosses into the social cell).
        let answered_after = |c: u32| {
            std::fs::read_to_string(&record)
                .unwrap_or_default()
                .lines()
                .skip(1)
                .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                .any(|v| v["at"]["trial"].as_u64().is_some_and(|t| t > u64::from(c)))
        };
        if !r.is_multiple_of(K) && answered_after(r - r % K) {
            let agent = running.child_pid("agent-proc");
            kill(agent, libc::SIGKILL);
            kill(world, libc::SIGCONT);
            break (agent, r % K);
        }
        kill(world, libc::SIGCONT);
        wait_for("another trial", Duration::from_secs(120), || {
            common::rows(&out) as u32 > r
        });
    };
    let (ok, stderr) = running.finish(Duration::from_secs(300));
    assert!(ok, "the run failed: {stderr}");
    assert!(
        stderr.contains(&format!(
            "agent-proc 0 (pid {agent}) was killed by signal 9 (SIGKILL); restarting its pair"
        )),
        "{stderr}"
    );
    assert!(
        stderr.contains(&format!(
            "affectrl: setting a run 0: {behind} rows after trial "
        )),
        "{stderr}"
    );
    // The recording holds the answer of each judged view once: those of the first play
    // of the trials played again were cut.
    let mut keys = std::collections::BTreeMap::new();
    for line in std::fs::read_to_string(&record).unwrap().lines().skip(1) {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let at = &v["at"];
        let key = (
            at["run"].as_u64(),
            at["trial"].as_u64(),
            at["step"].as_u64(),
        );
        *keys.entry(key).or_insert(0) += 1;
    }
    let twice: Vec<_> = keys.iter().filter(|(_, n)| **n > 1).collect();
    assert!(
        !keys.is_empty() && twice.is_empty(),
        "views answered more than once in the recording (run, trial, step): {twice:?}"
    );
    // The recording replays the run: every trial once, as the trio played it.
    let replay = t.0.join("replay");
    let record = format!("replay:{}", record.display());
    common::run_in_process_with(&out.join("config.toml"), &replay, &["--affect", &record]);
    let (played, replayed) = (rows_without_missing(&out), rows_without_missing(&replay));
    assert_eq!(played.len() as u32, trials, "{played:?}");
    assert_eq!(
        played, replayed,
        "the run's trials and its recording's replay"
    );
    println!(
        "the agent process killed {behind} trials after a checkpoint: the pair restarted; {} judged views in the recording, each once; {trials} rows equal to the replay of the recording",
        keys.len()
    );
}
