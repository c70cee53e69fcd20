//! Running a participant's study: plan, start the gateway, then one session of the
//! process trio per run in the study file's order, each held until the participant is
//! ready (consented and calibrated, not on a break), each run's affect recorded
//! beside its trials. Finished runs are never redone: `--resume` goes on with the next.
//!
//! The gateway is a child process (`affectrl-gateway`, next to `affectrl`); its stdout
//! carries what the participant and the experimenter did, its stdin the session to
//! show. If it dies, the study stops with one line naming it.
//!
//! The trio's faults are survived as in `affectrl run` (`[supervise]`): a dead affect
//! process is restarted and goes on with the run's recording; a dead world or agent
//! process restarts its pair, which goes on from the run's last checkpoint
//! (`[checkpoint] every_trials`). A run that did not finish in an earlier sitting goes
//! on from its checkpoint too, its recording cut back to it (without a checkpoint it
//! starts again, and so does its recording). Each restart is in the study's record.

use crate::results::ResultsDir;
use crate::runs::launcher::{bin_dir, describe_status, launch_into, Ending, LaunchOptions};
use crate::runs::sweep::NoProgress;
use crate::study::budget::{self, Budget};
use crate::study::file::StudyFile;
use crate::study::record::StudyRecord;
use affectrl_shared::config::{Config, Setting};
use anyhow::{bail, Context};
use serde_json::json;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The gateway's binary, next to the trio's.
pub const GATEWAY_BIN: &str = "affectrl-gateway";
/// The folder of the per-run affect recordings in the results folder.
pub const AFFECT_DIR: &str = "affect";
/// How long a held session waits for the participant before it gives up.
const HOLD_LIMIT: Duration = Duration::from_secs(3600);

#[derive(Debug, Clone)]
pub struct StudyOptions {
    pub file: PathBuf,
    pub resume: bool,
    /// Listen elsewhere than 127.0.0.1 (any free port).
    pub listen: Option<String>,
    pub bin_dir: Option<PathBuf>,
}

/// What a study (or this sitting of it) did.
#[derive(Debug, Clone)]
pub struct StudyOutcome {
    pub out: PathBuf,
    pub runs_done: usize,
    pub runs_total: usize,
    /// Latencies the pages reported (ms).
    pub step_to_drawn_ms: Vec<f64>,
    pub frame_to_shown_ms: Vec<f64>,
    pub rejected: u64,
    pub steps: u64,
    pub wall_s: f64,
}

/// The recording of one run's affect.
pub fn affect_recording(out: &Path, setting: Setting, run: u32) -> PathBuf {
    out.join(AFFECT_DIR)
        .join(format!("{setting}-run{run:02}.jsonl"))
}

fn text_of(path: &Option<PathBuf>, builtin: &str) -> anyhow::Result<String> {
    match path {
        Some(p) => std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display())),
        None => Ok(builtin.to_string()),
    }
}

const CONSENT: &str = "You are invited to take part in a study on teaching a simulated robot \
with facial expressions. A camera reads your face while you watch the robot; the \
expressions it reads are stored with the robot's results. No image of your face is \
stored. You may pause or stop at any time without giving a reason.";

const INSTRUCTIONS: &str = "A small robot (the red disc) looks for food (green) in a maze. \
From time to time it enters the yellow cell. When the page says \"Watch now\", show the \
robot what you think of what it does: smile when it does well, make a fearful face when it \
does badly. The rest of the time the robot explores on its own and you can relax. There \
will be breaks.";

/// What the gateway reports at its end: step → drawn (ms), frame → preview shown (ms),
/// page messages rejected.
type PageReport = (Vec<f64>, Vec<f64>, u64);

struct Gateway {
    child: Child,
    stdin: Option<ChildStdin>,
    died: Arc<AtomicBool>,
    /// Set once the study ends the gateway itself (its end is then no failure).
    finishing: Arc<AtomicBool>,
    aborted: Arc<AtomicBool>,
    latency: Arc<Mutex<PageReport>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Gateway {
    fn send(&mut self, cmd: serde_json::Value) {
        if let Some(stdin) = self.stdin.as_mut() {
            let _ = writeln!(stdin, "{cmd}");
            let _ = stdin.flush();
        }
    }

    /// Close its stdin (it ends), wait for it and its last events.
    fn finish(mut self) -> PageReport {
        self.finishing.store(true, Ordering::SeqCst);
        self.stdin = None;
        for _ in 0..100 {
            if let Ok(Some(_)) = self.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        self.latency
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}

fn start_gateway(
    bins: &Path,
    plan_file: &Path,
    listen: &str,
    record: Arc<Mutex<StudyRecord>>,
    out: PathBuf,
) -> anyhow::Result<(Gateway, String, String)> {
    let bin = bins.join(GATEWAY_BIN);
    let mut child = Command::new(&bin)
        .args([
            "--plan",
            &plan_file.display().to_string(),
            "--listen",
            listen,
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {} (build it with `cargo build`)", bin.display()))?;
    let stdin = child.stdin.take();
    let mut lines = BufReader::new(child.stdout.take().context("the gateway's stdout")?).lines();
    let first = lines
        .next()
        .transpose()?
        .context("the gateway ended before it listened")?;
    let event: serde_json::Value =
        serde_json::from_str(&first).context("the gateway's first line")?;
    if event["event"] != "listening" {
        bail!("the gateway said {first} instead of where it listens");
    }
    let participant = event["participant"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    let experimenter = event["experimenter"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    let died = Arc::new(AtomicBool::new(false));
    let finishing = Arc::new(AtomicBool::new(false));
    let aborted = Arc::new(AtomicBool::new(false));
    let latency = Arc::new(Mutex::new((Vec::new(), Vec::new(), 0u64)));
    let (d, f, a, l) = (
        died.clone(),
        finishing.clone(),
        aborted.clone(),
        latency.clone(),
    );
    let reader = std::thread::Builder::new()
        .name("affectrl-study-gateway".into())
        .spawn(move || {
            for line in lines {
                let Ok(line) = line else { break };
                let Ok(e) = serde_json::from_str::<serde_json::Value>(&line) else {
                    continue;
                };
                let name = e["event"].as_str().unwrap_or("").to_string();
                let floats = |k: &str| -> Vec<f64> {
                    e[k].as_array()
                        .map(|v| v.iter().filter_map(|x| x.as_f64()).collect())
                        .unwrap_or_default()
                };
                match name.as_str() {
                    "latency" => {
                        let mut g = l.lock().unwrap_or_else(|p| p.into_inner());
                        g.0 = floats("step_to_drawn_ms");
                        g.1 = floats("frame_to_shown_ms");
                        continue;
                    }
                    "rejected" => {
                        l.lock().unwrap_or_else(|p| p.into_inner()).2 =
                            e["count"].as_u64().unwrap_or(0);
                        continue;
                    }
                    "abort" => {
                        a.store(true, Ordering::SeqCst);
                        affectrl_ipc::request_stop();
                    }
                    _ => {}
                }
                let mut r = record.lock().unwrap_or_else(|p| p.into_inner());
                if name == "consent" && r.consent.is_none() {
                    r.consent = Some(crate::results::now_rfc3339());
                }
                let mut detail = e.clone();
                if let Some(o) = detail.as_object_mut() {
                    o.remove("event");
                }
                let detail = if detail.as_object().is_some_and(|o| o.is_empty()) {
                    serde_json::Value::Null
                } else {
                    detail
                };
                r.push(&name, detail);
                let _ = r.save(&out);
                affectrl_ipc::say!("affectrl study: {name}");
            }
            // Its stdout closed: it ended (or is about to). Unless the study ended it,
            // the session that runs (or waits for the participant) stops now.
            d.store(true, Ordering::SeqCst);
            if !f.load(Ordering::SeqCst) {
                affectrl_ipc::request_stop();
            }
        })?;
    Ok((
        Gateway {
            child,
            stdin,
            died,
            finishing,
            aborted,
            latency,
            reader: Some(reader),
        },
        participant,
        experimenter,
    ))
}

/// Run (or resume) the study of `options.file`.
pub fn run_study(options: &StudyOptions) -> anyhow::Result<StudyOutcome> {
    let study = StudyFile::from_file(&options.file)?;
    let mut config = study.experiment_config()?;
    // The first run waits for consent and calibration; a later one for a break.
    config.ipc.connect_timeout_ms = HOLD_LIMIT.as_millis() as u64;
    let out = study.out.clone();
    let previous = StudyRecord::read(&out)?;
    if previous.is_some() && !options.resume {
        bail!(
            "{} holds a study already (study.json); `affectrl study --resume {}` goes on with its next run",
            out.display(),
            options.file.display()
        );
    }
    if options.resume && previous.is_none() {
        bail!(
            "--resume: {} holds no study (no study.json) to resume",
            out.display()
        );
    }
    if let Some(p) = &previous {
        if p.participant != study.participant {
            bail!(
                "{} is participant {}'s record, not {}'s",
                out.display(),
                p.participant,
                study.participant
            );
        }
    }
    let bins = bin_dir(options.bin_dir.as_deref())?;
    if !bins.join(GATEWAY_BIN).is_file() {
        bail!(
            "{GATEWAY_BIN} not found in {} (`cargo build` builds it)",
            bins.display()
        );
    }
    let mut results = ResultsDir::open(&out, &config, &study.settings)?;
    std::fs::create_dir_all(out.join(AFFECT_DIR))?;
    // A run that goes on from its checkpoint goes on with its recording: made with
    // another source or config, it is refused before anything starts.
    for (setting, run) in results.resume.keys() {
        let recording = affect_recording(&out, *setting, *run);
        let made_in = affect_proc::record::config_fingerprint(&session_config(&config, *setting));
        if let Err(e) = affect_proc::record::check_made_with(
            &recording,
            &config.affect.source.to_string(),
            Some(&made_in),
        ) {
            bail!(
                "{e} (this study's affect is {}); remove {} to play setting {setting} run {run} again from its first trial",
                config.affect.source,
                crate::results::checkpoints::path(&out, *setting, *run).display()
            );
        }
    }

    affectrl_ipc::say!(
        "affectrl study: planning participant {}'s time (the runs played with the oracle)…",
        study.participant
    );
    let plan: Budget = budget::plan(&study, &config)?;
    let done_runs: Vec<(Setting, u32)> = plan
        .runs
        .iter()
        .filter(|r| results.done.contains(&(r.setting, r.run)))
        .map(|r| (r.setting, r.run))
        .collect();
    let done_s: f64 = plan
        .runs
        .iter()
        .filter(|r| done_runs.contains(&(r.setting, r.run)))
        .map(|r| r.seconds)
        .sum();
    println!(
        "Participant {}: {} runs ({} done before)",
        study.participant,
        plan.runs.len(),
        done_runs.len()
    );
    print!("{}", plan.text());

    let mut record = previous.unwrap_or_else(|| StudyRecord {
        participant: study.participant.clone(),
        study_file: options.file.clone(),
        study_text: std::fs::read_to_string(&options.file).unwrap_or_default(),
        ..Default::default()
    });
    record.sittings += 1;
    record.push(
        if options.resume { "resumed" } else { "started" },
        json!({"runs_done": done_runs.len(), "planned_s": plan.total_s()}),
    );
    if !study.affect.is_live() {
        // `faces:DIR`: stills shown to the classifier, no camera.
        record.push(
            "no_calibration",
            json!({"why": format!("{}: a set of stills, no camera to calibrate", study.affect)}),
        );
    }
    record.save(&out)?;
    let consented = record.consent.is_some();
    let record = Arc::new(Mutex::new(record));

    let gateway_plan = affectrl_gateway_plan(&study, &plan, consented, done_s, done_runs.len())?;
    let plan_file = out.join("gateway-plan.json");
    std::fs::write(&plan_file, gateway_plan)?;
    let listen = options
        .listen
        .clone()
        .unwrap_or_else(|| "127.0.0.1:0".into());
    let (mut gateway, participant_url, experimenter_url) =
        start_gateway(&bins, &plan_file, &listen, record.clone(), out.clone())?;
    if options.listen.is_some() {
        affectrl_ipc::say!("affectrl study: WARNING: the pages listen on {listen}, not only on this machine (--listen): anyone who can reach it and has the link can watch; the token is the only protection");
    }
    println!("Participant page:  {participant_url}");
    println!("Experimenter page: {experimenter_url}");

    // The children: the agents follow the gateway's hold, the affect process publishes
    // its annotated frames. Set before any child is started.
    std::env::set_var(agent_proc::hold::STUDY_HOLD_ENV, "1");
    std::env::set_var(affect_proc::preview::PREVIEW_ENV, "320");
    // Every affect process of a run goes on with the run's recording (a restarted one,
    // one of a run resumed from its checkpoint), which this loop prepares.
    std::env::set_var(affect_proc::publish::RECORD_CONTINUE_ENV, "1");

    let mut runs_done = 0;
    let mut steps = 0u64;
    let started = std::time::Instant::now();
    let mut previous_break = false;
    let mut first_of_sitting = true;
    let mut failure: Option<String> = None;
    for (index, planned) in plan.runs.iter().enumerate() {
        let (setting, run) = (planned.setting, planned.run);
        if results.done.contains(&(setting, run)) {
            previous_break = planned.break_after;
            continue;
        }
        let recording = affect_recording(&out, setting, run);
        match results.resume.get(&(setting, run)) {
            // A run that goes on from its checkpoint: its recording up to that trial.
            Some(c) => {
                let dropped = affect_proc::record::cut(&recording, run, (c.trials_done + 1, 0))?;
                affectrl_ipc::say!(
                    "affectrl study: setting {setting} run {run} goes on after trial {} (its checkpoint); {} samples after it dropped from {}",
                    c.trials_done,
                    dropped,
                    recording.display()
                );
            }
            // A run without one is played again from its start: so is its recording.
            None => match std::fs::remove_file(&recording) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(e).with_context(|| format!("removing {}", recording.display()))
                }
                _ => {}
            },
        }
        std::env::set_var("AFFECTRL_AFFECT_RECORD", &recording);
        let id = affectrl_ipc::new_session_id();
        gateway.send(
            json!({"cmd": "session", "id": id, "setting": setting.to_string(), "run": run,
            "index": index, "break_before": previous_break && !first_of_sitting,
            "pre_trial_steps": planned.pre_trial_steps}),
        );
        first_of_sitting = false;
        previous_break = planned.break_after;
        let launch = LaunchOptions {
            config: session_config(&config, setting),
            out: out.clone(),
            agents: 1,
            pairs: 1,
            session: Some(id),
            bin_dir: Some(bins.clone()),
            hold_for_clients: 1,
            threads: 1,
            share: Vec::new(),
            shared_trials: 0,
        };
        let (ending, summary) = launch_into(&launch, &mut results, &[run], &mut NoProgress)?;
        steps += summary.steps;
        results.record_waits(&summary.waits);
        results.record_affect_restarts(summary.affect_restarts, summary.missing_affect);
        results.record_pair_restarts(summary.pair_restarts, summary.replayed);
        let mut r = record.lock().unwrap_or_else(|p| p.into_inner());
        if summary.affect_restarts + summary.pair_restarts > 0 {
            r.push(
                "restarts",
                json!({"setting": setting.to_string(), "run": run,
                "affect": summary.affect_restarts, "pairs": summary.pair_restarts,
                "missing_affect": summary.missing_affect, "replayed_trials": summary.replayed}),
            );
            r.save(&out)?;
            affectrl_ipc::say!(
                "affectrl study: setting {setting} run {run}: {} affect-process restarts ({} judged steps without affect), {} pair restarts ({} trials played again)",
                summary.affect_restarts,
                summary.missing_affect,
                summary.pair_restarts,
                summary.replayed
            );
        }
        match ending {
            Ending::Finished => {
                runs_done += 1;
                r.push(
                    "run_done",
                    json!({"setting": setting.to_string(), "run": run, "steps": summary.steps}),
                );
                r.save(&out)?;
                drop(r);
                gateway.send(json!({"cmd": "run_done", "index": index}));
                affectrl_ipc::say!(
                    "affectrl study: run {} of {} done (setting {setting}, run {run})",
                    index + 1,
                    plan.runs.len()
                );
            }
            Ending::Interrupted(sig) => {
                let why = if gateway.aborted.load(Ordering::SeqCst) {
                    "aborted from the experimenter page".to_string()
                } else if gateway.died.load(Ordering::SeqCst) {
                    let status = gateway
                        .child
                        .wait()
                        .map(describe_status)
                        .unwrap_or_else(|e| e.to_string());
                    format!(
                        "the web gateway ({GATEWAY_BIN}, pid {}) {status}",
                        gateway.child.id()
                    )
                } else {
                    format!("interrupted by signal {sig}")
                };
                r.push(
                    "stopped",
                    json!({"why": why, "setting": setting.to_string(), "run": run}),
                );
                r.save(&out)?;
                failure = Some(why);
                break;
            }
            Ending::Failed(line) => {
                r.push(
                    "failed",
                    json!({"why": line, "setting": setting.to_string(), "run": run}),
                );
                r.save(&out)?;
                failure = Some(line);
                break;
            }
        }
        if gateway.died.load(Ordering::SeqCst) {
            let status = gateway
                .child
                .wait()
                .map(describe_status)
                .unwrap_or_else(|e| e.to_string());
            failure = Some(format!(
                "the web gateway ({GATEWAY_BIN}, pid {}) {status}",
                gateway.child.id()
            ));
            break;
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    if failure.is_none() {
        gateway.send(json!({"cmd": "done"}));
        std::thread::sleep(Duration::from_millis(500));
    }
    let (drawn, shown, rejected) = gateway.finish();
    let total_done = results.done.len() + runs_done;
    if let Some(why) = failure {
        results.sync()?;
        bail!(
            "{why}; the study stopped after {total_done} of {} runs, which are in {}; `affectrl study --resume {}` goes on with the next run",
            plan.runs.len(),
            out.display(),
            options.file.display()
        );
    }
    // meta.json counts the faults of the whole study, every sitting: the restarts of
    // the study's record, the judged steps without affect of its rows.
    let (mut affect, mut pairs, mut replayed) = (0u32, 0u32, 0u64);
    {
        let r = record.lock().unwrap_or_else(|p| p.into_inner());
        for e in r.events.iter().filter(|e| e.event == "restarts") {
            let n = |k: &str| e.detail[k].as_u64().unwrap_or(0);
            affect += n("affect") as u32;
            pairs += n("pairs") as u32;
            replayed += n("replayed_trials");
        }
    }
    let missing = results.missing_affect_in_rows()?;
    results.set_fault_counts((affect, missing), (pairs, replayed));
    results.finish(steps, steps, wall_s)?;
    let report = crate::analysis::report::write_report(&out, &out)?;
    {
        let mut r = record.lock().unwrap_or_else(|p| p.into_inner());
        r.push("finished", json!({"files": report.files.len()}));
        r.save(&out)?;
    }
    Ok(StudyOutcome {
        out,
        runs_done,
        runs_total: plan.runs.len(),
        step_to_drawn_ms: drawn,
        frame_to_shown_ms: shown,
        rejected,
        steps,
        wall_s,
    })
}

/// The config of the session of one of `setting`'s runs.
fn session_config(config: &Config, setting: Setting) -> Config {
    let mut c = config.clone();
    c.experiment.setting = setting;
    c
}

fn affectrl_gateway_plan(
    study: &StudyFile,
    plan: &Budget,
    consented: bool,
    done_s: f64,
    runs_done: usize,
) -> anyhow::Result<String> {
    Ok(json!({
        "participant": study.participant,
        "consent_text": text_of(&study.texts.consent, CONSENT)?,
        "instructions_text": text_of(&study.texts.instructions, INSTRUCTIONS)?,
        "consented": consented,
        "social_step_s": study.social_step_s,
        "total_s": plan.total_s(),
        "done_s": done_s,
        "runs_total": plan.runs.len(),
        "runs_done": runs_done,
        "break_s": plan.break_s,
        "wait_for_face": study.faults.wait_for_face,
        "no_face_warning_s": study.faults.no_face_warning_s,
        "no_camera": !study.affect.is_live(),
    })
    .to_string())
}
