//! `world-proc`: serve one agent's world over iceoryx2. A thin shell over
//! `world_proc::serve`.

use affectrl_ipc as ipc;
use affectrl_ipc::cli::IpcArgs;
use clap::Parser;
use std::path::PathBuf;
use std::time::Duration;
use world_proc::serve::{self, ServeEnd, ServeOptions};

#[global_allocator]
static ALLOCATOR: ipc::CountingAlloc = ipc::CountingAlloc;

/// Serve the grid world of docs/model.md §1-§4 to the agents of one world/agent process pair.
///
/// Serves agents K..K+N (`--agent K --agents N`, one world each) and answers their
/// agent process's batches of acts on `affectrl/ID/K/step` (request-response, one batch
/// of acts → one batch of transitions), and publishes the steps that cross a social
/// cell's border to the affect process (`affectrl/ID/J/view` of the step's agent J).
/// Normally started by `affectrl run`; run it by hand with the same `--session`,
/// `--agent` and `--agents` as an `agent-proc` to debug one process.
///
/// Exit status: 0 when the agent quit or a signal (SIGTERM, SIGINT) stopped it, 3 when
/// the agent's process died, 2 on an error.
#[derive(Parser)]
#[command(name = "world-proc", version)]
struct Args {
    #[command(flatten)]
    ipc: IpcArgs,
    /// The first agent this process serves (0..N); `--agents` says how many (default 1).
    #[arg(long, default_value_t = 0)]
    agent: u32,
    /// Experiment config (default: the session's config.toml, written by the launcher).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Check that the agent is alive after this many ms without an act.
    #[arg(long, default_value_t = 1000)]
    idle_check_ms: u64,
    /// Serve one connection on this Unix-domain socket instead of iceoryx2 (the
    /// latency baseline of `affectrl bench latency`).
    #[arg(long)]
    uds: Option<PathBuf>,
    /// Number the published views from N + 1 (the launcher gives a restarted pair's
    /// world a base above its predecessor's views).
    #[arg(long, value_name = "N", default_value_t = 0)]
    view_seq_base: u64,
}

fn main() {
    affectrl_ipc::cli::init_tracing();
    let args = Args::parse();
    ipc::init_iox_logging();
    let name = format!("world-proc {}", args.agent);
    let result = (|| -> Result<i32, ipc::IpcError> {
        let (session, config) = args.ipc.open_session(args.config.as_deref())?;
        if let Some(path) = &args.uds {
            let h = serve::serve_uds(&config, args.agent, path)?;
            affectrl_ipc::say!(
                "{name}: served {} steps over {}; {}",
                h.steps,
                path.display(),
                h.rejections.summary()
            );
            return Ok(0);
        }
        let options = ServeOptions {
            agent: args.agent,
            agents: args.ipc.agents.unwrap_or(1),
            wait: config.ipc.wait,
            idle_check: Duration::from_millis(args.idle_check_ms.max(10)),
            view_seq_base: args.view_seq_base,
        };
        let served = serve::serve(&session, &config, &options)?;
        let end = served.end;
        let how = match end {
            ServeEnd::Quit => "the agent quit",
            ServeEnd::Stopped => "stopped by a signal",
            ServeEnd::AgentGone => "the agent's process died",
        };
        let waits = ipc::WaitReport::new(&name, "acts", options.wait, served.waits);
        // The launcher reads it for meta.json; a session folder that is gone (a
        // hand-run process) loses only the report.
        if let Err(e) = ipc::write_wait_reports(&session, &name, std::slice::from_ref(&waits)) {
            affectrl_ipc::say!("{name}: {e}");
        }
        affectrl_ipc::say!(
            "{name}: {how}; served {} steps of {} agents, published {} views; {}; {:.2} heap allocations per step; wait for acts ({}): {}",
            served.steps,
            options.agents,
            served.views,
            served.rejections.summary(),
            served.allocations as f64 / served.steps.max(1) as f64,
            options.wait,
            served.waits
        );
        Ok(if end == ServeEnd::AgentGone { 3 } else { 0 })
    })();
    match result {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            affectrl_ipc::say!("{name}: {e}");
            std::process::exit(2);
        }
    }
}
