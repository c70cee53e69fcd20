//! The study planner (`affectrl plan`): for a study (its settings and runs a setting,
//! from a participant study file or given on the command line) and a classifier
//! accuracy, the participant's expected time and the power of each claim, from results
//! folders of `reproduce` (the oracle, the face sets).
//!
//! - **Time.** A participant judges every step of a critical period, one every
//!   `social_step_s` seconds (the paced social steps); the steps of a setting's period
//!   per run are the mean over the folder's complete runs of `social_steps` summed over
//!   the period's trials (trials.csv), so a run of setting s costs that many steps ×
//!   `social_step_s`. The non-social setting needs no participant.
//! - **Power.** The probability that each claim holds at the study's runs a setting,
//!   resampled from a folder (`power`). The folders' accuracies (1 for the oracle, the
//!   face sets' from their `faces.csv`) place them on an axis: an accuracy between two
//!   folders' gives their numbers interpolated linearly; outside the folders' range, the
//!   nearest folder's.

use crate::analysis::power::{check_n, power, ClaimId, PowerRow};
use crate::analysis::power_report::Folder;
use crate::results::complete_runs;
use affectrl_shared::config::Setting;
use anyhow::{anyhow, bail};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Parse setting names (`a`, `b`, `c`, `none`); `origin` names where they came from.
pub fn parse_settings(names: &[String], origin: &str) -> anyhow::Result<Vec<Setting>> {
    let mut out = Vec::new();
    for n in names {
        let s = Setting::parse(n.trim())
            .ok_or_else(|| anyhow!("{origin}: setting {n:?} is not one of none, a, b, c"))?;
        if !out.contains(&s) {
            out.push(s);
        }
    }
    if out.is_empty() {
        bail!("{origin}: no settings");
    }
    Ok(out)
}

/// What a study is, for the planner.
#[derive(Debug, Clone, PartialEq)]
pub struct Study {
    pub participant: Option<String>,
    pub settings: Vec<Setting>,
    pub runs: usize,
    pub social_step_s: f64,
}

/// Mean paced social steps per run of each social setting: `social_steps` summed over
/// the critical period's trials, averaged over the complete runs.
pub fn paced_steps_per_run(folder: &Folder) -> BTreeMap<Setting, f64> {
    let trials = folder.config.experiment.trials;
    let complete = complete_runs(&folder.records, trials);
    let mut sums: BTreeMap<Setting, BTreeMap<u32, u64>> = BTreeMap::new();
    for r in &folder.records {
        let Some(p) = folder.config.period(r.setting) else {
            continue;
        };
        if complete.contains(&(r.setting, r.run)) && (p.first..=p.last).contains(&r.trial) {
            *sums.entry(r.setting).or_default().entry(r.run).or_default() +=
                u64::from(r.social_steps);
        }
    }
    sums.into_iter()
        .map(|(s, runs)| {
            let n = runs.len() as f64;
            (s, runs.values().sum::<u64>() as f64 / n)
        })
        .collect()
}

/// One folder's part in a plan, with its weight.
#[derive(Debug, Clone)]
pub struct PlanPart {
    pub dir: PathBuf,
    pub accuracy: Option<f64>,
    pub weight: f64,
    pub steps: BTreeMap<Setting, f64>,
    pub rows: Vec<PowerRow>,
}

/// The planner's answer.
#[derive(Debug, Clone)]
pub struct Plan {
    pub study: Study,
    pub accuracy: Option<f64>,
    pub parts: Vec<PlanPart>,
    /// Per social setting of the study: paced steps per run (weighted).
    pub steps: BTreeMap<Setting, f64>,
    /// Per claim of the study's settings: P(holds), mean interval width (weighted).
    pub claims: Vec<(ClaimId, f64, f64)>,
    pub resamples: usize,
}

impl Plan {
    /// Participant seconds of one setting (runs × paced steps × step time).
    pub fn seconds(&self, s: Setting) -> f64 {
        self.steps.get(&s).copied().unwrap_or(0.0)
            * self.study.runs as f64
            * self.study.social_step_s
    }

    pub fn total_seconds(&self) -> f64 {
        self.study.settings.iter().map(|&s| self.seconds(s)).sum()
    }
}

/// Which folders stand for `accuracy`, and with which weights (see the module text).
pub fn weights(
    accuracies: &[Option<f64>],
    accuracy: Option<f64>,
) -> anyhow::Result<Vec<(usize, f64)>> {
    let Some(x) = accuracy else {
        if accuracies.len() == 1 {
            return Ok(vec![(0, 1.0)]);
        }
        bail!("{} results folders and no --accuracy: give the classifier's accuracy (1 for the oracle) to choose between them, or one folder", accuracies.len());
    };
    if !(0.0..=1.0).contains(&x) {
        bail!("--accuracy {x} is not in [0, 1]");
    }
    let mut known: Vec<(usize, f64)> = accuracies
        .iter()
        .enumerate()
        .filter_map(|(i, a)| a.map(|a| (i, a)))
        .collect();
    if known.is_empty() {
        bail!("no results folder has a known accuracy (the oracle's, or a face set's faces.csv)");
    }
    known.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (lo, hi) = (known[0], known[known.len() - 1]);
    if let Some(&(i, _)) = known.iter().find(|(_, a)| *a == x) {
        return Ok(vec![(i, 1.0)]);
    }
    if x <= lo.1 {
        return Ok(vec![(lo.0, 1.0)]);
    }
    if x >= hi.1 {
        return Ok(vec![(hi.0, 1.0)]);
    }
    for w in known.windows(2) {
        let ((i, a), (j, b)) = (w[0], w[1]);
        if (a..=b).contains(&x) {
            if b == a {
                return Ok(vec![(i, 1.0)]);
            }
            let t = (x - a) / (b - a);
            return Ok(vec![(i, 1.0 - t), (j, t)]);
        }
    }
    unreachable!("x lies within the sorted accuracies")
}

/// Plan a study from results folders (`progress(done, total)` per resample).
pub fn plan(
    study: Study,
    accuracy: Option<f64>,
    folders: &[Folder],
    resamples: usize,
    seed: u64,
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<Plan> {
    let accs: Vec<Option<f64>> = folders.iter().map(|f| f.accuracy).collect();
    let ws = weights(&accs, accuracy)?;
    let mut parts = Vec::new();
    for (i, w) in ws {
        let f = &folders[i];
        check_n(&f.paired, study.runs).map_err(|e| anyhow!("{}: {e}", f.dir.display()))?;
        let mut missing = study
            .settings
            .iter()
            .filter(|&&s| s != Setting::None && !f.paired.settings().contains(&s));
        if let Some(s) = missing.next() {
            bail!(
                "{}: no complete runs of setting {s}, which the study runs",
                f.dir.display()
            );
        }
        let rows = power(&f.paired, &[study.runs], resamples, seed, progress)
            .map_err(|e| anyhow!("{}: {e}", f.dir.display()))?;
        parts.push(PlanPart {
            dir: f.dir.clone(),
            accuracy: f.accuracy,
            weight: w,
            steps: paced_steps_per_run(f),
            rows,
        });
    }
    let mut steps = BTreeMap::new();
    for &s in &study.settings {
        if s != Setting::None {
            let v: f64 = parts
                .iter()
                .map(|p| p.weight * p.steps.get(&s).copied().unwrap_or(0.0))
                .sum();
            steps.insert(s, v);
        }
    }
    let mut claims = Vec::new();
    for r in &parts[0].rows {
        if !study.settings.contains(&r.claim.setting) {
            continue;
        }
        let (mut holds, mut width) = (0.0, 0.0);
        for p in &parts {
            let row = p
                .rows
                .iter()
                .find(|x| x.claim == r.claim)
                .ok_or_else(|| anyhow!("{}: no claim {}", p.dir.display(), r.claim))?;
            holds += p.weight * row.holds;
            width += p.weight * row.width;
        }
        claims.push((r.claim, holds, width));
    }
    Ok(Plan {
        study,
        accuracy,
        parts,
        steps,
        claims,
        resamples,
    })
}

/// "1 h 02 min 05 s"
pub fn format_seconds(s: f64) -> String {
    let t = s.round() as u64;
    let (h, m, sec) = (t / 3600, (t / 60) % 60, t % 60);
    if h > 0 {
        format!("{h} h {m:02} min {sec:02} s")
    } else if m > 0 {
        format!("{m} min {sec:02} s")
    } else {
        format!("{sec} s")
    }
}

/// The plan as the planner prints it.
pub fn plan_text(p: &Plan) -> String {
    let mut s = String::new();
    let st = &p.study;
    let names: Vec<String> = st.settings.iter().map(|x| x.to_string()).collect();
    let _ = writeln!(
        s,
        "study{}: settings {}, {} runs a setting, one social step every {} s",
        st.participant
            .as_deref()
            .map_or(String::new(), |x| format!(" of {x}")),
        names.join(", "),
        st.runs,
        st.social_step_s
    );
    let acc = p
        .accuracy
        .map_or("not given".to_string(), |a| format!("{a:.3}"));
    let from: Vec<String> = p
        .parts
        .iter()
        .map(|x| {
            format!(
                "{} (accuracy {}, weight {:.2})",
                x.dir.display(),
                x.accuracy.map_or("unknown".into(), |a| format!("{a:.3}")),
                x.weight
            )
        })
        .collect();
    let _ = writeln!(s, "classifier accuracy {acc}: from {}", from.join(" and "));
    let _ = writeln!(s, "\nparticipant time (paced social steps of the critical periods; the non-social runs need no participant):");
    for &x in &st.settings {
        match p.steps.get(&x) {
            Some(&steps) => {
                let _ = writeln!(
                    s,
                    "  setting {x}: {} runs × {steps:.1} steps × {} s = {}",
                    st.runs,
                    st.social_step_s,
                    format_seconds(p.seconds(x))
                );
            }
            None => {
                let _ = writeln!(s, "  setting {x}: no participant (no social reward)");
            }
        }
    }
    let _ = writeln!(s, "  total: {}", format_seconds(p.total_seconds()));
    let _ = writeln!(
        s,
        "\npower at {} runs a setting ({} resamples of the folder's paired runs):",
        st.runs, p.resamples
    );
    let _ = writeln!(s, "| claim | P(holds) | mean 95 % interval width (steps) |");
    let _ = writeln!(s, "|---|---:|---:|");
    for (c, holds, width) in &p.claims {
        let _ = writeln!(
            s,
            "| {} {} | {holds:.2} | {width:.0} |",
            c.setting,
            c.kind.describe()
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_interpolate_between_the_bracketing_folders() {
        let accs = [Some(1.0), Some(0.4), Some(0.8), None];
        assert_eq!(weights(&accs, Some(0.8)).unwrap(), vec![(2, 1.0)]);
        let w = weights(&accs, Some(0.7)).unwrap();
        assert_eq!((w[0].0, w[1].0), (1, 2));
        assert!(
            (w[0].1 - 0.25).abs() < 1e-12 && (w[1].1 - 0.75).abs() < 1e-12,
            "{w:?}"
        );
        assert_eq!(weights(&accs, Some(0.1)).unwrap(), vec![(1, 1.0)]);
        assert!(weights(&accs, None).is_err());
        assert!(weights(&accs, Some(1.5)).is_err());
        assert_eq!(weights(&[None], None).unwrap(), vec![(0, 1.0)]);
    }

    #[test]
    fn settings_parse_and_name_a_bad_one() {
        assert_eq!(
            parse_settings(&["a".into(), " c".into(), "a".into()], "--settings").unwrap(),
            vec![Setting::A, Setting::C]
        );
        let e = parse_settings(&["d".into()], "--settings")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "--settings: setting \"d\" is not one of none, a, b, c");
    }

    #[test]
    fn seconds_format() {
        assert_eq!(format_seconds(3725.0), "1 h 02 min 05 s");
        assert_eq!(format_seconds(65.0), "1 min 05 s");
        assert_eq!(format_seconds(9.4), "9 s");
    }
}
