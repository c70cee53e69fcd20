//! Many runs on all cores: runs are independent (each seeded from (seed, run)), handed
//! out to worker threads one at a time; records flow to the one writer in completion
//! order and trials.csv is sorted when the sweep ends.

use crate::results::ResultsDir;
use crate::runs::experiment::{run_one, TrialRecord};
use affect_proc::FacesTally;
use affectrl_shared::config::{Config, Setting};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

/// One unit of work: a run of a setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Job {
    pub setting: Setting,
    pub run: u32,
}

enum Event {
    Trial(TrialRecord),
    RunDone {
        setting: Setting,
        steps: u64,
        faces: Option<Box<FacesTally>>,
    },
    Failed(String),
}

/// What a finished sweep did.
#[derive(Debug, Clone)]
pub struct SweepSummary {
    pub runs: usize,
    pub steps: u64,
    pub wall_s: f64,
    /// For a `faces:DIR` source: what it showed and read, per setting, over the runs
    /// this sweep ran (not those resumed from disk).
    pub faces: BTreeMap<Setting, FacesTally>,
}

impl SweepSummary {
    pub fn steps_per_s(&self) -> f64 {
        self.steps as f64 / self.wall_s.max(1e-9)
    }
}

/// Progress callbacks (a progress bar, or nothing).
pub trait Progress {
    fn run_done(&mut self, _runs_done: usize, _runs_total: usize, _steps: u64) {}
    /// A trial was written (for trial-level rates and time left).
    fn trial_done(&mut self, _record: &TrialRecord) {}
}

pub struct NoProgress;
impl Progress for NoProgress {}

/// Run `jobs` on `threads` workers, writing into `results`. Jobs already complete in
/// the results folder are skipped. `stop` ends the sweep early (Ctrl-C): finished runs
/// stay on disk, unfinished ones are redone by the next call.
pub fn run_sweep(
    config: &Config,
    jobs: &[Job],
    threads: usize,
    results: &mut ResultsDir,
    progress: &mut dyn Progress,
    stop: &AtomicBool,
) -> anyhow::Result<SweepSummary> {
    let todo: Vec<Job> = jobs
        .iter()
        .copied()
        .filter(|j| !results.done.contains(&(j.setting, j.run)))
        .collect();
    let started = Instant::now();
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<Event>();
    let threads = threads.clamp(1, todo.len().max(1));
    let mut steps = 0u64;
    let mut runs_done = 0usize;
    let mut first_error: Option<String> = None;
    let mut faces: BTreeMap<Setting, FacesTally> = BTreeMap::new();
    std::thread::scope(|scope| {
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, todo) = (&next, &todo);
            scope.spawn(move || loop {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = todo.get(i) else { return };
                let result = run_one(config, job.setting, job.run, |r| {
                    if stop.load(Ordering::Relaxed) {
                        anyhow::bail!("stopped");
                    }
                    tx.send(Event::Trial(*r))
                        .map_err(|_| anyhow::anyhow!("writer gone"))
                });
                let event = match result {
                    Ok(summary) => Event::RunDone {
                        setting: job.setting,
                        steps: summary.steps,
                        faces: summary.faces.map(Box::new),
                    },
                    Err(_) if stop.load(Ordering::Relaxed) => return,
                    Err(e) => {
                        Event::Failed(format!("setting {} run {}: {e:#}", job.setting, job.run))
                    }
                };
                if tx.send(event).is_err() {
                    return;
                }
            });
        }
        drop(tx);
        for event in rx {
            match event {
                Event::Trial(r) => {
                    if let Err(e) = results.append(&r) {
                        first_error.get_or_insert(format!("{e:#}"));
                        stop.store(true, Ordering::Relaxed);
                    }
                    progress.trial_done(&r);
                }
                Event::RunDone {
                    setting,
                    steps: s,
                    faces: tally,
                } => {
                    steps += s;
                    if let Some(t) = tally {
                        faces.entry(setting).or_default().add(&t);
                    }
                    runs_done += 1;
                    if let Err(e) = results.sync() {
                        first_error.get_or_insert(format!("{e:#}"));
                        stop.store(true, Ordering::Relaxed);
                    }
                    progress.run_done(runs_done, todo.len(), steps);
                }
                Event::Failed(msg) => {
                    first_error.get_or_insert(msg);
                    stop.store(true, Ordering::Relaxed);
                }
            }
        }
    });
    if let Some(e) = first_error {
        anyhow::bail!(e);
    }
    Ok(SweepSummary {
        runs: runs_done,
        steps,
        wall_s: started.elapsed().as_secs_f64(),
        faces,
    })
}

/// The jobs of `settings` × runs 0..runs.
pub fn all_jobs(settings: &[Setting], runs: u32) -> Vec<Job> {
    settings
        .iter()
        .flat_map(|&setting| (0..runs).map(move |run| Job { setting, run }))
        .collect()
}
