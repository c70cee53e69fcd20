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

#[test]
fn rerunning_a_finished_run_keeps_the_record_of_the_session_that_ran_it() {
    let dir = scratch("rerun");
    let config = tiny_config(&dir);
    let out = dir.join("out");
    assert!(run(&config, &out, "3", "2").status.success());
    let first = std::fs::read_to_string(out.join("meta.json")).unwrap();
    let trials = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    // One second later, so a rewritten meta.json would show another start time.
    std::thread::sleep(std::time::Duration::from_millis(1100));
    let o = run(&config, &out, "3", "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read_to_string(out.join("meta.json")).unwrap(),
        first,
        "nothing ran: meta.json still names the session that ran the trials"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("trials.csv")).unwrap(),
        trials
    );

    // A folder with a run left to do gets the record of the session that does it.
    let text = trials
        .lines()
        .filter(|l| !l.starts_with("b,3,"))
        .collect::<Vec<_>>();
    std::fs::write(out.join("trials.csv"), text.join("\n") + "\n").unwrap();
    assert!(run(&config, &out, "3", "1").status.success());
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta.json")).unwrap()).unwrap();
    let old: serde_json::Value = serde_json::from_str(&first).unwrap();
    assert_ne!(meta["started"], old["started"]);
    assert!(meta["finished"].is_string());
    assert_eq!(
        meta["total_steps"].as_u64().unwrap(),
        trials
            .lines()
            .filter(|l| l.starts_with("b,3,"))
            .map(|l| l.split(',').nth(3).unwrap().parse::<u64>().unwrap())
            .sum::<u64>(),
        "the resumed session counts the one run it ran"
    );
}

#[test]
fn a_meta_json_that_does_not_parse_is_one_line_naming_it() {
    let dir = scratch("badmeta");
    let config = tiny_config(&dir);
    let out = dir.join("out");
    assert!(run(&config, &out, "3", "2").status.success());
    std::fs::write(out.join("meta.json"), "{\"seed\": \"seven\"}\n").unwrap();
    let plot = affectrl(&["plot", out.to_str().unwrap()]);
    for (what, o) in [("plot", plot), ("run", run(&config, &out, "3", "2"))] {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success()
                && err.contains("meta.json: line 1: not a meta.json")
                && err.lines().count() == 1,
            "{what}: {err}"
        );
    }
}

#[test]
fn flags_that_do_not_apply_to_the_run_are_refused_in_one_line() {
    let dir = scratch("flags");
    let config = tiny_config(&dir);
    let out = dir.join("out");
    let base = [
        "run",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    for (extra, says) in [
        (
            &["--in-process", "--agents", "2"][..],
            "--agents applies only to the process trio",
        ),
        (
            &[
                "--in-process",
                "--wait",
                "poll",
                "--on-affect-exit",
                "continue",
            ][..],
            "--wait, --on-affect-exit apply only to the process trio",
        ),
        (
            &["--in-process", "--session", "x1"][..],
            "--session applies only",
        ),
        (
            &["--in-process", "--affect-timeout-ms", "5"][..],
            "--affect-timeout-ms applies only",
        ),
        (
            &["--in-process", "--connect-timeout-ms", "5"][..],
            "--connect-timeout-ms applies only",
        ),
        (
            &["--threads", "9"][..],
            "--threads 9 must be in 1..=8 over the process trio",
        ),
        (
            &["--threads", "0"][..],
            "--threads 0 must be in 1..=8 over the process trio",
        ),
    ] {
        let o = affectrl(&[&base[..], extra].concat());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(says) && err.lines().count() == 1,
            "{extra:?}: {err}"
        );
        assert!(!out.join("trials.csv").exists(), "{extra:?} ran anyway");
    }
}

#[test]
fn world_tools_read_the_world_of_a_config_file_or_preset() {
    let dir = scratch("worldconfig");
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        "[world]\nmap = \"\"\"\n#######\n#S...F#\n#######\n\"\"\"\nstart_heading = 0\n",
    )
    .unwrap();
    let o = affectrl(&["world", "show", "--config", config.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        text.lines().filter(|l| !l.trim().is_empty()).count(),
        3,
        "{text}"
    );
    assert!(text.contains('→') && !text.contains('E'), "{text}");
    // (x, y) = centre of the start cell (1, 1); east of it is path, not wall.
    let o = affectrl(&[
        "world",
        "percept",
        "--x",
        "30",
        "--y",
        "30",
        "--heading",
        "0",
        "--config",
        config.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Vec<f64> = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v.len(), 24);
    let o = affectrl(&["world", "show", "--preset", "chapter-literal"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = affectrl(&[
        "world",
        "show",
        "--preset",
        "chapter-literal",
        "--config",
        "x.toml",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("cannot be combined"),
        "{err}"
    );
}
