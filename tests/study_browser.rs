//! `affectrl study` in a real browser: Debian's headless Chromium driven over WebDriver
//! (`chromedriver`, installed by scripts/test.sh), the camera a video made in the test
//! from frames shipped in the venv's packages (a smiling face, then a fearful one,
//! alternating every two seconds), the real classifier, the real process trio and
//! gateway. One study of one short run of setting a is walked through as a participant
//! and an experimenter would: the pages refuse a wrong token; consent and calibration
//! pass; the robot is drawn where the world published it (a pixel test, twice, while
//! paused); the experimenter page shows the preview and the expression read; pause
//! stops the steps and resume goes on; a reload reconnects to the current state; the
//! folder's trials equal a replay of its recording. A second study of two runs, in
//! three sittings, holds for a missing face (the video then shows an empty frame for
//! a while) and for a closed participant tab, rests in a break, is aborted from the
//! experimenter page, loses its gateway, and is resumed to its end. A third study's
//! world process, then its agent process, is SIGKILLed: both pages follow the
//! restarted pair (the same session, the robot drawn where the new world published it,
//! the trials going on) to the end.
//!
//! With `AFFECTRL_STUDY_SCREENSHOTS=DIR` the test also saves both pages as PNG there
//! (the screenshots of docs/study.md).

mod common;
use affectrl::bench::webdriver;
use affectrl_ipc::{self as ipc, Session};
use common::{affectrl, ensure_children, replay_study_run, trials_without_wall, ROOT};
use serde_json::{json, Value};
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

// ----- the browser: the library's WebDriver client, failing the test on an error ------

/// Headless Chromium over WebDriver (`affectrl::bench::webdriver`): chromedriver in a
/// process group of its own, killed with every browser process when this drops (also
/// when a test panics).
struct Driver(webdriver::Driver);

fn ok<T>(r: Result<T, webdriver::WebDriverError>) -> T {
    r.unwrap_or_else(|e| panic!("{e}"))
}

impl Driver {
    fn start() -> Driver {
        Driver(ok(webdriver::Driver::start()))
    }
    fn goto(&self, url: &str) {
        ok(self.0.goto(url))
    }
    fn js(&self, script: &str) -> Value {
        ok(self.0.js(script))
    }
    fn new_window(&self) -> String {
        ok(self.0.new_window())
    }
    fn window(&self) -> String {
        ok(self.0.window())
    }
    fn switch(&self, handle: &str) {
        ok(self.0.switch(handle))
    }
    /// Close the current window (switch to another one after).
    fn close(&self) {
        ok(self.0.close())
    }
    fn refresh(&self) {
        ok(self.0.refresh())
    }
    fn screenshot(&self, path: &Path) {
        ok(self.0.screenshot(path))
    }
    /// Wait until `script` returns true.
    fn wait(&self, what: &str, timeout: Duration, script: &str) {
        ok(self.0.wait(what, timeout, script))
    }
}

// ----- the study -------------------------------------------------------------------

fn venv_python() -> PathBuf {
    let venv = std::env::var_os("AFFECTRL_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(ROOT).join(".venv"));
    let py = venv.join("bin/python");
    assert!(
        py.exists(),
        "no venv at {}: run `bash scripts/setup-python.sh`",
        venv.display()
    );
    py
}

/// A running `affectrl study` in a process group of its own. Dropped (the test ended
/// or panicked), the whole group goes: SIGTERM (the study and its children shut down
/// cleanly), SIGKILL after 10 s; a group already ended is swept with SIGKILL (a child
/// left behind by a study that failed).
struct Study {
    child: Child,
    participant: String,
    experimenter: String,
    stderr: Arc<Mutex<String>>,
}

fn kill_group(leader: u32, signal: i32) {
    // SAFETY: kill(2) on the process group the test created for the study.
    unsafe { libc::kill(-(leader as i32), signal) };
}

impl Drop for Study {
    fn drop(&mut self) {
        let pid = self.child.id();
        if self.child.try_wait().ok().flatten().is_none() {
            kill_group(pid, libc::SIGTERM);
            let t = Instant::now();
            while t.elapsed() < Duration::from_secs(10) {
                if self.child.try_wait().ok().flatten().is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        kill_group(pid, libc::SIGKILL);
        let _ = self.child.wait();
    }
}

fn start_study(dir: &Path, resume: bool) -> Study {
    let mut child = Command::new(affectrl())
        .args(["study"])
        .args(resume.then_some("--resume"))
        .arg(dir.join("study.toml"))
        .env(
            "AFFECTRL_VENV",
            venv_python().parent().unwrap().parent().unwrap(),
        )
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .unwrap();
    let stderr = Arc::new(Mutex::new(String::new()));
    let (err, sink) = (child.stderr.take().unwrap(), stderr.clone());
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            // A test that failed while printing this poisoned it: read on.
            let mut s = sink.lock().unwrap_or_else(|p| p.into_inner());
            s.push_str(&line);
            s.push('\n');
        }
    });
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let (mut participant, mut experimenter) = (String::new(), String::new());
    for line in lines.by_ref() {
        let line = line.unwrap();
        if let Some(u) = line.strip_prefix("Participant page:") {
            participant = u.trim().to_string();
        }
        if let Some(u) = line.strip_prefix("Experimenter page:") {
            experimenter = u.trim().to_string();
            break;
        }
    }
    // The rest (the summary and the pages' latencies) to the test's output.
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            println!("study: {line}");
        }
    });
    assert!(
        participant.contains("?t="),
        "no participant URL; stderr: {}",
        stderr.lock().unwrap()
    );
    Study {
        child,
        participant,
        experimenter,
        stderr,
    }
}

/// The newest pose agent 0's world published (the test's own subscriber to `watch`).
struct Watch {
    sub: ipc::Subscriber<affectrl_shared::messages::ViewMsg>,
    _service: ipc::PubSub<affectrl_shared::messages::ViewMsg>,
    /// The gateway's preview paces for the affect process, and every one seen (ms).
    pace: ipc::Subscriber<affectrl_shared::study_messages::PreviewPaceMsg>,
    _pace_service: ipc::PubSub<affectrl_shared::study_messages::PreviewPaceMsg>,
    paces: Vec<u32>,
    _node: ipc::IoxNode,
    newest: Option<affectrl_shared::messages::ViewMsg>,
}

impl Watch {
    fn join(id: &str) -> Watch {
        let session = Session::new(id).unwrap();
        let node = session.node("testwatch").unwrap();
        let service = node
            .service_builder(&session.watch_name(0).unwrap())
            .publish_subscribe::<affectrl_shared::messages::ViewMsg>()
            .open()
            .unwrap();
        let sub = service
            .subscriber_builder()
            .buffer_size(64)
            .create()
            .unwrap();
        let pace_service = ipc::preview_pace_service(&node, &session).unwrap();
        let pace = pace_service.subscriber_builder().create().unwrap();
        Watch {
            sub,
            _service: service,
            pace,
            _pace_service: pace_service,
            paces: Vec::new(),
            _node: node,
            newest: None,
        }
    }
    fn drain(&mut self) -> Option<affectrl_shared::messages::ViewMsg> {
        while let Some(s) = self.sub.receive().unwrap() {
            self.newest = Some(*s);
        }
        while let Some(p) = self.pace.receive().unwrap() {
            self.paces.push(p.every_ms);
        }
        self.newest
    }
}

fn session_of(stderr: &str) -> Option<String> {
    stderr.lines().find_map(|l| {
        l.strip_prefix("affectrl: session ")?
            .split(':')
            .next()
            .map(str::to_string)
    })
}

/// The canvas pixel `back` robot radii behind the world's pose `(x, y)` (against the
/// heading, away from the heading line), as the page maps the world.
fn pixel_at(d: &Driver, x: f32, y: f32, heading: u8, back: f32) -> Vec<u64> {
    let p = d.js(&format!(
        "const w = window.studyWorld, c = document.getElementById('world');
         const px = Math.floor(Math.min(c.width / w.rows[0].length, c.height / w.rows.length));
         const s = px / w.cell_size, r = Math.max(4, w.body_radius * s), a = {heading} * Math.PI / 8;
         const cx = {x} * s - Math.cos(a) * r * {back}, cy = {y} * s + Math.sin(a) * r * {back};
         const p = c.getContext('2d').getImageData(Math.round(cx), Math.round(cy), 1, 1).data;
         return [p[0], p[1], p[2]];"
    ));
    p.as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect()
}

fn robot_red(rgb: &[u64]) -> bool {
    rgb[0] > 150 && rgb[1] < 80 && rgb[2] < 80
}

/// The tests of this file one at a time (each drives a browser and a study).
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A study folder: the video (`empty_s` seconds without a face after each fearful
/// face), a short experiment (`trials` trials of at most 600 steps, feedback counting
/// in the trials of `period`) and a study file of `runs` runs of setting a, paced
/// social steps of `social_step_s`, the `[breaks]` table `breaks` and the `[faults]`
/// table `faults`.
#[allow(clippy::too_many_arguments)]
fn study_folder(
    name: &str,
    trials: u32,
    period: (u32, u32),
    runs: u32,
    social_step_s: f64,
    breaks: &str,
    faults: &str,
    empty_s: u32,
) -> PathBuf {
    ensure_children();
    let dir = std::env::temp_dir().join(format!("affectrl-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    affectrl::study::rehearsal::make_faces_video_with_empty(&dir.join("faces.mp4"), 240, empty_s)
        .unwrap();
    let config = Command::new(affectrl())
        .args(["config", "--trials", &trials.to_string()])
        .output()
        .unwrap();
    let mut text = String::from_utf8(config.stdout).unwrap();
    text = text.replacen("max_steps = 10000", "max_steps = 600", 1);
    let a = text.find("[social.a]").unwrap();
    let (head, tail) = text.split_at(a);
    let tail = tail
        .replacen("first = 20", &format!("first = {}", period.0), 1)
        .replacen("last = 30", &format!("last = {}", period.1), 1);
    std::fs::write(dir.join("exp.toml"), format!("{head}{tail}")).unwrap();
    std::fs::write(
        dir.join("study.toml"),
        format!(
            "participant = \"T1\"\nsettings = [\"a\"]\nruns_per_setting = {runs}\naffect = \"video:faces.mp4\"\n\
             social_step_s = {social_step_s}\nconfig = \"exp.toml\"\nout = \"res\"\n[breaks]\n{breaks}\n\
             [faults]\n{faults}\n"
        ),
    )
    .unwrap();
    dir
}

fn shown(id: &str) -> String {
    format!("return !document.getElementById('{id}').classList.contains('hidden')")
}

/// The participant page from its link through the calibration to the task (the
/// consent and the instructions only when `consent`).
fn walk_to_the_task(d: &Driver, url: &str, consent: bool, shots: Option<&Path>) {
    d.goto(url);
    if consent {
        d.wait(
            "the consent page",
            Duration::from_secs(20),
            &shown("consent"),
        );
        if let Some(s) = shots {
            d.screenshot(&s.join("participant-consent.png"));
        }
        d.js("document.getElementById('consent-yes').click()");
        d.wait(
            "the instructions",
            Duration::from_secs(10),
            &shown("instructions"),
        );
        d.js("document.getElementById('instructions-done').click()");
    }
    d.wait(
        "the calibration",
        Duration::from_secs(20),
        &shown("calibration"),
    );
    if let Some(s) = shots {
        d.wait(
            "the camera's view on the calibration page",
            Duration::from_secs(20),
            &format!(
                "return window.selfViewsShown > 0 || {}",
                shown("task").trim_start_matches("return ")
            ),
        );
        d.screenshot(&s.join("participant-calibration.png"));
    }
    d.wait(
        "the smile and the fearful face to be read",
        Duration::from_secs(40),
        &shown("task"),
    );
    // The participant saw the camera's annotated frames while calibrating.
    assert_eq!(
        d.js("const i = document.getElementById('self-view'); return window.selfViewsShown > 0 && i.complete && i.naturalWidth === 320"),
        json!(true),
        "the calibration showed no camera self-view (frames shown: {})",
        d.js("return window.selfViewsShown")
    );
    // And what a reading must reach: the gateway's least intensity, marked on the bar
    // (the calibration's elements keep what they showed last).
    assert_eq!(
        d.js("return [document.getElementById('calib-mark').style.left, document.getElementById('calib-hint').textContent]"),
        json!(["50%", "Your fearful face counts once the camera reads fear at 0.50 or more (the line on the bar)."]),
        "the calibration's mark and hint"
    );
}

/// The participant's banner and the calibration's meter, from the page's own functions
/// given states as the gateway sends them.
fn check_banner_and_meter(d: &Driver) {
    // A snapshot's hold, step and seconds to the feedback (of trial 10).
    let banner = |hold: &str, step: &str, s: &str| {
        d.js(&format!(
            r#"return participantBanner({{"hold": "{hold}", "step": {step}, "next_feedback": {{"trial": 10, "steps": 900, "s": {s}}}}})"#
        ))
    };
    let exploring = r#"{"social_on": false, "in_social": false}"#;
    assert_eq!(
        banner("release", exploring, "2.4"),
        json!([
            "ready",
            "Get ready: your feedback counts from trial 10, in 3 s"
        ])
    );
    assert_eq!(
        banner("release", "null", "0.2"),
        json!([
            "ready",
            "Get ready: your feedback counts from trial 10, in 1 s"
        ]),
        "before the first step too, and never 'in 0 s'"
    );
    for far in ["12.0", "5.5", "null"] {
        assert_eq!(
            banner("release", exploring, far),
            json!(["explore", "The robot is exploring"]),
            "the feedback {far} s ahead"
        );
    }
    assert_eq!(
        banner("pause", exploring, "2"),
        json!(["held", "Paused by the experimenter"]),
        "a hold wins over getting ready"
    );
    assert_eq!(
        banner(
            "release",
            r#"{"social_on": true, "in_social": true}"#,
            "null"
        ),
        json!([
            "watch",
            "Watch now: show the robot how you feel about what it does"
        ])
    );
    let meter = |phase: &str, reading: &str| {
        d.js(&format!(
            "const m = calibrationMeter('{phase}', {{\"min\": 0.5, \"reading\": {reading}}}); return [m.asked, m.value]"
        ))
    };
    assert_eq!(
        meter("calibrate_smile", r#"{"name": "happy", "value": 0.3}"#),
        json!(["happy", 0.3])
    );
    assert_eq!(
        meter("calibrate_smile", r#"{"name": "neutral", "value": 0.8}"#),
        json!(["happy", 0]),
        "another expression fills nothing"
    );
    assert_eq!(
        meter("calibrate_fear", r#"{"name": "fear", "value": 0.7}"#),
        json!(["fear", 0.7])
    );
    assert_eq!(
        meter("calibrate_fear", "null"),
        json!(["fear", 0]),
        "no face yet"
    );
}

/// Steps of the trials before trial `first` in run `run` of a folder's trials.csv.
fn steps_before(res: &Path, run: u32, first: u32) -> Vec<u64> {
    let text = std::fs::read_to_string(res.join("trials.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (c_run, c_trial, c_steps) = (col("run"), col("trial"), col("steps"));
    let mut steps: Vec<(u32, u64)> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[c_run] == run.to_string())
        .map(|f| (f[c_trial].parse().unwrap(), f[c_steps].parse().unwrap()))
        .filter(|(t, _)| *t < first)
        .collect();
    steps.sort();
    assert_eq!(steps.len() as u32, first - 1, "{text}");
    steps.into_iter().map(|(_, s)| s).collect()
}

/// Wait for the study to end; its exit status and its stderr.
fn wait_end(study: &mut Study, within: Duration) -> (std::process::ExitStatus, String) {
    let t = Instant::now();
    let status = loop {
        if let Some(s) = study.child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t.elapsed() < within,
            "the study did not end; stderr: {}",
            study.stderr.lock().unwrap()
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    // The stderr reader drains what is left.
    std::thread::sleep(Duration::from_millis(200));
    let stderr = study.stderr.lock().unwrap().clone();
    (status, stderr)
}

#[test]
fn a_participant_and_an_experimenter_walk_through_a_study_in_chromium() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = study_folder(
        "study-browser",
        20,
        (10, 19),
        1,
        0.02,
        "every_minutes = 0",
        "wait_for_face = false",
        0,
    );
    let mut study = start_study(&dir, false);
    let shots = std::env::var_os("AFFECTRL_STUDY_SCREENSHOTS").map(PathBuf::from);
    let d = Driver::start();

    // A wrong token is refused.
    let (base, _) = study.participant.split_once("?t=").unwrap();
    d.goto(&format!("{base}?t=0123456789abcdef0123456789abcdef"));
    assert_eq!(
        d.js("return document.body.innerText.trim()"),
        json!("wrong or missing token")
    );

    let participant_window = d.window();

    // The experimenter page, open from the start: a preview drawn and the expression
    // read (the camera is read from the calibration on).
    let experimenter_window = d.new_window();
    d.switch(&experimenter_window);
    d.goto(&study.experimenter);
    d.wait(
        "a preview image",
        Duration::from_secs(30),
        // Drawn on the preview's canvas: opaque, and a picture (its red channel spans
        // more than a flat fill would).
        "const c = document.getElementById('preview'); if (!(window.previewsShown > 0)) return false; \
         const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let lo = 255, hi = 0; \
         for (let i = 0; i < d.length; i += 4) { lo = Math.min(lo, d[i]); hi = Math.max(hi, d[i]); } \
         return d[3] === 255 && hi - lo > 40",
    );
    d.wait(
        "the expression read",
        Duration::from_secs(10),
        "return /face: (happy|fear) [01]\\.\\d\\d/.test(document.getElementById('face').textContent)",
    );

    // The test's own view of the world's steps (the session is up: the preview came).
    let id = {
        let t = Instant::now();
        loop {
            if let Some(id) = session_of(&study.stderr.lock().unwrap()) {
                break id;
            }
            assert!(t.elapsed() < Duration::from_secs(10));
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    let mut watch = Watch::join(&id);

    // Paused before the task: the run starts held, before its first step.
    d.js("document.getElementById('pause').click()");

    // Consent, instructions, calibration.
    d.switch(&participant_window);
    walk_to_the_task(&d, &study.participant, true, shots.as_deref());
    check_banner_and_meter(&d);

    // Before the first step the page tells from the plan how far the feedback is (the
    // steps of the trials before it; their time once the robot stepped).
    d.wait(
        "the time to the feedback before the first step",
        Duration::from_secs(10),
        "const s = window.studyState; return !!(s && s.joined && !s.step && s.next_feedback) && / · your feedback counts from trial 10$/.test(document.getElementById('task-status').textContent)",
    );
    let first_steps = d.js("return window.studyState.next_feedback.steps");
    // What the page said at a held step before the feedback: (trial, step, steps left
    // as the gateway counted them).
    let mut ahead: Option<(u32, u32, u64)> = None;

    // Paused (the run started with the task): the steps stop; resume: they go on.
    for moment in 0..2 {
        d.switch(&experimenter_window);
        d.js("document.getElementById('pause').click()");
        d.wait(
            "the pause",
            Duration::from_secs(5),
            "return document.getElementById('hold').textContent === 'pause'",
        );
        std::thread::sleep(Duration::from_millis(500));
        if watch.drain().is_none() {
            // Paused before a first step reached the test: let one through.
            d.js("document.getElementById('resume').click()");
            let t = Instant::now();
            while watch.drain().is_none() {
                assert!(
                    t.elapsed() < Duration::from_secs(20),
                    "no step within 20 s of resume (the run started paused)"
                );
                std::thread::sleep(Duration::from_millis(5));
            }
            d.js("document.getElementById('pause').click()");
            std::thread::sleep(Duration::from_millis(500));
        }
        let held = watch.drain().unwrap();
        std::thread::sleep(Duration::from_millis(700));
        let still = watch.drain().unwrap();
        assert_eq!(
            held.view.seq, still.view.seq,
            "a step was taken while paused"
        );
        if moment == 1 {
            if let Some(s) = &shots {
                d.screenshot(&s.join("experimenter.png"));
            }
        }
        // The robot on the participant's canvas where the world says.
        d.switch(&participant_window);
        d.wait(
            "the page to draw the held step",
            Duration::from_secs(5),
            &format!("return window.studyState && window.studyState.step && window.studyState.step.seq === {}", still.view.seq),
        );
        std::thread::sleep(Duration::from_millis(300));
        if still.view.trial < 10 {
            // Still exploring before the feedback: the steps left and their time at the
            // pace measured, on the page.
            let f = d.js("return window.studyState.next_feedback");
            let text = d.js("return document.getElementById('task-status').textContent");
            let secs = f["s"]
                .as_f64()
                .unwrap_or_else(|| panic!("no time to the feedback at a step: {f}"));
            let said = if secs < 1.0 {
                "in less than a second".to_string()
            } else {
                "in about".to_string()
            };
            assert!(
                text.as_str()
                    .unwrap()
                    .contains(&format!("your feedback counts from trial 10, {said}")),
                "the page says {text} (the gateway: {f})"
            );
            ahead = Some((
                still.view.trial,
                still.view.step,
                f["steps"].as_u64().unwrap(),
            ));
        }
        let (x, y, heading) = (
            still.view.after.x,
            still.view.after.y,
            still.view.after.heading,
        );
        let rgb = pixel_at(&d, x, y, heading, 0.5);
        assert!(
            robot_red(&rgb),
            "moment {moment}: the canvas half a radius behind the published pose ({x}, {y}) is {rgb:?}, not the robot's red"
        );
        // And the disc is there only: three radii behind, the maze.
        let off = pixel_at(&d, x, y, heading, 3.0);
        assert!(
            !robot_red(&off),
            "moment {moment}: the canvas three radii behind the pose ({x}, {y}) is the robot's red too"
        );
        if moment == 1 {
            if let Some(s) = &shots {
                d.screenshot(&s.join("participant-task.png"));
            }
        }
        d.switch(&experimenter_window);
        d.js("document.getElementById('resume').click()");
        let t = Instant::now();
        loop {
            if watch.drain().is_some_and(|v| v.view.seq > still.view.seq) {
                break;
            }
            assert!(
                t.elapsed() < Duration::from_secs(10),
                "no step after resume"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(400));
    }
    watch.drain();
    // The gateway asked the affect process for a preview a second while the robot
    // explored, and for every frame again when it was held (each moment above pauses
    // it after it explored or stepped).
    let paces = std::mem::take(&mut watch.paces);
    let throttled = paces.iter().position(|&p| p == 1000);
    assert!(
        throttled.is_some_and(|i| paces[i..].contains(&0))
            && paces.iter().all(|&p| p == 0 || p == 1000),
        "the preview paces seen: {paces:?}"
    );
    drop(watch);

    // Held again: a second participant page shows the same state, both are counted;
    // a reload reconnects and shows the current state (the task, not the consent).
    d.switch(&experimenter_window);
    d.js("document.getElementById('pause').click()");
    d.wait(
        "the pause",
        Duration::from_secs(5),
        "return document.getElementById('hold').textContent === 'pause'",
    );
    let second = d.new_window();
    d.switch(&second);
    d.goto(&study.participant);
    d.wait(
        "the task on a second page",
        Duration::from_secs(10),
        &shown("task"),
    );
    d.switch(&experimenter_window);
    d.wait(
        "two participant pages counted",
        Duration::from_secs(5),
        "return document.getElementById('participants').textContent === '2'",
    );
    // The participant's time passed the plan (the pauses count, the plan's paced steps
    // are short): the experimenter page says by how much.
    d.wait(
        "the time over the plan",
        Duration::from_secs(60),
        "return window.studyState.used_s > window.studyState.planned_s + 1",
    );
    let over = d.js(
        "const s = window.studyState; return [document.getElementById('left').textContent, document.getElementById('left-what').textContent, s.used_s - s.planned_s]",
    );
    let text = over[0].as_str().unwrap();
    let (m, sec) = text
        .strip_prefix("over plan by ")
        .and_then(|t| t.split_once(':'))
        .unwrap_or_else(|| panic!("the experimenter page says {over}, not \"over plan by M:SS\""));
    let shown_s = m.parse::<f64>().unwrap() * 60.0 + sec.parse::<f64>().unwrap();
    assert!(
        sec.len() == 2
            && over[1] == json!("")
            && (shown_s - over[2].as_f64().unwrap()).abs() <= 1.5,
        "the experimenter page says {over}"
    );
    d.switch(&participant_window);
    assert_eq!(
        d.js("return document.getElementById('left').textContent"),
        json!("a little more than planned"),
        "the participant page's time left past the plan"
    );
    d.switch(&experimenter_window);
    d.switch(&second);
    d.close();
    d.switch(&experimenter_window);
    d.wait(
        "one participant page counted",
        Duration::from_secs(5),
        "return document.getElementById('participants').textContent === '1'",
    );
    d.switch(&participant_window);
    d.js("document.getElementById('world').dataset.before = 'reload'");
    d.refresh();
    d.wait(
        "the task after a reload",
        Duration::from_secs(10),
        "return !document.getElementById('world').dataset.before && !document.getElementById('task').classList.contains('hidden') && !!window.studyWorld",
    );
    d.switch(&experimenter_window);
    d.js("document.getElementById('resume').click()");

    // The run ends; the record is whole.
    let (status, stderr) = wait_end(&mut study, Duration::from_secs(120));
    assert!(status.success(), "the study failed: {stderr}");
    // The affect process published previews and says how many frames went without one
    // (while the robot explored: the paces the gateway sent are checked above; that the
    // affect process follows them is affect-proc's `preview` tests. This walk-through's
    // stretches of exploring are short, a few frames without a preview in all, so
    // their count is printed, not asserted).
    let (published, skipped) = stderr
        .lines()
        .find_map(|l| {
            let rest = l.strip_prefix("affect-proc: preview: ")?;
            let (published, rest) = rest.split_once(" frames published, ")?;
            let (skipped, _) = rest.split_once(" without a preview")?;
            Some((published.parse::<u64>().ok()?, skipped.parse::<u64>().ok()?))
        })
        .unwrap_or_else(|| panic!("no preview line from the affect process: {stderr}"));
    println!("affect process: {published} previews published, {skipped} frames without one");
    assert!(published > 0, "{published} published, {skipped} skipped");
    let res = dir.join("res");
    // The steps to the feedback the pages were told are the steps the run played.
    let pre = steps_before(&res, 0, 10);
    assert_eq!(
        first_steps,
        json!(pre.iter().sum::<u64>()),
        "before the first step (trials 1-9 played {pre:?})"
    );
    match ahead {
        Some((trial, step, left)) => {
            let played: u64 = pre[..trial as usize - 1].iter().sum::<u64>() + u64::from(step);
            assert_eq!(
                left,
                pre.iter().sum::<u64>() - played,
                "at trial {trial} step {step} (trials 1-9 played {pre:?})"
            );
        }
        None => println!("(no held step before the feedback: its time on the page not seen)"),
    }
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(res.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["study"]["participant"], json!("T1"));
    assert!(
        meta["study"]["consent"].is_string(),
        "no consent time: {meta}"
    );
    let events: Vec<String> = meta["study"]["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["event"].as_str().unwrap().to_string())
        .collect();
    for e in [
        "consent",
        "calibrated",
        "pause",
        "resume",
        "run_done",
        "finished",
    ] {
        assert!(events.iter().any(|x| x == e), "no {e} event in {events:?}");
    }
    assert!(
        res.join("summary.md").exists()
            || std::fs::read_dir(&res).unwrap().any(|f| f
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "png"))
    );

    // The folder's trials are what a replay of its recording gives.
    let replay = dir.join("replay");
    replay_study_run(&res, &replay);
    assert_eq!(trials_without_wall(&replay), trials_without_wall(&res));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pid of `parent`'s child process named `name` (as /proc shows it, at most 15
/// characters).
fn child_named(parent: u32, name: &str) -> Option<u32> {
    let children =
        std::fs::read_to_string(format!("/proc/{parent}/task/{parent}/children")).ok()?;
    children
        .split_whitespace()
        .filter_map(|p| p.parse::<u32>().ok())
        .find(|p| {
            std::fs::read_to_string(format!("/proc/{p}/comm"))
                .is_ok_and(|c| name.starts_with(c.trim()))
        })
}

/// Every session id the study's stderr named, in order.
fn sessions_of(stderr: &str) -> Vec<String> {
    stderr
        .lines()
        .filter_map(|l| {
            l.strip_prefix("affectrl: session ")?
                .split(':')
                .next()
                .map(str::to_string)
        })
        .collect()
}

/// The newest session the study named (waits for a new one after `after`).
fn newest_session(study: &Study, after: Option<&str>) -> String {
    let t = Instant::now();
    loop {
        let all = sessions_of(&study.stderr.lock().unwrap());
        if let Some(id) = all.last().filter(|id| Some(id.as_str()) != after) {
            return id.clone();
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no new session named after {after:?}: {}",
            study.stderr.lock().unwrap()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn event_names(res: &Path) -> Vec<(String, Value)> {
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(res.join("meta.json")).unwrap()).unwrap();
    meta["study"]["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e["event"].as_str().unwrap().to_string(), e.clone()))
        .collect()
}

#[test]
fn a_study_waits_for_its_participant_and_a_face_rests_stops_when_aborted_or_its_gateway_dies_and_resume_goes_on(
) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // Two runs, a break of 3 s after each; in the first sitting the camera sees no face
    // for 6 s after each fearful face, and the session waits for a face after 1 s
    // without one.
    let dir = study_folder(
        "study-faults",
        12,
        (2, 11),
        2,
        0.02,
        "every_minutes = 0\nafter_each_run = true\nminutes = 0.05",
        "wait_for_face = true\nno_face_warning_s = 1",
        6,
    );
    let mut study = start_study(&dir, false);
    let d = Driver::start();
    let participant_window = d.window();
    let experimenter_window = d.new_window();
    d.switch(&experimenter_window);
    d.goto(&study.experimenter);
    d.switch(&participant_window);
    walk_to_the_task(&d, &study.participant, true, None);
    let first = newest_session(&study, None);
    let mut watch = Watch::join(&first);

    // No face during the paced social steps: the session waits, both pages say so,
    // no step is taken; the face back, the steps go on.
    d.switch(&experimenter_window);
    let no_face_hold = "return document.getElementById('hold').textContent === 'no face'";
    let t = Instant::now();
    let held = loop {
        d.wait(
            "the hold for a missing face",
            Duration::from_secs(60),
            &format!("{no_face_hold} && /no face for/.test(document.getElementById('no-face-warn').textContent) && document.getElementById('face').textContent === 'no face'"),
        );
        std::thread::sleep(Duration::from_millis(300));
        let held = watch.drain().unwrap();
        std::thread::sleep(Duration::from_millis(700));
        let still = watch.drain().unwrap();
        // The same hold throughout (a face stretch of the video lasts 4 s).
        if d.js(no_face_hold) == json!(true) {
            assert_eq!(
                held.view.seq, still.view.seq,
                "steps went on while no face was seen"
            );
            assert!(held.view.social_on == 1, "{:?}", held.view);
            break held;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no hold for a missing face lasted a second"
        );
    };
    d.switch(&participant_window);
    d.wait(
        "the participant page to say it waits for the face",
        Duration::from_secs(30),
        "return document.getElementById('banner').textContent === 'Waiting: the camera cannot see your face'",
    );
    let t = Instant::now();
    while watch.drain().is_none_or(|v| v.view.seq <= held.view.seq) {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "no step once the face was back"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    drop(watch);

    // Run 1 ends: the break, on the participant page, before run 2 starts; the page
    // lets the participant continue once its 3 s are up.
    d.wait("the break", Duration::from_secs(120), &shown("break"));
    let text = d.js("return document.getElementById('break').innerText");
    let text = text.as_str().unwrap();
    assert!(
        text.contains("Time for a break") && text.contains("You can continue in"),
        "the break page says {text:?}"
    );
    // And how far the feedback is after it: run 2's steps before its period, at run
    // 1's pace.
    let next = d.js("return window.studyState.next_feedback");
    assert!(
        next["trial"] == json!(2) && next["s"].as_f64().is_some_and(|s| s > 0.0),
        "during the break the gateway tells {next}"
    );
    assert!(
        text.contains(
            "After the break the robot explores first: your feedback counts from trial 2, in "
        ),
        "the break page says {text:?}"
    );
    assert_eq!(
        d.js("return document.getElementById('continue').disabled && window.studyState.index === 1 && !window.studyState.step"),
        json!(true),
        "during the break: continue not yet allowed, run 2 not started"
    );
    let second = newest_session(&study, Some(&first));
    d.wait(
        "continue to be allowed",
        Duration::from_secs(10),
        "return !document.getElementById('continue').disabled",
    );
    d.js("document.getElementById('continue').click()");
    d.wait(
        "the task after the break",
        Duration::from_secs(10),
        &shown("task"),
    );
    d.wait(
        "a step of run 2",
        Duration::from_secs(20),
        "return !!(window.studyState && window.studyState.index === 1 && window.studyState.step)",
    );

    // Abort from the experimenter page: the study ends with a line saying so, the
    // finished run kept, nothing of the sessions left in shared memory.
    d.switch(&experimenter_window);
    d.js("window.confirm = () => true; document.getElementById('abort').click()");
    let (status, stderr) = wait_end(&mut study, Duration::from_secs(30));
    assert_eq!(status.code(), Some(2), "the aborted study's exit: {stderr}");
    assert!(
        stderr.contains("aborted from the experimenter page; the study stopped after 1 of 2 runs"),
        "{stderr}"
    );
    for id in [&first, &second] {
        common::assert_clean(id);
    }
    let res = dir.join("res");
    let run_rows = |run: u32| {
        std::fs::read_to_string(res.join("trials.csv"))
            .unwrap()
            .lines()
            .filter(|l| l.starts_with(&format!("a,{run},")))
            .count()
    };
    assert_eq!(run_rows(0), 12, "run 1's trials are kept");
    let events = event_names(&res);
    let has = |name: &str| events.iter().any(|(e, _)| e == name);
    for e in ["hold", "release", "break_start", "break_end", "abort"] {
        assert!(has(e), "no {e} event in {events:?}");
    }
    assert!(
        events
            .iter()
            .any(|(e, v)| e == "hold" && v["detail"]["why"] == json!("no face")),
        "no hold for no face: {events:?}"
    );
    assert!(
        events.iter().any(|(e, v)| e == "stopped"
            && v["detail"]["why"] == json!("aborted from the experimenter page")),
        "{events:?}"
    );
    // The held steps were waited for, not counted as missing.
    let text = std::fs::read_to_string(res.join("trials.csv")).unwrap();
    assert!(
        text.lines()
            .skip(1)
            .all(|l| l.split(',').nth(6) == Some("0")),
        "missing affect counted: {text}"
    );

    // --resume: no consent asked again, the calibration is; run 2 plays (the camera
    // sees the face throughout from now on), waits while the participant's tab is
    // closed, goes on when it reopens, until the gateway is killed: the study stops
    // with a line naming it, nothing of the session is left.
    affectrl::study::rehearsal::make_faces_video(&dir.join("faces.mp4"), 240).unwrap();
    let mut study = start_study(&dir, true);
    d.switch(&experimenter_window);
    d.goto(&study.experimenter);
    d.switch(&participant_window);
    walk_to_the_task(&d, &study.participant, false, None);
    d.wait(
        "a step of run 2 in the second sitting",
        Duration::from_secs(20),
        "return !!(window.studyState && window.studyState.index === 1 && window.studyState.step)",
    );
    let third = newest_session(&study, None);
    let mut watch = Watch::join(&third);
    // The participant's tab closes during the task: at the next paced social step the
    // session waits, and the experimenter page says why.
    d.close();
    d.switch(&experimenter_window);
    d.wait(
        "the hold for a missing participant page",
        Duration::from_secs(60),
        "return document.getElementById('hold').textContent === 'no participant' && document.getElementById('participants').textContent === '0'",
    );
    std::thread::sleep(Duration::from_millis(300));
    let held = watch.drain().expect("steps before the hold");
    assert!(
        held.view.social_on == 1,
        "held at a step outside the social period: {:?}",
        held.view
    );
    std::thread::sleep(Duration::from_millis(1000));
    let still = watch.drain().unwrap();
    assert_eq!(
        held.view.seq, still.view.seq,
        "steps went on without a participant page"
    );
    // The tab reopens: the task again, the steps go on (after a hold for a missing
    // face, if the camera sees none now).
    let participant_window = d.new_window();
    d.switch(&participant_window);
    d.goto(&study.participant);
    d.wait(
        "the task on the reopened page",
        Duration::from_secs(10),
        &shown("task"),
    );
    let t = Instant::now();
    while watch.drain().is_none_or(|v| v.view.seq <= still.view.seq) {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "no step after the page reopened"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    drop(watch);
    let gateway = child_named(study.child.id(), "affectrl-gateway").expect("the gateway process");
    // SAFETY: kill(2) on a pid of our own child's child, read just now.
    assert_eq!(unsafe { libc::kill(gateway as i32, libc::SIGKILL) }, 0);
    let (status, stderr) = wait_end(&mut study, Duration::from_secs(30));
    assert!(!status.success(), "the study went on without its gateway");
    let line = stderr
        .lines()
        .find(|l| l.contains("the web gateway"))
        .unwrap_or_else(|| panic!("no line naming the gateway: {stderr}"));
    assert!(
        line.contains(&format!("pid {gateway}"))
            && line.contains("the study stopped after 1 of 2 runs")
            && line.contains("--resume"),
        "{line}"
    );
    common::assert_clean(&third);
    assert_eq!(run_rows(0), 12, "run 1's trials are kept");

    // --resume again: run 2 is played to its end, run 1 not again.
    let mut study = start_study(&dir, true);
    walk_to_the_task(&d, &study.participant, false, None);
    let (status, stderr) = wait_end(&mut study, Duration::from_secs(180));
    assert!(status.success(), "the resumed study failed: {stderr}");
    assert!(
        !stderr.contains("run 1 of 2 done"),
        "run 1 was played again: {stderr}"
    );
    assert!(stderr.contains("run 2 of 2 done"), "{stderr}");
    assert_eq!((run_rows(0), run_rows(1)), (12, 12));
    assert_eq!(
        next["steps"],
        json!(steps_before(&res, 1, 2)[0]),
        "the steps before run 2's feedback told during the break"
    );
    let events = event_names(&res);
    let count = |name: &str| events.iter().filter(|(e, _)| e == name).count();
    assert_eq!(count("consent"), 1, "{events:?}");
    assert_eq!(count("calibrated"), 3, "{events:?}");
    assert_eq!(count("run_done"), 2, "{events:?}");
    assert_eq!(count("resumed"), 2, "{events:?}");
    assert!(
        events
            .iter()
            .any(|(e, v)| e == "hold" && v["detail"]["why"] == json!("no participant")),
        "no hold for no participant: {events:?}"
    );
    let text = std::fs::read_to_string(res.join("trials.csv")).unwrap();
    assert!(
        text.lines()
            .skip(1)
            .all(|l| l.split(',').nth(6) == Some("0")),
        "missing affect counted: {text}"
    );
    assert!(
        events
            .iter()
            .any(|(e, v)| e == "stopped" && v.to_string().contains("the web gateway")),
        "{events:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The world's published pose (the test's `watch`) is on the participant's canvas: the
/// study held (paused from the experimenter page) so the pose stays, the canvas red
/// half a radius behind it and not three radii behind. Returns the held step.
fn robot_on_canvas(
    d: &Driver,
    (participant_window, experimenter_window): (&str, &str),
    watch: &mut Watch,
    what: &str,
) -> affectrl_shared::messages::ViewMsg {
    d.switch(experimenter_window);
    d.js("document.getElementById('pause').click()");
    d.wait(
        "the pause",
        Duration::from_secs(10),
        "return document.getElementById('hold').textContent === 'pause'",
    );
    std::thread::sleep(Duration::from_millis(500));
    let held = watch.drain().expect("a step before the pause");
    std::thread::sleep(Duration::from_millis(700));
    let still = watch.drain().unwrap();
    assert_eq!(
        held.view.seq, still.view.seq,
        "{what}: a step was taken while paused"
    );
    d.switch(participant_window);
    d.wait(
        &format!("{what}: the page to draw the held step"),
        Duration::from_secs(10),
        &format!(
            "return !!(window.studyState && window.studyState.step && window.studyState.step.seq === {})",
            still.view.seq
        ),
    );
    std::thread::sleep(Duration::from_millis(300));
    let (x, y, heading) = (
        still.view.after.x,
        still.view.after.y,
        still.view.after.heading,
    );
    let rgb = pixel_at(d, x, y, heading, 0.5);
    assert!(
        robot_red(&rgb),
        "{what}: the canvas half a radius behind the published pose ({x}, {y}) is {rgb:?}, not the robot's red"
    );
    assert!(
        !robot_red(&pixel_at(d, x, y, heading, 3.0)),
        "{what}: the canvas three radii behind the pose ({x}, {y}) is the robot's red too"
    );
    d.switch(experimenter_window);
    d.js("document.getElementById('resume').click()");
    d.wait(
        "the resume",
        Duration::from_secs(10),
        "return document.getElementById('hold').textContent !== 'pause'",
    );
    still
}

/// trials.csv's rows without `missing_affect` and `wall_s` (a replay misses no judged
/// step).
fn trials_without_missing(out: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (missing, wall) = (col("missing_affect"), col("wall_s"));
    lines
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != missing && *i != wall)
                .map(|(_, v)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

#[test]
fn the_pages_follow_the_pair_restarted_after_its_world_then_its_agent_process_was_killed() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // One run of 14 trials, feedback in trials 2-13, a checkpoint every 3 trials.
    let k = 3;
    let trials = 14;
    let dir = study_folder(
        "study-browser-pair",
        trials,
        (2, trials - 1),
        1,
        0.02,
        "every_minutes = 0",
        "wait_for_face = false",
        0,
    );
    let exp = dir.join("exp.toml");
    let mut config = affectrl_shared::config::Config::from_file(&exp).unwrap();
    config.checkpoint.every_trials = k;
    std::fs::write(&exp, config.to_toml()).unwrap();
    let res = dir.join("res");
    let mut study = start_study(&dir, false);
    let d = Driver::start();
    let participant_window = d.window();
    let experimenter_window = d.new_window();
    d.switch(&experimenter_window);
    d.goto(&study.experimenter);
    d.switch(&participant_window);
    walk_to_the_task(&d, &study.participant, true, None);
    let id = newest_session(&study, None);
    let mut watch = Watch::join(&id);
    let windows = (participant_window.as_str(), experimenter_window.as_str());
    let t = Instant::now();
    while watch.drain().is_none() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "no step within 30 s of the task"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    robot_on_canvas(&d, windows, &mut watch, "before the kill");

    // The world is killed once a checkpoint is behind the rows (4 rows: the checkpoint
    // of trial 3), then the agent process of the restarted pair (8 rows).
    let mut seen = Vec::new();
    for (comm, name, at_rows) in [
        ("world-proc", "world-proc 0", k + 1),
        ("agent-proc", "agent-proc 0", 2 * k + 2),
    ] {
        let t = Instant::now();
        while common::rows(&res) < at_rows as usize {
            assert!(
                t.elapsed() < Duration::from_secs(180),
                "{} rows after 180 s: {}",
                common::rows(&res),
                study.stderr.lock().unwrap()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let pid = child_named(study.child.id(), comm).unwrap_or_else(|| panic!("no {comm}"));
        let before = watch.drain().expect("steps before the kill");
        let rows_at_kill = common::rows(&res);
        // SAFETY: kill(2) on a pid of our own child's child, read just now.
        assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0);
        let t = Instant::now();
        while !study.stderr.lock().unwrap().contains(&format!(
            "{name} (pid {pid}) was killed by signal 9 (SIGKILL); restarting its pair"
        )) {
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "no restart line for {name}: {}",
                study.stderr.lock().unwrap()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let killed_at = before.view.trial;

        // The restarted world counts its steps from 0 again (`View::seq` on `watch`),
        // from the trial after the run's last checkpoint: the test's own subscriber
        // sees its first steps (fewer than the dead pair had taken), in the same
        // session. Both pages show them, still connected: the robot drawn where the new
        // world published it.
        let t = Instant::now();
        let first = loop {
            if let Some(v) = watch.drain().filter(|v| v.view.seq < before.view.seq) {
                break v;
            }
            assert!(
                t.elapsed() < Duration::from_secs(60),
                "no step of the pair restarted after {name}'s kill within 60 s: {}",
                study.stderr.lock().unwrap()
            );
            std::thread::sleep(Duration::from_millis(5));
        };
        let first_trial = first.view.trial;
        // It goes on from the trial after a checkpoint (one every k trials), at most
        // one trial past the last step the watch saw of the dead pair: a kill just
        // after a trial's last step (and its checkpoint) restarts at the next trial,
        // one later inside a trial goes back to the trial after the last checkpoint.
        assert!(
            first_trial > 1 && (first_trial - 1) % k == 0 && first_trial <= killed_at + 1,
            "the restarted pair's first step seen {:?} (the dead one's last: {:?})",
            first.view,
            before.view
        );
        let after = robot_on_canvas(&d, windows, &mut watch, &format!("after {name}'s kill"));
        d.switch(&participant_window);
        assert_eq!(
            d.js("return document.getElementById('conn').textContent"),
            json!("connected")
        );
        assert_eq!(
            newest_session(&study, None),
            id,
            "the restart is in the same session"
        );
        // The trials go on, on both pages: the experimenter's shows the trial and step,
        // the participant's the trial.
        let next = after.view.trial + 1;
        d.switch(&experimenter_window);
        d.wait(
            &format!("the experimenter page to show trial {next} after {name}'s kill"),
            Duration::from_secs(120),
            &format!(
                "const s = window.studyState; return !!(s && s.step && s.step.trial >= {next}) && document.getElementById('trial').textContent === `${{s.step.trial}} of {trials}` && document.getElementById('step').textContent === String(s.step.step) && document.getElementById('conn').textContent === 'connected'"
            ),
        );
        d.switch(&participant_window);
        d.wait(
            &format!("the participant page to show trial {next} after {name}'s kill"),
            Duration::from_secs(30),
            &format!(
                "const s = window.studyState; return !!(s && s.step && s.step.trial >= {next}) && document.getElementById('task-status').textContent.includes(`trial ${{s.step.trial}} of {trials}`)"
            ),
        );
        robot_on_canvas(
            &d,
            windows,
            &mut watch,
            &format!("trials after {name}'s kill"),
        );
        seen.push(format!(
            "{name} killed at trial {killed_at} ({rows_at_kill} rows), the pages showed the restarted pair from trial {first_trial} on"
        ));
    }
    drop(watch);

    let (status, stderr) = wait_end(&mut study, Duration::from_secs(240));
    assert!(status.success(), "the study failed: {stderr}");
    assert_eq!(common::rows(&res), trials as usize, "{stderr}");
    let events = event_names(&res);
    let restarts: Vec<&Value> = events
        .iter()
        .filter(|(e, _)| e == "restarts")
        .map(|(_, v)| v)
        .collect();
    assert_eq!(restarts.len(), 1, "{events:?}");
    assert_eq!(restarts[0]["detail"]["pairs"], json!(2), "{events:?}");
    d.switch(&participant_window);
    d.wait("the end page", Duration::from_secs(20), &shown("end"));
    let replay = dir.join("replay");
    replay_study_run(&res, &replay);
    assert_eq!(
        trials_without_missing(&replay),
        trials_without_missing(&res)
    );
    println!(
        "pages through pair restarts: {}; the robot drawn where the new world published it",
        seen.join("; ")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
