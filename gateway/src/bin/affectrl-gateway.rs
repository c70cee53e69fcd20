//! `affectrl-gateway`: the web gateway of a study, started by `affectrl study` (its
//! stdin carries the study's commands, its stdout the gateway's events, one JSON
//! object a line). A thin shell over `affectrl_gateway`.

use affectrl_gateway::{protocol, reader, server, AppState, Command, Event, Plan};
use clap::Parser;
use std::io::BufRead;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// Serve the participant's and the experimenter's pages of a study.
#[derive(Parser)]
#[command(name = "affectrl-gateway", version)]
struct Args {
    /// The study's plan (JSON, written by `affectrl study`).
    #[arg(long)]
    plan: PathBuf,
    /// Address to listen on (port 0: any free port).
    #[arg(long, default_value = "127.0.0.1:0")]
    listen: String,
}

fn main() {
    affectrl_ipc::cli::init_tracing();
    let args = Args::parse();
    if let Err(e) = run(args) {
        affectrl_ipc::say!("affectrl-gateway: {e:#}");
        std::process::exit(2);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    affectrl_ipc::init_iox_logging();
    affectrl_ipc::install_stop_handler()?;
    let plan_text = std::fs::read_to_string(&args.plan)
        .map_err(|e| anyhow::anyhow!("reading the plan {}: {e}", args.plan.display()))?;
    let plan: Plan = serde_json::from_str(&plan_text)
        .map_err(|e| anyhow::anyhow!("the plan {}: {e}", args.plan.display()))?;
    let token = affectrl_gateway::new_token()?;
    let state = AppState::new(token.clone(), plan);

    // The study's commands.
    let commands = state.clone();
    std::thread::Builder::new()
        .name("affectrl-gateway-stdin".into())
        .spawn(move || {
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                match serde_json::from_str::<Command>(&line) {
                    Ok(Command::Session(cmd)) => {
                        *commands.session.lock().unwrap_or_else(|p| p.into_inner()) = Some(cmd);
                    }
                    Ok(Command::RunDone { .. }) => {}
                    Ok(Command::Done) => {
                        let mut flow = commands.flow.lock().unwrap_or_else(|p| p.into_inner());
                        flow.phase = affectrl_gateway::Phase::End;
                    }
                    Err(e) => {
                        affectrl_ipc::say!(
                            "affectrl-gateway: a command it does not know: {e}: {line}"
                        )
                    }
                }
            }
            // The study is gone (or closed our stdin): end.
            commands.quit.store(true, Ordering::SeqCst);
        })?;
    let reading = state.clone();
    let reader_thread = std::thread::Builder::new()
        .name("affectrl-gateway-iox".into())
        .spawn(move || reader::run(reading))?;

    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(&args.listen)
            .await
            .map_err(|e| anyhow::anyhow!("listening on {}: {e}", args.listen))?;
        let addr = listener.local_addr()?;
        let host = addr.to_string();
        protocol::emit(&Event::Listening {
            addr: host.clone(),
            participant: format!("http://{host}/participant?t={token}"),
            experimenter: format!("http://{host}/experimenter?t={token}"),
        });
        let quit = state.clone();
        let stopped = async move {
            loop {
                tokio::time::sleep(Duration::from_millis(100)).await;
                if quit.quit.load(Ordering::Relaxed) || affectrl_ipc::stop_requested() {
                    // Let the pages see the end.
                    tokio::time::sleep(Duration::from_millis(300)).await;
                    quit.quit.store(true, Ordering::SeqCst);
                    break;
                }
            }
        };
        axum::serve(listener, server::router(state.clone()))
            .with_graceful_shutdown(stopped)
            .await?;
        Ok::<(), anyhow::Error>(())
    })?;
    state.quit.store(true, Ordering::SeqCst);
    let _ = reader_thread.join();
    let l = state
        .latency
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    let ms = |v: &[u64]| v.iter().map(|n| *n as f64 / 1e6).collect::<Vec<f64>>();
    protocol::emit(&Event::Latency {
        step_to_drawn_ms: ms(&l.step_to_drawn_ns),
        frame_to_shown_ms: ms(&l.frame_to_shown_ns),
    });
    protocol::emit(&Event::Rejected {
        count: state.rejected.load(Ordering::Relaxed),
    });
    Ok(())
}
