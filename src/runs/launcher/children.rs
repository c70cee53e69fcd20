//! The launcher's children: where their binaries are, starting one (it dies with the
//! launcher), signalling, reaping, and judging an exit (expected, or the end of the
//! session).

use super::pairs::Pair;
use super::supervise::{Supervisor, Verdict};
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

/// Reap children that ended; decide whether that ends the session. A dead affect
/// process goes to `supervisor` (if given), which schedules its restart or ends the
/// session.
pub(super) fn check_children(
    procs: &mut [Proc],
    done: &[u32],
    pairs: &[Pair],
    options: &LaunchOptions,
    node: &IoxNode,
    session: &Session,
    mut supervisor: Option<&mut Supervisor>,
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
            let Ok(Some(status)) = p.child.try_wait() else {
                continue;
            };
            p.status = Some(status);
            p.exited_at = Some(Instant::now());
        }
        if p.settled {
            continue;
        }
        let Some(status) = p.status else {
            continue;
        };
        let expected = match p.role {
            Role::Agent(g) | Role::World(g) => status.success() && pair_done(g),
            Role::Affect => all_done,
        };
        if expected {
            p.settled = true;
            continue;
        }
        // A pair that ended well just before its agent's last records were read: give
        // the records a moment to arrive.
        let recent = p
            .exited_at
            .is_some_and(|t| t.elapsed() < Duration::from_secs(3));
        if status.success() && p.role != Role::Affect && recent {
            continue;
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
            let crashed = supervisor.as_deref_mut().filter(|_| !status.success());
            match crashed.map(|s| s.died(p.child.id(), status)) {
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
        let why = match p.role {
            // It ended well but its last record never arrived (lost or rejected).
            Role::Agent(_) if status.success() => {
                " before all its trial records arrived (see the rejections above)"
            }
            _ => "",
        };
        return Some(Ending::Failed(format!(
            "{} (pid {}) {}{why}; stopping the session",
            p.name(),
            p.child.id(),
            describe_status(status)
        )));
    }
    None
}
