//! `affectrl power` (the power of each claim against runs a setting, resampled from
//! results folders) and `affectrl plan` (a study's participant time and power).

use super::ExitStatus;
use crate::analysis::plan::{parse_settings, plan, plan_text, Study};
use crate::analysis::power::{DEFAULT_RESAMPLES, DEFAULT_SEED};
use crate::analysis::power_report::{labels, power_of, read_folder, write_power};
use crate::analysis::report::command_line;
use crate::progress::{format_duration, interval_from_env};
use crate::study::file::StudyFile;
use anyhow::bail;
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct PowerArgs {
    /// Where power.csv, power.md and power-LABEL.{png,svg} go.
    #[arg(long)]
    pub out: PathBuf,
    /// Runs a setting to resample, comma-separated (each at most the runs of every
    /// folder).
    #[arg(long, value_delimiter = ',', default_value = "5,10,15,20,30,50,100")]
    pub n: Vec<usize>,
    /// Resamples per n.
    #[arg(long, default_value_t = DEFAULT_RESAMPLES)]
    pub resamples: usize,
    /// Seed of the resampling (the same seed gives the same numbers).
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// The n of power.md's table of all folders side by side.
    #[arg(long, default_value_t = 15)]
    pub compare: usize,
    /// Results folders of `reproduce` (the oracle's, each face set's).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
}

#[derive(Args)]
pub struct PlanArgs {
    /// A participant study file (TOML), read and checked as `affectrl study` reads it;
    /// the plan uses its `participant`, `settings`, `runs_per_setting` and
    /// `social_step_s`. --settings, --runs and --social-step-s override them.
    #[arg(long)]
    pub study: Option<PathBuf>,
    /// The study's social settings, comma-separated (as `reproduce --settings`).
    #[arg(long, value_delimiter = ',')]
    pub settings: Option<Vec<String>>,
    /// Runs a setting (as `reproduce --runs`).
    #[arg(long)]
    pub runs: Option<usize>,
    /// Seconds a participant spends on one social step [default: 1].
    #[arg(long)]
    pub social_step_s: Option<f64>,
    /// The classifier's accuracy (a face set's from its faces.md, or one measured on a
    /// rehearsal; 1 = the oracle). Needed with more than one folder.
    #[arg(long)]
    pub accuracy: Option<f64>,
    /// Resamples.
    #[arg(long, default_value_t = DEFAULT_RESAMPLES)]
    pub resamples: usize,
    /// Seed of the resampling.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Results folders of `reproduce` at known accuracies (the oracle's, face sets').
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
}

/// Resampling progress: a bar on a terminal, else a plain line every ~30 s.
struct Progress {
    bar: Option<ProgressBar>,
    what: String,
    start: Instant,
    every: Duration,
    next: Duration,
}

impl Progress {
    fn new(what: String, total: usize) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = ProgressBar::with_draw_target(Some(total as u64), ProgressDrawTarget::stderr());
            b.set_style(
                ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} resamples, {eta} left")
                    .expect("a valid template"),
            );
            b.set_message(what.clone());
            b
        });
        let every = interval_from_env();
        Progress {
            bar,
            what,
            start: Instant::now(),
            every,
            next: every,
        }
    }

    fn update(&mut self, done: usize, total: usize) {
        if let Some(b) = &self.bar {
            b.set_position(done as u64);
            return;
        }
        let t = self.start.elapsed();
        if t >= self.next {
            self.next = t + self.every;
            affectrl_ipc::say!(
                "progress: {}: {done}/{total} resamples, {} elapsed",
                self.what,
                format_duration(t)
            );
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Resample each folder and write the tables and figures.
pub fn power(args: PowerArgs) -> anyhow::Result<ExitStatus> {
    let labels = labels(&args.dirs);
    let mut sources = Vec::new();
    for (dir, label) in args.dirs.iter().zip(labels) {
        let folder = read_folder(dir)?;
        let mut p = Progress::new(label.clone(), args.n.len() * args.resamples);
        let src = power_of(
            &folder,
            label,
            &args.n,
            args.resamples,
            args.seed,
            &mut |d, t| p.update(d, t),
        )?;
        p.finish();
        affectrl_ipc::say!(
            "{}: {} paired runs, {} claims, {} resamples at each of n = {:?}",
            dir.display(),
            src.runs,
            src.observed.len(),
            args.resamples,
            args.n
        );
        sources.push(src);
    }
    let argv: Vec<String> = std::env::args().collect();
    let command = command_line(&argv).unwrap_or_else(|| "affectrl power".into());
    let files = write_power(&args.out, &sources, args.compare, &command)?;
    print!(
        "{}",
        crate::analysis::power_report::power_markdown(&sources, args.compare, &command)
    );
    for f in &files {
        println!("{}", f.display());
    }
    Ok(0)
}

/// Print a study's expected participant time and power.
pub fn plan_study(args: PlanArgs) -> anyhow::Result<ExitStatus> {
    let file = args
        .study
        .as_deref()
        .map(StudyFile::from_file)
        .transpose()?;
    let settings = match (&args.settings, &file) {
        (Some(s), _) => parse_settings(s, "--settings")?,
        (None, Some(f)) => f.settings.clone(),
        (None, None) => {
            bail!("no settings: give --settings a,b,c or a --study file with settings = [...]")
        }
    };
    let runs = match (args.runs, &file) {
        (Some(r), _) => r,
        (None, Some(f)) => f.runs_per_setting as usize,
        (None, None) => {
            bail!("no runs a setting: give --runs N or a --study file with runs_per_setting = N")
        }
    };
    let social_step_s = args
        .social_step_s
        .or(file.as_ref().map(|f| f.social_step_s))
        .unwrap_or(1.0);
    if !(social_step_s.is_finite() && social_step_s > 0.0) {
        bail!("--social-step-s {social_step_s} is not a time > 0 s");
    }
    let study = Study {
        participant: file.map(|f| f.participant),
        settings,
        runs,
        social_step_s,
    };
    let folders = args
        .dirs
        .iter()
        .map(|d| read_folder(d))
        .collect::<anyhow::Result<Vec<_>>>()?;
    // One bar per folder resampled (at most two: those around the accuracy).
    let mut p = Progress::new("plan".into(), args.resamples);
    let result = plan(
        study,
        args.accuracy,
        &folders,
        args.resamples,
        args.seed,
        &mut |d, t| p.update(d, t),
    )?;
    p.finish();
    print!("{}", plan_text(&result));
    Ok(0)
}
