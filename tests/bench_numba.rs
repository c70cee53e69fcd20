//! `affectrl bench numba` run for real (small sizes): the Rust in-process step and the
//! numba copy (benches/numba/agent_step.py) in the venv's real Python with real numba.
//! No speed is asserted (performance is measured, never tested), only that both sides
//! ran, that the table and the JSON agree, and that the numba copy learns.

mod common;

use common::{affectrl, Scratch};
use std::process::Command;

#[test]
fn bench_numba_measures_both_sides_and_the_numba_copy_learns() {
    let scratch = Scratch::new("bench-numba");
    let json = scratch.path("n.json");
    let out = Command::new(affectrl())
        .args([
            "bench", "numba", "--runs", "4", "--trials", "100", "--seed", "1", "--json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    for row in [
        "rust in-process, 1 thread",
        "numba 0.68.1 (python 3.",
        "rust / numba steps/s:",
        "numba JIT compile and warm-up:",
    ] {
        assert!(stdout.contains(row), "no {row:?} in\n{stdout}");
    }
    // The numba copy's progress, a line per run, on stderr.
    assert!(stderr.contains("numba: run 4/4 done"), "{stderr}");

    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let f = |v: &serde_json::Value, k: &str| {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("no number {k} in {v}"))
    };
    let (rust, numba) = (&r["rust"], &r["numba"]);
    assert_eq!(rust["what"], "rust");
    assert_eq!(numba["what"], "numba");
    for side in [rust, numba] {
        assert!(f(side, "steps") > 0.0, "{side}");
        assert!(f(side, "wall_s") > 0.0, "{side}");
        let rate = f(side, "steps") / f(side, "wall_s");
        assert!(
            (f(side, "steps_per_s") - rate).abs() <= 1e-6 * rate,
            "{side}"
        );
    }
    // The ratio is the JSON's own numbers'.
    let ratio = f(rust, "steps_per_s") / f(numba, "steps_per_s");
    assert!((f(&r, "ratio") - ratio).abs() <= 1e-9 * ratio, "{r}");
    assert!(f(&r, "numba_jit_s") > 0.0);
    // The table prints the same ratio.
    assert!(
        stdout.contains(&format!("rust / numba steps/s: {ratio:.2}×")),
        "{stdout}"
    );

    // The numba copy learns like the Rust agent: over 100 trials every run of seed 1
    // takes fewer steps in its last 20 trials than in its first 10 (both sides).
    for side in [rust, numba] {
        assert_eq!(side["runs_learned"], 4, "{side}");
        assert!(
            f(side, "last20_mean") < 0.8 * f(side, "first10_mean"),
            "{side}"
        );
        let want = f(side, "last20_mean") / f(side, "first10_mean");
        assert!((f(side, "learning_ratio") - want).abs() < 1e-9, "{side}");
    }
    // It does the Rust agent's work per step (docs/architecture.md, callgrind: 0.70
    // stacked passes, 2.15 forward_nets calls, 11.1 trainings in setting b).
    let work = &numba["work_per_step"];
    assert!(rust["work_per_step"].is_null());
    let stacked = f(work, "stacked_passes");
    let nets = f(work, "forward_nets_calls");
    let trainings = f(work, "trainings");
    assert!((0.6..0.8).contains(&stacked), "{work}");
    assert!((1.9..2.4).contains(&nets), "{work}");
    assert!((10.5..11.8).contains(&trainings), "{work}");
}

/// `bench numba` with `AFFECTRL_VENV=venv`: it fails, and its stderr is one line.
fn fails_in_one_line(venv: &std::path::Path) -> String {
    let out = Command::new(affectrl())
        .args(["bench", "numba", "--runs", "1", "--trials", "1"])
        .env("AFFECTRL_VENV", venv)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    stderr
}

#[test]
fn bench_numba_without_the_venv_is_one_line_naming_the_fix() {
    let scratch = Scratch::new("bench-numba-novenv");
    let stderr = fails_in_one_line(&scratch.path("no-venv"));
    assert!(
        stderr.contains("bench numba needs the Python venv with numba")
            && stderr.contains("scripts/setup-python.sh"),
        "{stderr}"
    );

    // A venv whose Python has no numba (the system's, in a venv-shaped folder).
    let venv = scratch.path("venv");
    std::fs::create_dir_all(venv.join("bin")).unwrap();
    std::fs::write(venv.join("pyvenv.cfg"), "home = /usr/bin\n").unwrap();
    let python = ["/usr/bin/python3", "/usr/local/bin/python3"]
        .into_iter()
        .find(|p| std::path::Path::new(p).exists())
        .expect("a system python3");
    std::os::unix::fs::symlink(python, venv.join("bin/python")).unwrap();
    let stderr = fails_in_one_line(&venv);
    assert!(
        stderr.contains("numba does not import in the venv")
            && stderr.contains("bash scripts/setup-python.sh"),
        "{stderr}"
    );
}
