//! `affectrl power` and `affectrl plan` on synthetic results folders whose effects are
//! known: trial rows where setting a's critical period is shifted from the non-social
//! run by d_k steps (normal quantiles of a chosen mean and sd), setting b's by a
//! symmetric d_k of mean 0 (no effect), setting c's during the period and after it. The
//! resampled power must match the analytic power of the paired t test, the null the
//! test's α, and a folder with too few runs must be refused in one line.

mod common;
use affectrl::analysis::plan::{plan, Study};
use affectrl::analysis::power::{paired_t_power, power, ClaimId, ClaimKind, PairedRuns};
use affectrl::analysis::power_report::read_folder;
use affectrl::results::{write_trials_sorted, TrialRecord, CONFIG_FILE, TRIALS_FILE};
use affectrl_shared::config::{Config, Setting};
use common::{affectrl, Scratch};
use statrs::distribution::{ContinuousCDF, Normal};
use std::path::Path;
use std::process::Command;

const TRIALS: u32 = 40;
/// The critical period of every social setting in the synthetic folders.
const PERIOD: (u32, u32) = (11, 15);

fn config(runs: u32) -> Config {
    let mut c = Config::default();
    c.experiment.trials = TRIALS;
    c.experiment.runs = runs;
    for p in [&mut c.social.a, &mut c.social.b, &mut c.social.c] {
        p.first = PERIOD.0;
        p.last = PERIOD.1;
    }
    c
}

/// N differences: round(mean + sd · Φ⁻¹((k + ½)/N)), k = 0..N (symmetric about the
/// mean, so mean 0 gives differences that sum to exactly 0).
fn differences(n: u32, mean: f64, sd: f64) -> Vec<i64> {
    let z = Normal::new(0.0, 1.0).unwrap();
    (0..n)
        .map(|k| (mean + sd * z.inverse_cdf((f64::from(k) + 0.5) / f64::from(n))).round() as i64)
        .collect()
}

/// A results folder of `runs` runs: none's steps vary by run and trial; a = none + d_k
/// during the period; b = none + a mean-0 d_k during it; c = none + d_k during and
/// after it (run k of c uses d of run (k·7) mod N after the period).
fn synthetic_folder(dir: &Path, runs: u32, mean: f64, sd: f64) -> (Vec<i64>, Vec<i64>) {
    let cfg = config(runs);
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(CONFIG_FILE), cfg.to_toml()).unwrap();
    let d = differences(runs, mean, sd);
    let null = differences(runs, 0.0, sd);
    let mut rows = Vec::new();
    for run in 0..runs {
        let k = run as usize;
        for trial in 1..=TRIALS {
            let none = 600 + i64::from((run * 37 + trial * 11) % 50);
            let during = (PERIOD.0..=PERIOD.1).contains(&trial);
            let after = trial > PERIOD.1;
            let later = d[(k * 7) % d.len()];
            for (setting, steps) in [
                (Setting::None, none),
                (Setting::A, none + if during { d[k] } else { 0 }),
                (Setting::B, none + if during { null[k] } else { 0 }),
                (
                    Setting::C,
                    none + if during {
                        d[k]
                    } else if after {
                        later
                    } else {
                        0
                    },
                ),
            ] {
                assert!(steps >= 1 && steps < i64::from(cfg.world.max_steps));
                rows.push(TrialRecord {
                    setting,
                    run,
                    trial,
                    steps: steps as u32,
                    censored: false,
                    social_steps: if during && setting != Setting::None {
                        20
                    } else {
                        0
                    },
                    missing_affect: 0,
                    wall_s: 0.0,
                });
            }
        }
    }
    write_trials_sorted(&dir.join(TRIALS_FILE), &mut rows).unwrap();
    (d, null)
}

/// mean / sd of the differences as the resampling sees them (sd with divisor N: the
/// resamples draw from these N values).
fn effect(d: &[i64]) -> f64 {
    let n = d.len() as f64;
    let m = d.iter().sum::<i64>() as f64 / n;
    let var = d.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / n;
    m / var.sqrt()
}

const RESAMPLES: usize = 4000;
/// Allowed gap between resampled and analytic probabilities: the Monte Carlo error of
/// 4000 resamples is at most 0.008 (√(¼/4000)); the rest allows for the resamples
/// drawing from 400 rounded values instead of a normal distribution.
const TOLERANCE: f64 = 0.03;

#[test]
fn power_matches_the_paired_t_test_and_the_null_gives_alpha() {
    let scratch = Scratch::new("power-known-effect");
    let dir = scratch.path("synthetic");
    // An effect of −0.5 sd: about half the studies of 15 runs show it.
    let (d, null) = synthetic_folder(&dir, 400, -50.0, 100.0);
    let folder = read_folder(&dir).unwrap();
    assert_eq!(folder.paired.len(), 400);
    let ns = [5, 15, 30];
    let rows = power(&folder.paired, &ns, RESAMPLES, 7, &mut |_, _| {}).unwrap();
    let get = |setting, kind, n| {
        rows.iter()
            .find(|r| r.claim == ClaimId { setting, kind } && r.n == n)
            .copied()
            .unwrap()
    };
    let (e, e_null) = (effect(&d), effect(&null));
    assert!(e_null == 0.0, "{e_null}");
    let c_after: Vec<i64> = (0..d.len()).map(|k| d[(k * 7) % d.len()]).collect();
    for n in ns {
        let (lower, both) = paired_t_power(n, e, 0.05);
        let a = get(Setting::A, ClaimKind::During, n);
        assert!(
            (a.holds - lower).abs() < TOLERANCE,
            "n = {n}: a during holds in {} of the resamples, the paired t test's power is {lower}",
            a.holds
        );
        assert!((a.significant - both).abs() < TOLERANCE, "{a:?} vs {both}");
        // Setting a returns to none exactly (difference 0 after the period), so it
        // "dips back" whenever the during claim holds.
        assert_eq!(get(Setting::A, ClaimKind::Returns, n).holds, a.holds);
        // Setting c keeps a benefit of the same size after the period.
        let (lower_c, _) = paired_t_power(n, effect(&c_after), 0.05);
        let c = get(Setting::C, ClaimKind::Kept, n);
        assert!((c.holds - lower_c).abs() < TOLERANCE, "{c:?} vs {lower_c}");
        // No effect: the two-sided test rejects in α of the studies, and the claim
        // (significantly fewer steps) holds in α/2.
        let b = get(Setting::B, ClaimKind::During, n);
        assert!((b.significant - 0.05).abs() < 0.015, "n = {n}: {b:?}");
        assert!((b.holds - 0.025).abs() < 0.012, "n = {n}: {b:?}");
        // The interval narrows as 1/√n: its mean width is close to 2·t·sd/√n.
        let t = affectrl::analysis::stats::t_quantile(0.975, (n - 1) as f64);
        let sd = 100.0;
        assert!(
            (a.width / (2.0 * t * sd / (n as f64).sqrt()) - 1.0).abs() < 0.1,
            "n = {n}: width {}",
            a.width
        );
    }
    // Seeded: the same seed gives the same numbers, another seed others.
    let again = power(&folder.paired, &[15], RESAMPLES, 7, &mut |_, _| {}).unwrap();
    assert_eq!(
        again[0],
        get(again[0].claim.setting, again[0].claim.kind, 15)
    );
    let other = power(&folder.paired, &[15], RESAMPLES, 8, &mut |_, _| {}).unwrap();
    assert_ne!(other, again);
}

#[test]
fn the_planner_counts_paced_steps_and_reports_power() {
    let scratch = Scratch::new("plan-synthetic");
    let dir = scratch.path("synthetic");
    synthetic_folder(&dir, 60, -50.0, 100.0);
    let folder = read_folder(&dir).unwrap();
    let study = Study {
        participant: None,
        settings: vec![Setting::A, Setting::C],
        runs: 15,
        social_step_s: 1.5,
    };
    let p = plan(study, None, &[folder], 500, 1, &mut |_, _| {}).unwrap();
    // 20 social steps on each of the 5 trials of the period: 100 steps a run.
    assert_eq!(p.steps[&Setting::A], 100.0);
    assert_eq!(p.seconds(Setting::C), 15.0 * 100.0 * 1.5);
    assert_eq!(p.total_seconds(), 2.0 * 15.0 * 100.0 * 1.5);
    let claims: Vec<ClaimId> = p.claims.iter().map(|c| c.0).collect();
    assert_eq!(
        claims,
        vec![
            ClaimId {
                setting: Setting::A,
                kind: ClaimKind::During
            },
            ClaimId {
                setting: Setting::A,
                kind: ClaimKind::Returns
            },
            ClaimId {
                setting: Setting::C,
                kind: ClaimKind::During
            },
            ClaimId {
                setting: Setting::C,
                kind: ClaimKind::Kept
            },
        ]
    );
}

#[test]
fn too_few_runs_for_n_is_one_clear_line() {
    let scratch = Scratch::new("power-few-runs");
    let dir = scratch.path("few");
    synthetic_folder(&dir, 12, -50.0, 100.0);
    let paired = PairedRuns::new(&config(12), &{
        let text = std::fs::read_to_string(dir.join(TRIALS_FILE)).unwrap();
        text.lines()
            .skip(1)
            .map(|l| TrialRecord::from_csv(l).unwrap())
            .collect::<Vec<_>>()
    })
    .unwrap();
    assert!(power(&paired, &[5, 12], 10, 1, &mut |_, _| {}).is_ok());
    let out = Command::new(affectrl())
        .args(["power", "--n", "5,15", "--resamples", "10", "--out"])
        .arg(scratch.path("out"))
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains(&*dir.to_string_lossy())
            && err.contains("12 runs are complete in every setting")
            && err.contains("n = 15"),
        "{err}"
    );
    assert!(!scratch.path("out").join("power.csv").exists());
    // The planner refuses the same way.
    let out = Command::new(affectrl())
        .args([
            "plan",
            "--settings",
            "a,b",
            "--runs",
            "15",
            "--resamples",
            "10",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("fewer than the n = 15"), "{err}");
}

#[test]
fn power_and_plan_write_and_print_their_tables() {
    let scratch = Scratch::new("power-cli");
    let dir = scratch.path("oracle");
    synthetic_folder(&dir, 40, -80.0, 100.0);
    let out = scratch.path("out");
    let run = Command::new(affectrl())
        .args([
            "power",
            "--n",
            "5,10,20",
            "--resamples",
            "200",
            "--compare",
            "10",
            "--out",
        ])
        .arg(&out)
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("P(claim holds) at n = 10 runs a setting"),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(out.join("power.csv")).unwrap();
    // 6 claims × 3 n + the header.
    assert_eq!(csv.lines().count(), 19, "{csv}");
    for f in ["power.md", "power-oracle.png", "power-oracle.svg"] {
        assert!(out.join(f).metadata().unwrap().len() > 0, "{f}");
    }
    let study = scratch.config(
        "study.toml",
        "participant = \"P01\"\nsettings = [\"c\"]\nruns_per_setting = 10\nsocial_step_s = 2.0\naffect = \"camera:0\"\nseed = 9\nout = \"P01\"\n[breaks]\nevery_minutes = 3\n",
    );
    let run = Command::new(affectrl())
        .args(["plan", "--resamples", "100", "--study"])
        .arg(&study)
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("study of P01: settings c, 10 runs a setting"),
        "{stdout}"
    );
    // 10 runs × 100 paced steps × 2 s.
    assert!(
        stdout.contains("setting c: 10 runs × 100.0 steps × 2 s = 33 min 20 s"),
        "{stdout}"
    );
    assert!(stdout.contains("| c benefit kept after it |"), "{stdout}");
    assert!(!stdout.contains("| a "), "{stdout}");
    // The study file is checked as `affectrl study` checks it: a misspelt key is one
    // line naming the file and the key.
    let typo = scratch.config(
        "typo.toml",
        "participant = \"P01\"\nsettings = [\"c\"]\nruns_per_settings = 10\nout = \"P01\"\n",
    );
    let run = Command::new(affectrl())
        .args(["plan", "--resamples", "100", "--study"])
        .arg(&typo)
        .arg(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("typo.toml")
            && stderr.contains("runs_per_settings")
            && stderr.lines().count() == 1,
        "{stderr}"
    );
}
