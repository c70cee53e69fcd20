//! The participant's time, before the study starts: each run's paced social steps
//! (the steps in the social cell during a critical period, which a live source slows to
//! `social_step_s` each) counted by playing the run in-process with the scripted oracle
//! (the same seeds; a person's answers change the learning and so the count somewhat),
//! times `social_step_s`; the other steps take microseconds. Breaks are planned
//! between runs from the study file's rule.

use crate::runs::experiment::run_one;
use crate::study::file::StudyFile;
use affectrl_shared::config::{Config, Setting};
use std::time::Duration;

/// One run of the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedRun {
    pub setting: Setting,
    pub run: u32,
    /// Paced social steps the oracle's run takes.
    pub paced_steps: u64,
    /// Their time at `social_step_s` each.
    pub seconds: f64,
    /// Steps of each trial before the critical period (trial 1 first; empty without a
    /// period). No affect counts before it, so the participant's run plays exactly
    /// these steps there: the gateway tells from them how far the feedback is.
    pub pre_trial_steps: Vec<u32>,
    /// A break is planned after this run.
    pub break_after: bool,
}

/// The whole plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Budget {
    pub runs: Vec<PlannedRun>,
    pub break_s: f64,
}

impl Budget {
    /// Seconds of task (paced steps) in all runs.
    pub fn task_s(&self) -> f64 {
        self.runs.iter().map(|r| r.seconds).sum()
    }
    pub fn breaks(&self) -> usize {
        self.runs.iter().filter(|r| r.break_after).count()
    }
    /// Task and breaks.
    pub fn total_s(&self) -> f64 {
        self.task_s() + self.breaks() as f64 * self.break_s
    }
    /// The plan in a few lines.
    pub fn text(&self) -> String {
        let mut per_setting: Vec<(Setting, u64, f64)> = Vec::new();
        for r in &self.runs {
            match per_setting.iter_mut().find(|(s, ..)| *s == r.setting) {
                Some(e) => {
                    e.1 += r.paced_steps;
                    e.2 += r.seconds;
                }
                None => per_setting.push((r.setting, r.paced_steps, r.seconds)),
            }
        }
        let mut out = String::new();
        for (s, steps, secs) in per_setting {
            out.push_str(&format!(
                "  setting {s}: {steps} paced social steps, {}\n",
                clock(secs)
            ));
        }
        out.push_str(&format!(
            "  {} breaks of {} each; expected participant time {} (task {})\n",
            self.breaks(),
            clock(self.break_s),
            clock(self.total_s()),
            clock(self.task_s())
        ));
        out
    }
}

/// "1 h 02 min" / "4 min 10 s" / "12 s".
pub fn clock(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    let (h, m, sec) = (s / 3600, (s / 60) % 60, s % 60);
    if h > 0 {
        format!("{h} h {m:02} min")
    } else if m > 0 {
        format!("{m} min {sec:02} s")
    } else {
        format!("{sec} s")
    }
}

/// The plan of `study` with the experiment `config` (its affect source replaced by
/// the oracle to count), playing the runs on the machine's cores.
pub fn plan(study: &StudyFile, config: &Config) -> anyhow::Result<Budget> {
    let mut oracle = config.clone();
    oracle.affect.source = affectrl_shared::source_spec::SourceSpec::Oracle;
    let jobs: Vec<(Setting, u32)> = study
        .settings
        .iter()
        .flat_map(|s| (0..study.runs_per_setting).map(move |r| (*s, r)))
        .collect();
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(jobs.len().max(1));
    type Counted = (u64, Vec<u32>);
    let counted: Vec<anyhow::Result<Counted>> = std::thread::scope(|scope| {
        let chunks: Vec<Vec<(usize, (Setting, u32))>> = (0..threads)
            .map(|t| {
                jobs.iter()
                    .copied()
                    .enumerate()
                    .filter(|(i, _)| i % threads == t)
                    .collect()
            })
            .collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|chunk| {
                let oracle = &oracle;
                scope.spawn(move || {
                    chunk
                        .into_iter()
                        .map(|(i, (setting, run))| {
                            // The world paces a social step only while the
                            // critical period is on: setting c's learned reward
                            // after it needs no person.
                            let period = oracle.period(setting).map(|p| p.first..=p.last);
                            let mut paced = 0u64;
                            let mut pre = Vec::new();
                            run_one(oracle, setting, run, |r| {
                                if period.as_ref().is_some_and(|p| p.contains(&r.trial)) {
                                    paced += u64::from(r.social_steps);
                                }
                                if period.as_ref().is_some_and(|p| r.trial < *p.start()) {
                                    pre.push(r.steps);
                                }
                                Ok(())
                            })
                            .map(|_| (i, (paced, pre)))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        let mut out: Vec<anyhow::Result<Counted>> =
            (0..jobs.len()).map(|_| Ok((0, Vec::new()))).collect();
        for h in handles {
            for r in h.join().unwrap_or_default() {
                match r {
                    Ok((i, paced)) => out[i] = Ok(paced),
                    Err(e) => return vec![Err(e)],
                }
            }
        }
        out
    });
    let mut runs = Vec::with_capacity(jobs.len());
    for ((setting, run), paced) in jobs.iter().zip(counted) {
        let (paced_steps, pre_trial_steps) = paced?;
        runs.push(PlannedRun {
            setting: *setting,
            run: *run,
            paced_steps,
            seconds: paced_steps as f64 * study.social_step_s,
            pre_trial_steps,
            break_after: false,
        });
    }
    plan_breaks(&mut runs, study);
    Ok(Budget {
        runs,
        break_s: study.breaks.minutes * 60.0,
    })
}

/// Mark the runs after which the participant rests: after every run, or once
/// `every_minutes` of task passed since the last break (never after the last run).
pub fn plan_breaks(runs: &mut [PlannedRun], study: &StudyFile) {
    let every = study.breaks.every_minutes * 60.0;
    let mut since = 0.0;
    let last = runs.len().saturating_sub(1);
    for (i, r) in runs.iter_mut().enumerate() {
        since += r.seconds;
        let due = study.breaks.after_each_run || (every > 0.0 && since >= every);
        if due && i < last {
            r.break_after = true;
            since = 0.0;
        }
    }
}

/// How long `paced` steps take.
pub fn paced_time(paced: u64, social_step_s: f64) -> Duration {
    Duration::from_secs_f64(paced as f64 * social_step_s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::file::INIT_TEXT;

    fn runs(secs: &[f64]) -> Vec<PlannedRun> {
        secs.iter()
            .enumerate()
            .map(|(i, s)| PlannedRun {
                setting: Setting::A,
                run: i as u32,
                paced_steps: *s as u64,
                seconds: *s,
                pre_trial_steps: Vec::new(),
                break_after: false,
            })
            .collect()
    }

    #[test]
    fn a_break_comes_once_every_minutes_of_task_passed_and_never_after_the_last_run() {
        let mut study = StudyFile::from_toml(INIT_TEXT, "init").unwrap();
        study.breaks.every_minutes = 10.0;
        let mut r = runs(&[300.0, 300.0, 300.0, 400.0, 200.0, 600.0]);
        plan_breaks(&mut r, &study);
        let b: Vec<bool> = r.iter().map(|r| r.break_after).collect();
        assert_eq!(b, vec![false, true, false, true, false, false]);
        study.breaks.after_each_run = true;
        plan_breaks(&mut r, &study);
        assert!(r[..5].iter().all(|r| r.break_after) && !r[5].break_after);
    }

    #[test]
    fn the_budget_counts_paced_steps_of_the_critical_period_only() {
        let mut study = StudyFile::from_toml(INIT_TEXT, "init").unwrap();
        study.settings = vec![Setting::None, Setting::A];
        study.runs_per_setting = 1;
        study.social_step_s = 0.5;
        let mut config = study.experiment_config().unwrap();
        config.experiment.trials = 12;
        config.social.a.first = 3;
        config.social.a.last = 5;
        let b = plan(&study, &config).unwrap();
        assert_eq!(b.runs.len(), 2);
        assert_eq!(
            b.runs[0].paced_steps, 0,
            "no critical period in setting none"
        );
        assert!(b.runs[1].paced_steps > 0);
        assert_eq!(b.runs[1].seconds, b.runs[1].paced_steps as f64 * 0.5);
        assert!(b.runs[0].pre_trial_steps.is_empty());
        assert_eq!(b.runs[1].pre_trial_steps.len(), 2, "trials 1 and 2");
        assert!(b.runs[1].pre_trial_steps.iter().all(|s| *s > 0));
    }

    #[test]
    fn setting_c_counts_no_steps_after_its_critical_period() {
        let mut study = StudyFile::from_toml(INIT_TEXT, "init").unwrap();
        study.settings = vec![Setting::C];
        study.runs_per_setting = 1;
        let mut config = study.experiment_config().unwrap();
        config.experiment.trials = 40;
        config.social.c.first = 3;
        config.social.c.last = 8;
        let b = plan(&study, &config).unwrap();
        let mut oracle = config.clone();
        oracle.affect.source = affectrl_shared::source_spec::SourceSpec::Oracle;
        let (mut during, mut after) = (0u64, 0u64);
        crate::runs::experiment::run_one(&oracle, Setting::C, 0, |r| {
            if (3..=8).contains(&r.trial) {
                during += u64::from(r.social_steps);
            } else {
                after += u64::from(r.social_steps);
            }
            Ok(())
        })
        .unwrap();
        assert!(during > 0 && after > 0, "during {during}, after {after}");
        assert_eq!(b.runs[0].paced_steps, during);
    }

    #[test]
    fn clock_reads_like_a_person_would_say_it() {
        assert_eq!(clock(12.4), "12 s");
        assert_eq!(clock(250.0), "4 min 10 s");
        assert_eq!(clock(3720.0), "1 h 02 min");
    }
}
