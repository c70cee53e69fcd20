//! Statistics of Figure 6.2 (docs/model.md §11): learning curves smoothed by a trailing moving
//! average of 6 trials with a 95 % band, trial-block summaries (mean, median, censored
//! count), the differences social − non-social with a 95 % interval and two tests, and
//! a verdict on each of the chapter's claims (§6.6).
//!
//! The methods, in the words summary.md uses:
//! - **Curve.** Each run's steps are smoothed by a trailing mean over trials
//!   max(1, t−5)..t; the curve is the mean of these over the runs (the same as the
//!   trailing mean of the per-trial means), and the band is that mean ± t(0.975, n−1) ·
//!   sd / √n over the n runs' smoothed values, so band and curve are smoothed alike.
//! - **Censored trials** count as `max_steps`, a lower bound of the true time; every
//!   block reports how many there were.
//! - **Differences.** Run k of every setting starts from the same agent seed (S, k), so
//!   the runs are paired. For a block, d_k = run k's mean steps in the block with social
//!   reward minus the same run's mean without; the difference is the mean of d_k, its
//!   95 % interval the paired t interval, and its tests the paired t test (two-sided p)
//!   and the Wilcoxon signed-rank test (normal approximation, zeros dropped, ties
//!   averaged, continuity correction), which does not lean on normality. Only runs
//!   present in both settings take part (all of them in a complete reproduction).
//! - **Verdicts** use the paired t test at α = 0.05, without correction for the number
//!   of blocks compared.
//!
//! The parts: `general` (statistics that know nothing of the experiment), `curves` (the
//! records grouped into runs, and the learning curves), `blocks` (trial blocks and their
//! comparisons), `claims` (the verdicts) and `format` (numbers as the summary prints
//! them); [`analyse`] here puts them together.

mod blocks;
mod claims;
mod curves;
mod format;
mod general;

pub use blocks::{
    block_stats, comparison_blocks, paired_block_differences, Block, BlockComparison, BlockKind,
    BlockStats, SettingComparison,
};
pub use claims::{claims_for, Claim, Verdict};
pub use curves::{group_runs, learning_curve, Curve, SettingRuns};
pub use format::{describe_diff, format_p};
pub use general::{
    mean, mean_interval, median, paired_test, sample_sd, t_quantile, t_two_sided_p, trailing_mean,
    wilcoxon_signed_rank_p, MeanInterval, PairedTest,
};

use crate::results::TrialRecord;
use affectrl_shared::config::{Config, Setting};
use std::collections::BTreeMap;

/// Trials in the trailing moving average (docs/model.md §11: the chapter's "linear smoothing factor 6").
pub const SMOOTHING_WINDOW: usize = 6;
/// Coverage of every interval and band.
pub const CONFIDENCE: f64 = 0.95;
/// Significance level of the verdicts.
pub const ALPHA: f64 = 0.05;
/// Length of the "start" block (trials 1-10).
pub const START_TRIALS: u32 = 10;
/// Length of the "after" block that follows a critical period.
pub const AFTER_TRIALS: u32 = 20;
/// Length of the "end" block (the last 20 trials).
pub const END_TRIALS: u32 = 20;

/// The trials of the summary line's two blocks: 1-10 and the last 20 (each within
/// 1..=trials).
pub fn summary_blocks(
    trials: u32,
) -> (std::ops::RangeInclusive<u32>, std::ops::RangeInclusive<u32>) {
    (
        1..=START_TRIALS.min(trials),
        trials.saturating_sub(END_TRIALS - 1).max(1)..=trials,
    )
}

/// Everything the figures and the summary show.
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    pub trials: u32,
    pub max_steps: u32,
    pub runs: BTreeMap<Setting, SettingRuns>,
    pub curves: BTreeMap<Setting, Curve>,
    pub comparisons: Vec<SettingComparison>,
    pub claims: Vec<Claim>,
}

/// Curves, block comparisons and claims of a results folder's records.
pub fn analyse(config: &Config, records: &[TrialRecord]) -> Analysis {
    let trials = config.experiment.trials;
    let runs = group_runs(records, trials);
    let curves = runs
        .iter()
        .map(|(&s, data)| (s, learning_curve(data, SMOOTHING_WINDOW)))
        .collect();
    let mut comparisons = Vec::new();
    let mut claims = Vec::new();
    if let Some(none) = runs.get(&Setting::None) {
        for (&setting, social) in &runs {
            let Some(period) = config.period(setting) else {
                continue;
            };
            let blocks = comparison_blocks(period.first, period.last, trials)
                .into_iter()
                .map(|block| BlockComparison {
                    block,
                    none: block_stats(none, &block),
                    social: block_stats(social, &block),
                    diff: paired_test(&paired_block_differences(none, social, &block)),
                })
                .collect();
            let c = SettingComparison {
                setting,
                first: period.first,
                last: period.last,
                magnitude: period.magnitude,
                learned: period.learned,
                blocks,
            };
            claims.extend(claims_for(&c));
            comparisons.push(c);
        }
    }
    Analysis {
        trials,
        max_steps: config.world.max_steps,
        runs,
        curves,
        comparisons,
        claims,
    }
}

#[cfg(test)]
fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[cfg(test)]
fn runs_of(setting: Setting, steps: Vec<Vec<u32>>) -> SettingRuns {
    SettingRuns {
        setting,
        runs: (0..steps.len() as u32).collect(),
        censored: steps
            .iter()
            .map(|s| s.iter().map(|&x| x >= 100).collect())
            .collect(),
        steps,
    }
}
