//! Commands that join a running session or measure one: `affectrl affect` (a
//! replacement affect process; `affectrl affect check`, the setup check without a
//! session), `affectrl view` and `affectrl bench` (latency, throughput, faces, numba).

use super::ExitStatus;
use crate::bench::faces::{faces_bench, faces_table, FacesBenchOptions};
use crate::bench::numba::{numba_bench, numba_table, NumbaOptions};
use crate::bench::throughput::{throughput, throughput_table, Layout, ThroughputOptions};
use crate::bench::{latency, table, LatencyOptions};
use affect_proc::publish::{publish, PublishEnd, PublishOptions};
use affectrl_ipc::{self as ipc, WaitMode};
use affectrl_shared::config::{FaceDetector, Setting};
use affectrl_shared::source_spec::SourceSpec;
use anyhow::Context;
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Args)]
pub struct ViewArgs {
    /// The session id (`affectrl run --session ID`, or the id `affectrl run` prints).
    #[arg(long)]
    pub session: String,
    /// The agent (world/agent pair) to watch.
    #[arg(long, default_value_t = 0)]
    pub agent: u32,
    /// Wait for the session to start instead of failing when it is not running.
    #[arg(long)]
    pub wait: bool,
    /// Redraws per second.
    #[arg(long, default_value_t = 20)]
    pub fps: u32,
    /// Print N frames as text to stdout instead of the terminal UI (ends early when the
    /// session ends).
    #[arg(long, value_name = "N")]
    pub frames: Option<u64>,
    /// Size of the text frames (--frames), COLSxROWS.
    #[arg(long, default_value = "80x24", value_parser = crate::view::parse_size)]
    pub size: (u16, u16),
}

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

#[derive(Subcommand)]
pub enum BenchCommand {
    /// World↔agent step round trip over iceoryx2 for each wait strategy, the affect
    /// publish→receive latency, the same step in-process, and a Unix-domain-socket round
    /// trip of the same bytes; prints one table (µs) and writes it as JSON.
    Latency {
        /// Measured round trips per row.
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Round trips before measuring.
        #[arg(long, default_value_t = 2_000)]
        warmup: usize,
        /// Wait strategies of the step round trip (auto, block, spin:N, poll).
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "auto,block,spin:1000,poll"
        )]
        modes: Vec<WaitMode>,
        /// Wait strategies of the affect hops.
        #[arg(long, value_delimiter = ',', default_value = "auto,block")]
        affect_modes: Vec<WaitMode>,
        /// Affect samples measured.
        #[arg(long, default_value_t = 2_000)]
        affect_samples: usize,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-latency.json")]
        json: PathBuf,
    },
    /// The classifier path's speed per face detector: a face set classified (images/s),
    /// judged steps/s of in-process runs with `--affect faces:DIR`, and frames/s and
    /// per-stage latency of a video through the live path; prints two tables and writes
    /// them as JSON. Needs the venv build.
    Faces {
        /// The face set (make one with affect-proc/python/make_face_set.py).
        #[arg(long, value_name = "DIR")]
        set: PathBuf,
        /// Face detectors measured, in order.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "blazeface,blazeface-full,haar"
        )]
        detectors: Vec<FaceDetector>,
        /// The video of the live path (default: py-feat's WolfgangLanger_Pexels.mp4).
        #[arg(long, value_name = "FILE")]
        video: Option<PathBuf>,
        /// Frames read on the live path.
        #[arg(long, default_value_t = 200)]
        frames: u64,
        /// The setting of the judged-steps runs (none, a, b, c).
        #[arg(long, default_value = "c")]
        setting: Setting,
        /// Runs of the judged-steps sweep.
        #[arg(long, default_value_t = 4)]
        runs: u32,
        /// Trials per run.
        #[arg(long, default_value_t = 50)]
        trials: u32,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-faces.json")]
        json: PathBuf,
    },
    /// The in-process step on one thread against a numba copy of the same agent
    /// (benches/numba/agent_step.py, run by the venv's Python on the Rust run's
    /// config.toml) in one run: steps/s of each and the ratio, steps per trial of trials
    /// 1-10 and the last 20, the numba copy's work per step; prints one table and writes
    /// it as JSON. Needs the venv with numba (`bash scripts/setup-python.sh`).
    Numba {
        /// The setting run (none, a, b, c).
        #[arg(long, default_value = "b")]
        setting: Setting,
        /// Runs of each side.
        #[arg(long, default_value_t = 8)]
        runs: u32,
        /// Trials per run.
        #[arg(long, default_value_t = 200)]
        trials: u32,
        /// Base seed (each side draws its own random numbers from it).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The numba copy (default: benches/numba/agent_step.py of the repository).
        #[arg(long, value_name = "FILE")]
        script: Option<PathBuf>,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-numba.json")]
        json: PathBuf,
    },
    /// Steps/s of the same runs in-process (per thread count) and over the process trio
    /// (per number of agents, layout and wait strategy), in one run; prints one table
    /// and writes it as JSON.
    Throughput {
        /// The setting run (none, a, b, c).
        #[arg(long, default_value = "b")]
        setting: Setting,
        /// Runs per case (at least the largest --agents, so every agent plays).
        #[arg(long, default_value_t = 16)]
        runs: u32,
        /// Trials per run.
        #[arg(long, default_value_t = 5)]
        trials: u32,
        /// In-process thread counts.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Trio sizes (--agents N).
        #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
        agents: Vec<u32>,
        /// Trio wait strategies (auto, block, spin:N, poll).
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "auto,block,spin:1000,poll"
        )]
        modes: Vec<WaitMode>,
        /// Trio layouts: batched (one world and one agent process for all agents,
        /// `--pairs 1`, in two halves taking turns), serial (batched in one batch a step,
        /// `--overlap false`), threads (batched, the agent process learning on two
        /// threads, `--threads 2`) and pairs (one world/agent process pair per agent,
        /// `--pairs N`).
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "batched,serial,threads,pairs"
        )]
        layouts: Vec<Layout>,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-throughput.json")]
        json: PathBuf,
    },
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
        live: affect_proc::LiveOptions {
            frames,
            realtime: true,
            ..affect_proc::LiveOptions::for_config(&config)
        },
    };
    eprintln!(
        "affectrl: affect source {} takes over session {} ({} agents)",
        args.affect, session_id, info.agents
    );
    let (end, s) = publish(&session, &config, &options)?;
    let how = match end {
        PublishEnd::Stopped => "stopped",
        PublishEnd::Retired => "retired by another replacement",
        PublishEnd::SessionGone => "the session ended",
    };
    eprintln!(
        "affectrl affect: {how}; {} views, {} judgements, {} abstentions; {}",
        s.views, s.judgements, s.abstentions, s.rejections
    );
    Ok(0)
}

/// `affectrl view --session ID`.
pub fn view(a: ViewArgs) -> anyhow::Result<ExitStatus> {
    crate::view::run(&crate::view::Options {
        session: a.session,
        agent: a.agent,
        wait: a.wait,
        fps: a.fps,
        frames: a.frames,
        size: a.size,
    })?;
    Ok(0)
}

/// `affectrl bench latency`, `throughput`, `faces` and `numba`.
pub fn bench(command: BenchCommand) -> anyhow::Result<ExitStatus> {
    ipc::init_iox_logging();
    let (text, json_text, json) = match command {
        BenchCommand::Latency {
            steps,
            warmup,
            modes,
            affect_modes,
            affect_samples,
            json,
        } => {
            let opts = LatencyOptions {
                steps,
                warmup,
                modes,
                affect_modes,
                affect_samples,
                bin_dir: None,
            };
            let report = latency(&opts, |r| {
                eprintln!("measured: {} (p50 {:.2} µs)", r.name, r.p50_us)
            })?;
            (table(&report), serde_json::to_string_pretty(&report)?, json)
        }
        BenchCommand::Throughput {
            setting,
            runs,
            trials,
            threads,
            agents,
            modes,
            layouts,
            json,
        } => {
            if let Some(&n) = agents.iter().max() {
                if n > runs {
                    anyhow::bail!("--agents {n} needs at least {n} runs (--runs {runs})");
                }
            }
            let opts = ThroughputOptions {
                setting,
                runs,
                trials,
                threads,
                agents,
                modes,
                layouts,
                bin_dir: None,
            };
            let report = throughput(&opts, |c| {
                eprintln!(
                    "measured: {} threads {} agents {} pairs {} wait {}: {:.0} steps/s",
                    c.kind, c.threads, c.agents, c.pairs, c.wait, c.steps_per_s
                )
            })?;
            (
                throughput_table(&report),
                serde_json::to_string_pretty(&report)?,
                json,
            )
        }
        BenchCommand::Numba {
            setting,
            runs,
            trials,
            seed,
            script,
            json,
        } => {
            let opts = NumbaOptions {
                setting,
                runs,
                trials,
                seed,
                script,
            };
            let report = numba_bench(&opts, |line| eprintln!("{line}"))?;
            (
                numba_table(&report),
                serde_json::to_string_pretty(&report)?,
                json,
            )
        }
        BenchCommand::Faces {
            set,
            detectors,
            video,
            frames,
            setting,
            runs,
            trials,
            json,
        } => {
            let opts = FacesBenchOptions {
                set,
                detectors,
                video,
                frames,
                setting,
                runs,
                trials,
            };
            let report = faces_bench(&opts, |c| {
                eprintln!(
                    "measured: {}: {:.1} images/s, {:.0} judged steps/s, {:.1} frames/s",
                    c.detector, c.images_per_s, c.judged_per_s, c.frames_per_s
                )
            })?;
            (
                faces_table(&report),
                serde_json::to_string_pretty(&report)?,
                json,
            )
        }
    };
    print!("{text}");
    std::fs::write(&json, json_text + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    println!("→ {}", json.display());
    Ok(0)
}
