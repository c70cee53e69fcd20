//! What clients and upstream tools find of a running session: `affectrl session list`
//! (agents, nodes, services), `affectrl session config ID` (the session's
//! `config/iceoryx2.toml`, which iceoryx2 reads back as the session's own config),
//! `affectrl session layouts`, and the `ready` marker. The Python side
//! (affect-proc/python/tests/test_ipc_*.py) reads and serves real sessions with the
//! upstream bindings.

mod common;
use affectrl_ipc::{self as ipc, Session};
use common::*;
use iceoryx2::prelude::*;
use std::process::Command;
use std::time::Duration;

const CFG: &str = r#"
[world]
max_steps = 2000
[experiment]
setting = "b"
trials = 8
runs = 40
seed = 11
"#;

fn affectrl_out(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(affectrl()).args(args).output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).to_string(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

/// `affectrl run --config CFG --out OUT --session ID` with `extra` arguments, over IPC.
fn start_session(
    cfg: &std::path::Path,
    out: &std::path::Path,
    id: &str,
    extra: &[&str],
) -> Running {
    let mut args = vec![
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--session",
        id,
    ];
    args.extend_from_slice(extra);
    Running::start(&args, false)
}

#[test]
fn a_running_session_is_listed_with_its_nodes_services_and_iceoryx2_config() {
    let scratch = Scratch::new("clients-list");
    let cfg = scratch.config("b.toml", CFG);
    let id = session_id("ls");
    let out = scratch.path("out");
    let run = start_session(&cfg, &out, &id, &["--agents", "1"]);
    let session = Session::new(&id).unwrap();
    wait_for("the session to be ready", Duration::from_secs(60), || {
        session.ready_file().exists()
    });

    let (ok, list, err) = affectrl_out(&["session", "list"]);
    assert!(ok, "{err}");
    let ours: String = list
        .split("session ")
        .find(|s| s.starts_with(&format!("{id}:")))
        .unwrap_or_else(|| panic!("session {id} not listed:\n{list}"))
        .to_string();
    assert!(ours.contains("running (launcher pid"), "{ours}");
    assert!(ours.contains(", 1 agent)"), "{ours}");
    for node in ["launcher", "world0", "agent0", "affect"] {
        assert!(ours.contains(&format!("{node} (pid ")), "{node}: {ours}");
    }
    assert!(ours.contains("services (11):"), "{ours}");
    for service in [
        "0/watch", "0/view", "0/affect", "0/step", "results", "control",
    ] {
        assert!(
            ours.contains(&format!("affectrl/{id}/{service} ")),
            "{service}: {ours}"
        );
    }
    assert!(
        ours.contains("publish-subscribe affectrl::ViewMsg"),
        "{ours}"
    );
    assert!(
        ours.contains(&format!("at most {} subscribers", 1 + ipc::CLIENT_SLOTS)),
        "{ours}"
    );

    // The printed config is the file, and iceoryx2 reads it as the session's config.
    let (ok, text, err) = affectrl_out(&["session", "config", &id]);
    assert!(ok, "{err}");
    assert_eq!(
        text,
        std::fs::read_to_string(session.iox_config_file()).unwrap()
    );
    assert!(text.contains(&format!("prefix = \"{}\"", session.prefix())));
    let path = session.iox_config_file();
    let read =
        ipc::IoxConfig::from_file(&FilePath::new(path.to_str().unwrap().as_bytes()).unwrap())
            .unwrap();
    assert_eq!(&read, session.iox_config());

    let (ok, err) = run.finish(Duration::from_secs(180));
    assert!(ok, "{err}");
    assert_clean(&id);
    let (ok, _, err) = affectrl_out(&["session", "config", &id]);
    assert!(!ok);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("does not exist"), "{err}");
}

#[test]
fn layouts_name_every_message_with_its_iceoryx2_type_name() {
    let (ok, json, err) = affectrl_out(&["session", "layouts"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let names: Vec<&str> = v["messages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["type_name"].as_str().unwrap())
        .collect();
    for want in [
        "affectrl::ViewMsg",
        "affectrl::AffectMsg",
        "affectrl::TrialRecordMsg",
        "affectrl::Control",
        "affectrl::Act",
        "affectrl::Transition",
    ] {
        assert!(names.contains(&want), "{want}: {names:?}");
    }
    assert_eq!(v["iceoryx2"], "0.10.0");
}

#[test]
fn session_records_prints_each_finished_trial_as_trials_csv_holds_it_until_the_session_ends() {
    let scratch = Scratch::new("clients-records");
    let cfg = scratch.config("b.toml", CFG);
    let id = session_id("rec");
    let out = scratch.path("out");
    // Not running yet: one line, and a failure.
    let (ok, _, err) = affectrl_out(&["session", "records", &id]);
    assert!(!ok);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains(&format!("session {id} is not running")),
        "{err}"
    );

    // With --wait it starts before the session (held until one client subscribes to the
    // results) and follows it to its end by itself.
    let follower = Command::new(affectrl())
        .args(["session", "records", &id, "--wait"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let run = start_session(
        &cfg,
        &out,
        &id,
        &["--agents", "2", "--hold-for-clients", "1"],
    );
    let (ok, err) = run.finish(Duration::from_secs(180));
    assert!(ok, "{err}");
    let followed = wait_output(follower, Duration::from_secs(30));
    assert!(followed.status.success(), "{followed:?}");
    let text = String::from_utf8(followed.stdout).unwrap();
    let stderr = String::from_utf8_lossy(&followed.stderr).to_string();
    assert!(stderr.contains(&format!("session {id} ended")), "{stderr}");
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("setting,run,trial,steps,censored,social_steps,missing_affect,wall_s,agent")
    );
    // Each printed trial is a row of trials.csv (its first seven columns), once, and
    // the agents held their first step for it, so every row is there.
    let rows: std::collections::HashSet<String> = std::fs::read_to_string(out.join("trials.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').take(7).collect::<Vec<_>>().join(","))
        .collect();
    let mut printed = std::collections::HashSet::new();
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), 9, "{line}");
        let agent: u32 = fields[8].parse().unwrap();
        assert!(agent < 2, "{line}");
        let row = fields[..7].join(",");
        assert!(rows.contains(&row), "{line} is no row of trials.csv");
        assert!(printed.insert(row), "{line} printed twice");
    }
    assert_eq!(printed, rows, "the printed trials are trials.csv's");
    assert!(
        stderr.contains(&format!("{} records", printed.len())),
        "{stderr}"
    );
    assert_clean(&id);
}

/// The output of `child` once it ends; killed (and the test failed) after `timeout`.
fn wait_output(mut child: std::process::Child, timeout: Duration) -> std::process::Output {
    let deadline = std::time::Instant::now() + timeout;
    while child.try_wait().unwrap().is_none() {
        if std::time::Instant::now() >= deadline {
            let _ = child.kill();
            panic!(
                "{:?} did not end within {timeout:?}",
                child.wait_with_output()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}
