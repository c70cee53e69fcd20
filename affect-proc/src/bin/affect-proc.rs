//! `affect-proc`: the affect process of a session. A thin shell over
//! `affect_proc::publish`.

use affect_proc::publish::{self, PublishEnd, PublishOptions};
use affect_proc::LiveOptions;
use affectrl_ipc as ipc;
use affectrl_ipc::cli::IpcArgs;
use clap::Parser;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Judge the agents' steps that cross a social cell's border and publish the affect.
///
/// Reads each agent's views (`affectrl/ID/K/view`), shows them to the source and
/// publishes one answer per view to that agent (`affectrl/ID/K/affect`). One affect
/// process serves all agents of a session. Normally started by `affectrl run`; to swap
/// the source of a running session use `affectrl affect --session ID --affect …`
/// (or this binary with `--retire-others`).
///
/// Sources: oracle, noisy-oracle (its parameters in the config's [affect]),
/// replay:FILE, camera[:INDEX], video:FILE, images:DIR, python:MODULE:FUNCTION,
/// faces:DIR.
///
/// Exit status: 0 when stopped (by the launcher, SIGTERM or SIGINT) or retired by a
/// replacement, 2 on an error.
#[derive(Parser)]
#[command(name = "affect-proc", version)]
struct Args {
    #[command(flatten)]
    ipc: IpcArgs,
    /// Experiment config (default: the session's config.toml, written by the launcher).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The affect source (default: the config's affect.source): oracle, noisy-oracle,
    /// replay:FILE, camera[:INDEX], video:FILE, images:DIR, faces:DIR or
    /// python:MODULE:FUNCTION.
    #[arg(long = "affect", alias = "source", value_name = "SOURCE")]
    affect: Option<affect_proc::SourceSpec>,
    /// Record every published sample to this JSONL file (replay it with replay:FILE).
    /// Default: `$AFFECTRL_AFFECT_RECORD` (so `affectrl run` can record its affect process).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Take over from the session's running affect process, which then ends.
    #[arg(long)]
    retire_others: bool,
    /// Keep the session's affect journal, and if it holds views (a restart of a dead
    /// affect process by the launcher) rebuild the deterministic sources from it and
    /// answer the view the dead process left unanswered.
    #[arg(long)]
    journal: bool,
    /// Continue the record file if it exists (a torn last line dropped; a run whose
    /// views go back, a pair restarted from a checkpoint, is cut back first) instead of
    /// refusing it: the launcher's restart of a dead affect process, a study's run.
    /// Default: set when `$AFFECTRL_AFFECT_RECORD_CONTINUE` is.
    #[arg(long)]
    continue_record: bool,
    /// For python:MODULE:FUNCTION: where the frames come from (camera:0, video:FILE, images:DIR).
    #[arg(long)]
    frames: Option<affect_proc::FrameSpec>,
}

fn main() {
    affectrl_ipc::cli::init_tracing();
    let args = Args::parse();
    ipc::init_iox_logging();
    let mut opened = None;
    let result = (|| -> Result<(PublishEnd, publish::PublishSummary), publish::PublishError> {
        let (session, config) = args.ipc.open_session(args.config.as_deref())?;
        opened = Some((session.clone(), config.ipc.wait));
        let id = session.id();
        let info = session.read_info().ok();
        let agents = match (args.ipc.agents, &info) {
            (Some(n), _) => n,
            (None, Some(i)) => i.agents,
            (None, None) => {
                return Err(ipc::IpcError::Invalid(format!(
                    "session {id}: no session.json; give --agents N"
                ))
                .into())
            }
        };
        let stop = Arc::new(AtomicBool::new(false));
        let frames = args.frames.clone();
        let options = PublishOptions {
            source: args
                .affect
                .clone()
                .unwrap_or_else(|| config.affect.source.clone()),
            agents,
            record: args
                .record
                .clone()
                .or_else(|| std::env::var_os("AFFECTRL_AFFECT_RECORD").map(PathBuf::from)),
            retire_others: args.retire_others,
            follow_launcher: info.is_some(),
            journal: args.journal,
            continue_record: args.continue_record
                || std::env::var_os(publish::RECORD_CONTINUE_ENV).is_some(),
            live: LiveOptions {
                frames,
                realtime: true,
                stop: Some(stop.clone()),
                ..LiveOptions::for_config(&config)
            },
        };
        let out = publish::publish(&session, &config, &options);
        stop.store(true, Ordering::SeqCst);
        out
    })();
    match result {
        Ok((end, s)) => {
            let how = match end {
                PublishEnd::Stopped => "stopped",
                PublishEnd::Retired => "retired by a replacement",
                PublishEnd::SessionGone => "the session's launcher is gone",
            };
            let name = format!("affect-proc {}", std::process::id());
            let mut wait = ipc::WaitMode::default();
            if let Some((session, mode)) = &opened {
                wait = *mode;
                let report = ipc::WaitReport::new(&name, "views", wait, s.waits);
                // The launcher reads it for meta.json; a session folder that is gone
                // loses only the report.
                if let Err(e) = ipc::write_wait_reports(session, &name, &[report]) {
                    affectrl_ipc::say!("affect-proc: {e}");
                }
            }
            affectrl_ipc::say!(
                "affect-proc: {how}; {} views, {} judgements, {} abstentions; {}; wait for views ({wait}): {}",
                s.views,
                s.judgements,
                s.abstentions,
                s.rejections,
                s.waits
            );
        }
        Err(e) => {
            affectrl_ipc::say!("affect-proc: {e}");
            std::process::exit(2);
        }
    }
}
