//! Many runs on all cores: runs are independent (each seeded from (seed, run)), handed
//! out to worker threads one at a time; records flow to the one writer in completion
//! order and trials.csv is sorted when the sweep ends.
//!
//! Settings whose runs are the same run in their first trials (none, a and b before
//! the critical period; `Schedule::shared_trials`) play those trials once: the worker
//! writes their records under each setting, forks the learner (and the affect source
//! that judged them) and queues the rest of each setting's run. The rows equal those of
//! playing each setting alone, wall time aside (a shared trial's row carries the time
//! of its one play); `SweepSummary::played_steps` counts the steps played.

use crate::results::ResultsDir;
use crate::runs::experiment::{
    run_after_shared, run_checkpointed, run_one, run_shared, Checkpoints, RunSummary, SharedStart,
    TrialRecord,
};
use affect_proc::FacesTally;
use affectrl_shared::config::{Config, Setting};
use agent_proc::RunCheckpoint;
use agent_proc::Schedule;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Condvar, Mutex};
use std::time::Instant;

pub use crate::results::{all_jobs, Job};

/// What a worker thread does next.
enum Work {
    /// A run of one setting, from its first trial or from its checkpoint.
    Whole(Job, Option<Box<RunCheckpoint>>),
    /// The first `trials` trials of `run`, played once for all of `settings` (they are
    /// the same trials there, `Schedule::shared_trials`); the rest of each setting's
    /// run goes back to the front of the queue.
    Shared {
        run: u32,
        settings: Vec<Setting>,
        trials: u32,
    },
    /// The rest of a shared run in one setting. The thread that plays it forks it from
    /// the shared start, so that what it writes every step was allocated by that thread
    /// (forked by the thread that played the shared trials, the rests of a and b ran
    /// at 60-90 % speed: cache lines shared with what that thread went on writing).
    Rest {
        setting: Setting,
        start: Arc<Mutex<SharedStart>>,
    },
}

/// The work of `jobs`, in their order: the settings of a run that share their first
/// trials become one `Shared` item where the first of them was (none, a and b share
/// trials 1-19 by default: 8.6 % of `reproduce`'s steps), the others `Whole`.
fn plan(config: &Config, jobs: &[Job]) -> VecDeque<Work> {
    let mut work = VecDeque::new();
    let mut planned: BTreeSet<Job> = BTreeSet::new();
    for (i, job) in jobs.iter().enumerate() {
        if planned.contains(job) {
            continue;
        }
        let mut group = vec![job.setting];
        for later in &jobs[i + 1..] {
            if later.run != job.run || group.contains(&later.setting) || planned.contains(later) {
                continue;
            }
            group.push(later.setting);
            if Schedule::shared_trials(config, &group) == 0 {
                group.pop();
            }
        }
        // Each setting plays at least its last trial itself (it is what forks).
        let shared = Schedule::shared_trials(config, &group).min(config.experiment.trials - 1);
        if group.len() == 1 || shared == 0 {
            work.push_back(Work::Whole(*job, None));
        } else {
            planned.extend(group.iter().map(|&setting| Job {
                setting,
                run: job.run,
            }));
            work.push_back(Work::Shared {
                run: job.run,
                trials: shared,
                settings: group,
            });
        }
    }
    work
}

enum Event {
    Trial(TrialRecord),
    /// A run's state after one of its trials, sent after that trial's record.
    Checkpoint(Box<RunCheckpoint>),
    RunDone {
        setting: Setting,
        run: u32,
        /// Steps of the run's trials, shared ones included.
        steps: u64,
        faces: Option<Box<FacesTally>>,
    },
    /// Steps this sweep played (a shared trial once).
    Played(u64),
    Failed(String),
}

/// What a finished sweep did.
#[derive(Debug, Clone)]
pub struct SweepSummary {
    pub runs: usize,
    /// Steps of the trials it wrote (what trials.csv's rows add up to).
    pub steps: u64,
    /// Steps it played: fewer than `steps` when settings shared trials.
    pub played_steps: u64,
    pub wall_s: f64,
    /// For a `faces:DIR` source: what it showed and read, per setting, over the runs
    /// this sweep ran (not those resumed from disk).
    pub faces: BTreeMap<Setting, FacesTally>,
}

impl SweepSummary {
    /// Steps played per second of wall time: the speed of the machine and the code.
    pub fn steps_per_s(&self) -> f64 {
        self.played_steps as f64 / self.wall_s.max(1e-9)
    }
}

pub use crate::progress::{NoProgress, Progress};

/// The queue of a sweep's workers: a worker that finds it empty waits while shared
/// trials are being played, since their rests come back to it.
struct Queue {
    state: Mutex<(VecDeque<Work>, usize)>,
    changed: Condvar,
}

impl Queue {
    /// The next work, or None when there is none and none will come.
    fn next(&self, stop: &AtomicBool) -> Option<Work> {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            if let Some(work) = state.0.pop_front() {
                if matches!(work, Work::Shared { .. }) {
                    state.1 += 1;
                }
                return Some(work);
            }
            if state.1 == 0 {
                return None;
            }
            state = self.changed.wait(state).unwrap_or_else(|e| e.into_inner());
        }
    }

    /// A `Shared` item is over: its rests (if it got that far) go to the front.
    fn shared_done(&self, rests: Vec<Work>) {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        for rest in rests.into_iter().rev() {
            state.0.push_front(rest);
        }
        state.1 -= 1;
        self.changed.notify_all();
    }

    /// Wake the waiting workers (the sweep stops).
    fn wake(&self) {
        let _guard = self.state.lock().unwrap_or_else(|e| e.into_inner());
        self.changed.notify_all();
    }
}

/// Ends a `Shared` item on every way out of it (a panic too), so that no worker waits
/// for rests that will not come.
struct SharedGuard<'a> {
    queue: &'a Queue,
    rests: Option<Vec<Work>>,
}

impl Drop for SharedGuard<'_> {
    fn drop(&mut self) {
        self.queue
            .shared_done(self.rests.take().unwrap_or_default());
    }
}

/// Run `jobs` on `threads` workers, writing into `results`. Jobs already complete in
/// the results folder are skipped. The settings of a run that share their first trials
/// play them once ([`plan`]): the records and numbers are those of playing each alone.
/// `stop` ends the sweep early (Ctrl-C): finished runs stay on disk, unfinished ones
/// are redone by the next call.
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
    // Runs with a checkpoint go on from it, first; the others are planned.
    let (from_checkpoint, fresh): (Vec<Job>, Vec<Job>) = todo
        .iter()
        .partition(|j| results.resume.contains_key(&(j.setting, j.run)));
    let mut work = plan(config, &fresh);
    for job in from_checkpoint.iter().rev() {
        let state = results.resume.remove(&(job.setting, job.run)).map(Box::new);
        work.push_front(Work::Whole(*job, state));
    }
    let queue = Queue {
        state: Mutex::new((work, 0)),
        changed: Condvar::new(),
    };
    let (tx, rx) = mpsc::channel::<Event>();
    let threads = threads.clamp(1, todo.len().max(1));
    let (mut steps, mut played_steps) = (0u64, 0u64);
    let mut runs_done = 0usize;
    let mut first_error: Option<String> = None;
    let mut faces: BTreeMap<Setting, FacesTally> = BTreeMap::new();
    std::thread::scope(|scope| {
        for _ in 0..threads {
            let tx = tx.clone();
            let queue = &queue;
            scope.spawn(move || {
                while let Some(work) = queue.next(stop) {
                    if !do_work(config, work, queue, &tx, stop) {
                        stop.store(true, Ordering::Relaxed);
                        queue.wake();
                        return;
                    }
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
                        queue.wake();
                    }
                    progress.trial_done(&r);
                }
                Event::Checkpoint(state) => {
                    if let Err(e) = results.checkpoint(&state) {
                        first_error.get_or_insert(format!("{e:#}"));
                        stop.store(true, Ordering::Relaxed);
                        queue.wake();
                    }
                }
                Event::RunDone {
                    setting,
                    run,
                    steps: s,
                    faces: tally,
                } => {
                    steps += s;
                    if let Some(t) = tally {
                        faces.entry(setting).or_default().add(&t);
                    }
                    runs_done += 1;
                    if let Err(e) = results.run_done(setting, run) {
                        first_error.get_or_insert(format!("{e:#}"));
                        stop.store(true, Ordering::Relaxed);
                        queue.wake();
                    }
                    progress.run_done(runs_done, todo.len(), steps);
                }
                Event::Played(s) => played_steps += s,
                Event::Failed(msg) => {
                    first_error.get_or_insert(msg);
                    stop.store(true, Ordering::Relaxed);
                    queue.wake();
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
        played_steps,
        wall_s: started.elapsed().as_secs_f64(),
        faces,
    })
}

/// Do one piece of work, its events to `tx`. False when the sweep must end (a failure
/// was sent, the writer is gone, or it was stopped).
fn do_work(
    config: &Config,
    work: Work,
    queue: &Queue,
    tx: &mpsc::Sender<Event>,
    stop: &AtomicBool,
) -> bool {
    let send = |r: TrialRecord| {
        if stop.load(Ordering::Relaxed) {
            anyhow::bail!("stopped");
        }
        tx.send(Event::Trial(r))
            .map_err(|_| anyhow::anyhow!("writer gone"))
    };
    let finished = |setting: Setting, run: u32, result: anyhow::Result<RunSummary>, shared: u64| {
        let event = match result {
            Ok(summary) => {
                if tx.send(Event::Played(summary.steps)).is_err() {
                    return false;
                }
                Event::RunDone {
                    setting,
                    run,
                    steps: shared + summary.steps,
                    faces: summary.faces.map(Box::new),
                }
            }
            Err(_) if stop.load(Ordering::Relaxed) => return false,
            Err(e) => Event::Failed(format!("setting {setting} run {run}: {e:#}")),
        };
        let failed = matches!(event, Event::Failed(_));
        tx.send(event).is_ok() && !failed
    };
    // Each run's checkpoints go to the writer after its rows (one channel keeps the
    // order), which syncs trials.csv before it writes one.
    let every = config.checkpoint.every_trials;
    let checkpoints = || {
        (every > 0).then(|| {
            let tx = tx.clone();
            Checkpoints {
                every,
                keep: Box::new(move |state| {
                    tx.send(Event::Checkpoint(Box::new(state)))
                        .map_err(|_| anyhow::anyhow!("writer gone"))
                }),
            }
        })
    };
    match work {
        Work::Whole(job, from) => {
            let result = match checkpoints() {
                Some(c) => {
                    run_checkpointed(config, job.setting, job.run, from.as_deref(), c, |r| {
                        send(*r)
                    })
                }
                None => run_one(config, job.setting, job.run, |r| send(*r)),
            };
            finished(job.setting, job.run, result, 0)
        }
        Work::Rest { setting, start } => {
            let start = start.lock().unwrap_or_else(|e| e.into_inner());
            let (run, shared) = (start.run(), start.steps);
            let result = start.fork(config, setting).and_then(|mine| {
                drop(start);
                run_after_shared(config, setting, mine, checkpoints(), |r| send(*r))
            });
            finished(setting, run, result, shared)
        }
        Work::Shared {
            run,
            settings,
            trials,
        } => {
            let mut guard = SharedGuard { queue, rests: None };
            let lead = settings
                .iter()
                .copied()
                .find(|&s| s != Setting::None)
                .unwrap_or(settings[0]);
            let result = run_shared(config, lead, run, trials, |r| {
                settings
                    .iter()
                    .try_for_each(|&setting| send(TrialRecord { setting, ..*r }))
            })
            .map(|start| {
                let steps = start.steps;
                let start = Arc::new(Mutex::new(start));
                let rests = settings
                    .iter()
                    .map(|&setting| Work::Rest {
                        setting,
                        start: start.clone(),
                    })
                    .collect::<Vec<Work>>();
                (steps, rests)
            });
            match result {
                Ok((played, rests)) => {
                    guard.rests = Some(rests);
                    drop(guard);
                    tx.send(Event::Played(played)).is_ok()
                }
                Err(e) => {
                    drop(guard);
                    if stop.load(Ordering::Relaxed) {
                        return false;
                    }
                    let names: Vec<&str> = settings.iter().map(|s| s.name()).collect();
                    let _ = tx.send(Event::Failed(format!(
                        "settings {} run {run}: {e:#}",
                        names.join(", ")
                    )));
                    false
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::results::{read_trials, TRIALS_FILE};
    use crate::runs::reproduce::reproduction_jobs as interleaved;
    use std::path::{Path, PathBuf};

    /// 8 short trials; a and b begin in trial 4 (they share trials 1-3 with none), c
    /// learns R.
    fn config(source: &str) -> Config {
        let mut c = Config::default();
        c.experiment.trials = 8;
        c.world.max_steps = 600;
        c.social.a.first = 4;
        c.social.a.last = 5;
        c.social.b.first = 4;
        c.social.b.last = 6;
        c.social.c.first = 3;
        c.social.c.last = 5;
        c.affect.source = source.parse().unwrap();
        c.affect.delay_steps = 2;
        c.affect.miss_probability = 0.2;
        c.affect.error_probability = 0.2;
        c
    }

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("affectrl-sweep-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// The sweep's rows (sorted, wall time zeroed) and summary.
    fn sweep(
        config: &Config,
        jobs: &[Job],
        threads: usize,
        dir: &Path,
    ) -> (Vec<TrialRecord>, SweepSummary) {
        let mut results = ResultsDir::open(dir, config, &Setting::ALL).unwrap();
        let stop = AtomicBool::new(false);
        let summary =
            run_sweep(config, jobs, threads, &mut results, &mut NoProgress, &stop).unwrap();
        results.sync().unwrap();
        let mut rows = read_trials(&dir.join(TRIALS_FILE)).unwrap();
        rows.iter_mut().for_each(|r| r.wall_s = 0.0);
        rows.sort_by_key(|r| (r.setting, r.run, r.trial));
        (rows, summary)
    }

    fn describe(work: &VecDeque<Work>) -> Vec<String> {
        work.iter()
            .map(|w| match w {
                Work::Whole(j, _) => format!("{} {}", j.setting, j.run),
                Work::Shared {
                    run,
                    settings,
                    trials,
                } => {
                    let names: Vec<&str> = settings.iter().map(|s| s.name()).collect();
                    format!("{} {run} share {trials}", names.join("+"))
                }
                Work::Rest { setting, .. } => format!("rest {setting}"),
            })
            .collect()
    }

    #[test]
    fn the_settings_of_a_run_that_share_trials_are_planned_together() {
        let c = config("oracle");
        assert_eq!(
            describe(&plan(&c, &interleaved(2))),
            ["none+a+b 0 share 3", "c 0", "none+a+b 1 share 3", "c 1"]
        );
        // What a resumed sweep has left: a run's a and b, another's none alone.
        let left = [
            Job {
                setting: Setting::A,
                run: 0,
            },
            Job {
                setting: Setting::C,
                run: 0,
            },
            Job {
                setting: Setting::B,
                run: 0,
            },
            Job {
                setting: Setting::None,
                run: 1,
            },
        ];
        assert_eq!(
            describe(&plan(&c, &left)),
            ["a+b 0 share 3", "c 0", "none 1"]
        );
        // Periods from trial 1 leave nothing to share; so does a sweep of one trial.
        let mut c1 = c.clone();
        c1.social.a.first = 1;
        c1.social.b.first = 1;
        assert_eq!(
            describe(&plan(&c1, &interleaved(1))),
            ["none 0", "a 0", "b 0", "c 0"]
        );
        let mut one = c.clone();
        one.experiment.trials = 1;
        one.social.a.first = 1;
        assert_eq!(
            describe(&plan(&one, &interleaved(1))),
            ["none 0", "a 0", "b 0", "c 0"]
        );
        // Periods past the last trial: all but the last trial shared.
        let mut late = c.clone();
        late.social.a = late.social.b;
        late.social.a.first = 9;
        late.social.b.first = 9;
        late.social.a.last = 9;
        late.social.b.last = 9;
        assert_eq!(
            describe(&plan(&late, &interleaved(1)))[0],
            "none+a+b 0 share 7"
        );
    }

    #[test]
    fn shared_trials_give_the_rows_each_setting_gives_alone_for_every_source() {
        for source in ["oracle", "noisy-oracle"] {
            let c = config(source);
            let (shared, summary) = sweep(
                &c,
                &interleaved(3),
                2,
                &scratch(&format!("shared-{source}")),
            );
            let mut alone = Vec::new();
            let mut alone_steps = 0;
            for setting in Setting::ALL {
                let jobs: Vec<Job> = (0..3).map(|run| Job { setting, run }).collect();
                let dir = scratch(&format!("alone-{source}-{setting}"));
                let (rows, s) = sweep(&c, &jobs, 1, &dir);
                assert_eq!(s.played_steps, s.steps, "one setting shares nothing");
                alone.extend(rows);
                alone_steps += s.steps;
            }
            assert_eq!(shared.len(), 4 * 3 * 8);
            assert_eq!(shared, alone, "{source}");
            assert!(shared
                .iter()
                .any(|r| r.social_steps > 0 && r.setting == Setting::A));
            // Trials 1-3 of none, a and b were played once.
            let prefix: u64 = shared
                .iter()
                .filter(|r| r.setting == Setting::None && r.trial <= 3)
                .map(|r| u64::from(r.steps))
                .sum();
            assert_eq!(summary.steps, alone_steps);
            assert_eq!(summary.played_steps, summary.steps - 2 * prefix, "{source}");
            assert_eq!(summary.runs, 12);
        }
    }

    #[test]
    fn a_run_that_fails_in_its_shared_trials_is_one_line_naming_its_settings() {
        let mut c = config("oracle");
        // A learning rate this large sends the networks to infinity at once.
        c.agent.learning_rate_start = 1e30;
        c.agent.learning_rate_end = 1e30;
        let dir = scratch("diverged");
        let mut results = ResultsDir::open(&dir, &c, &Setting::ALL).unwrap();
        let stop = AtomicBool::new(false);
        let e = run_sweep(&c, &interleaved(2), 2, &mut results, &mut NoProgress, &stop)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("settings none, a, b run 0: the agent diverged in run 0, trial ")
                || e.starts_with("setting c run 0: the agent diverged"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
    }
}
