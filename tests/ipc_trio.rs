//! The process trio over real iceoryx2 with real processes: identical numbers in-process
//! and over IPC for 1, 2 and 4 agents in batches and split over pairs, SIGKILL of each child, a stale session cleaned at
//! the next start, two sessions side by side, malformed messages, another OS user, and
//! swapping the affect source while the agents run.
//!
//! The child binaries (`world-proc`, `agent-proc`, `affect-proc`) must sit next to
//! `affectrl`; the first test that needs them builds them (`cargo build --profile test`,
//! or `--release` when the tests run in release). After every run the test checks that
//! the session left nothing in /dev/shm and in its directory.

mod common;
use affectrl_ipc::{self as ipc, Session};
use affectrl_shared::messages::{
    Act, ActKind, Affect, AffectMsg, PoseMsg, TrialRecordMsg, View, ViewMsg, RECORD_DONE,
    RECORD_TRIAL, STATUS_REJECTED,
};
use common::{
    affectrl, assert_clean, ensure_children, kill, no_timeouts, rows, run_in_process, session_id,
    trials_without_wall, wait_for, Running, Scratch,
};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// Setting b with a critical period in trials 2-6: judged steps matter.
const CFG_B: &str = r#"
[world]
max_steps = 2000
[experiment]
setting = "b"
trials = 8
runs = 4
seed = 11
[social.b]
first = 2
last = 6
magnitude = 2.0
learned = false
"#;

/// Setting c: critical period 2-4, learned social reward from trial 5 on.
const CFG_C: &str = r#"
[world]
max_steps = 2000
[experiment]
setting = "c"
trials = 8
runs = 4
seed = 12
[social.c]
first = 2
last = 4
magnitude = 2.0
learned = true
"#;

/// The noisy tutor without delay: its misses become `Abstain` answers, which must give
/// `NotJudged` exactly where the in-process `observe()` gives `None`.
const CFG_NOISY: &str = r#"
[world]
max_steps = 2000
[experiment]
setting = "b"
trials = 8
runs = 4
seed = 11
[social.b]
first = 2
last = 6
magnitude = 2.0
learned = false
[affect]
source = "noisy-oracle"
miss_probability = 0.3
error_probability = 0.2
delay_steps = 0
"#;

/// Setting none: nothing judged, nothing waited for.
const CFG_NONE: &str = r#"
[world]
max_steps = 2000
[experiment]
setting = "none"
trials = 8
runs = 4
seed = 13
"#;

/// Setting a: critical period 2-6 with a small magnitude.
const CFG_A: &str = r#"
[world]
max_steps = 2000
[experiment]
setting = "a"
trials = 8
runs = 4
seed = 14
[social.a]
first = 2
last = 6
magnitude = 0.5
learned = false
"#;

/// The noisy tutor with a delay: its late samples land on the next judged step, on
/// both paths (both show the source the crossing steps only).
const CFG_NOISY_DELAY: &str = r#"
[world]
max_steps = 2000
[experiment]
setting = "b"
trials = 8
runs = 4
seed = 15
[social.b]
first = 2
last = 6
magnitude = 2.0
learned = false
[affect]
source = "noisy-oracle"
miss_probability = 0.2
error_probability = 0.2
delay_steps = 4
"#;

/// A longer run (for killing children mid-run).
const CFG_LONG: &str = r#"
[world]
max_steps = 3000
[experiment]
setting = "a"
trials = 12
runs = 2
seed = 21
[social.a]
first = 1
last = 12
magnitude = 0.5
learned = false
"#;

/// Long enough to swap the affect source twice while it runs.
const CFG_SWAP: &str = r#"
[world]
max_steps = 3000
[experiment]
setting = "a"
trials = 40
runs = 2
seed = 23
[social.a]
first = 1
last = 40
magnitude = 0.5
learned = false
"#;

/// `affectrl run --config CONFIG --out OUT --session ID EXTRA…` in the background.
fn start_session(config: &str, out: &str, id: &str, extra: &[&str]) -> Running {
    let mut args = vec!["run", "--config", config, "--out", out, "--session", id];
    args.extend_from_slice(extra);
    Running::start(&args, false)
}

fn ipc_run(config: &Path, out: &Path, id: &str, extra: &[&str]) -> (bool, String) {
    let config = config.display().to_string();
    let out = out.display().to_string();
    let mut args = vec![
        "run",
        "--config",
        &config,
        "--out",
        &out,
        "--session",
        id,
        "--affect-timeout-ms",
        "20000",
    ];
    args.extend_from_slice(extra);
    Running::start(&args, false).finish(Duration::from_secs(120))
}

/// `N` agents stepped in batches by one world and one agent process, `N/P`: N agents
/// split over P world/agent process pairs (`N/N`: one pair per agent), `N/P/T`: and
/// each agent process learning on T threads.
/// `agents/pairs/threads/overlap` (missing parts: 1, 1, 1, t).
fn layout(case: &str) -> (&str, &str, &str, &str) {
    let mut parts = case.split('/');
    let agents = parts.next().unwrap();
    (
        agents,
        parts.next().unwrap_or("1"),
        parts.next().unwrap_or("1"),
        if parts.next() == Some("f") {
            "false"
        } else {
            "true"
        },
    )
}

/// The batches in turn of an agent process of `n` agents on `t` threads: two for each
/// thread of two agents or more with overlap, else one.
fn batches_in_turn(n: u32, t: u32, overlap: bool) -> u32 {
    let t = t.min(n);
    (0..t)
        .map(|g| {
            let size = n / t + u32::from(g < n % t);
            if overlap && size >= 2 {
                2
            } else {
                1
            }
        })
        .sum()
}

#[test]
fn same_numbers_in_process_and_over_ipc_for_every_setting_batched_1_2_4_agents_pairs_and_the_noisy_tutor(
) {
    let t = Scratch::new("identical");
    let all: &[&str] = &[
        "1", "2", "4", "4/2", "2/2", "4/1/2", "3/1/2", "4/2/2", "3/1/1", "4/1/1/f", "4/1/2/f",
    ];
    for (i, (name, text, cases)) in [
        ("none", CFG_NONE, &["1", "2"][..]),
        ("a", CFG_A, &["2"][..]),
        ("b", CFG_B, all),
        ("c", CFG_C, all),
        ("n", CFG_NOISY, &["2"][..]),
        ("nd", CFG_NOISY_DELAY, &["1", "2"][..]),
    ]
    .into_iter()
    .enumerate()
    {
        let config = t.config(&format!("{name}.toml"), text);
        let reference = t.path(&format!("{name}-in-process"));
        run_in_process(&config, &reference);
        let want = trials_without_wall(&reference);
        let social: u32 = want
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(5).unwrap().parse::<u32>().unwrap())
            .sum();
        assert_eq!(
            social > 0,
            name != "none",
            "setting {name}: social steps {social} (none gives none, the others some)"
        );
        for &case in cases {
            let (agents, pairs, threads, overlap) = layout(case);
            let id = session_id(&format!("i{i}{agents}{pairs}{threads}{}", &overlap[..1]));
            let out = t.path(&format!("{name}-ipc-{agents}-{pairs}-{threads}-{overlap}"));
            let (ok, stderr) = ipc_run(
                &config,
                &out,
                &id,
                &[
                    "--agents",
                    agents,
                    "--pairs",
                    pairs,
                    "--threads",
                    threads,
                    "--overlap",
                    overlap,
                ],
            );
            assert!(ok, "setting {name}, {case}:\n{stderr}");
            assert_eq!(
                trials_without_wall(&out),
                want,
                "setting {name}, {case}: trials.csv differs from in-process\n{stderr}"
            );
            assert!(no_timeouts(&stderr), "{stderr}");
            // The layout asked for: P world processes, each serving its block of agents,
            // and as many agent processes.
            let (n, p): (u32, u32) = (agents.parse().unwrap(), pairs.parse().unwrap());
            let served: Vec<&str> = stderr
                .lines()
                .filter(|l| l.starts_with("world-proc ") && l.contains("; served "))
                .collect();
            let per_pair = format!("steps of {} agents,", n / p);
            assert!(
                served.len() == p as usize && served.iter().all(|l| l.contains(&per_pair)),
                "setting {name}, {case}: want {p} world processes of {} agents each:\n{stderr}",
                n / p
            );
            let t_asked: u32 = threads.parse().unwrap();
            let learners = format!(
                "{} learner threads, {} batches in turn",
                t_asked.min(n / p),
                batches_in_turn(n / p, t_asked, overlap == "true")
            );
            let agent_lines = stderr
                .lines()
                .filter(|l| {
                    l.starts_with("agent-proc ") && l.contains(": done: ") && l.contains(&learners)
                })
                .count();
            assert_eq!(
                agent_lines, p as usize,
                "setting {name}, {case}: want {p} agent processes on {learners}:\n{stderr}"
            );
            assert_clean(&id);
        }
    }
}

/// SIGKILL one child mid-run with `--no-restart`: the launcher names it, keeps the
/// finished trials, cleans up; a rerun resumes (from the runs' checkpoints) and ends
/// with the in-process numbers. (Without `--no-restart` the launcher restarts the
/// affect process or the pair: `tests/fault_injection.rs`.)
fn kill_child_and_resume(which: &str) {
    let no_restart: &[&str] = &["--no-restart"];
    let t = Scratch::new(&format!("kill-{which}"));
    let config = t.config("long.toml", CFG_LONG);
    let reference = t.path("in-process");
    run_in_process(&config, &reference);
    let out = t.path("ipc");
    let id = session_id(&format!("k{}", &which[..2]));
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let mut args = vec!["run", "--config", &c, "--out", &o, "--session", &id];
    args.extend_from_slice(no_restart);
    let run = Running::start(&args, false);
    wait_for("two finished trials", Duration::from_secs(60), || {
        rows(&out) >= 2
    });
    let pid = run.child_pid(which);
    kill(pid, libc::SIGKILL);
    let before = rows(&out);
    let (ok, stderr) = run.finish(Duration::from_secs(30));
    assert!(!ok, "the launcher must fail when {which} dies:\n{stderr}");
    assert!(
        stderr.contains(&format!("(pid {pid}) was killed by signal 9 (SIGKILL)")),
        "no line naming the killed {which}:\n{stderr}"
    );
    assert!(
        stderr.contains("rerun the same command to resume"),
        "{stderr}"
    );
    assert!(rows(&out) >= before, "finished trials were lost");
    assert_clean(&id);
    // The rerun resumes and ends with the reference numbers.
    let (ok, stderr) = ipc_run(&config, &out, &id, &[]);
    assert!(ok, "rerun after killing {which}:\n{stderr}");
    assert_eq!(
        trials_without_wall(&out),
        trials_without_wall(&reference),
        "{stderr}"
    );
    assert_clean(&id);
}

#[test]
fn sigkill_of_the_world_is_reported_and_a_rerun_resumes() {
    kill_child_and_resume("world-proc");
}

#[test]
fn sigkill_of_the_agent_is_reported_and_a_rerun_resumes() {
    kill_child_and_resume("agent-proc");
}

#[test]
fn sigkill_of_the_affect_process_is_reported_and_a_rerun_resumes() {
    kill_child_and_resume("affect-proc");
}

#[test]
fn a_session_killed_whole_is_cleaned_at_the_next_start() {
    let t = Scratch::new("stale");
    let config = t.config("long.toml", CFG_LONG);
    let out = t.path("ipc");
    let id = session_id("st");
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let run = Running::start(
        &["run", "--config", &c, "--out", &o, "--session", &id],
        true,
    );
    wait_for("a finished trial", Duration::from_secs(60), || {
        rows(&out) >= 1
    });
    // SIGKILL the launcher and all its children at once (their process group).
    kill(-(run.child.id() as i32), libc::SIGKILL);
    let _ = run.finish(Duration::from_secs(10));
    let left = ipc::leftovers(&Session::new(&id).unwrap());
    assert!(
        left.iter().any(|p| p.starts_with("/dev/shm")),
        "a SIGKILLed session should leave shared memory behind: {left:?}"
    );
    // The next start (another session) removes it.
    let id2 = session_id("st2");
    let (ok, stderr) = ipc_run(&config, &t.path("ipc2"), &id2, &[]);
    assert!(ok, "{stderr}");
    assert!(
        stderr.contains(&format!("removed stale session {id} ")),
        "the stale session was not reported:\n{stderr}"
    );
    assert_clean(&id);
    assert_clean(&id2);
}

#[test]
fn two_sessions_side_by_side_do_not_see_each_other() {
    let t = Scratch::new("side");
    let cb = t.config("b.toml", CFG_B);
    let cc = t.config("c.toml", CFG_C);
    run_in_process(&cb, &t.path("b-ref"));
    run_in_process(&cc, &t.path("c-ref"));
    let (ib, ic) = (session_id("sb"), session_id("sc"));
    let (cbs, ccs) = (cb.display().to_string(), cc.display().to_string());
    let (ob, oc) = (
        t.path("b-ipc").display().to_string(),
        t.path("c-ipc").display().to_string(),
    );
    // The same agent indices and service names in both sessions, at the same time.
    let rb = Running::start(
        &[
            "run",
            "--config",
            &cbs,
            "--out",
            &ob,
            "--session",
            &ib,
            "--agents",
            "2",
            "--affect-timeout-ms",
            "20000",
        ],
        false,
    );
    let rc = Running::start(
        &[
            "run",
            "--config",
            &ccs,
            "--out",
            &oc,
            "--session",
            &ic,
            "--agents",
            "2",
            "--affect-timeout-ms",
            "20000",
        ],
        false,
    );
    let (okb, eb) = rb.finish(Duration::from_secs(120));
    let (okc, ec) = rc.finish(Duration::from_secs(120));
    assert!(okb && okc, "{eb}\n{ec}");
    assert_eq!(
        trials_without_wall(Path::new(&ob)),
        trials_without_wall(&t.path("b-ref"))
    );
    assert_eq!(
        trials_without_wall(Path::new(&oc)),
        trials_without_wall(&t.path("c-ref"))
    );
    for e in [&eb, &ec] {
        assert!(!e.contains("rejected 1") && no_timeouts(e), "{e}");
    }
    assert_clean(&ib);
    assert_clean(&ic);
}

/// `--hold-for-clients 1`: the agents take no step until a client subscribes to the
/// results, which then gets every record from the first; with no client the session
/// ends after the connect timeout with one line naming the hold.
#[test]
fn held_agents_start_when_a_client_subscribes_and_fail_clearly_without_one() {
    let t = Scratch::new("hold");
    let cb = t.config("b.toml", CFG_B);
    run_in_process(&cb, &t.path("ref"));
    let (c, out) = (cb.display().to_string(), t.path("ipc"));
    let o = out.display().to_string();
    let id = session_id("hd");
    let run = start_session(&c, &o, &id, &["--hold-for-clients", "1"]);
    let session = Session::new(&id).unwrap();
    wait_for("the agents to hold", Duration::from_secs(60), || {
        run.stderr()
            .contains("holding the first step until 1 clients")
    });
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(rows(&out), 0, "a trial ended before any client subscribed");
    let node = session.node("holder").unwrap();
    let results = ipc::results_service(&node, &session).unwrap();
    let subscriber = results.subscriber_builder().create().unwrap();
    let mut records: Vec<TrialRecordMsg> = Vec::new();
    let drain = |records: &mut Vec<TrialRecordMsg>| {
        while let Some(s) = subscriber.receive().unwrap() {
            records.push(*s.payload());
        }
    };
    wait_for(
        "the session's last record",
        Duration::from_secs(120),
        || {
            drain(&mut records);
            // Each agent's last record says it is done (the 4 runs play on 4 agents).
            let agents = |kind| {
                let mut a: Vec<u32> = records
                    .iter()
                    .filter(|r| r.kind == kind)
                    .map(|r| r.agent)
                    .collect();
                a.sort_unstable();
                a.dedup();
                a
            };
            let trials = records.iter().filter(|r| r.kind == RECORD_TRIAL).count();
            trials == 4 * 8 && agents(RECORD_DONE) == agents(RECORD_TRIAL)
        },
    );
    // The client leaves before the launcher cleans the session up.
    drop(subscriber);
    drop(results);
    drop(node);
    let (ok, err) = run.finish(Duration::from_secs(60));
    assert!(ok, "{err}");
    let trials = records.iter().filter(|r| r.kind == RECORD_TRIAL).count();
    assert_eq!((trials, records[0].seq), (4 * 8, 1), "{records:?}");
    assert_eq!(
        trials_without_wall(&out),
        trials_without_wall(&t.path("ref"))
    );
    assert_clean(&id);

    // Nobody comes: one line naming the hold and the timeout, nothing recorded.
    let id = session_id("hn");
    let o = t.path("none").display().to_string();
    let run = start_session(
        &c,
        &o,
        &id,
        &["--hold-for-clients", "2", "--connect-timeout-ms", "1500"],
    );
    let (ok, err) = run.finish(Duration::from_secs(60));
    assert!(!ok, "{err}");
    assert!(
        err.contains(
            "2 clients to subscribe to the results (--hold-for-clients) did not happen within 1.5s"
        ),
        "{err}"
    );
    assert_eq!(rows(&t.path("none")), 0);
    assert_clean(&id);
    // Only the trio holds.
    let o = t.path("inproc").display().to_string();
    let out = Command::new(affectrl())
        .args([
            "run",
            "--in-process",
            "--config",
            &c,
            "--out",
            &o,
            "--hold-for-clients",
            "1",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("--hold-for-clients applies only to the process trio"),
        "{err}"
    );
}

fn pose(x: f32, y: f32) -> PoseMsg {
    PoseMsg {
        x,
        y,
        heading: 12,
        _pad: [0; 3],
    }
}

/// Publish malformed views, affect samples and trial records into a running session:
/// each is rejected and counted, and the numbers stay those of the in-process run.
#[test]
fn malformed_messages_are_rejected_and_counted() {
    let t = Scratch::new("malformed");
    let config = t.config("long.toml", CFG_LONG);
    let reference = t.path("in-process");
    run_in_process(&config, &reference);
    let out = t.path("ipc");
    let id = session_id("mf");
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let run = Running::start(
        &[
            "run",
            "--config",
            &c,
            "--out",
            &o,
            "--session",
            &id,
            "--affect-timeout-ms",
            "20000",
        ],
        false,
    );
    wait_for("a finished trial", Duration::from_secs(60), || {
        rows(&out) >= 1
    });
    // The agents hold still while the intruder publishes (the session would otherwise
    // end within a second); the world, the affect process and the launcher stay awake.
    let paused = run.pause("agent-proc");
    let session = Session::new(&id).unwrap();
    {
        let node = session.node("intruder").unwrap();
        // Views with a non-finite pose, an action out of range, another agent's index,
        // and an old sequence number.
        let views = ipc::view_service(&node, &session, 0).unwrap();
        let vp = views.publisher_builder().create().unwrap();
        let good = View {
            seq: 1,
            agent: 0,
            trial: 1,
            step: 1,
            before: pose(90.0, 78.0),
            after: pose(90.0, 81.0),
            ..Default::default()
        };
        for v in [
            View {
                before: pose(f32::NAN, 78.0),
                seq: u64::MAX - 3,
                ..good
            },
            View {
                action: 9,
                seq: u64::MAX - 2,
                ..good
            },
            View {
                agent: 5,
                seq: u64::MAX - 1,
                ..good
            },
            View {
                after: PoseMsg {
                    heading: 40,
                    ..pose(1.0, 1.0)
                },
                seq: u64::MAX,
                ..good
            },
        ] {
            vp.send_copy(ViewMsg {
                view: v,
                run: 0,
                crossing: 1,
                lineage: 0,
                _pad: [0; 2],
            })
            .unwrap();
        }
        let wake = ipc::wake_event(&node, &session)
            .unwrap()
            .notifier_builder()
            .create()
            .unwrap();
        ipc::notify(&wake).unwrap();
        // Affect samples for agent 0: a NaN intensity, an unknown kind, another agent,
        // a view not yet published.
        let ap = ipc::affect_service(&node, &session, 0)
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        let mut bad_intensity = Affect {
            face: 1,
            ..Default::default()
        };
        bad_intensity.intensities[3] = f32::NAN;
        let base = AffectMsg {
            kind: 1,
            affect: Affect {
                face: 1,
                intensities: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            },
            ..Default::default()
        };
        for m in [
            AffectMsg {
                affect: bad_intensity,
                view_seq: u64::MAX,
                ..base
            },
            AffectMsg {
                kind: 7,
                view_seq: u64::MAX,
                ..base
            },
            AffectMsg {
                agent: 3,
                view_seq: u64::MAX,
                ..base
            },
            AffectMsg {
                view_seq: u64::MAX,
                ..base
            },
        ] {
            ap.send_copy(m).unwrap();
        }
        let ae = ipc::affect_event(&node, &session, 0)
            .unwrap()
            .notifier_builder()
            .create()
            .unwrap();
        ipc::notify(&ae).unwrap();
        // Trial records: an unknown agent, trial 0, steps above the cap.
        let rp = ipc::results_service(&node, &session)
            .unwrap()
            .publisher_builder()
            .create()
            .unwrap();
        for m in [
            TrialRecordMsg {
                seq: 1,
                agent: 7,
                trial: 1,
                steps: 10,
                setting: 1,
                ..Default::default()
            },
            TrialRecordMsg {
                seq: 1,
                agent: 0,
                trial: 0,
                steps: 10,
                setting: 1,
                ..Default::default()
            },
            TrialRecordMsg {
                seq: 1,
                agent: 0,
                trial: 1,
                steps: 99_999,
                setting: 1,
                ..Default::default()
            },
        ] {
            rp.send_copy(m).unwrap();
        }
        let re = ipc::results_event(&node, &session)
            .unwrap()
            .notifier_builder()
            .create()
            .unwrap();
        ipc::notify(&re).unwrap();
        // The agents go on and read the affect samples while the intruder's node lives.
        drop(paused);
        std::thread::sleep(Duration::from_millis(200));
    }
    let (ok, stderr) = run.finish(Duration::from_secs(120));
    assert!(ok, "{stderr}");
    assert!(
        stderr.contains("affect-proc: stopped;") && stderr.contains("rejected 4 messages (view 4)"),
        "views:\n{stderr}"
    );
    assert!(
        stderr.contains("rejected 3 messages (record 3)"),
        "records:\n{stderr}"
    );
    // The agent validates every affect message it received: while it waits for a
    // judgement, and what is left at the end of its runs. All four were received and
    // rejected.
    let agent_line = stderr
        .lines()
        .find(|l| l.starts_with("agent-proc 0: done"))
        .unwrap_or("");
    assert!(
        agent_line.contains("rejected 4 messages (affect 4)"),
        "{agent_line}"
    );
    assert_eq!(
        trials_without_wall(&out),
        trials_without_wall(&reference),
        "{stderr}"
    );
    assert_clean(&id);
}

/// The N of every "rejected N messages" in the processes' last lines.
fn rejection_counts(stderr: &str) -> Vec<u64> {
    stderr
        .lines()
        .filter_map(|l| l.split_once("rejected ").map(|(_, rest)| rest))
        .filter_map(|rest| rest.split_once(" messages").map(|(n, _)| n))
        .filter_map(|n| n.parse().ok())
        .collect()
}

/// Bad acts sent straight to a world process are answered "rejected" and change nothing.
#[test]
fn malformed_acts_are_rejected_by_the_world() {
    ensure_children();
    let t = Scratch::new("acts");
    let id = session_id("wa");
    let session = Session::new(&id).unwrap();
    session.create_dir().unwrap();
    let config = session.config_file();
    std::fs::write(&config, affectrl_shared::Config::default().to_toml()).unwrap();
    let bin = affectrl().parent().unwrap().join("world-proc");
    let world = Command::new(bin)
        .args(["--session", &id, "--agent", "0"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let node = session.node("agent0").unwrap();
    let mut client =
        agent_proc::drive::StepClient::open(&node, &session, 0, 1, ipc::WaitMode::Block).unwrap();
    wait_for("world-proc", Duration::from_secs(20), || {
        client.world_connected()
    });
    let reset = Act {
        seq: 1,
        agent: 0,
        trial: 1,
        kind: ActKind::Reset as u8,
        ..Default::default()
    };
    assert_eq!(client.round_trip(reset).unwrap().status, 0);
    for bad in [
        Act {
            seq: 2,
            trial: 1,
            step: 1,
            kind: ActKind::Step as u8,
            action: 5,
            ..Default::default()
        },
        Act {
            seq: 9,
            trial: 1,
            step: 1,
            kind: ActKind::Step as u8,
            ..Default::default()
        },
        Act {
            seq: 2,
            agent: 3,
            trial: 1,
            step: 1,
            kind: ActKind::Step as u8,
            ..Default::default()
        },
        Act {
            seq: 2,
            trial: 1,
            step: 4,
            kind: ActKind::Step as u8,
            ..Default::default()
        },
        Act {
            seq: 2,
            trial: 1,
            step: 1,
            kind: 200,
            ..Default::default()
        },
    ] {
        assert_eq!(
            client.round_trip(bad).unwrap().status,
            STATUS_REJECTED,
            "{bad:?}"
        );
    }
    let good = Act {
        seq: 2,
        trial: 1,
        step: 1,
        kind: ActKind::Step as u8,
        ..Default::default()
    };
    let answer = client.round_trip(good).unwrap();
    assert_eq!((answer.status, answer.step), (0, 1));
    let quit = Act {
        seq: 3,
        kind: ActKind::Quit as u8,
        ..Default::default()
    };
    client.round_trip(quit).unwrap();
    drop(client);
    drop(node);
    let out = world.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("served 1 steps") && stderr.contains("rejected 5 messages (act 5)"),
        "{stderr}"
    );
    ipc::remove_session(&session).unwrap();
    assert_clean(&id);
    drop(t);
}

/// Run as another OS user (by `a_session_of_another_user_cannot_publish_into_ours`,
/// which starts it with `--ignored --exact`): try to reach the session named by
/// AFFECTRL_PROBE_SESSION by every way in — list its nodes, create a node in it
/// (straight through iceoryx2, without our own ownership check), and open each of its
/// shared-memory segments for reading and writing — and print what happened.
#[test]
#[ignore = "run as another OS user by a_session_of_another_user_cannot_publish_into_ours"]
fn probe_as_other_user() {
    use iceoryx2::prelude::{NodeBuilder, NodeName};
    let id = std::env::var("AFFECTRL_PROBE_SESSION").expect("AFFECTRL_PROBE_SESSION");
    let session = Session::new(&id).unwrap();
    let seen = ipc::list_nodes(session.iox_config()).map_or(0, |n| n.len());
    println!("PROBE list: saw {seen} nodes");
    let node = NodeBuilder::new()
        .name(&NodeName::new("intruder").unwrap())
        .config(session.iox_config())
        .create::<ipc::Ipc>();
    match node {
        Err(e) => println!("PROBE node: denied ({e:?})"),
        Ok(node) => {
            let published = ipc::results_service(&node, &session)
                .ok()
                .and_then(|s| s.publisher_builder().create().ok())
                .map(|p| p.send_copy(TrialRecordMsg::default()).is_ok())
                .unwrap_or(false);
            println!(
                "PROBE node: created; publish: {}",
                if published { "SENT" } else { "denied" }
            );
        }
    }
    let (mut denied, mut opened) = (0, 0);
    for entry in std::fs::read_dir(ipc::SHM_DIR).unwrap().flatten() {
        if !entry
            .file_name()
            .to_string_lossy()
            .starts_with(session.prefix())
        {
            continue;
        }
        let read = std::fs::File::open(entry.path()).is_ok();
        let write = std::fs::OpenOptions::new()
            .write(true)
            .open(entry.path())
            .is_ok();
        if read || write {
            opened += 1;
            println!("PROBE opened {}", entry.path().display());
        } else {
            denied += 1;
        }
    }
    println!("PROBE segments: {denied} denied, {opened} opened");
}

#[test]
fn a_session_of_another_user_cannot_publish_into_ours() {
    common::other_user_uid();
    let t = Scratch::new("user");
    let config = t.config("long.toml", CFG_LONG);
    let reference = t.path("in-process");
    run_in_process(&config, &reference);
    let out = t.path("ipc");
    let id = session_id("ou");
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let run = Running::start(
        &["run", "--config", &c, "--out", &o, "--session", &id],
        false,
    );
    wait_for("a finished trial", Duration::from_secs(60), || {
        rows(&out) >= 1
    });
    // The session holds still while the probe looks at it.
    let paused = run.pause("agent-proc");
    // The test binary itself is the probe, run as the other user. Copy it where that
    // user can execute it.
    let probe = std::env::temp_dir().join(format!("affectrl-probe-{}", std::process::id()));
    std::fs::copy(std::env::current_exe().unwrap(), &probe).unwrap();
    let o = Command::new("runuser")
        .args(["-u", common::OTHER_USER, "--"])
        .arg(&probe)
        .args([
            "--ignored",
            "--exact",
            "probe_as_other_user",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("AFFECTRL_PROBE_SESSION", &id)
        // The probe looks for the session where ours lives, not in its own base.
        .env("AFFECTRL_IPC_DIR", ipc::base_dir())
        .current_dir("/")
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&probe);
    let said = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(
        said.contains("PROBE segments:"),
        "the probe did not run:\n{said}"
    );
    // The session has live nodes (launcher, world, agent, affect): the other user sees
    // none of them, cannot create a node, and cannot open one segment.
    assert!(said.contains("PROBE list: saw 0 nodes"), "{said}");
    assert!(said.contains("PROBE node: denied"), "{said}");
    let segments = said
        .lines()
        .find_map(|l| l.strip_prefix("PROBE segments: "))
        .and_then(|l| l.split_once(" denied, "))
        .map(|(d, o)| {
            (
                d.parse::<u32>().unwrap(),
                o.trim_end_matches(" opened").parse::<u32>().unwrap(),
            )
        })
        .unwrap();
    // iceoryx2 0.10 creates one 16-byte `…global_mgmt` file 0666 (docs/ipc.md); every
    // segment that carries the session's data is closed to the other user.
    let opened: Vec<&str> = said
        .lines()
        .filter_map(|l| l.strip_prefix("PROBE opened "))
        .collect();
    assert!(
        opened.iter().all(|p| p.ends_with(".global_mgmt")) && opened.len() as u32 == segments.1,
        "{opened:?}:\n{said}"
    );
    assert!(segments.0 >= 10 && segments.1 <= 1, "{segments:?}:\n{said}");
    let nodes = ipc::list_nodes(Session::new(&id).unwrap().iox_config()).unwrap();
    assert!(nodes.iter().filter(|n| n.alive).count() >= 4, "{nodes:?}");
    drop(paused);
    let (ok, stderr) = run.finish(Duration::from_secs(120));
    assert!(ok, "{stderr}");
    // Every process reports its rejections; none rejected anything (nothing came in).
    let counts = rejection_counts(&stderr);
    assert!(
        counts.len() >= 3,
        "world, agent and affect lines:\n{stderr}"
    );
    assert!(counts.iter().all(|n| *n == 0), "{counts:?}:\n{stderr}");
    assert_eq!(trials_without_wall(&out), trials_without_wall(&reference));
    assert_clean(&id);
}

/// Kill the affect process mid-run: the agents go on (missing affect counted); a
/// replacement with another source takes over; a second replacement retires the first.
#[test]
fn the_affect_source_can_be_swapped_while_the_agents_run() {
    let t = Scratch::new("swap");
    let config = t.config("swap.toml", CFG_SWAP);
    let out = t.path("ipc");
    let id = session_id("sw");
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let run = Running::start(
        &[
            "run",
            "--config",
            &c,
            "--out",
            &o,
            "--session",
            &id,
            "--on-affect-exit",
            "continue",
            "--no-restart",
            "--affect-timeout-ms",
            "300",
        ],
        false,
    );
    wait_for("a finished trial", Duration::from_secs(60), || {
        rows(&out) >= 1
    });
    let (pid, _) = run
        .children()
        .into_iter()
        .find(|(_, c)| c == "affect-proc")
        .unwrap();
    kill(pid, libc::SIGKILL);
    // A gap without affect, then a noisy tutor.
    std::thread::sleep(Duration::from_millis(300));
    let at_swap = rows(&out);
    let first = Running::start(
        &["affect", "--session", &id, "--affect", "noisy-oracle"],
        false,
    );
    wait_for(
        "the replacement to connect",
        Duration::from_secs(60),
        || first.stderr().contains("serving session"),
    );
    // A trial after the swap with a social reward: the replacement judged.
    wait_for(
        "a trial judged by the replacement",
        Duration::from_secs(60),
        || {
            std::fs::read_to_string(out.join("trials.csv"))
                .unwrap_or_default()
                .lines()
                .skip(1 + at_swap)
                .any(|l| l.split(',').nth(5).is_some_and(|v| v != "0"))
        },
    );
    // A second replacement retires the first (named with the old flag, a hidden alias
    // of --affect that scripts may still use).
    let second = Running::start(&["affect", "--session", &id, "--source", "oracle"], false);
    let (ok1, e1) = first.finish(Duration::from_secs(30));
    let at_end = rows(&out);
    let (ok, stderr) = run.finish(Duration::from_secs(120));
    let (ok2, e2) = second.finish(Duration::from_secs(30));
    let all = format!("run:\n{stderr}\nfirst replacement:\n{e1}\nsecond replacement:\n{e2}");
    assert!(
        ok1 && e1.contains("retired by another replacement"),
        "{all}"
    );
    let served = e1
        .lines()
        .find_map(|l| l.split("; ").nth(1)?.split(' ').next()?.parse::<u64>().ok())
        .unwrap_or(0);
    assert!(served > 0, "the first replacement judged nothing:\n{all}");
    assert!(ok, "the run must finish despite the swap:\n{all}");
    assert!(
        at_end < 2 * 40,
        "the run ended before the second swap; make CFG_SWAP longer"
    );
    assert!(
        stderr.contains(&format!(
            "affect-proc (pid {pid}) was killed by signal 9 (SIGKILL); the agents continue"
        )),
        "{all}"
    );
    assert!(ok2 && e2.contains("affectrl affect: stopped"), "{all}");
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    assert_eq!(
        text.lines().count() - 1,
        2 * 40,
        "every trial of both runs:\n{text}"
    );
    let missing: u32 = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(6).unwrap().parse::<u32>().unwrap())
        .sum();
    assert!(
        missing > 0,
        "the gap should leave missing affect in the records:\n{text}\n{stderr}"
    );
    assert_clean(&id);
}

/// A deterministic source never turns into "missing" because the machine is busy: beside
/// a CPU hog (two busy threads, bounded in time) and with the live-source timeout cut to
/// 1 ms, the trio still gives the in-process numbers, with no judged step timed out.
#[test]
fn a_busy_machine_does_not_change_the_numbers_of_a_deterministic_source() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let t = Scratch::new("hog");
    let config = t.config("b.toml", CFG_NOISY);
    let reference = t.path("in-process");
    run_in_process(&config, &reference);
    let stop = Arc::new(AtomicBool::new(false));
    let hogs: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let end = std::time::Instant::now() + Duration::from_secs(180);
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) && std::time::Instant::now() < end {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let id = session_id("hog");
    let out = t.path("ipc");
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let run = Running::start(
        &[
            "run",
            "--config",
            &c,
            "--out",
            &o,
            "--session",
            &id,
            "--agents",
            "2",
            "--affect-timeout-ms",
            "1",
        ],
        false,
    );
    let (ok, stderr) = run.finish(Duration::from_secs(170));
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        h.join().unwrap();
    }
    assert!(ok, "{stderr}");
    assert!(no_timeouts(&stderr), "{stderr}");
    assert_eq!(
        trials_without_wall(&out),
        trials_without_wall(&reference),
        "{stderr}"
    );
    assert_clean(&id);
}

/// A recorded multi-run session replays exactly on both paths: record the noisy tutor
/// (misses, errors, a delay) of a 4-run trio session with 2 pairs, then replay the
/// recording over the trio and in-process; all three trials.csv are the same.
#[test]
fn a_multi_run_recording_replays_the_same_numbers_in_process_and_over_the_trio() {
    let t = Scratch::new("replay");
    let config = t.config("noisy.toml", CFG_NOISY_DELAY);
    let record = t.path("tutor.jsonl");
    let recorded = t.path("recorded");
    let id = session_id("rr");
    let (c, o) = (config.display().to_string(), recorded.display().to_string());
    let run = Running::start_with_env(
        &[
            "run",
            "--config",
            &c,
            "--out",
            &o,
            "--session",
            &id,
            "--agents",
            "2",
        ],
        false,
        &[("AFFECTRL_AFFECT_RECORD", &record)],
    );
    let (ok, stderr) = run.finish(Duration::from_secs(120));
    assert!(ok, "{stderr}");
    let want = trials_without_wall(&recorded);
    let lines = std::fs::read_to_string(&record).unwrap();
    assert!(
        lines.starts_with("{\"format\":\"affectrl-affect\",\"version\":2"),
        "{lines:.200}"
    );
    for run in 0..4 {
        assert!(
            lines.contains(&format!("\"at\":{{\"run\":{run},")),
            "run {run} not in the recording"
        );
    }
    // The replay, as a config: the same experiment with source = replay:FILE.
    let replay_text = CFG_NOISY_DELAY.replace(
        "source = \"noisy-oracle\"",
        &format!("source = \"replay:{}\"", record.display()),
    );
    let replay_config = t.config("replay.toml", &replay_text);
    let in_process = t.path("replay-in-process");
    run_in_process(&replay_config, &in_process);
    assert_eq!(trials_without_wall(&in_process), want, "in-process replay");
    let over_ipc = t.path("replay-ipc");
    let id2 = session_id("rp");
    let (ok, stderr) = ipc_run(&replay_config, &over_ipc, &id2, &["--agents", "2"]);
    assert!(ok, "{stderr}");
    assert_eq!(
        trials_without_wall(&over_ipc),
        want,
        "trio replay:\n{stderr}"
    );
    assert_clean(&id);
    assert_clean(&id2);
}

#[test]
fn setting_none_over_the_trio_publishes_and_judges_nothing_and_every_wait_is_reported() {
    let t = Scratch::new("none-quiet");
    let config = t.config("none.toml", CFG_NONE);
    let reference = t.path("none-in-process");
    run_in_process(&config, &reference);
    let out = t.path("none-ipc");
    let id = session_id("nq");
    let (ok, stderr) = ipc_run(&config, &out, &id, &["--agents", "2"]);
    assert!(ok, "{stderr}");
    assert_eq!(trials_without_wall(&out), trials_without_wall(&reference));
    // No view is published, so the affect process judges nothing and the agents reject
    // nothing (an answer to a view nobody asked for used to count as malformed).
    let line = |prefix: &str| {
        stderr
            .lines()
            .find(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("no line starting {prefix:?}:\n{stderr}"))
    };
    assert!(
        line("world-proc 0: the agent quit").contains("published 0 views"),
        "{stderr}"
    );
    assert!(
        line("affect-proc: stopped").contains("0 views, 0 judgements, 0 abstentions"),
        "{stderr}"
    );
    let agent = line("agent-proc 0: done");
    assert!(
        agent.contains("0 judged steps") && agent.contains("rejected 0 messages"),
        "{stderr}"
    );
    assert!(!stderr.contains("rejected affect"), "{stderr}");
    // Every waiter of every process reports what it did, in its done line and in
    // meta.json: the agent's and the world's waits add up to the steps and resets.
    assert!(agent.contains("wait for the world (auto): "), "{agent}");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta.json")).unwrap()).unwrap();
    let waits = meta["waits"].as_array().expect("meta.json has waits");
    let find = |process: &str, waiter: &str| {
        waits
            .iter()
            .find(|w| w["process"] == process && w["waiter"] == waiter)
            .unwrap_or_else(|| panic!("no {process} {waiter} in {waits:?}"))
    };
    let count =
        |w: &serde_json::Value| w["spun"].as_u64().unwrap() + w["blocked"].as_u64().unwrap();
    let steps: u64 = trials_without_wall(&out)
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(3).unwrap().parse::<u64>().unwrap())
        .sum();
    let resets = 4 * 8;
    // One wait per batch: at most one per step and reset (two agents share batches).
    let agent_waits = count(find("agent-proc 0", "step answers"));
    let world_waits = count(find("world-proc 0", "acts"));
    assert!(
        agent_waits >= (steps + resets) / 2 && agent_waits <= steps + resets + 1,
        "{agent_waits} waits for {steps} steps"
    );
    assert!(world_waits >= agent_waits, "{world_waits} < {agent_waits}");
    assert_eq!(count(find("agent-proc 0", "affect")), 0, "{waits:?}");
    assert_eq!(find("world-proc 0", "acts")["mode"], "auto", "{waits:?}");
    assert_clean(&id);
}

/// A sweep far larger than a command line could list run by run: each agent process
/// gets its share of 200 000 runs (every second one) as one short argument, the session
/// starts and plays, and an interrupt ends it as usual.
#[test]
fn a_sweep_of_200000_runs_over_two_pairs_starts_and_plays() {
    let s = Scratch::new("bigsweep");
    let out = s.path("out");
    let id = session_id("big");
    let out_arg = out.display().to_string();
    let run = Running::start(
        &[
            "run",
            "--setting",
            "none",
            "--runs",
            "200000",
            "--trials",
            "1",
            "--agents",
            "2",
            "--pairs",
            "2",
            "--out",
            &out_arg,
            "--session",
            &id,
        ],
        false,
    );
    wait_for(
        "the first trials of the sweep",
        Duration::from_secs(60),
        || rows(&out) >= 4 || run.stderr().contains("error"),
    );
    kill(run.child.id() as i32, libc::SIGINT);
    let (_, stderr) = run.finish(Duration::from_secs(30));
    assert!(rows(&out) >= 4, "the sweep did not play:\n{stderr}");
    assert!(
        stderr.contains("rerun the same command to resume"),
        "not ended by the interrupt:\n{stderr}"
    );
    assert_clean(&id);
}

/// A pair that is done before the launcher looked: the affect process comes up slowly
/// (4 s: a cold machine, a classifier loading), the agents of setting `none` do not need
/// it. The agent process must not play (and end, and take its records with it) before
/// the launcher is connected to its records, and the world's exit with status 0 once its
/// agent quit is no fault: the run completes with the numbers of an in-process run.
#[test]
fn a_pair_that_ends_before_the_launcher_looked_is_not_a_fault() {
    let t = Scratch::new("slow-affect");
    let config = t.config(
        "short.toml",
        r#"
[world]
max_steps = 500
[experiment]
setting = "none"
trials = 2
runs = 1
seed = 5
"#,
    );
    let reference = t.path("in-process");
    run_in_process(&config, &reference);
    ensure_children();
    let real = affectrl().parent().unwrap().to_path_buf();
    let bins = t.path("bin");
    std::fs::create_dir(&bins).unwrap();
    for bin in ["world-proc", "agent-proc"] {
        std::os::unix::fs::symlink(real.join(bin), bins.join(bin)).unwrap();
    }
    let slow = bins.join("affect-proc");
    std::fs::write(
        &slow,
        format!(
            "#!/bin/sh\nsleep 4\nexec '{}' \"$@\"\n",
            real.join("affect-proc").display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&slow, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = t.path("out");
    let id = session_id("sa");
    let (config, out_s) = (config.display().to_string(), out.display().to_string());
    let args = [
        "run",
        "--config",
        &config,
        "--out",
        &out_s,
        "--session",
        &id,
    ];
    let (ok, stderr) = Running::start_with_env(&args, false, &[("AFFECTRL_BIN_DIR", &bins)])
        .finish(Duration::from_secs(60));
    assert!(ok, "{stderr}");
    assert!(stderr.contains("done: 1 runs, 2 trials"), "{stderr}");
    assert_eq!(trials_without_wall(&out), trials_without_wall(&reference));
    assert_clean(&id);
}
