//! `affectrl affect`: a replacement affect process for a running session, and
//! `affectrl affect check`, the setup check of a camera, video or image folder and the
//! classifier without a session.

use super::ExitStatus;
use affect_proc::publish::{publish, PublishEnd, PublishOptions};
use affectrl_ipc as ipc;
use affectrl_shared::config::FaceDetector;
use affectrl_shared::source_spec::SourceSpec;
use anyhow::Context;
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct AffectArgs {
    #[command(subcommand)]
    pub command: Option<AffectCommand>,
    /// The session id (printed by `affectrl run` at the start).
    #[arg(long, required = true)]
    pub session: Option<String>,
    /// The new source: oracle, noisy-oracle, replay:FILE, camera[:INDEX], video:FILE,
    /// images:DIR, python:MODULE:FUNCTION or faces:DIR (noisy-oracle takes its parameters from the
    /// session's config).
    #[arg(
        long = "affect",
        alias = "source",
        value_name = "SOURCE",
        default_value = "oracle"
    )]
    pub affect: SourceSpec,
    /// Record every published sample to this JSONL file.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// For python:MODULE:FUNCTION: the frames (camera:0, video:FILE, images:DIR).
    #[arg(long)]
    pub frames: Option<affect_proc::FrameSpec>,
}

#[derive(Subcommand)]
pub enum AffectCommand {
    /// Check the camera and the classifier before a session (no session needed): read
    /// frames through the embedded classifier, print per frame the face box, the
    /// dominant expression and the intensities, and at the end the frame rate and the
    /// per-stage latency; optionally save every frame annotated.
    Check(CheckArgs),
}

#[derive(Args)]
pub struct CheckArgs {
    /// Where frames come from: camera[:INDEX], video:FILE, images:DIR (or
    /// python:MODULE:FUNCTION with --frames).
    #[arg(long = "affect", alias = "source", value_name = "SOURCE")]
    pub affect: SourceSpec,
    /// For python:MODULE:FUNCTION: the frames (camera:0, video:FILE, images:DIR).
    #[arg(long, alias = "input")]
    pub frames: Option<affect_proc::FrameSpec>,
    /// Stop after this many frames (a camera runs until Ctrl-C otherwise).
    #[arg(long, value_name = "N")]
    pub max_frames: Option<u64>,
    /// Save every frame with its face box and reading drawn into this folder
    /// (frame-NNNNNN.jpg).
    #[arg(long, value_name = "DIR")]
    pub annotate: Option<PathBuf>,
    /// Deliver video and image frames at their own pace (as a camera would), not as
    /// fast as they classify.
    #[arg(long)]
    pub realtime: bool,
    /// Print only the summary, not a line per frame.
    #[arg(long)]
    pub quiet: bool,
    /// The built-in classifier's face detector: blazeface, blazeface-full or haar.
    #[arg(long, value_enum, default_value_t = FaceDetector::default())]
    pub detector: FaceDetector,
}

/// `affectrl affect check --affect S`: the setup check, no session.
pub fn check(args: CheckArgs) -> anyhow::Result<ExitStatus> {
    let spec = args.affect;
    let frames = args.frames.clone();
    if let Some(dir) = &args.annotate {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    let live = affect_proc::LiveOptions {
        frames,
        realtime: args.realtime,
        max_frames: args.max_frames,
        annotate: args.annotate.clone(),
        stop: Some(stop),
        detector: args.detector,
        ..Default::default()
    };
    let quiet = args.quiet;
    let summary = affect_proc::setup_check::run_check(&spec, &live, |s| {
        if !quiet {
            println!("{}", affect_proc::setup_check::frame_line(s));
        }
    })?;
    print!("{}", affect_proc::setup_check::summary_text(&summary));
    if let Some(dir) = &args.annotate {
        println!("annotated frames → {}", dir.display());
    }
    Ok(match summary.end {
        affect_proc::live::LiveEnd::Failed(_) => 2,
        _ => 0,
    })
}

/// `affectrl affect --session ID --affect S`: a replacement affect process.
pub fn affect(args: AffectArgs) -> anyhow::Result<ExitStatus> {
    if let Some(AffectCommand::Check(c)) = args.command {
        return check(c);
    }
    let Some(session_id) = args.session else {
        anyhow::bail!("affectrl affect needs --session ID (or the check subcommand)");
    };
    ipc::init_iox_logging();
    ipc::install_stop_handler()?;
    let session = ipc::Session::new(&session_id)?;
    let info = session.read_info()?;
    let config = ipc::load_config(&session, None)?;
    let frames = args.frames.clone();
    let options = PublishOptions {
        source: args.affect.clone(),
        agents: info.agents,
        record: args.record,
        retire_others: true,
        follow_launcher: true,
        journal: false,
        continue_record: false,
        live: affect_proc::LiveOptions {
            frames,
            realtime: true,
            ..affect_proc::LiveOptions::for_config(&config)
        },
    };
    affectrl_ipc::say!(
        "affectrl: affect source {} takes over session {} ({} agents)",
        args.affect,
        session_id,
        info.agents
    );
    let (end, s) = publish(&session, &config, &options)?;
    let how = match end {
        PublishEnd::Stopped => "stopped",
        PublishEnd::Retired => "retired by another replacement",
        PublishEnd::SessionGone => "the session ended",
    };
    affectrl_ipc::say!(
        "affectrl affect: {how}; {} views, {} judgements, {} abstentions; {}",
        s.views,
        s.judgements,
        s.abstentions,
        s.rejections
    );
    Ok(0)
}
