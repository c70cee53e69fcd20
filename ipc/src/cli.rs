//! The command-line pieces every binary shares (`affectrl`, `world-proc`, `agent-proc`,
//! `affect-proc`): the IPC options, which override the config's `[ipc]` section, and the
//! log subscriber that makes the libraries' `tracing` lines visible on stderr.
//!
//! Not here: the options of one binary only (each binary's own `Args`).

use crate::{IpcError, Session, WaitMode};
use affectrl_shared::config::{IpcConfig, OnAffectExit};
use affectrl_shared::Config;
use std::io::IsTerminal;
use std::path::Path;

/// The options of a session over iceoryx2. The four binaries flatten this one struct;
/// the launcher writes the resulting `[ipc]` section into the session's config.toml,
/// so the processes it starts wait the same way without flags of their own.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct IpcArgs {
    /// IPC: the session id (letters and digits, at most 12). `affectrl run`: default a
    /// fresh one; the processes: required.
    #[arg(long, value_name = "ID")]
    pub session: Option<String>,
    /// IPC: agents (`affectrl run` and each session of `reproduce --ipc`: default the
    /// runs spread evenly over at most 32 agents, 1 with a live source; the runs are
    /// split over them, stepped in batches by one world and one agent process unless
    /// `--pairs` says more;
    /// world-proc/agent-proc: the agents of this pair from `--agent` on, default 1;
    /// affect-proc: all agents of the session, default from its session.json).
    #[arg(long, value_name = "N")]
    pub agents: Option<u32>,
    /// IPC: how world, agent and affect process wait for each other: auto, block, spin,
    /// spin:N (N polls, then block) or poll (busy; a core per process). Overrides
    /// ipc.wait (default auto).
    #[arg(long, value_name = "MODE")]
    pub wait: Option<WaitMode>,
    /// IPC: longest wait (ms) for a live source's judgement of a step; then it counts
    /// as missing. Deterministic sources (oracle, noisy tutor, replay) are waited for as
    /// long as the affect process lives. Overrides ipc.affect_timeout_ms (default 2000).
    #[arg(long, value_name = "MS")]
    pub affect_timeout_ms: Option<u64>,
    /// IPC: longest wait (ms) for every process to connect. Overrides
    /// ipc.connect_timeout_ms (default 30000).
    #[arg(long, value_name = "MS")]
    pub connect_timeout_ms: Option<u64>,
    /// IPC: when the affect process dies: stop (end the session) or continue (the agents
    /// go on with missing affect until `affectrl affect --session ID` connects).
    /// Overrides ipc.on_affect_exit (default stop).
    #[arg(long, value_enum, value_name = "WHAT")]
    pub on_affect_exit: Option<OnAffectExit>,
    /// IPC: each learner thread steps its agents in two halves that take turns, the
    /// world stepping one while the thread learns the other (true), or in one batch
    /// (false). Overrides ipc.overlap (default true).
    #[arg(long, value_name = "BOOL")]
    pub overlap: Option<bool>,
    /// IPC: never restart a dead affect process: the session ends with one line and the
    /// same command resumes it (supervise.max_restarts = 0; default: up to 5 restarts).
    #[arg(long)]
    pub no_restart: bool,
}

impl IpcArgs {
    /// Write the given flags over the config's `[ipc]` section.
    pub fn apply(&self, ipc: &mut IpcConfig) {
        if let Some(w) = self.wait {
            ipc.wait = w;
        }
        if let Some(ms) = self.affect_timeout_ms {
            ipc.affect_timeout_ms = ms;
        }
        if let Some(ms) = self.connect_timeout_ms {
            ipc.connect_timeout_ms = ms;
        }
        if let Some(what) = self.on_affect_exit {
            ipc.on_affect_exit = what;
        }
        if let Some(on) = self.overlap {
            ipc.overlap = on;
        }
    }

    /// Write the given flags over the config: its `[ipc]` section, and `--no-restart`
    /// over `[supervise]`.
    pub fn apply_to(&self, config: &mut Config) {
        self.apply(&mut config.ipc);
        if self.no_restart {
            config.supervise.max_restarts = 0;
        }
    }

    /// The flags given on the command line, as `--name`, for a command to refuse those
    /// that do not apply to what it runs (e.g. `affectrl run --in-process`).
    pub fn given(&self) -> Vec<&'static str> {
        [
            (self.session.is_some(), "--session"),
            (self.agents.is_some(), "--agents"),
            (self.wait.is_some(), "--wait"),
            (self.affect_timeout_ms.is_some(), "--affect-timeout-ms"),
            (self.connect_timeout_ms.is_some(), "--connect-timeout-ms"),
            (self.on_affect_exit.is_some(), "--on-affect-exit"),
            (self.overlap.is_some(), "--overlap"),
            (self.no_restart, "--no-restart"),
        ]
        .into_iter()
        .filter_map(|(given, name)| given.then_some(name))
        .collect()
    }

    /// What each process does first: install the stop handler (SIGINT/SIGTERM), open the
    /// session given by `--session`, and read its config (`config`, default the
    /// session's config.toml) with these flags written over its `[ipc]` section, validated.
    pub fn open_session(&self, config: Option<&Path>) -> Result<(Session, Config), IpcError> {
        crate::install_stop_handler()?;
        let session = Session::new(self.session()?)?;
        let mut loaded = crate::load_config(&session, config)?;
        self.apply_to(&mut loaded);
        loaded.validate()?;
        Ok((session, loaded))
    }

    /// The session id, for the processes that need one.
    pub fn session(&self) -> Result<&str, crate::IpcError> {
        self.session.as_deref().ok_or_else(|| {
            crate::IpcError::Invalid(
                "--session ID is required (the id `affectrl run` prints)".into(),
            )
        })
    }
}

/// Install the log subscriber: `tracing` events at `warn` and above (or as `RUST_LOG`
/// says) go to stderr, one line each, coloured only on a terminal. Call it first thing
/// in `main`; a second call does nothing.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .without_time()
        .try_init();
}

/// Buffers at least this large get a mapping of their own (glibc's `M_MMAP_THRESHOLD`).
pub const OWN_MAPPING_BYTES: i32 = 64 * 1024;

/// Keep a long-lived process's heap from creeping. glibc raises its mmap threshold to
/// the size of each large buffer freed (up to 32 MiB), after which such buffers come
/// from the heap: a run's checkpoints (its networks, and the views its source judged,
/// a list that grows through the run) then leave holes of ever larger sizes, and the
/// heap's resident part creeps up through a long session (`affectrl bench soak`). Fixing the threshold
/// (which turns its adjustment off) gives every buffer of [`OWN_MAPPING_BYTES`] or more
/// its own mapping, returned to the kernel when freed. Call before threads start.
pub fn steady_heap() {
    // SAFETY: mallopt sets allocator parameters only; no thread allocates yet.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, OWN_MAPPING_BYTES);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 2 * OWN_MAPPING_BYTES);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Probe {
        #[command(flatten)]
        ipc: IpcArgs,
    }

    #[test]
    fn flags_override_the_ipc_section_and_absent_flags_keep_it() {
        let p = Probe::parse_from(["p", "--wait", "spin:10", "--on-affect-exit", "continue"]);
        let mut ipc = affectrl_shared::Config::default().ipc;
        p.ipc.apply(&mut ipc);
        assert_eq!(ipc.wait, WaitMode::Spin(10));
        assert_eq!(ipc.on_affect_exit, OnAffectExit::Continue);
        assert_eq!(ipc.affect_timeout_ms, 2000);
        assert!(Probe::try_parse_from(["p", "--wait", "fast"]).is_err());
        assert!(Probe::parse_from(["p"]).ipc.session().is_err());
    }

    #[test]
    fn given_names_exactly_the_flags_on_the_command_line() {
        assert!(Probe::parse_from(["p"]).ipc.given().is_empty());
        let p = Probe::parse_from(["p", "--agents", "2", "--affect-timeout-ms", "5"]);
        assert_eq!(p.ipc.given(), ["--agents", "--affect-timeout-ms"]);
        let all = Probe::parse_from([
            "p",
            "--session",
            "x",
            "--agents",
            "1",
            "--wait",
            "poll",
            "--affect-timeout-ms",
            "1",
            "--connect-timeout-ms",
            "1",
            "--on-affect-exit",
            "stop",
        ]);
        assert_eq!(all.ipc.given().len(), 6);
    }
}
