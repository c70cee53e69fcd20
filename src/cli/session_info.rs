//! `affectrl session list|config|layouts`: what a client of another language or an
//! upstream tool (`iox2`, the iceoryx2 Python bindings) needs to find and read a
//! session (docs/clients.md). Read-only: nothing here joins a session.

use super::ExitStatus;
use affectrl_ipc::{self as ipc, Session};
use anyhow::bail;
use clap::Subcommand;

#[derive(Subcommand)]
pub enum SessionCommand {
    /// The sessions of this user (running or left behind), each with its agents, its
    /// iceoryx2 nodes and services, and where its iceoryx2 config is.
    List,
    /// Print the iceoryx2 config of session ID (prefix, root and every default): the
    /// file ID/config/iceoryx2.toml under the session folder, which upstream tools read
    /// when run from that folder.
    Config {
        /// The session id.
        id: String,
    },
    /// Print the memory layout of every message (size, alignment, field offsets and
    /// types, iceoryx2 type names) and the values of their kind fields, as JSON: what
    /// clients in other languages check their definitions against.
    Layouts,
    /// Follow session ID's trial records: a CSV header, then one line per finished
    /// trial (agent, setting, run, trial, steps, social steps, missing affect, censored,
    /// wall seconds) as the agents finish them, from the moment it joins until the
    /// session ends or Ctrl-C. A results client for shells and notebooks.
    Records {
        /// The session id.
        id: String,
        /// Wait for the session to start instead of failing when it is not running.
        #[arg(long)]
        wait: bool,
    },
}

/// Print to stdout; a closed pipe (`| head`) ends the output quietly.
fn emit(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

pub fn session(command: SessionCommand) -> anyhow::Result<ExitStatus> {
    match command {
        SessionCommand::List => list(),
        SessionCommand::Config { id } => {
            let session = Session::new(&id)?;
            let path = session.iox_config_file();
            if !path.exists() {
                bail!(
                    "session {id}: {} does not exist (no session {id} is running under {}; `affectrl session list` shows the sessions)",
                    path.display(),
                    ipc::base_dir().display()
                );
            }
            session.check_owned()?;
            emit(&std::fs::read_to_string(&path)?)?;
            Ok(0)
        }
        SessionCommand::Records { id, wait } => {
            ipc::init_iox_logging();
            let session = Session::new(&id)?;
            // SIGINT, SIGTERM and SIGHUP end it between two records.
            ipc::install_stop_handler()?;
            crate::results::follow::wait_for(&session, wait)?;
            let followed = crate::results::follow::follow(&session, &mut std::io::stdout().lock())?;
            let lost = if followed.lost > 0 {
                format!(
                    ", {} lost (the subscriber's buffer overflowed)",
                    followed.lost
                )
            } else {
                String::new()
            };
            affectrl_ipc::say!(
                "affectrl: session records: {} records{lost}; {}",
                followed.records,
                followed.ended
            );
            Ok(0)
        }
        SessionCommand::Layouts => {
            let layouts = affectrl_shared::layout::layouts();
            emit(&(serde_json::to_string_pretty(&layouts)? + "\n"))?;
            Ok(0)
        }
    }
}

fn list() -> anyhow::Result<ExitStatus> {
    ipc::init_iox_logging();
    let sessions = ipc::list_sessions();
    let base = ipc::base_dir();
    if sessions.is_empty() {
        emit(&format!("no sessions under {}\n", base.display()))?;
        return Ok(0);
    }
    let mut text = String::new();
    use std::fmt::Write as _;
    for s in &sessions {
        let id = s.session.id();
        let state = if s.running {
            format!(
                "running (launcher pid {}, {} agent{})",
                s.launcher_pid.unwrap_or(0),
                s.agents.unwrap_or(0),
                if s.agents == Some(1) { "" } else { "s" }
            )
        } else {
            "not running (left behind; the next `affectrl run` removes it)".to_string()
        };
        writeln!(text, "session {id}: {state}")?;
        writeln!(text, "  folder: {}", s.session.dir().display())?;
        writeln!(
            text,
            "  iceoryx2 config: {} (prefix {})",
            s.session.iox_config_file().display(),
            s.session.prefix()
        )?;
        let alive: Vec<String> = s
            .nodes
            .iter()
            .map(|n| {
                format!(
                    "{} (pid {}{})",
                    if n.name.is_empty() { "?" } else { &n.name },
                    n.pid,
                    if n.alive { "" } else { ", dead" }
                )
            })
            .collect();
        writeln!(
            text,
            "  shared memory: {} files in /dev/shm, {:.1} KiB ({:.1} KiB resident)",
            s.shm_files,
            s.shm_bytes as f64 / 1024.0,
            s.shm_resident_bytes as f64 / 1024.0
        )?;
        writeln!(text, "  nodes ({}): {}", alive.len(), alive.join(", "))?;
        writeln!(text, "  services ({}):", s.services.len())?;
        for v in &s.services {
            let what = match &v.payload {
                Some(p) => format!("{} {p}", v.pattern),
                None => v.pattern.to_string(),
            };
            let readers = match v.pattern {
                "publish-subscribe" => "subscribers",
                "event" => "listeners",
                _ => "clients",
            };
            writeln!(
                text,
                "    {:<28} {:<38} {} nodes, at most {} {readers}",
                v.name, what, v.nodes, v.max_readers
            )?;
        }
    }
    emit(&text)?;
    Ok(0)
}
