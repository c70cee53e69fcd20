//! Injected faults over real processes and real iceoryx2: a seeded driver SIGKILLs the
//! affect process, a world process or an agent process, and SIGSTOPs children (for a
//! while) every few hundred milliseconds while `affectrl run` plays 4 agents in 2
//! world/agent process pairs with a noisy tutor (a generator and a delay queue to
//! rebuild at each restart), and SIGKILLs the launcher itself once (the same command
//! resumes from the runs' checkpoints). A dead affect process is restarted; a dead
//! world or agent process restarts its pair, which goes on from its runs' last
//! checkpoints. Checked: the run completes, its trial rows equal those of an
//! in-process run of the same config, no row is duplicated or torn, nothing of the
//! session is left in /dev/shm, and the restarts the launcher reports (its lines, its
//! summary, meta.json) equal the kills.

mod common;
use common::{
    assert_clean, ensure_children, kill, run_in_process, session_id, trials_without_wall, Running,
    Scratch,
};
use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

/// Long enough (≈ 10-20 s over the trio on 2 cores) for the faults; a critical period
/// over most trials, so most faults land while views are being judged.
const CFG: &str = r#"
[world]
max_steps = 3000
[experiment]
setting = "a"
trials = 150
runs = 8
seed = 41
[affect]
source = "noisy-oracle"
[social.a]
first = 1
last = 140
magnitude = 0.5
learned = false
[supervise]
max_restarts = 1000
restart_delay_ms = 0
max_restart_delay_ms = 20
min_uptime_ms = 50
"#;

/// xorshift64*: the driver's choices, the same for every run of the test.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    /// Uniform in lo..hi.
    fn range(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.next() % (hi - lo)
    }
}

#[derive(Default, Debug)]
struct Faults {
    affect_kills: u32,
    world_kills: u32,
    agent_kills: u32,
    stops: u32,
    launcher_kills: u32,
}

impl Faults {
    fn total(&self) -> u32 {
        self.affect_kills + self.world_kills + self.agent_kills + self.stops + self.launcher_kills
    }
}

/// Lines of restarts of the affect process.
fn affect_restart_lines(stderr: &str) -> u32 {
    count_lines(stderr, "; restarting it in")
}

/// Lines of restarts of a world/agent process pair.
fn pair_restart_lines(stderr: &str) -> u32 {
    count_lines(stderr, "; restarting its pair")
}

fn restart_lines(stderr: &str) -> u32 {
    affect_restart_lines(stderr) + pair_restart_lines(stderr)
}

fn count_lines(stderr: &str, needle: &str) -> u32 {
    stderr.lines().filter(|l| l.contains(needle)).count() as u32
}

/// Has `pid` run (not a zombie waiting to be reaped) for at least `ms` milliseconds? A
/// kill comes only after the restarted process has lived longer than
/// `supervise.min_uptime_ms`: one that dies sooner is a fault loop, which ends the
/// session by design.
fn running_for(pid: i32, ms: u64) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    let Some(rest) = stat.rfind(')').map(|i| &stat[i + 2..]) else {
        return false;
    };
    let fields: Vec<&str> = rest.split(' ').collect();
    if fields.first().is_none_or(|s| *s == "Z" || *s == "X") {
        return false;
    }
    // Field 22 of the stat line (the 20th after the name): start time in clock ticks.
    let started_ticks: u64 = fields.get(19).and_then(|f| f.parse().ok()).unwrap_or(0);
    // SAFETY: sysconf has no preconditions.
    let ticks = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
    let uptime_s: f64 = std::fs::read_to_string("/proc/uptime")
        .ok()
        .and_then(|u| u.split(' ').next()?.parse().ok())
        .unwrap_or(0.0);
    let age_ms = ((uptime_s * 1e3) as u64).saturating_sub(started_ticks * 1000 / ticks);
    age_ms >= ms
}

/// Inject faults into `run` until it ends, or (with `launcher_after`) until that many
/// faults, then SIGKILL the launcher. Returns the kills of this run that the launcher
/// restarted something for.
fn inject(
    run: &mut Running,
    rng: &mut Rng,
    faults: &mut Faults,
    launcher_after: Option<u32>,
) -> u32 {
    let mut kills = 0;
    let mut killed: Vec<i32> = Vec::new();
    // Faults from the moment the session is connected (a pair that dies before is a
    // session that never started: one line, as before).
    common::wait_for("the session", Duration::from_secs(120), || {
        run.stderr().contains("connected in") || run.child.try_wait().ok().flatten().is_some()
    });
    loop {
        std::thread::sleep(Duration::from_millis(rng.range(150, 450)));
        if run.child.try_wait().ok().flatten().is_some() {
            return kills;
        }
        if launcher_after.is_some_and(|n| faults.total() >= n) {
            kill(run.child.id() as i32, libc::SIGKILL);
            faults.launcher_kills += 1;
            return kills;
        }
        let children: Vec<(i32, String)> = run
            .children()
            .into_iter()
            .filter(|(p, _)| running_for(*p, 200) && !killed.contains(p))
            .collect();
        if children.is_empty() {
            continue;
        }
        if rng.range(0, 10) < 7 {
            // SIGKILL a child: the affect process, a world process or an agent process.
            let (pid, comm) = children[rng.range(0, children.len() as u64) as usize].clone();
            let done_before = count_lines(&run.stderr(), "after its pair was done");
            let others: Vec<i32> = run
                .children()
                .into_iter()
                .map(|(p, _)| p)
                .filter(|p| *p != pid)
                .collect();
            kill(pid, libc::SIGKILL);
            killed.push(pid);
            // The launcher saw it and restarted it (or its pair) before the next fault
            // (a kill after the agents were done is no fault to survive: not counted;
            // nor one while the session ends, which `reproduce --ipc` follows with the
            // next: every other child of the session then ends too).
            let deadline = Instant::now() + Duration::from_secs(30);
            let mut ended_at: Option<Instant> = None;
            loop {
                let stderr = run.stderr();
                if restart_lines(&stderr) > kills {
                    kills += 1;
                    match comm.as_str() {
                        "affect-proc" => faults.affect_kills += 1,
                        "world-proc" => faults.world_kills += 1,
                        _ => faults.agent_kills += 1,
                    }
                    break;
                }
                if count_lines(&stderr, "after its pair was done") > done_before
                    || run.child.try_wait().ok().flatten().is_some()
                {
                    break;
                }
                let now: Vec<i32> = run.children().into_iter().map(|(p, _)| p).collect();
                if ended_at.is_none() && !others.iter().any(|p| now.contains(p)) {
                    ended_at = Some(Instant::now());
                }
                // A restart line still on its way through the pipe has come by then.
                if ended_at.is_some_and(|t| t.elapsed() > Duration::from_millis(500)) {
                    break;
                }
                assert!(
                    Instant::now() < deadline,
                    "no restart after kill {} ({comm}):\n{stderr}",
                    kills + 1
                );
                std::thread::sleep(Duration::from_millis(5));
            }
        } else {
            // SIGSTOP a child for a while.
            let (pid, _) = children[rng.range(0, children.len() as u64) as usize];
            kill(pid, libc::SIGSTOP);
            std::thread::sleep(Duration::from_millis(rng.range(50, 300)));
            kill(pid, libc::SIGCONT);
            faults.stops += 1;
        }
    }
}

/// Every line whole (8 fields, a line end at the end) and no (setting, run, trial) twice.
fn assert_whole_and_unique(out: &Path) -> usize {
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    assert!(text.ends_with('\n'), "a torn last row");
    let mut keys = BTreeSet::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), 8, "line {}: {line:?}", i + 1);
        assert!(
            keys.insert((fields[0], fields[1], fields[2])),
            "line {}: a duplicated row {line:?}",
            i + 1
        );
    }
    keys.len()
}

/// (affect restarts, pair restarts) in meta.json.
fn meta_restarts(out: &Path) -> (u64, u64) {
    let text = std::fs::read_to_string(out.join("meta.json")).unwrap();
    let meta: serde_json::Value = serde_json::from_str(&text).unwrap();
    (
        meta["affect_restarts"].as_u64().unwrap_or(0),
        meta["pair_restarts"].as_u64().unwrap_or(0),
    )
}

#[test]
fn faults_injected_every_few_hundred_ms_leave_the_numbers_of_an_in_process_run() {
    ensure_children();
    let t = Scratch::new("fault-injection");
    let config = t.config("faults.toml", CFG);
    let reference = t.path("in-process");
    run_in_process(&config, &reference);
    let out = t.path("ipc");
    let id = session_id("fi");
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let args = [
        "run",
        "--config",
        &c,
        "--out",
        &o,
        "--session",
        &id,
        "--agents",
        "4",
        "--pairs",
        "2",
    ];
    let mut rng = Rng(0x005e_ed0f_fa17);
    let mut faults = Faults::default();

    // The first command: faults, then SIGKILL of the launcher.
    let mut run = Running::start(&args, false);
    let first_kills = inject(&mut run, &mut rng, &mut faults, Some(12));
    let children: Vec<i32> = run.children().into_iter().map(|(p, _)| p).collect();
    let (ok, first) = run.finish(Duration::from_secs(30));
    assert!(
        !ok && faults.launcher_kills == 1,
        "the run ended before the launcher was killed:\n{first}"
    );
    assert_eq!(restart_lines(&first), first_kills, "{first}");
    for pid in children {
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z"))
        {
            assert!(
                Instant::now() < deadline,
                "child {pid} outlived its launcher"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let rows_then = assert_whole_and_unique(&out);

    // The same command resumes; faults until it ends.
    let mut run = Running::start(&args, false);
    let second_kills = inject(&mut run, &mut rng, &mut faults, None);
    let (ok, second) = run.finish(Duration::from_secs(120));
    assert!(ok, "the resumed run under faults:\n{second}");
    eprintln!(
        "faults: {} affect-process kills, {} world-process kills, {} agent-process kills, {} stops, {} launcher kill ({} in all); {rows_then} rows before the launcher's kill",
        faults.affect_kills,
        faults.world_kills,
        faults.agent_kills,
        faults.stops,
        faults.launcher_kills,
        faults.total()
    );
    assert!(
        faults.total() >= 20,
        "only {} faults: the run ended too soon (make CFG longer)",
        faults.total()
    );
    assert!(
        faults.world_kills + faults.agent_kills > 0 && faults.affect_kills > 0,
        "{faults:?}"
    );
    assert_eq!(restart_lines(&second), second_kills, "{second}");
    let (affect, pair) = (affect_restart_lines(&second), pair_restart_lines(&second));
    if affect > 0 {
        assert!(
            second.contains(&format!("the affect process was restarted {affect} time")),
            "{second}"
        );
    }
    if pair > 0 {
        assert!(
            second.contains(&format!("process pairs were restarted {pair} time")),
            "{second}"
        );
    }
    assert_eq!(meta_restarts(&out), (u64::from(affect), u64::from(pair)));
    let rows = assert_whole_and_unique(&out);
    assert_eq!(rows, 8 * 150);
    assert_eq!(
        trials_without_wall(&out),
        trials_without_wall(&reference),
        "the rows differ from the in-process run's:\n{second}"
    );
    assert_clean(&id);
    eprintln!(
        "faults: restarts reported {} + {} = kills {}; {rows} rows equal to the in-process run's",
        restart_lines(&first),
        restart_lines(&second),
        faults.affect_kills + faults.world_kills + faults.agent_kills
    );
}

/// A restarted affect process that dies at once is a fault loop: one line naming it,
/// the session ends, nothing is left; `--no-restart` ends the session at the first death.
#[test]
fn a_fault_loop_and_no_restart_each_end_the_session_with_one_line() {
    ensure_children();
    let t = Scratch::new("fault-loop");
    let config = t.config(
        "loop.toml",
        &CFG.replace("min_uptime_ms = 50", "min_uptime_ms = 60000"),
    );
    let out = t.path("ipc");
    let id = session_id("fl");
    let (c, o) = (config.display().to_string(), out.display().to_string());
    let run = Running::start(
        &["run", "--config", &c, "--out", &o, "--session", &id],
        false,
    );
    common::wait_for("a finished trial", Duration::from_secs(60), || {
        common::rows(&out) >= 1
    });
    let killed = run.child_pid("affect-proc");
    kill(killed, libc::SIGKILL);
    let deadline = Instant::now() + Duration::from_secs(20);
    let pid = loop {
        assert!(
            Instant::now() < deadline,
            "no restarted affect-proc:\n{}",
            run.stderr()
        );
        if let Some((p, _)) = run
            .children()
            .into_iter()
            .find(|(p, c)| c == "affect-proc" && *p != killed)
        {
            break p;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    kill(pid, libc::SIGKILL);
    let (ok, stderr) = run.finish(Duration::from_secs(30));
    assert!(!ok, "{stderr}");
    let lines: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("fault loop"))
        .collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(
        lines[0].contains(&format!("affect-proc (pid {pid})"))
            && lines[0].contains("rerun the same command to resume"),
        "{stderr}"
    );
    assert_clean(&id);

    let run = Running::start(
        &[
            "run",
            "--config",
            &c,
            "--out",
            &o,
            "--session",
            &id,
            "--no-restart",
        ],
        false,
    );
    common::wait_for("the session", Duration::from_secs(60), || {
        run.stderr().contains("connected in")
    });
    let pid = run.child_pid("affect-proc");
    kill(pid, libc::SIGKILL);
    let (ok, stderr) = run.finish(Duration::from_secs(30));
    assert!(!ok, "{stderr}");
    assert_eq!(restart_lines(&stderr), 0, "{stderr}");
    assert!(
        stderr.contains(&format!(
            "affect-proc (pid {pid}) was killed by signal 9 (SIGKILL); stopping the session"
        )),
        "{stderr}"
    );
    assert_clean(&id);
}

/// `reproduce --ipc` of 4 runs a setting: a session of none, a and b sharing their
/// first 8 trials, then one of c; the noisy tutor; a checkpoint every 7 trials.
const REPRODUCE_CFG: &str = r#"
[world]
max_steps = 2500
[experiment]
trials = 60
seed = 43
[affect]
source = "noisy-oracle"
[social.a]
first = 9
last = 55
[social.b]
first = 9
last = 45
[social.c]
first = 6
last = 40
[checkpoint]
every_trials = 7
[supervise]
max_restarts = 1000
restart_delay_ms = 0
max_restart_delay_ms = 20
min_uptime_ms = 50
"#;

/// Runs of each setting in the reproduce test, and its checkpoint interval.
const REPRODUCE_RUNS: &str = "4";
const REPRODUCE_EVERY: u32 = 7;

/// Per (setting, run), the trials of its rows in `out`'s trials.csv.
fn rows_by_run(out: &Path) -> std::collections::BTreeMap<(String, u32), u32> {
    let text = std::fs::read_to_string(out.join("trials.csv")).unwrap_or_default();
    let mut rows = std::collections::BTreeMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        *rows
            .entry((f[0].to_string(), f[1].parse::<u32>().unwrap()))
            .or_insert(0) += 1;
    }
    rows
}

/// Per (setting, run), the trials its checkpoint in `out` holds.
fn checkpoints_by_run(out: &Path) -> std::collections::BTreeMap<(String, u32), u32> {
    let mut found = std::collections::BTreeMap::new();
    let Ok(entries) = std::fs::read_dir(out.join("checkpoints")) else {
        return found;
    };
    for e in entries.flatten() {
        if !e.file_name().to_string_lossy().ends_with(".ckpt") {
            continue;
        }
        let bytes = std::fs::read(e.path()).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        // The header's fourth line: "setting a run 3 trials 14".
        let words: Vec<&str> = text.lines().nth(3).unwrap().split(' ').collect();
        found.insert(
            (words[1].to_string(), words[3].parse().unwrap()),
            words[5].parse().unwrap(),
        );
    }
    found
}

#[test]
fn faults_during_reproduce_over_the_trio_leave_the_in_process_rows() {
    ensure_children();
    let t = Scratch::new("fault-injection-reproduce");
    let config = t.config("faults.toml", REPRODUCE_CFG);
    let c = config.display().to_string();
    let reference = t.path("in-process");
    let r = reference.display().to_string();
    let o = std::process::Command::new(common::affectrl())
        .args(["reproduce", "--config", &c, "--runs", REPRODUCE_RUNS])
        .args(["--threads", "2", "--out", &r])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = t.path("ipc");
    let o = out.display().to_string();
    let id = session_id("fr");
    let args = [
        "reproduce",
        "--ipc",
        "--config",
        &c,
        "--runs",
        REPRODUCE_RUNS,
        "--out",
        &o,
        "--session",
        &id,
        "--agents",
        "4",
        "--pairs",
        "2",
    ];
    let mut rng = Rng(0x0bad_5eed_0f1e);
    let mut faults = Faults::default();

    // The first command: faults, then SIGKILL of the launcher.
    let mut run = Running::start(&args, false);
    let first_kills = inject(&mut run, &mut rng, &mut faults, Some(12));
    let (ok, first) = run.finish(Duration::from_secs(30));
    assert!(
        !ok && faults.launcher_kills == 1,
        "the sweep ended before the launcher was killed:\n{first}"
    );
    assert_eq!(restart_lines(&first), first_kills, "{first}");
    let rows_then = assert_whole_and_unique(&out);
    // What the rerun redoes of each run it goes on with: its rows after its checkpoint.
    let (rows, kept) = (rows_by_run(&out), checkpoints_by_run(&out));
    let trials = 60;
    let redone: Vec<((String, u32), u32)> = rows
        .iter()
        .filter(|(_, n)| **n < trials)
        .map(|(k, n)| (k.clone(), n - kept.get(k).copied().unwrap_or(0)))
        .collect();
    let most = redone.iter().map(|(_, n)| *n).max().unwrap_or(0);
    assert!(
        most <= REPRODUCE_EVERY,
        "trials redone {redone:?} (rows {rows:?}, checkpoints {kept:?})"
    );

    // The same command resumes; faults until it ends.
    let mut run = Running::start(&args, false);
    let second_kills = inject(&mut run, &mut rng, &mut faults, None);
    let (ok, second) = run.finish(Duration::from_secs(120));
    assert!(ok, "the resumed sweep under faults:\n{second}");
    eprintln!(
        "reproduce faults: {} affect-process kills, {} world-process kills, {} agent-process kills, {} stops, {} launcher kill ({} in all); {rows_then} rows before the launcher's kill, at most {most} trials a run redone after it (a checkpoint every {REPRODUCE_EVERY}): {redone:?}",
        faults.affect_kills,
        faults.world_kills,
        faults.agent_kills,
        faults.stops,
        faults.launcher_kills,
        faults.total()
    );
    assert!(
        faults.total() >= 20,
        "only {} faults: the sweep ended too soon (make REPRODUCE_CFG longer)",
        faults.total()
    );
    assert!(
        faults.world_kills + faults.agent_kills > 0 && faults.affect_kills > 0,
        "{faults:?}"
    );
    assert_eq!(restart_lines(&second), second_kills, "{second}");
    let (affect, pair) = (affect_restart_lines(&second), pair_restart_lines(&second));
    assert_eq!(meta_restarts(&out), (u64::from(affect), u64::from(pair)));
    let rows = assert_whole_and_unique(&out);
    assert_eq!(rows, 4 * 4 * 60);
    assert_eq!(
        trials_without_wall(&out),
        trials_without_wall(&reference),
        "the rows differ from the in-process reproduce's:\n{second}"
    );
    assert_clean(&id);
    eprintln!(
        "reproduce faults: restarts reported {} + {} = kills {}; {rows} rows equal to the in-process reproduce's",
        restart_lines(&first),
        restart_lines(&second),
        faults.affect_kills + faults.world_kills + faults.agent_kills
    );
}
