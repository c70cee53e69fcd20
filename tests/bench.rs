//! `affectrl bench throughput` and `bench latency` run for real (small sizes): every
//! case is measured against real child processes and reported in the table and JSON.
//! No figure is asserted (performance is measured, never tested), only that each case
//! ran and, for throughput, that every case played the same steps.

mod common;

use common::{affectrl, ensure_children, Scratch};
use std::process::Command;

#[test]
fn bench_throughput_measures_in_process_and_every_trio_case_with_the_same_steps() {
    ensure_children();
    let scratch = Scratch::new("bench-throughput");
    let json = scratch.path("t.json");
    let out = Command::new(affectrl())
        .args([
            "bench",
            "throughput",
            "--runs",
            "2",
            "--trials",
            "2",
            "--threads",
            "1,2",
            "--agents",
            "1,2",
            "--modes",
            "auto,block",
            "--json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for row in [
        "in-process, 1 thread(s)",
        "in-process, 2 thread(s)",
        "trio, 1 agents, batched, wait auto",
        "trio, 1 agents, batched, wait block",
        "trio, 2 agents, batched, wait auto",
        "trio, 2 agents, batched, wait block",
        "trio, 2 agents, serial, wait auto",
        "trio, 2 agents, serial, wait block",
        "trio, 2 agents, batched on 2 threads, wait auto",
        "trio, 2 agents, batched on 2 threads, wait block",
        "trio, 2 agents, 2 pairs, wait auto",
        "trio, 2 agents, 2 pairs, wait block",
    ] {
        assert!(stdout.contains(row), "no row {row:?} in\n{stdout}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let cases = report["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 12);
    // One agent serial, in pairs or on two threads is the batched case, run once.
    let pairs: Vec<u64> = cases.iter().map(|c| c["pairs"].as_u64().unwrap()).collect();
    assert_eq!(pairs, [0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2]);
    // Only the serial rows step their agents in one batch.
    let overlap: Vec<bool> = cases
        .iter()
        .map(|c| c["overlap"].as_bool().unwrap())
        .collect();
    assert_eq!(
        overlap,
        [false, false, true, true, true, true, false, false, true, true, true, true]
    );
    // In-process threads, then the trio's learner threads.
    let threads: Vec<u64> = cases
        .iter()
        .map(|c| c["threads"].as_u64().unwrap())
        .collect();
    assert_eq!(threads, [1, 2, 1, 1, 1, 1, 1, 1, 2, 2, 1, 1]);
    let steps: Vec<u64> = cases.iter().map(|c| c["steps"].as_u64().unwrap()).collect();
    assert!(steps[0] > 0);
    assert!(steps.iter().all(|&s| s == steps[0]), "{steps:?}");
    // Ratios are against the in-process rows of the same run.
    let trio = &cases[2];
    let ratio = trio["vs_in_process_1"].as_f64().unwrap();
    let expected =
        trio["steps_per_s"].as_f64().unwrap() / cases[0]["steps_per_s"].as_f64().unwrap();
    assert!((ratio - expected).abs() < 1e-9 * expected.max(1.0));
}

#[test]
fn bench_throughput_rounds_play_every_case_in_turn_and_report_the_median() {
    ensure_children();
    let scratch = Scratch::new("bench-throughput-rounds");
    let json = scratch.path("t.json");
    let out = Command::new(affectrl())
        .args([
            "bench",
            "throughput",
            "--runs",
            "1",
            "--trials",
            "2",
            "--threads",
            "1",
            "--agents",
            "1",
            "--modes",
            "auto,block",
            "--rounds",
            "3",
            "--json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("the median of 3 rounds"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["rounds"].as_u64(), Some(3));
    let cases = report["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 3);
    for c in cases {
        let mut rounds: Vec<f64> = c["rounds"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(rounds.len(), 3, "{c}");
        rounds.sort_by(f64::total_cmp);
        assert_eq!(c["steps_per_s"].as_f64(), Some(rounds[1]), "{c}");
    }
    // The ratios are of the medians.
    let ratio = cases[1]["vs_in_process_1"].as_f64().unwrap();
    let expected =
        cases[1]["steps_per_s"].as_f64().unwrap() / cases[0]["steps_per_s"].as_f64().unwrap();
    assert!((ratio - expected).abs() < 1e-9 * expected.max(1.0));
}

#[test]
fn bench_throughput_refuses_more_agents_than_runs() {
    let out = Command::new(affectrl())
        .args(["bench", "throughput", "--runs", "2", "--agents", "4"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--agents 4 needs at least 4 runs"),
        "{stderr}"
    );
}

#[test]
fn bench_latency_measures_the_auto_wait_beside_the_socket_and_prints_the_ratios() {
    ensure_children();
    let scratch = Scratch::new("bench-latency");
    let json = scratch.path("l.json");
    let out = Command::new(affectrl())
        .args([
            "bench",
            "latency",
            "--steps",
            "300",
            "--warmup",
            "50",
            "--affect-samples",
            "50",
            "--modes",
            "auto,poll",
            "--affect-modes",
            "auto",
            "--json",
        ])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for row in [
        "step round trip, Unix-domain socket (baseline)",
        "step round trip, iceoryx2, wait auto",
        "step round trip, iceoryx2, wait poll",
        "view → affect-proc (oracle) → answer, wait auto",
        "step round trip p50: wait auto / wait poll",
        "step round trip p50: wait auto / Unix socket",
        "judged step p50",
        "step round trip with agent work",
        "step round trip with agent work mean: wait auto / best fixed mode",
        "step round trip with agent work p99: wait auto / best fixed mode",
    ] {
        assert!(stdout.contains(row), "no row {row:?} in\n{stdout}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // Three of the plain rows, three of the rows with an agent's work (p50, mean, p99).
    assert_eq!(report["ratios"].as_array().unwrap().len(), 6);
}
