//! The launcher's children: where their binaries are, starting one (it dies with the
//! launcher), signalling, reaping, and judging an exit (expected, or the end of the
//! session).

use super::pairs::Pair;
use super::supervise::{Supervisors, Verdict};
use super::{Ending, LaunchOptions, OnAffectExit};
use affectrl_ipc::{self as ipc, IoxNode, Session};
use anyhow::{bail, Context};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A child's role; a pair is named by its index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Role {
    World(usize),
    Agent(usize),
    Affect,
}

pub(super) struct Proc {
    pub(super) role: Role,
    /// The first agent of its pair (names it).
    pub(super) first: u32,
    pub(super) child: Child,
    pub(super) status: Option<ExitStatus>,
    pub(super) exited_at: Option<Instant>,
    /// Its exit was judged (expected, or reported).
    pub(super) settled: bool,
}

impl Proc {
    pub(super) fn name(&self) -> String {
        match self.role {
            Role::World(_) => format!("world-proc {}", self.first),
            Role::Agent(_) => format!("agent-proc {}", self.first),
            Role::Affect => "affect-proc".to_string(),
        }
    }
}

/// "exited with status 2" / "was killed by signal 9 (SIGKILL)".
pub fn describe_status(status: ExitStatus) -> String {
    if let Some(code) = status.code() {
        return format!("exited with status {code}");
    }
    let sig = status.signal().unwrap_or(0);
    let name = match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGHUP => "SIGHUP",
        _ => "",
    };
    if name.is_empty() {
        format!("was killed by signal {sig}")
    } else {
        format!("was killed by signal {sig} ({name})")
    }
}

/// The directory of the child binaries.
pub fn bin_dir(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    let dir = match explicit {
        Some(d) => d.to_path_buf(),
        None => match std::env::var_os("AFFECTRL_BIN_DIR") {
            Some(d) => PathBuf::from(d),
            None => std::env::current_exe()
                .context("locating the current executable")?
                .parent()
                .map(Path::to_path_buf)
                .context("the current executable has no directory")?,
        },
    };
    for bin in ["world-proc", "agent-proc", "affect-proc"] {
        if !dir.join(bin).is_file() {
            bail!(
                "{bin} not found in {} (the child binaries must sit next to affectrl: `cargo build --release` builds all four; or set AFFECTRL_BIN_DIR)",
                dir.display()
            );
        }
    }
    Ok(dir)
}

pub(super) fn spawn(bin: &Path, args: &[String]) -> std::io::Result<Child> {
    let mut cmd = Command::new(bin);
    cmd.args(args).stdin(Stdio::null());
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    tracing::debug!("starting {} {}", bin.display(), args.join(" "));
    cmd.spawn()
}

pub(super) fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
}

/// SIGTERM every live child, wait up to `grace`, then SIGKILL and reap.
pub(super) fn stop_children(procs: &mut [Proc], grace: Duration) {
    for p in procs.iter_mut() {
        if p.status.is_none() {
            if let Ok(Some(s)) = p.child.try_wait() {
                p.status = Some(s);
            } else {
                signal(&p.child, libc::SIGTERM);
            }
        }
    }
    let deadline = Instant::now() + grace;
    loop {
        let mut running = false;
        for p in procs.iter_mut().filter(|p| p.status.is_none()) {
            match p.child.try_wait() {
                Ok(Some(s)) => p.status = Some(s),
                _ => running = true,
            }
        }
        if !running {
            return;
        }
        if Instant::now() >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        affectrl_ipc::say!(
            "affectrl: {} (pid {}) did not end within {grace:?} of SIGTERM; killing it",
            p.name(),
            p.child.id()
        );
        let _ = p.child.kill();
        p.status = p.child.wait().ok();
    }
}

/// The exit status of a world or agent process whose partner's process died.
const PEER_DIED: i32 = 3;

/// How long a pair's process that exited with status 0 may wait for the rest of its
/// pair: its agents' last records read, and the other process of the pair ended.
pub(super) const PAIR_END_GRACE: Duration = Duration::from_secs(10);

/// The judgement of a world or agent process that exited with status 0.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum CleanExit {
    /// Not yet judged: the pair's records or its other process may still come.
    Wait,
    /// The pair ended as it should.
    Expected,
    /// Still not complete [`PAIR_END_GRACE`] after the exit: a fault, for this reason.
    Fault(String),
}

/// Judge a world or agent process that exited with status 0 `since` ago: expected once
/// every agent of its pair sent its last record and read (`drained`) and its `partner`
/// (the other process of the pair: its name, and whether it ended) ended too; until
/// then it waits, at most [`PAIR_END_GRACE`]. The world ends normally once its agent
/// process quits, which can be before the launcher read the agent's last records or saw
/// the agent end; a partner that ended badly is judged on its own.
pub(super) fn judge_clean_exit(
    drained: bool,
    (partner, partner_ended): (&str, bool),
    since: Duration,
) -> CleanExit {
    if drained && partner_ended {
        return CleanExit::Expected;
    }
    if since < PAIR_END_GRACE {
        return CleanExit::Wait;
    }
    let grace = PAIR_END_GRACE.as_secs();
    CleanExit::Fault(if drained {
        format!("{partner} had not ended {grace} s later")
    } else {
        format!(
            "its pair's last trial records had not arrived {grace} s later (see the rejections above)"
        )
    })
}

/// Reap children that ended; decide whether that ends the session. A dead affect
/// process goes to its supervisor (if `supervisors` are given), which schedules its
/// restart or ends the session; so does a dead world or agent process (with
/// `restart_pairs`): its partner is killed (the pair restarts whole) unless the pair was
/// done. A pair's process that exited with status 0 is judged by [`judge_clean_exit`].
pub(super) fn check_children(
    procs: &mut [Proc],
    done: &[u32],
    pairs: &[Pair],
    options: &LaunchOptions,
    node: &IoxNode,
    session: &Session,
    supervisors: Option<&mut Supervisors>,
) -> Option<Ending> {
    let pair_done = |g: usize| pairs[g].agents().all(|k| done.contains(&k));
    let all_done = !procs.is_empty()
        && procs
            .iter()
            .filter_map(|p| match p.role {
                Role::Agent(g) => Some(pair_done(g)),
                _ => None,
            })
            .all(|d| d);
    for p in procs.iter_mut() {
        if p.status.is_none() {
            if let Ok(Some(status)) = p.child.try_wait() {
                p.status = Some(status);
                p.exited_at = Some(Instant::now());
            }
        }
    }
    // The other process of each pair process's pair: its name and how it ended.
    let partners: Vec<Option<(String, Option<ExitStatus>)>> = procs
        .iter()
        .map(|p| {
            let other = match p.role {
                Role::World(g) => Role::Agent(g),
                Role::Agent(g) => Role::World(g),
                Role::Affect => return None,
            };
            procs
                .iter()
                .rev()
                .find(|q| q.role == other)
                .map(|q| (q.name(), q.status))
        })
        .collect();
    // Partners of processes whose pair restarts: killed, their end not judged.
    let mut retired: Vec<usize> = Vec::new();
    let ending = judge_children(
        procs,
        &partners,
        &mut retired,
        (&pair_done, all_done),
        options,
        node,
        session,
        supervisors,
    );
    if !retired.is_empty() {
        for p in procs.iter_mut() {
            if let Role::World(g) | Role::Agent(g) = p.role {
                if retired.contains(&g) && !p.settled {
                    p.settled = true;
                    if p.status.is_none() {
                        signal(&p.child, libc::SIGKILL);
                    }
                }
            }
        }
    }
    ending
}

/// [`check_children`]'s judgement of each child that ended; the pairs to restart go to
/// `retired`.
#[allow(clippy::too_many_arguments)]
fn judge_children(
    procs: &mut [Proc],
    partners: &[Option<(String, Option<ExitStatus>)>],
    retired: &mut Vec<usize>,
    (pair_done, all_done): (&dyn Fn(usize) -> bool, bool),
    options: &LaunchOptions,
    node: &IoxNode,
    session: &Session,
    mut supervisors: Option<&mut Supervisors>,
) -> Option<Ending> {
    for (p, partner) in procs.iter_mut().zip(partners) {
        if p.settled {
            continue;
        }
        if let Role::World(g) | Role::Agent(g) = p.role {
            if retired.contains(&g) {
                continue;
            }
        }
        let Some(status) = p.status else {
            continue;
        };
        let mut reason = String::new();
        match p.role {
            Role::Agent(g) | Role::World(g) if status.success() => {
                let (name, ended) = partner
                    .as_ref()
                    .map_or(("its partner", true), |(n, e)| (n.as_str(), e.is_some()));
                let since = p.exited_at.map_or(Duration::ZERO, |t| t.elapsed());
                match judge_clean_exit(pair_done(g), (name, ended), since) {
                    CleanExit::Wait => continue,
                    CleanExit::Expected => {
                        p.settled = true;
                        continue;
                    }
                    CleanExit::Fault(why) => reason = format!(", but {why}"),
                }
            }
            Role::Affect if all_done => {
                p.settled = true;
                continue;
            }
            Role::Agent(g) | Role::World(g) => {
                if pair_done(g) {
                    // Its agents' last records are in: nothing is lost, nothing to redo.
                    p.settled = true;
                    affectrl_ipc::say!(
                        "affectrl: {} (pid {}) {} after its pair was done",
                        p.name(),
                        p.child.id(),
                        describe_status(status)
                    );
                    continue;
                }
                // A crash restarts the pair: killed by a signal, or ended because its
                // partner was (status 3). One that was asked to end (SIGTERM: the
                // world exits 0, the agent 1) ends the session, as does an error.
                let partner_stopped = partner
                    .as_ref()
                    .and_then(|(_, e)| *e)
                    .is_some_and(|e| e.success());
                let crashed = status.signal().is_some()
                    || (status.code() == Some(PEER_DIED) && !partner_stopped);
                let pairs = supervisors
                    .as_deref_mut()
                    .filter(|s| s.restart_pairs && crashed);
                match pairs.map(|s| s.pairs[g].died(&p.name(), p.child.id(), status)) {
                    Some(Verdict::Restart) => {
                        p.settled = true;
                        retired.push(g);
                        continue;
                    }
                    Some(Verdict::Stop(line)) => {
                        p.settled = true;
                        return Some(Ending::Failed(line));
                    }
                    Some(Verdict::Unsupervised) | None => {}
                }
            }
            _ => {}
        }
        p.settled = true;
        if p.role == Role::Affect {
            // Retired by a replacement that is now serving?
            node.try_cleanup_dead_nodes();
            let replacement = ipc::list_nodes(session.iox_config())
                .map(|v| v.iter().any(|x| x.alive && x.name == "affect"))
                .unwrap_or(false);
            if status.success() && replacement {
                affectrl_ipc::say!(
                    "affectrl: affect-proc (pid {}) was retired by a replacement",
                    p.child.id()
                );
                continue;
            }
            // A crash is restarted; an affect process that ended well (SIGTERM from
            // someone, or it stopped) was asked to end, which ends the session.
            let crashed = supervisors.as_deref_mut().filter(|_| !status.success());
            match crashed.map(|s| s.affect.died("affect-proc", p.child.id(), status)) {
                Some(Verdict::Restart) => continue,
                Some(Verdict::Stop(line)) => return Some(Ending::Failed(line)),
                Some(Verdict::Unsupervised) | None => {}
            }
            if options.config.ipc.on_affect_exit == OnAffectExit::Continue {
                affectrl_ipc::say!(
                    "affectrl: affect-proc (pid {}) {}; the agents continue, judged steps count as missing affect until a replacement connects (affectrl affect --session {})",
                    p.child.id(),
                    describe_status(status),
                    session.id()
                );
                continue;
            }
        }
        return Some(Ending::Failed(format!(
            "{} (pid {}) {}{reason}; stopping the session",
            p.name(),
            p.child.id(),
            describe_status(status)
        )));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The race of a cold machine: the world ends (its agent process sent `Quit`)
    /// before the launcher read the agent's records or saw the agent end. The events
    /// come in that order, seconds apart; none of them is a fault.
    #[test]
    fn a_world_that_ends_before_its_agents_records_are_read_is_not_a_fault() {
        let agent = "agent-proc 0";
        // The world exited 0; nothing read yet, the agent process still runs.
        for since in [0, 1, 3, 5, 9] {
            assert_eq!(
                judge_clean_exit(false, (agent, false), Duration::from_secs(since)),
                CleanExit::Wait,
                "{since} s after the world's exit"
            );
        }
        // The agent's records were read, the agent process still runs.
        assert_eq!(
            judge_clean_exit(true, (agent, false), Duration::from_secs(6)),
            CleanExit::Wait
        );
        // The agent process ended too (or ended first: records still on their way).
        assert_eq!(
            judge_clean_exit(false, (agent, true), Duration::from_secs(6)),
            CleanExit::Wait
        );
        assert_eq!(
            judge_clean_exit(true, (agent, true), Duration::from_secs(7)),
            CleanExit::Expected
        );
    }

    #[test]
    fn a_pair_that_does_not_complete_within_the_grace_is_a_fault() {
        let late = PAIR_END_GRACE + Duration::from_millis(1);
        let CleanExit::Fault(why) = judge_clean_exit(false, ("agent-proc 3", true), late) else {
            panic!("records that never arrive must end the session")
        };
        assert!(why.contains("last trial records had not arrived"), "{why}");
        let CleanExit::Fault(why) = judge_clean_exit(true, ("world-proc 3", false), late) else {
            panic!("a partner that never ends must end the session")
        };
        assert!(why.contains("world-proc 3 had not ended"), "{why}");
    }
}
