//! The chapter's claims (§6.6) about each social setting, decided from its block
//! comparisons by the paired t test at [`ALPHA`], with the numbers behind each verdict.

use super::blocks::{BlockComparison, BlockKind, SettingComparison};
use super::format::describe_diff;
use super::{AFTER_TRIALS, ALPHA, END_TRIALS};
use affectrl_shared::config::Setting;

/// How a chapter claim fared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Holds,
    /// The direction is right but the test is not significant, or the claim rests on
    /// another that did not hold.
    Inconclusive,
    DoesNotHold,
    /// The data cannot test it (no non-social runs, too few runs, no such trials).
    NotTestable,
}

impl Verdict {
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Holds => "holds",
            Verdict::Inconclusive => "inconclusive",
            Verdict::DoesNotHold => "does not hold",
            Verdict::NotTestable => "not testable",
        }
    }
}

/// One of the chapter's claims about one setting, and what the data say.
#[derive(Debug, Clone, PartialEq)]
pub struct Claim {
    pub setting: Setting,
    /// The chapter's claim, paraphrased.
    pub claim: String,
    /// The test that decides it.
    pub test: String,
    pub verdict: Verdict,
    /// The numbers behind the verdict.
    pub evidence: String,
}

/// Fewer steps than without social reward in a block: (verdict, evidence).
fn lower_in(b: Option<&BlockComparison>) -> (Verdict, String) {
    let Some(b) = b else {
        return (Verdict::NotTestable, "no such trials in the runs".into());
    };
    let Some(d) = &b.diff else {
        return (Verdict::NotTestable, describe_diff(b));
    };
    let verdict = if d.mean < 0.0 && d.p < ALPHA {
        Verdict::Holds
    } else if d.mean < 0.0 {
        Verdict::Inconclusive
    } else {
        Verdict::DoesNotHold
    };
    (verdict, describe_diff(b))
}

/// The chapter's claims (§6.6) for one setting.
pub fn claims_for(c: &SettingComparison) -> Vec<Claim> {
    let mut out = Vec::new();
    let (during_verdict, during_evidence) = lower_in(c.block(BlockKind::During));
    out.push(Claim {
        setting: c.setting,
        claim: format!(
            "fewer steps to food during the critical period (trials {}-{})",
            c.first, c.last
        ),
        test: "during-block difference < 0, paired t p < 0.05".into(),
        verdict: during_verdict,
        evidence: during_evidence,
    });
    if c.learned {
        let (verdict, mut evidence) = lower_in(c.block(BlockKind::After));
        for kind in [BlockKind::Rest, BlockKind::End] {
            if let Some(b) = c.block(kind) {
                evidence.push_str("; ");
                evidence.push_str(&describe_diff(b));
            }
        }
        out.push(Claim {
            setting: c.setting,
            claim: "the benefit is kept after the critical period (learned social reward)".into(),
            test: format!(
                "difference in the {AFTER_TRIALS} trials after the period < 0, paired t p < 0.05"
            ),
            verdict,
            evidence,
        });
    } else {
        let end = c.end_block();
        let mut evidence = String::new();
        if let Some(b) = c.block(BlockKind::After).filter(|b| Some(*b) != end) {
            evidence.push_str(&describe_diff(b));
            evidence.push_str("; ");
        }
        let verdict = match end {
            None => {
                evidence.push_str("no trials after the period");
                Verdict::NotTestable
            }
            Some(b) => {
                evidence.push_str(&describe_diff(b));
                match &b.diff {
                    None => Verdict::NotTestable,
                    Some(_) if during_verdict != Verdict::Holds => {
                        evidence.push_str("; no significant dip during the period to return from");
                        Verdict::Inconclusive
                    }
                    Some(d) if d.p >= ALPHA => Verdict::Holds,
                    Some(_) => Verdict::DoesNotHold,
                }
            }
        };
        out.push(Claim {
            setting: c.setting,
            claim: "after the period the curve dips back to the non-social one (benefit lost)"
                .into(),
            test: format!(
                "no significant difference in the last {END_TRIALS} trials (paired t p >= 0.05; the interval says how close)"
            ),
            verdict,
            evidence,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::stats::{analyse, close};
    use crate::results::TrialRecord;
    use affectrl_shared::config::Config;

    /// Records where setting a lowers the steps by 40 + run during trials 4-6 only,
    /// and setting c (period 4-6, learned) lowers them from trial 4 on.
    fn synthetic_records(config: &Config) -> Vec<TrialRecord> {
        let mut out = Vec::new();
        for run in 0..6u32 {
            for trial in 1..=config.experiment.trials {
                let base = 200 + 10 * run + trial;
                for (setting, effect) in [
                    (Setting::None, 0),
                    (
                        Setting::A,
                        if (4..=6).contains(&trial) {
                            40 + run
                        } else {
                            0
                        },
                    ),
                    (Setting::C, if trial >= 4 { 30 + run } else { 0 }),
                ] {
                    out.push(TrialRecord {
                        setting,
                        run,
                        trial,
                        steps: base - effect,
                        censored: false,
                        social_steps: 0,
                        missing_affect: 0,
                        wall_s: 0.0,
                    });
                }
            }
        }
        out
    }

    #[test]
    fn claims_hold_on_data_made_to_fit_them() {
        let mut config = Config::default();
        config.experiment.trials = 30;
        config.social.a.first = 4;
        config.social.a.last = 6;
        config.social.c.first = 4;
        config.social.c.last = 6;
        let a = analyse(&config, &synthetic_records(&config));
        assert_eq!(a.comparisons.len(), 2);
        let verdicts: Vec<(Setting, Verdict)> =
            a.claims.iter().map(|c| (c.setting, c.verdict)).collect();
        assert_eq!(
            verdicts,
            vec![
                (Setting::A, Verdict::Holds),
                (Setting::A, Verdict::Holds),
                (Setting::C, Verdict::Holds),
                (Setting::C, Verdict::Holds),
            ],
            "{:#?}",
            a.claims
        );
        let during = a.comparisons[0].block(BlockKind::During).unwrap();
        let d = during.diff.unwrap();
        // Mean effect −(40 + mean run 2.5) = −42.5.
        assert!(close(d.mean, -42.5, 1e-9));
        assert!(a.curves[&Setting::None].smoothed.len() == 30);
    }

    #[test]
    fn claims_fail_on_data_that_contradict_them() {
        let mut config = Config::default();
        config.experiment.trials = 30;
        config.social.a.first = 4;
        config.social.a.last = 6;
        config.social.c.first = 4;
        config.social.c.last = 6;
        // Swap the roles: a keeps the benefit (so it does not return), c loses it.
        let records: Vec<TrialRecord> = synthetic_records(&config)
            .into_iter()
            .map(|mut r| {
                r.setting = match r.setting {
                    Setting::A => Setting::C,
                    Setting::C => Setting::A,
                    s => s,
                };
                r
            })
            .collect();
        let a = analyse(&config, &records);
        let verdicts: Vec<Verdict> = a.claims.iter().map(|c| c.verdict).collect();
        assert_eq!(
            verdicts,
            vec![
                Verdict::Holds,
                Verdict::DoesNotHold,
                Verdict::Holds,
                Verdict::DoesNotHold
            ],
            "{:#?}",
            a.claims
        );
    }
}
