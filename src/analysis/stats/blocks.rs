//! Trial blocks relative to a setting's critical period (start, before, during, after,
//! rest, end), each setting's steps in a block, and a social setting's block against the
//! same block without social reward.

use super::curves::SettingRuns;
use super::general::{mean, median, PairedTest};
use super::{AFTER_TRIALS, END_TRIALS, START_TRIALS};
use affectrl_shared::config::Setting;
use std::collections::BTreeMap;

/// What part of a run a block covers, relative to a setting's critical period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum BlockKind {
    /// Trials 1-10.
    Start,
    /// From trial 11 to the trial before the critical period.
    Before,
    /// The critical period.
    During,
    /// The 20 trials after the critical period.
    After,
    /// Every trial after the critical period.
    Rest,
    /// The last 20 trials (those after the critical period only).
    End,
}

impl BlockKind {
    pub fn name(self) -> &'static str {
        match self {
            BlockKind::Start => "start",
            BlockKind::Before => "before",
            BlockKind::During => "during",
            BlockKind::After => "after",
            BlockKind::Rest => "rest",
            BlockKind::End => "end",
        }
    }
}

/// A range of trials, inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Block {
    pub kind: BlockKind,
    pub first: u32,
    pub last: u32,
}

impl Block {
    pub fn label(&self) -> String {
        format!("{} ({}-{})", self.kind.name(), self.first, self.last)
    }
}

/// The blocks compared for a critical period `first..=last` in runs of `trials` trials;
/// blocks that would be empty, or the same trials as an earlier block (short runs), are
/// left out.
pub fn comparison_blocks(first: u32, last: u32, trials: u32) -> Vec<Block> {
    let mut out: Vec<Block> = Vec::new();
    let mut push = |kind, a: u32, b: u32| {
        let b = b.min(trials);
        if a >= 1 && a <= b && !out.iter().any(|x| (x.first, x.last) == (a, b)) {
            out.push(Block {
                kind,
                first: a,
                last: b,
            });
        }
    };
    push(BlockKind::Start, 1, START_TRIALS);
    push(BlockKind::Before, START_TRIALS + 1, first.saturating_sub(1));
    push(BlockKind::During, first, last);
    push(BlockKind::After, last + 1, last + AFTER_TRIALS);
    push(BlockKind::Rest, last + 1, trials);
    push(
        BlockKind::End,
        (last + 1).max(trials.saturating_sub(END_TRIALS - 1)),
        trials,
    );
    out
}

/// One setting's steps in a block, pooled over runs and trials.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockStats {
    pub runs: usize,
    /// Trials in the block, all runs together.
    pub trials: usize,
    pub mean: f64,
    pub median: f64,
    pub censored: usize,
}

pub fn block_stats(data: &SettingRuns, block: &Block) -> BlockStats {
    let range = (block.first - 1) as usize..block.last as usize;
    let mut values = Vec::new();
    let mut censored = 0;
    for (steps, cens) in data.steps.iter().zip(&data.censored) {
        values.extend(steps[range.clone()].iter().map(|&x| f64::from(x)));
        censored += cens[range.clone()].iter().filter(|&&c| c).count();
    }
    BlockStats {
        runs: data.runs.len(),
        trials: values.len(),
        mean: mean(&values),
        median: median(&values),
        censored,
    }
}

/// Per-run differences (social − none) of the block means, over the runs both have.
pub fn paired_block_differences(
    none: &SettingRuns,
    social: &SettingRuns,
    block: &Block,
) -> Vec<f64> {
    let range = (block.first - 1) as usize..block.last as usize;
    let len = range.len() as f64;
    let index: BTreeMap<u32, usize> = none.runs.iter().enumerate().map(|(i, &r)| (r, i)).collect();
    social
        .runs
        .iter()
        .enumerate()
        .filter_map(|(j, run)| {
            let i = *index.get(run)?;
            let sum = |s: &[u32]| s[range.clone()].iter().map(|&x| u64::from(x)).sum::<u64>();
            // Integer sums first: equal differences compare equal (Wilcoxon ties).
            let d = sum(&social.steps[j]) as f64 - sum(&none.steps[i]) as f64;
            Some(d / len)
        })
        .collect()
}

/// A block of a social setting against the same block without social reward.
#[derive(Debug, Clone, PartialEq)]
pub struct BlockComparison {
    pub block: Block,
    pub none: BlockStats,
    pub social: BlockStats,
    /// None when fewer than two runs are in both settings.
    pub diff: Option<PairedTest>,
}

/// A social setting against the non-social one.
#[derive(Debug, Clone, PartialEq)]
pub struct SettingComparison {
    pub setting: Setting,
    pub first: u32,
    pub last: u32,
    pub magnitude: f32,
    pub learned: bool,
    pub blocks: Vec<BlockComparison>,
}

impl SettingComparison {
    pub fn block(&self, kind: BlockKind) -> Option<&BlockComparison> {
        self.blocks.iter().find(|b| b.block.kind == kind)
    }

    /// The last trials after the period: the end block, or in short runs the block
    /// after the period that covers the same trials.
    pub fn end_block(&self) -> Option<&BlockComparison> {
        self.block(BlockKind::End)
            .or_else(|| self.block(BlockKind::Rest))
            .or_else(|| self.block(BlockKind::After))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::stats::runs_of;

    #[test]
    fn block_stats_pool_runs_and_count_censored() {
        let data = runs_of(Setting::A, vec![vec![10, 100, 30], vec![20, 40, 100]]);
        let b = Block {
            kind: BlockKind::During,
            first: 2,
            last: 3,
        };
        let s = block_stats(&data, &b);
        assert_eq!((s.runs, s.trials, s.censored), (2, 4, 2));
        assert_eq!(s.mean, 67.5);
        assert_eq!(s.median, 70.0);
    }

    #[test]
    fn blocks_of_the_default_settings() {
        let b = comparison_blocks(20, 30, 200);
        let got: Vec<(BlockKind, u32, u32)> = b.iter().map(|b| (b.kind, b.first, b.last)).collect();
        assert_eq!(
            got,
            vec![
                (BlockKind::Start, 1, 10),
                (BlockKind::Before, 11, 19),
                (BlockKind::During, 20, 30),
                (BlockKind::After, 31, 50),
                (BlockKind::Rest, 31, 200),
                (BlockKind::End, 181, 200),
            ]
        );
        // A short run: after, rest and end are the same trials, kept once.
        let b = comparison_blocks(3, 5, 12);
        let got: Vec<(BlockKind, u32, u32)> = b.iter().map(|b| (b.kind, b.first, b.last)).collect();
        assert_eq!(
            got,
            vec![
                (BlockKind::Start, 1, 10),
                (BlockKind::During, 3, 5),
                (BlockKind::After, 6, 12),
            ]
        );
        // A period at the end of a short run: nothing after it.
        let b = comparison_blocks(5, 12, 12);
        assert_eq!(
            b.iter().map(|b| b.kind).collect::<Vec<_>>(),
            vec![BlockKind::Start, BlockKind::During]
        );
    }

    #[test]
    fn paired_differences_use_the_runs_both_settings_have() {
        let none = runs_of(
            Setting::None,
            vec![vec![10, 20], vec![30, 40], vec![50, 60]],
        );
        let mut a = runs_of(Setting::A, vec![vec![8, 20], vec![30, 30]]);
        a.runs = vec![0, 2];
        let b = Block {
            kind: BlockKind::During,
            first: 1,
            last: 2,
        };
        // Run 0: (28 − 30)/2 = −1; run 2: (60 − 110)/2 = −25.
        assert_eq!(paired_block_differences(&none, &a, &b), vec![-1.0, -25.0]);
    }
}
