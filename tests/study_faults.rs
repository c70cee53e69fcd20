//! `affectrl study` survives the faults of its process trio, over real processes and
//! real iceoryx2, without a browser: the participant's page is a plain WebSocket
//! client (`affectrl::bench::ws_page`, it consents and reads the instructions at once),
//! the face the rehearsal video (`video:FILE`, the real classifier; calibration passes
//! by itself). A SIGKILLed affect process is restarted and goes on with the run's
//! recording; a SIGKILLed world process restarts its pair from the run's last
//! checkpoint; a SIGKILLed study is resumed (`--resume`) from that checkpoint, its
//! recording cut back to it. Each time the study ends well, reports the restart, and
//! its trials equal `affectrl run --affect replay:RECORDING` of the run's recording
//! (but for the judged steps without affect, which the replay does not miss). A
//! gateway sent SIGTERM ends, and the study stops with a line naming it.

mod common;
use affectrl::bench::ws_page::{Role, WsPage};
use affectrl_shared::config::Config;
use common::{affectrl, children_of, ensure_children, kill, replay_study_run, wait_for};
use serde_json::Value;
use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Checkpoints every this many trials.
const K: u32 = 3;

/// The tests of this file one at a time (each plays a study with the classifier).
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A study folder: the rehearsal video, a short experiment of `trials` trials (at
/// most 600 steps, the critical period over trials 2 to `trials` - 1, checkpoints
/// every [`K`] trials) and a study file of one run of setting a, paced social steps
/// of 10 ms, no breaks.
fn folder(name: &str, trials: u32) -> PathBuf {
    ensure_children();
    let dir = std::env::temp_dir().join(format!("affectrl-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    affectrl::study::rehearsal::make_faces_video(&dir.join("faces.mp4"), 300).unwrap();
    let mut config = Config::default();
    config.experiment.trials = trials;
    config.world.max_steps = 600;
    config.social.a.first = 2;
    config.social.a.last = trials - 1;
    config.checkpoint.every_trials = K;
    config.validate().unwrap();
    std::fs::write(dir.join("exp.toml"), config.to_toml()).unwrap();
    std::fs::write(
        dir.join("study.toml"),
        "participant = \"F1\"\nsettings = [\"a\"]\nruns_per_setting = 1\naffect = \"video:faces.mp4\"\n\
         social_step_s = 0.01\nconfig = \"exp.toml\"\nout = \"res\"\n[breaks]\nevery_minutes = 0\n\
         [faults]\nwait_for_face = false\n",
    )
    .unwrap();
    dir
}

/// A running `affectrl study` in a process group of its own, its participant page
/// open. Dropped, the whole group goes (SIGTERM, then SIGKILL).
struct Study {
    child: Child,
    stderr: Arc<Mutex<String>>,
    page: Option<WsPage>,
}

impl Drop for Study {
    fn drop(&mut self) {
        drop(self.page.take());
        let pid = self.child.id() as i32;
        if self.child.try_wait().ok().flatten().is_none() {
            kill(-pid, libc::SIGTERM);
            let t = Instant::now();
            while t.elapsed() < Duration::from_secs(10) {
                if self.child.try_wait().ok().flatten().is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        kill(-pid, libc::SIGKILL);
        let _ = self.child.wait();
    }
}

impl Study {
    fn start(dir: &Path, resume: bool) -> Study {
        let mut child = Command::new(affectrl())
            .arg("study")
            .args(resume.then_some("--resume"))
            .arg(dir.join("study.toml"))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0)
            .spawn()
            .unwrap();
        let stderr = Arc::new(Mutex::new(String::new()));
        let (mut err, sink) = (child.stderr.take().unwrap(), stderr.clone());
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = err.read(&mut buf) {
                if n == 0 {
                    break;
                }
                let mut s = sink.lock().unwrap_or_else(|p| p.into_inner());
                s.push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let participant = lines.by_ref().map_while(Result::ok).find_map(|l| {
            l.strip_prefix("Participant page:")
                .map(|u| u.trim().to_string())
        });
        std::thread::spawn(move || for _ in lines.map_while(Result::ok) {});
        let mut study = Study {
            child,
            stderr,
            page: None,
        };
        let url = participant
            .unwrap_or_else(|| panic!("no participant page; stderr: {}", study.stderr()));
        study.page = Some(WsPage::open(&url, Role::Participant).unwrap());
        study
    }

    fn stderr(&self) -> String {
        self.stderr
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// The pid of the study's child `comm` (as /proc names it).
    fn child_pid(&self, comm: &str) -> i32 {
        let children = children_of(self.child.id());
        children
            .iter()
            .find(|(_, c)| c == comm)
            .map(|(p, _)| *p)
            .unwrap_or_else(|| panic!("no {comm} among the study's children: {children:?}"))
    }

    /// Wait for the end: (success, stderr).
    fn finish(mut self, within: Duration) -> (bool, String) {
        let t = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(
                t.elapsed() < within,
                "the study did not end within {within:?}; stderr: {}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        std::thread::sleep(Duration::from_millis(200));
        (status.success(), self.stderr())
    }
}

/// Rows of trials.csv (0 before it exists).
fn rows(res: &Path) -> u32 {
    std::fs::read_to_string(res.join("trials.csv"))
        .map(|t| t.lines().count().saturating_sub(1) as u32)
        .unwrap_or(0)
}

/// trials.csv's rows, sorted, without `missing_affect` and `wall_s`; and the sum of
/// `missing_affect`.
fn trials_and_missing(out: &Path) -> (Vec<String>, u64) {
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (missing, wall) = (col("missing_affect"), col("wall_s"));
    let mut sum = 0;
    let mut rows: Vec<String> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            sum += f[missing].parse::<u64>().unwrap();
            f.iter()
                .enumerate()
                .filter(|(i, _)| *i != missing && *i != wall)
                .map(|(_, v)| *v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    rows.sort();
    (rows, sum)
}

/// The folder's trials equal an in-process replay of its recording, every trial of
/// the run once.
fn assert_replay_equals(dir: &Path, trials: u32) -> u64 {
    let res = dir.join("res");
    let replay = dir.join("replay");
    let _ = std::fs::remove_dir_all(&replay);
    replay_study_run(&res, &replay);
    let (study, missing) = trials_and_missing(&res);
    let (replayed, replay_missing) = trials_and_missing(&replay);
    assert_eq!(study.len() as u32, trials, "{study:?}");
    assert_eq!(replay_missing, 0);
    assert_eq!(
        study, replayed,
        "the folder's trials and its recording's replay"
    );
    missing
}

/// `affectrl study --resume` that is expected to stop before the participant's page
/// is needed: (success, stderr); one that is still running after 120 s is ended (its
/// process group) and its stderr returned as a failure to stop.
fn refused_resume(dir: &Path) -> (bool, String) {
    let err_file = dir.join("refused.stderr");
    let mut child = Command::new(affectrl())
        .arg("study")
        .arg("--resume")
        .arg(dir.join("study.toml"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&err_file).unwrap())
        .process_group(0)
        .spawn()
        .unwrap();
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if t.elapsed() > Duration::from_secs(120) {
            kill(-(child.id() as i32), libc::SIGKILL);
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let err = std::fs::read_to_string(&err_file).unwrap_or_default();
    match status {
        Some(s) => (s.success(), err),
        None => (true, format!("still running after 120 s: {err}")),
    }
}

fn meta(res: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(res.join("meta.json")).unwrap()).unwrap()
}

/// The study's `restarts` events.
fn restart_events(res: &Path) -> Vec<Value> {
    meta(res)["study"]["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["event"] == "restarts")
        .map(|e| e["detail"].clone())
        .collect()
}

/// Trial `t`'s `missing_affect` for every row of trials.csv.
fn missing_by_trial(res: &Path) -> Vec<(u32, u64)> {
    let text = std::fs::read_to_string(res.join("trials.csv")).unwrap_or_default();
    let mut lines = text.lines();
    let Some(head) = lines.next() else {
        return Vec::new();
    };
    let head: Vec<&str> = head.split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (trial, missing) = (col("trial"), col("missing_affect"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[trial].parse().unwrap(), f[missing].parse().unwrap())
        })
        .collect()
}

/// The trial of run 0's checkpoint (0 without one).
fn checkpoint_trial(res: &Path) -> u32 {
    std::fs::read(res.join("checkpoints").join("a-0.ckpt"))
        .ok()
        .and_then(|b| {
            String::from_utf8_lossy(&b)
                .lines()
                .find_map(|l| l.strip_prefix("setting a run 0 trials ")?.parse().ok())
        })
        .unwrap_or(0)
}

#[test]
fn a_killed_affect_process_is_restarted_and_its_recording_goes_on() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let trials = 14;
    let dir = folder("study-affect-kill", trials);
    let res = dir.join("res");
    let study = Study::start(&dir, false);
    // In the critical period (trial 2 on), with samples recorded.
    wait_for("two trials", Duration::from_secs(120), || rows(&res) >= 2);
    let pid = study.child_pid("affect-proc");
    kill(pid, libc::SIGKILL);
    // The study is stopped (SIGTERM, as Ctrl-C) once the gap's judged steps without
    // affect are in rows its checkpoint holds, and resumed: meta.json counts the faults
    // of both sittings.
    wait_for(
        "a row with missing affect behind the checkpoint",
        Duration::from_secs(120),
        || {
            let c = checkpoint_trial(&res);
            missing_by_trial(&res)
                .iter()
                .any(|(t, m)| *m > 0 && *t <= c)
        },
    );
    kill(study.child.id() as i32, libc::SIGTERM);
    let (ok, first) = study.finish(Duration::from_secs(60));
    assert!(!ok, "the study was not stopped: {first}");
    assert!(
        first.contains(&format!(
            "affect-proc (pid {pid}) was killed by signal 9 (SIGKILL); restarting it"
        )),
        "{first}"
    );
    let c = checkpoint_trial(&res);
    let kept: u64 = missing_by_trial(&res)
        .iter()
        .filter(|(t, _)| *t <= c)
        .map(|(_, m)| *m)
        .sum();
    assert!(kept > 0, "{first}");
    let sitting_line = first
        .lines()
        .find(|l| l.starts_with("affectrl study: setting a run 0: 1 affect-process restarts ("))
        .unwrap_or_else(|| panic!("no restarts line: {first}"))
        .to_string();

    let study = Study::start(&dir, true);
    let (ok, second) = study.finish(Duration::from_secs(240));
    assert!(ok, "the resumed study failed: {second}");
    assert!(
        second.contains(&format!(
            "affectrl study: setting a run 0 goes on after trial {c} (its checkpoint)"
        )),
        "{second}"
    );
    let missing = assert_replay_equals(&dir, trials);
    assert!(missing >= kept, "{missing} < {kept}");
    // Reported: a line and the study's record in the first sitting; meta.json counts
    // both sittings' faults: the restart, and the judged steps without affect of every
    // row (the gap's among them).
    let events = restart_events(&res);
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(events[0]["affect"], 1, "{events:?}");
    assert_eq!(events[0]["pairs"], 0, "{events:?}");
    let m = meta(&res);
    assert_eq!(m["affect_restarts"], 1, "{m}");
    assert_eq!(m["pair_restarts"], 0, "{m}");
    assert_eq!(m["missing_affect"], missing, "{m}");
    println!(
        "judged steps without affect through the restart: {} in the first sitting ({sitting_line}), {kept} of them in rows up to its checkpoint (trial {c}); meta.json after the resume: {missing}",
        events[0]["missing_affect"]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_study_resumes_and_a_killed_world_restarts_its_pair_from_the_last_checkpoint() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let trials = 14;
    let dir = folder("study-pair-kill", trials);
    let res = dir.join("res");

    // The study itself is killed after a checkpoint (trial 3): its children end with it.
    let study = Study::start(&dir, false);
    wait_for("four trials", Duration::from_secs(120), || rows(&res) >= 4);
    kill(study.child.id() as i32, libc::SIGKILL);
    let (_, first) = study.finish(Duration::from_secs(30));
    // What the first sitting left (its children end with it).
    std::thread::sleep(Duration::from_secs(1));
    let left = rows(&res);
    assert!(left >= 4, "{first}");

    // A recording made with another source or another experiment config is not
    // continued: `--resume` refuses it in one line naming the file and what differs,
    // before anything starts, and leaves it as it was.
    let recording = res.join("affect").join("a-run00.jsonl");
    let original = std::fs::read_to_string(&recording).unwrap();
    let header: Value = serde_json::from_str(original.lines().next().unwrap()).unwrap();
    let (source, made_in) = (
        header["source"].as_str().unwrap().to_string(),
        header["config"].as_str().unwrap().to_string(),
    );
    assert!(source.starts_with("video:"), "{header}");
    let other_source = source.replace("faces.mp4", "other.mp4");
    let other_config = format!("{:016x}", u64::from_str_radix(&made_in, 16).unwrap() ^ 1);
    for (from, to, what) in [
        (
            format!("\"source\":\"{source}\""),
            format!("\"source\":\"{other_source}\""),
            format!("made with source {other_source}, not {source}; not continued"),
        ),
        (
            format!("\"config\":\"{made_in}\""),
            format!("\"config\":\"{other_config}\""),
            format!(
                "made with another experiment config (fingerprint {other_config}, not {made_in}); not continued"
            ),
        ),
    ] {
        let forged = original.replacen(&from, &to, 1);
        assert_ne!(forged, original);
        std::fs::write(&recording, &forged).unwrap();
        let (ok, err) = refused_resume(&dir);
        assert!(!ok, "{err}");
        let line = err
            .lines()
            .find(|l| l.contains(&format!("record file {}", recording.display())))
            .unwrap_or_else(|| panic!("no line naming the recording: {err}"));
        assert!(line.contains(&what), "{line}");
        assert!(
            line.contains(&format!(
                "remove {} to play setting a run 0 again",
                res.join("checkpoints").join("a-0.ckpt").display()
            )),
            "{line}"
        );
        assert_eq!(std::fs::read_to_string(&recording).unwrap(), forged);
        println!("refused: {line}");
    }
    std::fs::write(&recording, &original).unwrap();

    // --resume goes on after the run's last checkpoint: at most K trials played again.
    let study = Study::start(&dir, true);
    let from = {
        let mut from = None;
        wait_for("the resume line", Duration::from_secs(60), || {
            from = study.stderr().lines().find_map(|l| {
                l.strip_prefix("affectrl study: setting a run 0 goes on after trial ")?
                    .split(' ')
                    .next()?
                    .parse::<u32>()
                    .ok()
            });
            from.is_some()
        });
        from.unwrap()
    };
    assert!(
        from >= K && from.is_multiple_of(K) && left - from <= K,
        "{left} rows left, resumed after trial {from}"
    );
    // Its world is killed two trials later, while the trials are still long and many
    // steps judged: the pair restarts from the last checkpoint, the rows after it are
    // dropped and come again from the second play (the live source's frames are new).
    // The world is held (SIGSTOP) while the test reads how far the run is, and killed
    // where the last checkpoint is behind the last row (trials after it to play again).
    wait_for("two more trials", Duration::from_secs(120), || {
        rows(&res) >= from + 2
    });
    let (world, behind) = loop {
        let world = study.child_pid("world-proc");
        kill(world, libc::SIGSTOP);
        // The records sent before the stop are in trials.csv by then.
        std::thread::sleep(Duration::from_millis(500));
        let r = rows(&res);
        if !r.is_multiple_of(K) {
            break (world, r % K);
        }
        kill(world, libc::SIGCONT);
        wait_for("another trial", Duration::from_secs(120), || rows(&res) > r);
    };
    kill(world, libc::SIGKILL);
    let (ok, stderr) = study.finish(Duration::from_secs(240));
    assert!(ok, "the resumed study failed: {stderr}");
    assert!(
        stderr.contains(&format!(
            "world-proc 0 (pid {world}) was killed by signal 9 (SIGKILL); restarting its pair"
        )),
        "{stderr}"
    );
    assert_replay_equals(&dir, trials);
    let events = restart_events(&res);
    assert_eq!(events.len(), 1, "{events:?}");
    assert_eq!(
        (events[0]["affect"].as_u64(), events[0]["pairs"].as_u64()),
        (Some(0), Some(1)),
        "{events:?}"
    );
    // The rows after the checkpoint were dropped and written again from the second
    // play: at most K trials redone.
    let replayed = events[0]["replayed_trials"].as_u64().unwrap();
    assert_eq!(replayed, u64::from(behind), "{stderr}");
    assert!(replayed <= u64::from(K));
    assert!(
        stderr.contains(&format!(
            "affectrl: setting a run 0: {behind} rows after trial "
        )),
        "{stderr}"
    );
    assert!(
        !res.join("checkpoints").join("a-0.ckpt").exists(),
        "the finished run's checkpoint is left"
    );
    println!(
        "killed with {left} rows, resumed after trial {from}; the world's kill replayed {replayed} trials"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A study whose face is a set of labelled stills (`faces:DIR`, built by
/// `affect-proc/python/make_face_set.py` from the test-data packages' photos): no
/// camera, so nothing to calibrate and no face to wait for. It plays to its end with
/// the participant's page open, and its trials equal those of the in-process run of
/// its config (the source is deterministic) and of a replay of its recording.
#[test]
fn a_study_of_face_stills_plays_without_a_camera() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let trials = 8;
    let dir = folder("study-faces", trials);
    let venv = affect_proc::live::find_venv(None).unwrap();
    let o = Command::new(&venv.python)
        .arg(Path::new(common::ROOT).join("affect-proc/python/make_face_set.py"))
        .arg(dir.join("set"))
        .args(["--difficulty", "0.3", "--per-class", "6"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The study file of `folder`, with the face set, waiting for a face (the default).
    let text = std::fs::read_to_string(dir.join("study.toml"))
        .unwrap()
        .replace("affect = \"video:faces.mp4\"", "affect = \"faces:set\"")
        .replace("wait_for_face = false", "wait_for_face = true");
    std::fs::write(dir.join("study.toml"), text).unwrap();
    let res = dir.join("res");
    let study = Study::start(&dir, false);
    let (ok, stderr) = study.finish(Duration::from_secs(240));
    assert!(ok, "the study failed: {stderr}");
    assert_eq!(rows(&res), trials, "{stderr}");
    assert_replay_equals(&dir, trials);
    // The in-process run of the folder's config (faces:set in it).
    let alone = dir.join("alone");
    common::run_in_process_with(
        &res.join("config.toml"),
        &alone,
        &["--setting", "a", "--runs", "1"],
    );
    assert_eq!(
        trials_and_missing(&res),
        trials_and_missing(&alone),
        "the study's trials and the in-process run's"
    );
    let events: Vec<Value> = meta(&res)["study"]["events"].as_array().unwrap().clone();
    let names: Vec<&str> = events.iter().filter_map(|e| e["event"].as_str()).collect();
    // No calibration (no camera) and no hold (no face to wait for).
    assert!(
        names.contains(&"no_calibration")
            && !names.contains(&"calibrated")
            && !names.iter().any(|n| n.starts_with("hold")),
        "{names:?}"
    );
    println!("a faces:DIR study: {trials} trials equal to the in-process run's; events {names:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The web gateway ends on SIGTERM, as every process of the project does, and the
/// study stops with one line naming it and saying how to go on; nothing of its
/// session is left in shared memory.
#[test]
fn a_gateway_sent_sigterm_ends_and_the_study_stops_with_a_line_naming_it() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = folder("study-gateway-term", 200);
    let res = dir.join("res");
    let study = Study::start(&dir, false);
    wait_for("a finished trial", Duration::from_secs(120), || {
        rows(&res) >= 1
    });
    let agent = study.child_pid("agent-proc");
    let cmdline = std::fs::read(format!("/proc/{agent}/cmdline")).unwrap();
    let args: Vec<String> = cmdline
        .split(|b| *b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    let session = args
        .iter()
        .position(|a| a == "--session")
        .map(|i| args[i + 1].clone())
        .unwrap_or_else(|| panic!("no --session in the agent's arguments {args:?}"));
    // /proc truncates a command's name to 15 bytes.
    let gateway = study.child_pid("affectrl-gatewa");
    kill(gateway, libc::SIGTERM);
    let (ok, stderr) = study.finish(Duration::from_secs(30));
    assert!(!ok, "the study went on without its gateway: {stderr}");
    let line = stderr
        .lines()
        .find(|l| l.contains("the web gateway"))
        .unwrap_or_else(|| panic!("no line naming the gateway: {stderr}"));
    assert!(
        line.contains(&format!("pid {gateway}")) && line.contains("--resume"),
        "{line}"
    );
    assert!(
        !Path::new(&format!("/proc/{gateway}")).exists(),
        "the gateway (pid {gateway}) still runs after SIGTERM"
    );
    assert!(
        rows(&res) < 200,
        "the run ended before the SIGTERM: {stderr}"
    );
    common::assert_clean(&session);
    println!("the gateway sent SIGTERM: {line}");
    let _ = std::fs::remove_dir_all(&dir);
}
