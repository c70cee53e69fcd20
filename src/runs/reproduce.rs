//! `affectrl reproduce`: the chapter's experiment in one command. Runs of the settings
//! none, a, b and c go into one pool of jobs (one run a job) on all cores, into one
//! results folder; when every run is done the figures and the summary are written.
//!
//! Nothing is lost: every finished run is synced to disk before it counts, Ctrl-C stops
//! after the trials in flight, and the same command run again resumes (finished runs
//! are kept, partial ones redone from their start; runs are deterministic, and
//! trials.csv is sorted at the end, so the numbers equal an uninterrupted sweep's).
//! `--shard I/N` runs one slice of the runs for `affectrl merge` to join.
//!
//! With `--affect faces:DIR` it also writes `faces.csv` and `faces.md`: the confusion
//! matrix of intended vs read expression and the effective social reward, over the
//! runs it ran (`analysis::faces`).

use crate::analysis::faces::{write_faces_report, Speed};
use crate::analysis::report::{read_meta, write_report, Report};
use crate::analysis::stats::Verdict;
use crate::progress::Reporter;
use crate::results::shard::Shard;
use crate::results::ResultsDir;
use crate::runs::sweep::{run_sweep, Job, SweepSummary};
use affect_proc::{FaceSet, LiveOptions};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::source_spec::SourceSpec;
use anyhow::bail;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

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
    let sweep = run_sweep(config, &jobs, opts.threads, &mut results, &mut bar, stop)?;
    bar.finish();
    if stop.load(Ordering::SeqCst) && sweep.runs < todo {
        return Ok(Outcome::Interrupted {
            runs_done: resumed + sweep.runs,
            runs_left: todo - sweep.runs,
        });
    }
    let dir = results.path().to_path_buf();
    results.finish(sweep.steps, sweep.wall_s)?;
    let mut report = match opts.shard {
        Some(_) => None,
        None => Some(Box::new(write_report(&dir, &dir)?)),
    };
    if !sweep.faces.is_empty() {
        // The set this process read (the cache gives the same one back).
        let set = match config.affect.source_spec()? {
            SourceSpec::Faces(d) => Some(FaceSet::cached(&d, &LiveOptions::for_config(config))?),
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
                steps: sweep.steps,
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
            let _ = writeln!(
                s,
                "{} runs ({} resumed from disk), {} steps in {:.1} s: {:.0} steps/s ({} threads)",
                sweep.runs + resumed,
                resumed,
                sweep.steps,
                sweep.wall_s,
                sweep.steps_per_s(),
                opts.threads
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
