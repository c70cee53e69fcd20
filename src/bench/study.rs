//! `affectrl bench study`: what the study's gateway and its two pages cost the session.
//!
//! One short study of one run of setting a is played in alternating rounds, each in a
//! fresh folder, the face a rehearsal video ([`crate::study::rehearsal`]):
//! - **without**: the process trio alone, as `affectrl run` starts it (no gateway, no
//!   page, no hold watcher, no preview frames), from the study's own experiment config;
//! - **with**: `affectrl study` (the trio, the gateway, the preview frames), both pages
//!   open in a real headless Chromium (participant and experimenter, over WebDriver)
//!   from the consent to the end (or the participant's only, `experimenter_page`
//!   false); or, with [`PageClient::Ws`], the same pages as plain WebSocket clients
//!   ([`super::ws_page`]) that acknowledge what they are sent and render nothing: what
//!   the gateway, the preview frames and the holds cost without a browser.
//!
//! Steps/s come from each round's trials.csv (played steps over the trials' own wall
//! times, so the wait for consent and calibration is not counted). Paced social steps
//! (`social_step_s` each) are wall time by design, the same with or without pages, and
//! what the classifier read changes where the robot goes after the social period
//! starts, so the headline compares the trials *before* the social period: the same
//! seed and no affect yet, so both kinds of round play exactly the same steps there
//! (checked: the report says whether they did) and only their wall time differs. Its
//! first `warmup_trials` are left out of the headline in both kinds of round alike
//! (and reported on their own): with pages, the run starts the moment the calibration
//! passes, so the participant's page turns from the calibration to the task and draws
//! the maze for the first time while they play; the headline is the steady state after. The
//! rounds come in pairs, the order alternating within them (without-with, with-without,
//! ...) so a drift of the machine's load weighs on both kinds alike; the headline is
//! the median over the pairs of each pair's ratio, with its range. The steps/s of the
//! trials outside the social period and of all trials are printed too. The pages'
//! latencies (world step → page drawn, camera frame → preview shown) are the ones the
//! study prints.

use super::stats::{median, Spread};
use super::webdriver::Driver;
use super::ws_page::{Role as WsRole, WsPage};
use crate::results::trials::{reader, TrialRecord};
use crate::study::rehearsal::make_faces_video;
use crate::study::StudyFile;
use affectrl_shared::config::Config;
use anyhow::{bail, Context};
use serde::Serialize;
use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Clone)]
pub struct StudyBenchOptions {
    /// Pairs of rounds (one of each kind, the order alternating from pair to pair).
    pub rounds: u32,
    pub trials: u32,
    pub max_steps: u32,
    /// The social period of setting a (trials, inclusive).
    pub period: (u32, u32),
    /// The first trials, left out of the headline in every round (reported apart).
    pub warmup_trials: u32,
    pub social_step_s: f64,
    /// Where the rounds' folders go (kept).
    pub dir: PathBuf,
    /// The rounds with pages open the experimenter's page too (else the participant's
    /// only: what the experimenter's page costs is the difference).
    pub experimenter_page: bool,
    /// What opens the pages in the rounds with pages.
    pub client: PageClient,
    /// How the session's processes wait (`ipc.wait`; None: the config's default).
    pub wait: Option<affectrl_ipc::WaitMode>,
}

impl StudyBenchOptions {
    /// The session's wait as the reports name it (the config's default when unset).
    fn wait_name(&self) -> String {
        self.wait.unwrap_or(Config::default().ipc.wait).to_string()
    }
}

/// What opens the pages in the rounds with pages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum PageClient {
    /// Headless Chromium over WebDriver: the real pages, rendered.
    Chromium,
    /// A plain WebSocket client per page ([`super::ws_page`]) that acknowledges what it
    /// is sent and renders nothing: the gateway's own cost.
    Ws,
}

/// How the rounds with pages are compared with those without.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Compare {
    /// Separate sessions, one without pages and one with them, in pairs.
    Rounds,
    /// One session, its pages disconnected and connected in alternating windows.
    Windows,
}

/// One round.
#[derive(Debug, Clone, Serialize)]
pub struct Round {
    /// The pair it belongs to (from 0).
    pub pair: u32,
    pub pages: bool,
    /// Steps and steps/s over the first `warmup_trials` trials.
    pub warmup_steps: u64,
    pub warmup_steps_per_s: f64,
    /// Steps and steps/s over the trials after those and before the social period (the
    /// same steps in every round): the headline's.
    pub pre_steps: u64,
    pub pre_steps_per_s: f64,
    pub steps: u64,
    /// Steps/s over all trials (paced ones included).
    pub steps_per_s: f64,
    /// Steps and steps/s over the trials outside the social period.
    pub unpaced_steps: u64,
    pub unpaced_steps_per_s: f64,
    /// The social period's social steps and the mean wall time of one (ms; the
    /// period's wall time less its other steps at the pace of the trials before it).
    pub social_steps: u64,
    pub social_step_ms: Option<f64>,
    /// From the study's `pages:` line (with pages only).
    pub step_to_drawn_p50_ms: Option<f64>,
    pub step_to_drawn_p99_ms: Option<f64>,
    pub steps_drawn: Option<u64>,
    pub frame_to_shown_p50_ms: Option<f64>,
    pub frames_shown: Option<u64>,
    /// CPU seconds of the round's processes by command name (sampled every 0.2 s).
    pub cpu_s: Vec<(String, f64)>,
    /// The share of the world's waits for an act that blocked (from its done line; the
    /// whole run): the rest found the act while spinning.
    pub world_blocked_pct: Option<f64>,
    /// Of all its waits, the share that blocked at once because the machine was
    /// crowded (more processes wanted to run than there are cores).
    pub world_crowded_pct: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct StudyBenchReport {
    pub host: String,
    pub cpus: usize,
    pub trials: u32,
    pub max_steps: u32,
    pub period: (u32, u32),
    pub warmup_trials: u32,
    pub social_step_s: f64,
    pub experimenter_page: bool,
    pub client: PageClient,
    /// The session's wait (`ipc.wait`).
    pub wait: String,
    pub rounds: Vec<Round>,
    /// Each pair's steps/s before the social period with pages over without, in pair
    /// order.
    pub pre_ratios: Vec<f64>,
    /// Their median: the headline.
    pub pre_ratio_median: f64,
    /// Their spread: range and a confidence interval of the median.
    pub pre_ratio_spread: Spread,
    /// Whether every round played the same steps before the social period.
    pub pre_steps_identical: bool,
    /// The warm-up trials' steps/s with pages over without (sums of all rounds of each
    /// kind).
    pub warmup_ratio: f64,
    /// Unpaced steps/s with pages over without (sums of all rounds of each kind).
    pub unpaced_ratio: f64,
    /// All trials' steps/s with pages over without.
    pub all_ratio: f64,
}

/// A child `affectrl` in a process group of its own; the group is ended when dropped
/// (SIGTERM, then SIGKILL after 5 s).
struct Group(Child);

impl Drop for Group {
    fn drop(&mut self) {
        if let Ok(Some(_)) = self.0.try_wait() {
            return;
        }
        let pid = self.0.id() as libc::pid_t;
        // SAFETY: kill(2) on the process group this bench created.
        unsafe { libc::kill(-pid, libc::SIGTERM) };
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // SAFETY: as above.
        unsafe { libc::kill(-pid, libc::SIGKILL) };
        let _ = self.0.wait();
    }
}

/// CPU time used by the processes of some process groups, by command name, as seen by
/// sampling /proc (a process's last sample before it ends counts).
#[derive(Default)]
struct CpuSampler {
    seen: std::collections::HashMap<u32, (String, u64)>,
}

impl CpuSampler {
    fn sample(&mut self, groups: &[u32]) {
        for p in crate::bench::procfs::processes() {
            if groups.contains(&p.pgrp) {
                self.seen.insert(p.pid, (p.comm, p.utime + p.stime));
            }
        }
    }

    /// CPU seconds by command name since `earlier` (a process first seen here counts
    /// whole), largest first.
    fn since(&self, earlier: &CpuSampler) -> Vec<(String, f64)> {
        let mut d = CpuSampler::default();
        for (pid, (comm, ticks)) in &self.seen {
            let before = earlier.seen.get(pid).map_or(0, |(_, t)| *t);
            d.seen
                .insert(*pid, (comm.clone(), ticks.saturating_sub(before)));
        }
        d.by_command()
    }

    /// CPU seconds by command name, largest first.
    fn by_command(&self) -> Vec<(String, f64)> {
        // SAFETY: sysconf has no preconditions.
        let tick = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
        let mut sums: std::collections::BTreeMap<String, u64> = Default::default();
        for (comm, ticks) in self.seen.values() {
            *sums.entry(comm.clone()).or_default() += ticks;
        }
        let mut v: Vec<(String, f64)> = sums
            .into_iter()
            .map(|(c, t)| (c, t as f64 / tick))
            .collect();
        v.sort_by(|a, b| b.1.total_cmp(&a.1));
        v
    }
}

fn affectrl_command() -> anyhow::Result<Command> {
    let exe = std::env::current_exe().context("finding the affectrl executable")?;
    let mut cmd = Command::new(exe);
    cmd.process_group(0).stdin(Stdio::null());
    Ok(cmd)
}

/// Played steps over wall time of a round's trials: all, outside `period`, the
/// warm-up, and after it before `period`.
struct Steps {
    all: (u64, f64),
    unpaced: (u64, f64),
    warmup: (u64, f64),
    pre: (u64, f64),
    /// The social period's steps, its social steps and its wall time.
    period: (u64, u64, f64),
}

impl Steps {
    /// The mean wall time of a social step of the period (ms): the period's wall time
    /// less its other steps at the pace of the trials before it, over its social steps.
    fn social_step_ms(&self) -> Option<f64> {
        let (steps, social, wall) = self.period;
        (social > 0).then(|| {
            let others = (steps - social) as f64 / rate(self.pre).max(1e-9);
            1e3 * (wall - others) / social as f64
        })
    }
}

/// Played steps and their wall time (s) in trials.csv of `out`.
fn steps_of(out: &Path, period: (u32, u32), warmup: u32) -> anyhow::Result<Steps> {
    let path = out.join("trials.csv");
    let file = std::fs::File::open(&path).with_context(|| format!("reading {}", path.display()))?;
    let (mut all, mut unpaced, mut pre) = ((0u64, 0f64), (0u64, 0f64), (0u64, 0f64));
    let mut warm = (0u64, 0f64);
    let mut in_period = (0u64, 0u64, 0f64);
    for row in reader(file, true).deserialize::<TrialRecord>() {
        let r = row.with_context(|| format!("a row of {}", path.display()))?;
        all.0 += u64::from(r.steps);
        all.1 += r.wall_s;
        if r.trial < period.0 || r.trial > period.1 {
            unpaced.0 += u64::from(r.steps);
            unpaced.1 += r.wall_s;
        } else {
            in_period.0 += u64::from(r.steps);
            in_period.1 += u64::from(r.social_steps);
            in_period.2 += r.wall_s;
        }
        if r.trial <= warmup {
            warm.0 += u64::from(r.steps);
            warm.1 += r.wall_s;
        } else if r.trial < period.0 {
            pre.0 += u64::from(r.steps);
            pre.1 += r.wall_s;
        }
    }
    if all.0 == 0 || pre.0 == 0 {
        bail!(
            "{} holds no steps (between the warm-up and the social period)",
            path.display()
        );
    }
    Ok(Steps {
        all,
        unpaced,
        warmup: warm,
        pre,
        period: in_period,
    })
}

impl Round {
    /// A round's figures from its trials' steps and, with pages, the study's `pages:` line.
    fn measured(
        pair: u32,
        steps: &Steps,
        pages: Option<PagesLine>,
        cpu_s: Vec<(String, f64)>,
        stderr: &str,
    ) -> Round {
        let (world_blocked_pct, world_crowded_pct) = world_waits(stderr).unzip();
        let (drawn50, drawn99, drawn_n, shown50, shown_n) =
            pages.unwrap_or((None, None, None, None, None));
        Round {
            pair,
            pages: pages.is_some(),
            warmup_steps: steps.warmup.0,
            warmup_steps_per_s: rate(steps.warmup),
            pre_steps: steps.pre.0,
            pre_steps_per_s: rate(steps.pre),
            steps: steps.all.0,
            steps_per_s: rate(steps.all),
            unpaced_steps: steps.unpaced.0,
            unpaced_steps_per_s: rate(steps.unpaced),
            social_steps: steps.period.1,
            social_step_ms: steps.social_step_ms(),
            step_to_drawn_p50_ms: drawn50,
            step_to_drawn_p99_ms: drawn99,
            steps_drawn: drawn_n,
            frame_to_shown_p50_ms: shown50,
            frames_shown: shown_n,
            cpu_s,
            world_blocked_pct,
            world_crowded_pct,
        }
    }
}

/// From the world's done line ("world-proc 0: ... wait for acts (auto): 65832 spun,
/// 1095666 blocked (94.3 %), 1095666 crowded, ..."): the blocked share (%) and the
/// crowded share (%) of its waits.
fn world_waits(stderr: &str) -> Option<(f64, f64)> {
    let line = stderr
        .lines()
        .find(|l| l.contains("world-proc") && l.contains("wait for acts"))?;
    let tail = line.split_once("wait for acts")?.1;
    let tail = tail.split_once("):")?.1;
    let mut n = tail.split(',').map(|part| {
        part.split_whitespace()
            .next()
            .and_then(|v| v.parse::<f64>().ok())
    });
    let (spun, blocked, crowded) = (n.next()??, n.next()??, n.next()??);
    let waits = (spun + blocked).max(1.0);
    Some((100.0 * blocked / waits, 100.0 * crowded / waits))
}

fn rate((steps, s): (u64, f64)) -> f64 {
    steps as f64 / s.max(1e-9)
}

/// The folder of one round: its study file, experiment config and video.
fn prepare(dir: &Path, options: &StudyBenchOptions, video: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir)?;
    let mut config = Config::default();
    config.experiment.trials = options.trials;
    config.world.max_steps = options.max_steps;
    config.social.a.first = options.period.0;
    config.social.a.last = options.period.1;
    if let Some(wait) = options.wait {
        config.ipc.wait = wait;
    }
    config.validate()?;
    std::fs::write(dir.join("exp.toml"), config.to_toml())?;
    let study = format!(
        "participant = \"bench\"\nsettings = [\"a\"]\nruns_per_setting = 1\naffect = \"video:{}\"\n\
         social_step_s = {}\nconfig = \"exp.toml\"\nout = \"res\"\n[breaks]\nevery_minutes = 0\n\
         [faults]\nwait_for_face = false\n",
        video.display(),
        options.social_step_s
    );
    let file = dir.join("study.toml");
    std::fs::write(&file, study)?;
    Ok(file)
}

/// Without pages: the trio from the study's experiment config, as `affectrl run`.
fn round_without(
    pair: u32,
    dir: &Path,
    options: &StudyBenchOptions,
    video: &Path,
) -> anyhow::Result<Round> {
    let file = prepare(dir, options, video)?;
    let config = StudyFile::from_file(&file)?.experiment_config()?;
    let config_file = dir.join("run.toml");
    std::fs::write(&config_file, config.to_toml())?;
    let out = dir.join("res");
    std::fs::create_dir_all(out.join("affect"))?;
    let mut cmd = affectrl_command()?;
    cmd.args(["run", "--threads", "1", "--pairs", "1", "--config"])
        .arg(&config_file)
        .arg("--out")
        .arg(&out)
        // The study records its affect: so does this run.
        .env("AFFECTRL_AFFECT_RECORD", out.join("affect/a-run00.jsonl"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut child = Group(cmd.spawn().context("starting affectrl run")?);
    let err = child.0.stderr.take().context("its stderr")?;
    let reader = std::thread::spawn(move || {
        let mut stderr = String::new();
        let _ = BufReader::new(err).read_to_string(&mut stderr);
        stderr
    });
    let mut cpu = CpuSampler::default();
    let group = child.0.id();
    let status = loop {
        cpu.sample(&[group]);
        if let Some(s) = child.0.try_wait()? {
            break s;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let stderr = reader.join().unwrap_or_default();
    if !status.success() {
        bail!("the run without pages failed ({status}): {stderr}");
    }
    let steps = steps_of(&out, options.period, options.warmup_trials)?;
    Ok(Round::measured(
        pair,
        &steps,
        None,
        cpu.by_command(),
        &stderr,
    ))
}

/// The numbers of the study's `pages:` line: step → drawn p50, p99 (ms), steps drawn,
/// frame → preview p50 (ms), frames.
type PagesLine = (
    Option<f64>,
    Option<f64>,
    Option<u64>,
    Option<f64>,
    Option<u64>,
);

fn pages_line(line: &str) -> PagesLine {
    let after = |key: &str| -> Option<&str> {
        let i = line.find(key)? + key.len();
        line[i..].split_whitespace().next()
    };
    let f = |key: &str| after(key).and_then(|v| v.parse::<f64>().ok());
    let n = |key: &str| after(key).and_then(|v| v.trim_start_matches('(').parse::<u64>().ok());
    (
        f("drawn p50 "),
        f(" ms p99 "),
        n(" ms ("),
        f("shown p50 "),
        line.rsplit_once("shown p50 ")
            .and_then(|(_, r)| r.split_once(" ms ("))
            .and_then(|(_, r)| r.split_whitespace().next())
            .and_then(|v| v.parse().ok()),
    )
}

/// The pages a round with pages keeps open.
enum Pages {
    Chromium(Driver),
    Ws(Vec<WsPage>),
}

/// Both pages (or the participant's only) in headless Chromium, the participant's past
/// the consent and the instructions.
fn chromium_pages(
    participant: &str,
    experimenter: &str,
    experimenter_page: bool,
) -> anyhow::Result<(Driver, Vec<(String, String)>)> {
    let d = Driver::start()?;
    let participant_window = d.window()?;
    let mut windows = Vec::new();
    if experimenter_page {
        let experimenter_window = d.new_window()?;
        d.switch(&experimenter_window)?;
        d.goto(experimenter)?;
        d.switch(&participant_window)?;
        windows.push((experimenter_window, experimenter.to_string()));
    }
    windows.push((participant_window, participant.to_string()));
    d.goto(participant)?;
    let shown =
        |id: &str| format!("return !document.getElementById('{id}').classList.contains('hidden')");
    d.wait(
        "the consent page",
        Duration::from_secs(30),
        &shown("consent"),
    )?;
    d.js("document.getElementById('consent-yes').click()")?;
    d.wait(
        "the instructions",
        Duration::from_secs(10),
        &shown("instructions"),
    )?;
    d.js("document.getElementById('instructions-done').click()")?;
    Ok((d, windows))
}

/// A running `affectrl study` of the bench: its group, its page links, its stderr and
/// the last `pages:` line of its stdout.
struct StudyProcess {
    child: Group,
    participant: String,
    experimenter: String,
    stderr: Arc<Mutex<String>>,
    pages_line: Arc<Mutex<String>>,
    stdout: std::thread::JoinHandle<()>,
}

impl StudyProcess {
    /// `affectrl study FILE`, up to its printed page links.
    fn start(file: &Path) -> anyhow::Result<StudyProcess> {
        let mut cmd = affectrl_command()?;
        cmd.arg("study")
            .arg(file)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = Group(cmd.spawn().context("starting affectrl study")?);
        let stderr = Arc::new(Mutex::new(String::new()));
        let (err, sink) = (child.0.stderr.take().context("its stderr")?, stderr.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                let mut s = sink.lock().unwrap_or_else(|p| p.into_inner());
                s.push_str(&line);
                s.push('\n');
            }
        });
        let mut lines = BufReader::new(child.0.stdout.take().context("its stdout")?).lines();
        let (mut participant, mut experimenter) = (None, None);
        for line in lines.by_ref() {
            let line = line?;
            if let Some(u) = line.strip_prefix("Participant page:") {
                participant = Some(u.trim().to_string());
            }
            if let Some(u) = line.strip_prefix("Experimenter page:") {
                experimenter = Some(u.trim().to_string());
                break;
            }
        }
        let (Some(participant), Some(experimenter)) = (participant, experimenter) else {
            bail!("the study printed no page links: {}", said(&stderr));
        };
        let pages_line = Arc::new(Mutex::new(String::new()));
        let keep = pages_line.clone();
        let stdout = std::thread::spawn(move || {
            for line in lines.map_while(Result::ok) {
                if line.starts_with("pages:") {
                    *keep.lock().unwrap_or_else(|p| p.into_inner()) = line;
                }
            }
        });
        Ok(StudyProcess {
            child,
            participant,
            experimenter,
            stderr,
            pages_line,
            stdout,
        })
    }

    fn stderr(&self) -> String {
        said(&self.stderr)
    }
}

fn said(stderr: &Arc<Mutex<String>>) -> String {
    stderr.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

/// The pages (Chromium's windows or the WebSocket clients), opened past the consent and
/// the instructions; Chromium's window handles with their pages' links.
fn open_pages(
    study: &StudyProcess,
    options: &StudyBenchOptions,
) -> anyhow::Result<(Pages, Vec<(String, String)>)> {
    Ok(match options.client {
        PageClient::Chromium => {
            let (d, windows) = chromium_pages(
                &study.participant,
                &study.experimenter,
                options.experimenter_page,
            )?;
            (Pages::Chromium(d), windows)
        }
        PageClient::Ws => (ws_pages(study, options)?, Vec::new()),
    })
}

fn ws_pages(study: &StudyProcess, options: &StudyBenchOptions) -> anyhow::Result<Pages> {
    let mut v = Vec::new();
    if options.experimenter_page {
        v.push(WsPage::open(&study.experimenter, WsRole::Experimenter)?);
    }
    v.push(WsPage::open(&study.participant, WsRole::Participant)?);
    Ok(Pages::Ws(v))
}

impl Pages {
    fn close(self) -> anyhow::Result<()> {
        match self {
            Pages::Chromium(d) => drop(d),
            Pages::Ws(v) => {
                for p in v {
                    p.close()?;
                }
            }
        }
        Ok(())
    }
}

/// With pages: `affectrl study`, both pages open throughout.
fn round_with(
    pair: u32,
    dir: &Path,
    options: &StudyBenchOptions,
    video: &Path,
) -> anyhow::Result<Round> {
    let file = prepare(dir, options, video)?;
    let mut study = StudyProcess::start(&file)?;
    // The pages, from the consent to the end of the study: in Chromium, or as plain
    // WebSocket clients (which agree to the consent and read the instructions at once).
    let mut cpu = CpuSampler::default();
    let mut groups = vec![study.child.0.id()];
    let (pages, _) = open_pages(&study, options)?;
    if let Pages::Chromium(d) = &pages {
        groups.push(d.pid());
    }
    // The calibration passes by itself with the rehearsal video; then the run plays
    // with the pages open until the study ends.
    let t = Instant::now();
    let status = loop {
        cpu.sample(&groups);
        if let Some(s) = study.child.0.try_wait()? {
            break s;
        }
        if t.elapsed() > Duration::from_secs(1800) {
            bail!("the study did not end within 30 min: {}", study.stderr());
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    pages.close()?;
    let StudyProcess {
        stdout,
        pages_line: last,
        ..
    } = study;
    let _ = stdout.join();
    if !status.success() {
        bail!(
            "the study with pages failed ({status}): {}",
            said(&study.stderr)
        );
    }
    let steps = steps_of(&dir.join("res"), options.period, options.warmup_trials)?;
    let line = last.lock().unwrap_or_else(|p| p.into_inner()).clone();
    Ok(Round::measured(
        pair,
        &steps,
        Some(pages_line(&line)),
        cpu.by_command(),
        &said(&study.stderr),
    ))
}

/// The warm-up and the social period leave trials to compare.
fn check_trials(options: &StudyBenchOptions) -> anyhow::Result<()> {
    if options.warmup_trials + 1 >= options.period.0 {
        bail!(
            "--warmup-trials {}: leaves no trial before the social period (trial {}) to compare",
            options.warmup_trials,
            options.period.0
        );
    }
    if !(options.period.0 >= 2
        && options.period.0 <= options.period.1
        && options.period.1 < options.trials)
    {
        bail!(
            "--period {}-{}: must lie within trials 2..{} and leave trials before and after it",
            options.period.0,
            options.period.1,
            options.trials
        );
    }
    Ok(())
}

/// Play the rounds; `progress` hears of each as it ends.
pub fn study_bench(
    options: &StudyBenchOptions,
    mut progress: impl FnMut(&Round),
) -> anyhow::Result<StudyBenchReport> {
    if options.rounds == 0 {
        bail!("--rounds 0: nothing to measure");
    }
    check_trials(options)?;
    std::fs::create_dir_all(&options.dir)
        .with_context(|| format!("creating {}", options.dir.display()))?;
    let video = options.dir.join("faces.mp4");
    // Long enough for the slowest round (the video ends the affect source).
    make_faces_video(&video, 300)?;
    let mut rounds = Vec::new();
    for i in 0..options.rounds {
        let order = if i % 2 == 0 {
            [false, true]
        } else {
            [true, false]
        };
        for pages in order {
            let dir = options
                .dir
                .join(format!("{}-{i}", if pages { "with" } else { "without" }));
            let _ = std::fs::remove_dir_all(&dir);
            let round = if pages {
                round_with(i, &dir, options, &video)?
            } else {
                round_without(i, &dir, options, &video)?
            };
            progress(&round);
            rounds.push(round);
        }
    }
    let pre_ratios: Vec<f64> = (0..options.rounds)
        .map(|i| {
            let of = |pages: bool| {
                rounds
                    .iter()
                    .find(|r| r.pair == i && r.pages == pages)
                    .map_or(f64::NAN, |r| r.pre_steps_per_s)
            };
            of(true) / of(false)
        })
        .collect();
    let pre_steps_identical = rounds.iter().all(|r| r.pre_steps == rounds[0].pre_steps);
    #[derive(Clone, Copy)]
    enum Part {
        Warmup,
        Unpaced,
        All,
    }
    let sum = |pages: bool, part: Part| -> f64 {
        let (steps, s) = rounds
            .iter()
            .filter(|r| r.pages == pages)
            .map(|r| {
                let (n, per_s) = match part {
                    Part::Warmup => (r.warmup_steps, r.warmup_steps_per_s),
                    Part::Unpaced => (r.unpaced_steps, r.unpaced_steps_per_s),
                    Part::All => (r.steps, r.steps_per_s),
                };
                (n as f64, n as f64 / per_s.max(1e-9))
            })
            .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
        steps / s.max(1e-9)
    };
    Ok(StudyBenchReport {
        host: crate::results::hostname(),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        trials: options.trials,
        max_steps: options.max_steps,
        period: options.period,
        warmup_trials: options.warmup_trials,
        social_step_s: options.social_step_s,
        experimenter_page: options.experimenter_page,
        client: options.client,
        wait: options.wait_name(),
        pre_ratio_median: median(&pre_ratios),
        pre_ratio_spread: Spread::of(&pre_ratios),
        pre_ratios,
        pre_steps_identical,
        warmup_ratio: sum(true, Part::Warmup) / sum(false, Part::Warmup),
        unpaced_ratio: sum(true, Part::Unpaced) / sum(false, Part::Unpaced),
        all_ratio: sum(true, Part::All) / sum(false, Part::All),
        rounds,
    })
}

/// The report as a table.
pub fn study_table(r: &StudyBenchReport) -> String {
    let ms = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.1}"));
    let n = |v: Option<u64>| v.map_or("–".to_string(), |v| v.to_string());
    let mut s = format!(
        "study of 1 run of setting a: {} trials of at most {} steps, warm-up trials 1-{}, compared (\"pre\") trials {}-{}, social period trials {}-{} (paced at {} s a social step); pages {}; wait {}; {} cpus on {}\n",
        r.trials,
        r.max_steps,
        r.warmup_trials,
        r.warmup_trials + 1,
        r.period.0 - 1,
        r.period.0,
        r.period.1,
        r.social_step_s,
        match r.client {
            PageClient::Chromium => "in headless Chromium",
            PageClient::Ws => "as plain WebSocket clients (nothing rendered)",
        },
        r.wait,
        r.cpus,
        r.host
    );
    s += &format!(
        "{:<4} {:<8} {:>14} {:>9} {:>12} {:>9} {:>12} {:>13} {:>15} {:>7} {:>10} {:>11} {:>11} {:>7} {:>15} {:>7} {:>14}\n",
        "pair",
        "pages",
        "warm-up steps/s",
        "pre steps",
        "pre steps/s",
        "steps",
        "steps/s",
        "unpaced steps",
        "unpaced steps/s",
        "social",
        "social ms",
        "drawn p50",
        "drawn p99",
        "drawn",
        "preview p50",
        "frames",
        "world blocked"
    );
    for x in &r.rounds {
        s += &format!(
            "{:<4} {:<8} {:>15.0} {:>9} {:>12.0} {:>9} {:>12.0} {:>13} {:>15.0} {:>7} {:>10} {:>11} {:>11} {:>7} {:>15} {:>7} {:>14}\n",
            x.pair + 1,
            match (x.pages, r.experimenter_page, r.client) {
                (false, _, _) => "none",
                (true, true, PageClient::Chromium) => "both",
                (true, false, PageClient::Chromium) => "partic.",
                (true, true, PageClient::Ws) => "ws both",
                (true, false, PageClient::Ws) => "ws part.",
            },
            x.warmup_steps_per_s,
            x.pre_steps,
            x.pre_steps_per_s,
            x.steps,
            x.steps_per_s,
            x.unpaced_steps,
            x.unpaced_steps_per_s,
            x.social_steps,
            ms(x.social_step_ms),
            ms(x.step_to_drawn_p50_ms),
            ms(x.step_to_drawn_p99_ms),
            n(x.steps_drawn),
            ms(x.frame_to_shown_p50_ms),
            n(x.frames_shown),
            match (x.world_blocked_pct, x.world_crowded_pct) {
                (Some(b), Some(c)) => format!("{b:.1} % ({c:.1})"),
                _ => "–".to_string(),
            },
        );
    }
    for x in &r.rounds {
        let cpu: Vec<String> = x
            .cpu_s
            .iter()
            .filter(|(_, s)| *s >= 0.05)
            .map(|(c, s)| format!("{c} {s:.1}"))
            .collect();
        s += &format!(
            "cpu s, pair {}, {} pages: {}\n",
            x.pair + 1,
            match (x.pages, r.experimenter_page) {
                (false, _) => "no",
                (true, true) => "both",
                (true, false) => "the participant's",
            },
            cpu.join(", ")
        );
    }
    let ratios: Vec<String> = r.pre_ratios.iter().map(|v| format!("{v:.3}")).collect();
    s += &format!(
        "with pages / without, steps/s of the trials after the warm-up before the social period (the same steps in every round: {}): {} (pairs: {})\n",
        if r.pre_steps_identical { "yes" } else { "NO" },
        r.pre_ratio_spread.text("pairs"),
        ratios.join(", ")
    );
    s += &format!(
        "with pages / without, summed over the rounds, steps/s of the warm-up trials: {:.3}; of the trials outside the social period: {:.3}; of all trials: {:.3}\n",
        r.warmup_ratio, r.unpaced_ratio, r.all_ratio
    );
    s += "social: the social period's social steps; social ms: the mean wall time of one (the period's wall time less its other steps at the pace of the trials before it)\n";
    s += "world blocked: the share of the world's waits for an act that blocked (in brackets: blocked at once, the machine crowded), over the whole run\n";
    s
}

/// The within-session comparison (`--compare windows`): one `affectrl study` whose run
/// is long enough, its pages opened and then disconnected and connected again in
/// alternating windows (Chromium's windows sent to `about:blank` and back to their
/// pages, or the WebSocket clients closed and opened again), in pairs whose order
/// alternates (without-with, with-without, ...: ABBA, so a linear drift of the
/// machine's load cancels); each window's steps/s from the trials that end in it after
/// its first `settle_s` (the reload of a page and its first drawing, and the page's
/// going, are left out alike). The same processes play throughout, so what differs
/// between the windows of a pair is only whether pages are open.
#[derive(Debug, Clone)]
pub struct WindowsOptions {
    /// Pairs of windows.
    pub pairs: u32,
    /// Measured seconds of a window (after its settling time).
    pub window_s: f64,
    /// Seconds at the start of each window that are not measured.
    pub settle_s: f64,
}

/// One window of the within-session comparison.
#[derive(Debug, Clone, Serialize)]
pub struct Window {
    /// The pair it belongs to (from 0).
    pub pair: u32,
    pub pages: bool,
    /// Trials that ended in the measured part of the window, their steps and steps/s.
    pub trials: u32,
    pub steps: u64,
    pub steps_per_s: f64,
    /// The measured part's length (s).
    pub measured_s: f64,
    /// CPU seconds of the session's and the browser's processes by command name in the
    /// measured part.
    pub cpu_s: Vec<(String, f64)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct WindowsBenchReport {
    pub host: String,
    pub cpus: usize,
    pub trials: u32,
    pub max_steps: u32,
    pub period: (u32, u32),
    pub warmup_trials: u32,
    pub pairs_asked: u32,
    pub window_s: f64,
    pub settle_s: f64,
    pub experimenter_page: bool,
    pub client: PageClient,
    /// The session's wait (`ipc.wait`).
    pub wait: String,
    pub windows: Vec<Window>,
    /// Each pair's steps/s with pages over without, in pair order.
    pub ratios: Vec<f64>,
    /// Their median, range and a confidence interval of the median: the headline.
    pub spread: Spread,
    /// The same state against itself: each two-pair block's later window without pages
    /// over its earlier one (three windows apart, as the pages' windows are from each
    /// other in the worst case): the noise of the comparison itself.
    pub without_spread: Spread,
    /// Chromium's CPU seconds per measured second in the windows with pages (all its
    /// processes).
    pub chromium_cpu_per_s: f64,
}

/// The rows appended to a growing trials.csv since the last look.
struct TrialTail {
    path: PathBuf,
    file: Option<std::fs::File>,
    partial: String,
}

impl TrialTail {
    fn new(path: PathBuf) -> TrialTail {
        TrialTail {
            path,
            file: None,
            partial: String::new(),
        }
    }

    fn poll(&mut self) -> anyhow::Result<Vec<TrialRecord>> {
        let file = match &mut self.file {
            Some(f) => f,
            None => match std::fs::File::open(&self.path) {
                Ok(f) => self.file.insert(f),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
                Err(e) => {
                    return Err(e).with_context(|| format!("reading {}", self.path.display()))
                }
            },
        };
        file.read_to_string(&mut self.partial)
            .with_context(|| format!("reading {}", self.path.display()))?;
        let Some(end) = self.partial.rfind('\n') else {
            return Ok(Vec::new());
        };
        let complete: String = self.partial.drain(..=end).collect();
        complete
            .lines()
            .filter(|l| !l.is_empty() && *l != TrialRecord::CSV_HEADER)
            .map(|l| {
                TrialRecord::from_csv(l)
                    .with_context(|| format!("a row of {}: {l}", self.path.display()))
            })
            .collect()
    }
}

/// Disconnect the pages (`on` false) or connect them again.
fn set_pages(
    pages: &mut Pages,
    windows: &[(String, String)],
    study: &StudyProcess,
    options: &StudyBenchOptions,
    on: bool,
) -> anyhow::Result<()> {
    match pages {
        Pages::Chromium(d) => {
            for (handle, url) in windows {
                d.switch(handle)?;
                d.goto(if on { url } else { "about:blank" })?;
            }
        }
        Pages::Ws(v) => {
            for p in v.drain(..) {
                p.close()?;
            }
            if on {
                *pages = ws_pages(study, options)?;
            }
        }
    }
    Ok(())
}

/// Play the within-session comparison; `progress` hears of each window as it ends.
pub fn study_windows_bench(
    options: &StudyBenchOptions,
    w: &WindowsOptions,
    mut progress: impl FnMut(&Window),
) -> anyhow::Result<WindowsBenchReport> {
    if w.pairs == 0 {
        bail!("--windows 0: nothing to measure");
    }
    if !(w.window_s > 0.0 && w.settle_s >= 0.0) {
        bail!(
            "--window-s {} / --settle-s {}: a window must last and settle for no negative time",
            w.window_s,
            w.settle_s
        );
    }
    check_trials(options)?;
    std::fs::create_dir_all(&options.dir)
        .with_context(|| format!("creating {}", options.dir.display()))?;
    let video = options.dir.join("faces.mp4");
    make_faces_video(&video, 300)?;
    let dir = options.dir.join("windows");
    let _ = std::fs::remove_dir_all(&dir);
    let file = prepare(&dir, options, &video)?;
    let mut study = StudyProcess::start(&file)?;
    let (mut pages, handles) = open_pages(&study, options)?;
    let mut groups = vec![study.child.0.id()];
    if let Pages::Chromium(d) = &pages {
        groups.push(d.pid());
    }
    let mut tail = TrialTail::new(dir.join("res/trials.csv"));
    let alive = |study: &mut StudyProcess| -> anyhow::Result<()> {
        if let Some(status) = study.child.0.try_wait()? {
            bail!(
                "the study ended ({status}) during the bench: {}",
                study.stderr()
            );
        }
        Ok(())
    };
    // The calibration passes by itself with the rehearsal video; the run then plays
    // its warm-up trials with the pages open.
    let t = Instant::now();
    let mut last_trial = 0;
    while last_trial < options.warmup_trials.max(1) {
        if let Some(r) = tail.poll()?.last() {
            last_trial = r.trial;
        }
        alive(&mut study)?;
        if t.elapsed() > Duration::from_secs(600) {
            bail!(
                "the run did not pass its warm-up within 10 min: {}",
                study.stderr()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut on = true;
    let mut windows: Vec<Window> = Vec::new();
    'pairs: for pair in 0..w.pairs {
        let order = if pair % 2 == 0 {
            [false, true]
        } else {
            [true, false]
        };
        let mut this: Vec<Window> = Vec::new();
        for want in order {
            if want != on {
                set_pages(&mut pages, &handles, &study, options, want)?;
                on = want;
            }
            let settle_end = Instant::now() + Duration::from_secs_f64(w.settle_s);
            while Instant::now() < settle_end {
                if tail.poll()?.iter().any(|r| r.trial >= options.period.0) {
                    break 'pairs;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let mut cpu0 = CpuSampler::default();
            cpu0.sample(&groups);
            let t0 = Instant::now();
            let (mut trials, mut steps, mut wall) = (0u32, 0u64, 0f64);
            while t0.elapsed().as_secs_f64() < w.window_s {
                for r in tail.poll()? {
                    if r.trial >= options.period.0 {
                        break 'pairs;
                    }
                    trials += 1;
                    steps += u64::from(r.steps);
                    wall += r.wall_s;
                }
                alive(&mut study)?;
                std::thread::sleep(Duration::from_millis(5));
            }
            let measured_s = t0.elapsed().as_secs_f64();
            let mut cpu1 = CpuSampler::default();
            cpu1.sample(&groups);
            if trials == 0 {
                bail!(
                    "no trial ended within a window of {} s: raise --window-s",
                    w.window_s
                );
            }
            let window = Window {
                pair,
                pages: want,
                trials,
                steps,
                steps_per_s: rate((steps, wall)),
                measured_s,
                cpu_s: cpu1.since(&cpu0),
            };
            progress(&window);
            this.push(window);
        }
        windows.extend(this);
    }
    pages.close()?;
    drop(study);
    Ok(windows_report(options, w, windows))
}

/// The report of the windows: the pairs' ratios and their spreads.
fn windows_report(
    options: &StudyBenchOptions,
    w: &WindowsOptions,
    windows: Vec<Window>,
) -> WindowsBenchReport {
    let of = |pair: u32, pages: bool| {
        windows
            .iter()
            .find(|x| x.pair == pair && x.pages == pages)
            .map(|x| x.steps_per_s)
    };
    let pairs = windows.iter().map(|x| x.pair + 1).max().unwrap_or(0);
    let ratios: Vec<f64> = (0..pairs)
        .filter_map(|p| Some(of(p, true)? / of(p, false)?))
        .collect();
    let without: Vec<f64> = (0..pairs / 2)
        .filter_map(|b| Some(of(2 * b + 1, false)? / of(2 * b, false)?))
        .collect();
    let (chromium, seconds) = windows
        .iter()
        .filter(|x| x.pages)
        .map(|x| {
            let c: f64 = x
                .cpu_s
                .iter()
                .filter(|(c, _)| c.starts_with("chrom"))
                .map(|(_, s)| s)
                .sum();
            (c, x.measured_s)
        })
        .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    WindowsBenchReport {
        host: crate::results::hostname(),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        trials: options.trials,
        max_steps: options.max_steps,
        period: options.period,
        warmup_trials: options.warmup_trials,
        pairs_asked: w.pairs,
        window_s: w.window_s,
        settle_s: w.settle_s,
        experimenter_page: options.experimenter_page,
        client: options.client,
        wait: options.wait_name(),
        spread: Spread::of(&ratios),
        without_spread: Spread::of(&without),
        ratios,
        chromium_cpu_per_s: chromium / seconds.max(1e-9),
        windows,
    }
}

/// The windows report as a table.
pub fn windows_table(r: &WindowsBenchReport) -> String {
    let mut s = format!(
        "one study of 1 run of setting a ({} trials of at most {} steps, social period trials {}-{}), its pages ({}) disconnected and connected in alternating windows of {} s measured after {} s settling, from trial {}; wait {}; {} cpus on {}\n",
        r.trials,
        r.max_steps,
        r.period.0,
        r.period.1,
        match (r.client, r.experimenter_page) {
            (PageClient::Chromium, true) => "both, in headless Chromium",
            (PageClient::Chromium, false) => "the participant's, in headless Chromium",
            (PageClient::Ws, true) => "both, as plain WebSocket clients",
            (PageClient::Ws, false) => "the participant's, as a plain WebSocket client",
        },
        r.window_s,
        r.settle_s,
        r.warmup_trials + 1,
        r.wait,
        r.cpus,
        r.host
    );
    s += &format!(
        "{:<4} {:<6} {:>7} {:>9} {:>11} {:>10}  cpu s\n",
        "pair", "pages", "trials", "steps", "steps/s", "measured s"
    );
    for x in &r.windows {
        let cpu: Vec<String> = x
            .cpu_s
            .iter()
            .filter(|(_, s)| *s >= 0.01)
            .map(|(c, s)| format!("{c} {s:.2}"))
            .collect();
        s += &format!(
            "{:<4} {:<6} {:>7} {:>9} {:>11.0} {:>10.2}  {}\n",
            x.pair + 1,
            if x.pages { "open" } else { "none" },
            x.trials,
            x.steps,
            x.steps_per_s,
            x.measured_s,
            cpu.join(", ")
        );
    }
    if r.spread.n < r.pairs_asked as usize {
        s += &format!(
            "the run reached its social period after {} of the {} pairs asked: raise --trials for more\n",
            r.spread.n, r.pairs_asked
        );
    }
    let ratios: Vec<String> = r.ratios.iter().map(|v| format!("{v:.3}")).collect();
    s += &format!(
        "with pages / without, steps/s of the windows: {} (pairs: {})\n",
        r.spread.text("pairs"),
        ratios.join(", ")
    );
    s += &format!(
        "without / without (each two pairs' later window without pages over the earlier): {}\n",
        r.without_spread.text("blocks")
    );
    s += &format!(
        "Chromium: {:.2} CPU s per measured second of the windows with pages\n",
        r.chromium_cpu_per_s
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_worlds_waits_are_read_from_its_done_line() {
        let e = "affectrl: something\nworld-proc 0: stopped by a signal; served 1158577 steps of 1 agents, published 7512 views; rejected 0 messages; 3.01 heap allocations per step; wait for acts (auto): 65832 spun, 1095666 blocked (94.3 %), 1095666 crowded, budget 5.5 µs, crowded now\n";
        let (b, c) = world_waits(e).unwrap();
        assert!((b - 94.33).abs() < 0.01, "{b}");
        assert!((c - 94.33).abs() < 0.01, "{c}");
        let e = "world-proc 0: done; wait for acts (spin): 10 spun, 0 blocked (0.0 %), 0 crowded, budget 5.5 µs\n";
        assert_eq!(world_waits(e), Some((0.0, 0.0)));
        assert_eq!(
            world_waits("agent-proc 0: wait for step answers (auto): 1 spun"),
            None
        );
    }

    #[test]
    fn the_pages_line_is_read() {
        let l = "pages: step → drawn p50 23.9 ms p99 52.5 ms (233 steps drawn); frame → preview shown p50 17.1 ms (98 frames); 0 page messages rejected";
        assert_eq!(
            pages_line(l),
            (Some(23.9), Some(52.5), Some(233), Some(17.1), Some(98))
        );
        let l = "pages: step → drawn p50 – ms p99 – ms (0 steps drawn); frame → preview shown p50 – ms (0 frames); 0 page messages rejected";
        assert_eq!(pages_line(l), (None, None, Some(0), None, Some(0)));
    }

    fn window(pair: u32, pages: bool, steps_per_s: f64) -> Window {
        Window {
            pair,
            pages,
            trials: 10,
            steps: 1000,
            steps_per_s,
            measured_s: 0.5,
            cpu_s: if pages {
                vec![("chromium".into(), 0.1), ("chrome_crashpad".into(), 0.05)]
            } else {
                vec![("world-proc".into(), 0.5)]
            },
        }
    }

    #[test]
    fn the_windows_pair_up_and_the_same_state_is_compared_with_itself() {
        let options = StudyBenchOptions {
            rounds: 1,
            trials: 100,
            max_steps: 10,
            period: (91, 95),
            warmup_trials: 10,
            social_step_s: 0.02,
            dir: PathBuf::from("x"),
            experimenter_page: true,
            client: PageClient::Chromium,
            wait: None,
        };
        let w = WindowsOptions {
            pairs: 5,
            window_s: 0.5,
            settle_s: 0.1,
        };
        // ABBA: pair 0 without first, pair 1 with first; a third pair cut short (its
        // window with pages never came) counts in neither figure.
        let windows = vec![
            window(0, false, 100.0),
            window(0, true, 90.0),
            window(1, true, 120.0),
            window(1, false, 150.0),
            window(2, false, 80.0),
        ];
        let r = windows_report(&options, &w, windows);
        assert_eq!(r.ratios, vec![0.9, 0.8]);
        assert_eq!(r.spread.n, 2);
        assert!((r.spread.median - 0.85).abs() < 1e-12);
        // Pair 1's window without pages over pair 0's.
        assert_eq!(r.without_spread.n, 1);
        assert!((r.without_spread.median - 1.5).abs() < 1e-12);
        // Chromium's processes only, over the windows with pages: 0.3 CPU s in 1 s.
        assert!((r.chromium_cpu_per_s - 0.3).abs() < 1e-12);
        assert!(windows_table(&r).contains("after 2 of the 5 pairs asked"));
    }

    #[test]
    fn the_tail_of_trials_csv_returns_each_whole_row_once() {
        let dir = std::env::temp_dir().join(format!("affectrl-tail-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("trials.csv");
        let mut tail = TrialTail::new(path.clone());
        // Not written yet: nothing, no error.
        assert!(tail.poll().unwrap().is_empty());
        let row = |trial: u32| TrialRecord {
            setting: affectrl_shared::config::Setting::A,
            run: 0,
            trial,
            steps: 100 + trial,
            censored: false,
            social_steps: 0,
            missing_affect: 0,
            wall_s: 0.001,
        };
        use std::io::Write;
        let mut f = std::fs::File::create(&path).unwrap();
        write!(f, "{}\n{}\n", TrialRecord::CSV_HEADER, row(1).to_csv()).unwrap();
        // Half a row: held back until its line ends.
        let second = row(2).to_csv();
        write!(f, "{}", &second[..5]).unwrap();
        let got = tail.poll().unwrap();
        assert_eq!(got.iter().map(|r| r.trial).collect::<Vec<_>>(), vec![1]);
        write!(f, "{}\n{}\n", &second[5..], row(3).to_csv()).unwrap();
        let got = tail.poll().unwrap();
        assert_eq!(
            got.iter().map(|r| (r.trial, r.steps)).collect::<Vec<_>>(),
            vec![(2, 102), (3, 103)]
        );
        assert!(tail.poll().unwrap().is_empty());
        writeln!(f, "not,a,row").unwrap();
        assert!(tail.poll().is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
