//! `affectrl reproduce`: the chapter's experiment in one command. Runs of the settings
//! none, a, b and c go into one pool of jobs (one run a job) on all cores, into one
//! results folder; when every run is done the figures and the summary are written.
//!
//! Nothing is lost: every finished run is synced to disk before it counts, Ctrl-C stops
//! after the trials in flight, and the same command run again resumes (finished runs
//! are kept, partial ones go on from their last checkpoints; runs are deterministic,
//! and trials.csv is sorted at the end, so the numbers equal an uninterrupted sweep's).
//! `--shard I/N` runs one slice of the runs for `affectrl merge` to join.
//!
//! In-process, settings none, a and b play their shared first trials once per run
//! (`runs::sweep`; trials 1-19 by default): the rows are those of playing each alone.
//!
//! With `--ipc` the runs go over the process trio instead ([`ipc_sweep`]): one session
//! per setting (none, a, b, c, in that order; the agents of a session step in batches),
//! into the same results folder, with the same progress, resume and shards, and the
//! same trials.csv as in-process (the wall-time column aside).
//!
//! With `--affect faces:DIR` it also writes `faces.csv` and `faces.md`: the confusion
//! matrix of intended vs read expression and the effective social reward, over the
//! runs it ran (`analysis::faces`).

use crate::analysis::faces::{write_faces_report, Speed};
use crate::analysis::report::{read_meta, write_report, Report};
use crate::analysis::stats::Verdict;
use crate::progress::Reporter;
use crate::results::shard::Shard;
use crate::results::{ResultsDir, TrialRecord};
use crate::runs::launcher::{
    default_agents, launch_into, Ending, LaunchOptions, MAX_DEFAULT_AGENTS,
};
use crate::runs::sweep::{run_sweep, Job, Progress, SweepSummary};
use affect_proc::{FaceSet, LiveOptions};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::source_spec::SourceSpec;
use agent_proc::Schedule;
use anyhow::bail;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Runs per setting unless `--runs` says otherwise (the chapter's non-social count).
pub const DEFAULT_RUNS: u32 = 200;
/// Results folder unless `--out` says otherwise.
pub const DEFAULT_OUT: &str = "results/reproduce";

/// Everything `reproduce` needs; `config.experiment.runs` is the runs per setting.
pub struct Options {
    pub config: Config,
    pub out: PathBuf,
    pub threads: usize,
    pub shard: Option<Shard>,
    /// Show progress on stderr: a bar on a terminal, else a line every 30 s (`progress`).
    pub progress: bool,
    /// Over the process trio instead of in this process.
    pub ipc: Option<IpcSweep>,
}

/// How `reproduce --ipc` runs its sessions (the config's `[ipc]` says how they wait).
#[derive(Debug, Clone)]
pub struct IpcSweep {
    /// Agents of each session (`--agents`; default [`default_agents`] of the
    /// session's runs).
    pub agents: Option<u32>,
    /// World/agent process pairs of each session (`--pairs`).
    pub pairs: u32,
    /// Session id of every session, one after the other (default: a fresh one each).
    pub session: Option<String>,
    /// Where the child binaries are (default: next to the current executable).
    pub bin_dir: Option<PathBuf>,
    /// Learner threads of each agent process (`--threads`).
    pub threads: u32,
}

/// How a reproduction ended.
pub enum Outcome {
    /// Every run of the shard (or of the whole sweep) is on disk.
    Finished {
        sweep: SweepSummary,
        /// Runs found complete on disk when the folder was opened.
        resumed: usize,
        /// None for a shard: the report waits for `affectrl merge`.
        report: Option<Box<Report>>,
    },
    /// Stopped by Ctrl-C; the finished runs are kept.
    Interrupted { runs_done: usize, runs_left: usize },
}

/// The jobs of a reproduction, interleaved (run 0 of none, a, b, c, then run 1, …) so
/// that an interrupted sweep has comparable numbers of runs of every setting.
pub fn reproduction_jobs(runs: u32) -> Vec<Job> {
    (0..runs)
        .flat_map(|run| {
            Setting::ALL
                .into_iter()
                .map(move |setting| Job { setting, run })
        })
        .collect()
}

/// Run (or resume) a reproduction and, unless it is a shard, write its report.
pub fn reproduce(opts: &Options, stop: &AtomicBool) -> anyhow::Result<Outcome> {
    let config = &opts.config;
    config.validate()?;
    if opts.ipc.is_some() && matches!(config.affect.source, SourceSpec::Faces(_)) {
        bail!(
            "reproduce --ipc with affect.source = \"{}\": the faces report (faces.csv, faces.md) is counted in-process only; drop --ipc",
            config.affect.source
        );
    }
    if let Some(meta) = read_meta(&opts.out)? {
        let had = meta.shard;
        if had != opts.shard {
            let show = |s: Option<Shard>| {
                s.map_or("all runs (no --shard)".to_string(), |s| {
                    format!("shard {s}")
                })
            };
            bail!(
                "results folder {} holds {}, not {}; rerun with the same --shard or choose another --out",
                opts.out.display(),
                show(had),
                show(opts.shard)
            );
        }
    }
    let mut results = ResultsDir::open(&opts.out, config, &Setting::ALL)?;
    results.set_shard(opts.shard)?;
    let mut jobs = reproduction_jobs(config.experiment.runs);
    if let Some(shard) = opts.shard {
        jobs = shard.jobs(&jobs);
    }
    let resumed = jobs
        .iter()
        .filter(|j| results.done.contains(&(j.setting, j.run)))
        .count();
    let todo = jobs.len() - resumed;
    let mut bar = Reporter::new(opts.progress, todo, config.experiment.trials, resumed);
    let sweep = match &opts.ipc {
        None => run_sweep(config, &jobs, opts.threads, &mut results, &mut bar, stop)?,
        Some(plan) => ipc_sweep(config, &jobs, plan, &mut results, &mut bar)?,
    };
    bar.finish();
    let stopped = stop.load(Ordering::SeqCst) || affectrl_ipc::stop_requested();
    if stopped && sweep.runs < todo {
        return Ok(Outcome::Interrupted {
            runs_done: resumed + sweep.runs,
            runs_left: todo - sweep.runs,
        });
    }
    let dir = results.path().to_path_buf();
    results.finish(sweep.steps, sweep.played_steps, sweep.wall_s)?;
    let mut report = match opts.shard {
        Some(_) => None,
        None => Some(Box::new(write_report(&dir, &dir)?)),
    };
    if !sweep.faces.is_empty() {
        // The set this process read (the cache gives the same one back).
        let set = match &config.affect.source {
            SourceSpec::Faces(d) => Some(FaceSet::cached(d, &LiveOptions::for_config(config))?),
            _ => None,
        };
        let files = write_faces_report(
            &dir,
            &config.affect,
            &sweep.faces,
            sweep.runs,
            resumed,
            set.as_deref(),
            Some(Speed {
                steps: sweep.played_steps,
                wall_s: sweep.wall_s,
            }),
        )?;
        if let Some(r) = report.as_mut() {
            r.files.extend(files);
        }
    }
    Ok(Outcome::Finished {
        sweep,
        resumed,
        report,
    })
}

/// Progress of one session of an IPC sweep, counted into the whole sweep's.
struct SessionProgress<'a> {
    inner: &'a mut dyn Progress,
    runs_before: usize,
    steps_before: u64,
    runs_total: usize,
}

impl Progress for SessionProgress<'_> {
    fn run_done(&mut self, runs_done: usize, _runs_total: usize, steps: u64) {
        self.inner.run_done(
            self.runs_before + runs_done,
            self.runs_total,
            self.steps_before + steps,
        );
    }
    fn trial_done(&mut self, record: &TrialRecord) {
        self.inner.trial_done(record);
    }
}

/// The jobs not yet on disk, over the process trio: one session per setting (in the
/// order of `Setting::ALL`) playing that setting's runs. Stops after a session that
/// was interrupted (the stop flag of `affectrl_ipc::stop_requested` is then set) and
/// fails with the line of a session that failed; finished runs stay on disk either way.
pub fn ipc_sweep(
    config: &Config,
    jobs: &[Job],
    plan: &IpcSweep,
    results: &mut ResultsDir,
    progress: &mut dyn Progress,
) -> anyhow::Result<SweepSummary> {
    let started = Instant::now();
    let todo: Vec<Job> = jobs
        .iter()
        .copied()
        .filter(|j| !results.done.contains(&(j.setting, j.run)))
        .collect();
    let mut progress = SessionProgress {
        inner: progress,
        runs_before: 0,
        steps_before: 0,
        runs_total: todo.len(),
    };
    let mut played = 0u64;
    let from_checkpoints: std::collections::BTreeSet<Job> = results
        .resume
        .keys()
        .map(|&(setting, run)| Job { setting, run })
        .collect();
    for (share, shared_trials, runs) in trio_sessions(config, &todo, &from_checkpoints)? {
        if affectrl_ipc::stop_requested() {
            break;
        }
        let mut session_config = config.clone();
        // The lead: a social setting, so that the source judges the shared trials as it
        // does in a social setting (as in-process sweeps do).
        session_config.experiment.setting = share
            .iter()
            .copied()
            .find(|&s| s != Setting::None)
            .unwrap_or(share[0]);
        let names: Vec<&str> = share.iter().map(|s| s.name()).collect();
        let options = LaunchOptions {
            config: session_config,
            out: results.path().to_path_buf(),
            agents: plan
                .agents
                .unwrap_or_else(|| default_agents(config, runs.len() as u32)),
            pairs: plan.pairs,
            session: plan.session.clone(),
            bin_dir: plan.bin_dir.clone(),
            hold_for_clients: 0,
            threads: plan.threads,
            share: if share.len() > 1 {
                share.clone()
            } else {
                Vec::new()
            },
            shared_trials,
        };
        let (ending, summary) = launch_into(&options, results, &runs, &mut progress)?;
        results.record_waits(&summary.waits);
        results.record_affect_restarts(summary.affect_restarts, summary.missing_affect);
        results.record_pair_restarts(summary.pair_restarts, summary.replayed);
        progress.runs_before += summary.runs;
        progress.steps_before += summary.steps;
        played += summary.played_steps;
        match ending {
            Ending::Finished => {}
            Ending::Interrupted(_) => break,
            Ending::Failed(line) => {
                results.sync()?;
                bail!(
                    "setting {}: {line}; the finished runs are in {}; rerun the same command to resume",
                    names.join(", "),
                    results.path().display()
                );
            }
        }
    }
    Ok(SweepSummary {
        runs: progress.runs_before,
        steps: progress.steps_before,
        played_steps: played,
        wall_s: started.elapsed().as_secs_f64(),
        faces: Default::default(),
    })
}

/// One session of an IPC sweep: its settings, the trials they share (0 alone), its runs.
type TrioSession = (Vec<Setting>, u32, Vec<u32>);

/// The sessions of an IPC sweep over `todo`: first, the runs whose settings all still
/// to play share their first trials (`Schedule::shared_trials`: none, a and b before
/// the first critical period) in one session per group of settings, which plays those
/// trials once and forks the rest (as in-process sweeps do; not for a live source,
/// which cannot be copied, nor while the affect process records, nor for a run that
/// goes on from a checkpoint: it is past them); then each setting's other runs in a
/// session of its own, in the order of `Setting::ALL`. Each item: the settings, the
/// shared trials (0 alone), the runs.
fn trio_sessions(
    config: &Config,
    todo: &[Job],
    from_checkpoints: &std::collections::BTreeSet<Job>,
) -> anyhow::Result<Vec<TrioSession>> {
    let mut left: std::collections::BTreeSet<Job> = todo.iter().copied().collect();
    let mut out: Vec<TrioSession> = Vec::new();
    let live = config.affect.source.is_live();
    let recording = std::env::var_os("AFFECTRL_AFFECT_RECORD").is_some();
    if !live && !recording {
        let mut runs: Vec<u32> = todo.iter().map(|j| j.run).collect();
        runs.sort_unstable();
        runs.dedup();
        for run in runs {
            let mut group: Vec<Setting> = Vec::new();
            for setting in Setting::ALL {
                let job = Job { setting, run };
                if !left.contains(&job) || from_checkpoints.contains(&job) {
                    continue;
                }
                group.push(setting);
                if Schedule::shared_trials(config, &group) == 0 {
                    group.pop();
                }
            }
            let shared = Schedule::shared_trials(config, &group)
                .min(config.experiment.trials.saturating_sub(1));
            if group.len() < 2 || shared == 0 {
                continue;
            }
            for &setting in &group {
                left.remove(&Job { setting, run });
            }
            match out.iter_mut().find(|(g, t, _)| *g == group && *t == shared) {
                Some((_, _, rs)) => rs.push(run),
                None => out.push((group, shared, vec![run])),
            }
        }
    }
    for setting in Setting::ALL {
        let runs: Vec<u32> = todo
            .iter()
            .filter(|j| j.setting == setting && left.contains(j))
            .map(|j| j.run)
            .collect();
        if !runs.is_empty() {
            out.push((vec![setting], 0, runs));
        }
    }
    Ok(out)
}

/// A few lines for the terminal: the verdicts and where the files are.
pub fn outcome_text(opts: &Options, outcome: &Outcome) -> String {
    let mut s = String::new();
    match outcome {
        Outcome::Interrupted {
            runs_done,
            runs_left,
        } => {
            let _ = writeln!(
                s,
                "interrupted: {runs_done} runs on disk, {runs_left} left; run the same command again to resume {}",
                opts.out.display()
            );
        }
        Outcome::Finished {
            sweep,
            resumed,
            report,
        } => {
            let how = match &opts.ipc {
                None => format!("{} threads", opts.threads),
                Some(p) => format!(
                    "over the process trio, {} in {} world/agent process pairs per setting, {} learner threads each",
                    match p.agents {
                        Some(n) => format!("{n} agents"),
                        None => format!(
                            "the runs spread evenly over at most {MAX_DEFAULT_AGENTS} agents"
                        ),
                    },
                    p.pairs,
                    p.threads
                ),
            };
            let played = if sweep.played_steps < sweep.steps {
                format!(
                    " ({} played: the trials settings share, played once)",
                    sweep.played_steps
                )
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                "{} runs ({} resumed from disk), {} steps{played} in {:.1} s: {:.0} steps/s played ({how})",
                sweep.runs + resumed,
                resumed,
                sweep.steps,
                sweep.wall_s,
                sweep.steps_per_s(),
            );
            match report {
                None => {
                    let _ = writeln!(
                        s,
                        "shard {} done in {}; when every shard is done: affectrl merge OUT DIR...",
                        opts.shard.map_or(String::new(), |x| x.to_string()),
                        opts.out.display()
                    );
                }
                Some(r) => {
                    for c in &r.analysis.claims {
                        let mark = match c.verdict {
                            Verdict::Holds => "holds",
                            Verdict::Inconclusive => "inconclusive",
                            Verdict::DoesNotHold => "DOES NOT HOLD",
                            Verdict::NotTestable => "not testable",
                        };
                        let _ = writeln!(s, "  {}: {} — {mark}", c.setting, c.claim);
                    }
                    let _ = writeln!(
                        s,
                        "report: {} ({} files)",
                        opts.out.join(crate::analysis::report::SUMMARY_MD).display(),
                        r.files.len()
                    );
                }
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_interleave_the_settings_run_by_run() {
        let jobs = reproduction_jobs(2);
        let got: Vec<(Setting, u32)> = jobs.iter().map(|j| (j.setting, j.run)).collect();
        assert_eq!(
            got,
            vec![
                (Setting::None, 0),
                (Setting::A, 0),
                (Setting::B, 0),
                (Setting::C, 0),
                (Setting::None, 1),
                (Setting::A, 1),
                (Setting::B, 1),
                (Setting::C, 1),
            ]
        );
    }
}
