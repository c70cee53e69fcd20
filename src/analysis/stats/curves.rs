//! The records grouped into each setting's complete runs, and each setting's smoothed
//! learning curve with its band.

use super::general::{mean, mean_interval, trailing_mean};
use crate::results::complete_runs;
use crate::results::TrialRecord;
use affectrl_shared::config::Setting;
use std::collections::BTreeMap;

/// The complete runs of one setting: `steps[i][t − 1]` is trial t of run `runs[i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct SettingRuns {
    pub setting: Setting,
    pub runs: Vec<u32>,
    pub steps: Vec<Vec<u32>>,
    pub censored: Vec<Vec<bool>>,
}

/// Group the records of complete runs (all `trials` trials present) by setting; runs
/// ascending. Partial runs (an interrupted sweep) are left out.
pub fn group_runs(records: &[TrialRecord], trials: u32) -> BTreeMap<Setting, SettingRuns> {
    let complete = complete_runs(records, trials);
    let mut by_run: BTreeMap<(Setting, u32), Vec<&TrialRecord>> = BTreeMap::new();
    for r in records {
        if complete.contains(&(r.setting, r.run)) {
            by_run.entry((r.setting, r.run)).or_default().push(r);
        }
    }
    let mut out: BTreeMap<Setting, SettingRuns> = BTreeMap::new();
    for ((setting, run), mut rs) in by_run {
        rs.sort_by_key(|r| r.trial);
        let entry = out.entry(setting).or_insert_with(|| SettingRuns {
            setting,
            runs: Vec::new(),
            steps: Vec::new(),
            censored: Vec::new(),
        });
        entry.runs.push(run);
        entry.steps.push(rs.iter().map(|r| r.steps).collect());
        entry.censored.push(rs.iter().map(|r| r.censored).collect());
    }
    out
}

/// A learning curve: per trial (index t − 1) the raw mean over runs, the smoothed mean
/// and its 95 % band.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub setting: Setting,
    pub runs: usize,
    pub mean: Vec<f64>,
    pub smoothed: Vec<f64>,
    pub low: Vec<f64>,
    pub high: Vec<f64>,
}

/// The smoothed learning curve of a setting and its band (see the module text).
pub fn learning_curve(data: &SettingRuns, window: usize) -> Curve {
    let trials = data.steps.first().map_or(0, Vec::len);
    let smoothed_runs: Vec<Vec<f64>> = data
        .steps
        .iter()
        .map(|s| {
            let v: Vec<f64> = s.iter().map(|&x| f64::from(x)).collect();
            trailing_mean(&v, window)
        })
        .collect();
    let mut curve = Curve {
        setting: data.setting,
        runs: data.runs.len(),
        mean: Vec::with_capacity(trials),
        smoothed: Vec::with_capacity(trials),
        low: Vec::with_capacity(trials),
        high: Vec::with_capacity(trials),
    };
    for t in 0..trials {
        let raw: Vec<f64> = data.steps.iter().map(|s| f64::from(s[t])).collect();
        let sm: Vec<f64> = smoothed_runs.iter().map(|s| s[t]).collect();
        let ci = mean_interval(&sm);
        curve.mean.push(mean(&raw));
        curve.smoothed.push(ci.mean);
        curve.low.push(ci.low);
        curve.high.push(ci.high);
    }
    curve
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::stats::{close, runs_of};

    #[test]
    fn band_is_a_t_interval_of_the_smoothed_runs() {
        // Runs [10, 20] and [30, 40]: smoothed [10, 15] and [30, 35]; means 20 and 25;
        // sd at trial 1 = 14.142136, se = 10, half width = 12.706205 · 10.
        let c = learning_curve(&runs_of(Setting::None, vec![vec![10, 20], vec![30, 40]]), 6);
        assert_eq!(c.mean, vec![20.0, 30.0]);
        assert_eq!(c.smoothed, vec![20.0, 25.0]);
        assert!(close(c.low[0], 20.0 - 127.062_05, 1e-4), "{c:?}");
        assert!(close(c.high[1], 25.0 + 127.062_05, 1e-4), "{c:?}");
    }
}
