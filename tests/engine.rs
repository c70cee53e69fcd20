//! The engine through the real `affectrl` binary, in-process: determinism of trials.csv,
//! the results folder's provenance files, the world tools, and clear config errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn affectrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_affectrl"))
        .args(args)
        .output()
        .expect("affectrl runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("engine-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A small but real config: 12 trials, a low step cap, social period inside the run.
fn tiny_config(dir: &Path) -> PathBuf {
    let path = dir.join("tiny.toml");
    std::fs::write(
        &path,
        "[world]\nmax_steps = 1500\n[experiment]\ntrials = 12\n[social.b]\nfirst = 3\nlast = 6\n",
    )
    .unwrap();
    path
}

/// trials.csv without its last column (wall_s).
fn trials_without_wall_time(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("trials.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string() + "\n")
        .collect()
}

fn run(config: &Path, out: &Path, seed: &str, threads: &str) -> Output {
    affectrl(&[
        "run",
        "--in-process",
        "--config",
        config.to_str().unwrap(),
        "--setting",
        "b",
        "--runs",
        "4",
        "--seed",
        seed,
        "--threads",
        threads,
        "--out",
        out.to_str().unwrap(),
    ])
}

#[test]
fn same_seed_gives_identical_trials_different_seed_does_not() {
    let dir = scratch("determinism");
    let config = tiny_config(&dir);
    let (a, b, c) = (dir.join("a"), dir.join("b"), dir.join("c"));
    assert!(run(&config, &a, "5", "2").status.success());
    assert!(
        run(&config, &b, "5", "1").status.success(),
        "one thread or two: same numbers"
    );
    assert!(run(&config, &c, "6", "2").status.success());
    let (ta, tb, tc) = (
        trials_without_wall_time(&a),
        trials_without_wall_time(&b),
        trials_without_wall_time(&c),
    );
    assert_eq!(ta.lines().count(), 1 + 4 * 12);
    assert_eq!(ta, tb);
    assert_ne!(ta, tc);
    assert!(ta.starts_with("setting,run,trial,steps,censored,social_steps,missing_affect\n"));
}

#[test]
fn results_folder_records_config_seed_and_revision() {
    let dir = scratch("provenance");
    let config = tiny_config(&dir);
    let out = dir.join("out");
    let o = run(&config, &out, "9", "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("steps/s"));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["seed"], 9);
    assert!(meta["git_revision"].as_str().is_some_and(|r| !r.is_empty()));
    assert!(meta["finished"].is_string() && meta["host"].is_string());
    let saved = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(saved.contains("max_steps = 1500") && saved.contains("seed = 9"));
    // The saved config reproduces the run by itself.
    let again = dir.join("again");
    let o = affectrl(&[
        "run",
        "--in-process",
        "--config",
        out.join("config.toml").to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        trials_without_wall_time(&out),
        trials_without_wall_time(&again)
    );
}

#[test]
fn a_different_config_is_refused_for_an_existing_results_folder() {
    let dir = scratch("refuse");
    let config = tiny_config(&dir);
    let out = dir.join("out");
    assert!(run(&config, &out, "1", "2").status.success());
    let o = run(&config, &out, "2", "2");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("different config"));
}

#[test]
fn percept_prints_24_values_as_json() {
    let o = affectrl(&[
        "world",
        "percept",
        "--x",
        "150",
        "--y",
        "70",
        "--heading",
        "0",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Vec<f64> = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v.len(), 24);
    // Start cell (7,3) of the compact map: straight ahead (east) is the wall at (8,3).
    assert_eq!(v[8], 1.0);
}

#[test]
fn world_show_draws_the_agent() {
    let o = affectrl(&["world", "show"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains('←') && text.contains('E') && text.contains('F'),
        "{text}"
    );
}

#[test]
fn bad_config_and_bad_map_give_one_clear_line() {
    let dir = scratch("errors");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[agent]\ngamma = 2.0\n").unwrap();
    let o = affectrl(&[
        "run",
        "--in-process",
        "--config",
        bad.to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("agent.gamma") && err.lines().count() == 1,
        "{err}"
    );

    let map = dir.join("bad.map");
    std::fs::write(&map, "#####\n#S.F#\n###\n").unwrap();
    let o = affectrl(&["world", "show", "--map", map.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("line 3") && err.lines().count() == 1,
        "{err}"
    );
    assert!(!String::from_utf8_lossy(&o.stderr).contains("panicked"));
}

#[test]
fn config_prints_a_loadable_default() {
    let dir = scratch("config");
    let o = affectrl(&["config"]);
    assert!(o.status.success());
    let path = dir.join("default.toml");
    std::fs::write(&path, &o.stdout).unwrap();
    let o2 = affectrl(&["config", "--config", path.to_str().unwrap()]);
    assert_eq!(o.stdout, o2.stdout);
    let literal = affectrl(&["config", "--preset", "chapter-literal"]);
    assert!(String::from_utf8_lossy(&literal.stdout).contains("compensation = \"always\""));
}

#[test]
fn a_live_pace_not_below_the_affect_timeout_and_a_live_source_in_process_are_one_line() {
    let dir = scratch("pace");
    let slow = dir.join("slow.toml");
    std::fs::write(
        &slow,
        "[affect]\nsource = \"images:/nonexistent\"\nsocial_step_s = 3.0\n",
    )
    .unwrap();
    let out = dir.join("o");
    let o = affectrl(&[
        "run",
        "--config",
        slow.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("affect.social_step_s = 3 s is not below the affect timeout (2000 ms)")
            && err.lines().count() == 1,
        "{err}"
    );
    let o = affectrl(&[
        "run",
        "--in-process",
        "--config",
        slow.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("live source") && err.lines().count() == 1,
        "{err}"
    );
}
