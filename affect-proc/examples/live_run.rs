//! Run a live affect source and print its samples: the way to try a camera, a video,
//! an image folder or your own classifier by hand, and the process the Ctrl-C and
//! missing-package tests start.
//!
//! ```text
//! cargo run -p affect-proc --features python --example live_run -- --affect video:clip.mp4 [--realtime]
//! cargo run -p affect-proc --features python --example live_run -- \
//!     --affect python:affectrl_face.example_user_classifier:classify --frames camera:0
//! ```
//!
//! Options: `--affect SPEC` (required), `--frames SPEC` (python: sources),
//! `--realtime`, `--max-frames N`, `--record FILE` (the stream, `"at": null`),
//! `--python-path DIR` (repeatable), `--stop-timeout-ms MS` (default 2000), `--quiet`
//! (no per-sample lines), `--check` (only start Python and load the classifier).
//!
//! Prints `ready ...` on stderr once frames flow, one line per sample on stdout, and a
//! summary on stderr. Exit status: 0 at the end of the frames, 130 after SIGINT/SIGTERM,
//! 1 with one `live_run: error: ...` line when the source cannot start or fails, 2 for
//! bad arguments.

use affect_proc::live::{check_python, LiveEnd, LiveEvent, LiveOptions, LiveSource};
use affect_proc::record::RecordWriter;
use affectrl_shared::source_spec::{FrameSpec, SourceSpec};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

struct Args {
    source: Option<String>,
    frames: Option<String>,
    realtime: bool,
    max_frames: Option<u64>,
    record: Option<PathBuf>,
    python_path: Vec<PathBuf>,
    stop_timeout_ms: u64,
    quiet: bool,
    check: bool,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        source: None,
        frames: None,
        realtime: false,
        max_frames: None,
        record: None,
        python_path: Vec::new(),
        stop_timeout_ms: 2000,
        quiet: false,
        check: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().ok_or_else(|| format!("{name} needs a value"));
        match arg.as_str() {
            "--affect" => a.source = Some(value("--affect")?),
            "--frames" => a.frames = Some(value("--frames")?),
            "--realtime" => a.realtime = true,
            "--max-frames" => {
                let v = value("--max-frames")?;
                a.max_frames = Some(
                    v.parse()
                        .map_err(|_| format!("--max-frames {v:?}: not a number"))?,
                )
            }
            "--record" => a.record = Some(value("--record")?.into()),
            "--python-path" => a.python_path.push(value("--python-path")?.into()),
            "--stop-timeout-ms" => {
                let v = value("--stop-timeout-ms")?;
                a.stop_timeout_ms = v
                    .parse()
                    .map_err(|_| format!("--stop-timeout-ms {v:?}: not a number"))?
            }
            "--quiet" => a.quiet = true,
            "--check" => a.check = true,
            "--help" | "-h" => return Err(String::new()),
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    if a.source.is_none() && !a.check {
        return Err("--affect SPEC is required".into());
    }
    Ok(a)
}

fn main() -> ExitCode {
    affectrl_ipc::cli::init_tracing();
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            if !e.is_empty() {
                affectrl_ipc::say!("live_run: {e}");
            }
            affectrl_ipc::say!(
                "usage: live_run --affect SPEC [--frames SPEC] [--realtime] [--max-frames N] \
                 [--record FILE] [--python-path DIR]... [--stop-timeout-ms MS] [--quiet] [--check]"
            );
            return ExitCode::from(2);
        }
    };
    match run(args) {
        Ok(code) => code,
        Err(e) => {
            affectrl_ipc::say!("live_run: error: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(args: Args) -> Result<ExitCode, String> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .map_err(|e| format!("cannot install the signal handler: {e}"))?;
    }
    let mut options = LiveOptions {
        realtime: args.realtime,
        max_frames: args.max_frames,
        python_path: args.python_path,
        stop: Some(Arc::clone(&stop)),
        ..LiveOptions::default()
    };
    if args.check {
        let (info, t) = check_python(&options).map_err(|e| e.to_string())?;
        affectrl_ipc::say!(
            "python ok: {} ({}), venv {}, interpreter {:.0} ms, import {:.0} ms, classifier {:.0} ms",
            info.version.split_whitespace().next().unwrap_or(""),
            info.libpython,
            info.venv.display(),
            t.interpreter_ms,
            t.import_ms,
            t.classifier_ms
        );
        return Ok(ExitCode::SUCCESS);
    }
    let spec_text = args.source.unwrap_or_default();
    let spec = SourceSpec::parse(&spec_text).map_err(|e| e.to_string())?;
    if let Some(f) = &args.frames {
        options.frames = Some(FrameSpec::parse(f).map_err(|e| e.to_string())?);
    }
    let mut record = match &args.record {
        Some(path) => Some(
            RecordWriter::create(path, &spec.to_string(), "live_run stream")
                .map_err(|e| e.to_string())?,
        ),
        None => None,
    };
    let mut source = LiveSource::start(&spec, &options).map_err(|e| e.to_string())?;
    let t = source.start_timing();
    affectrl_ipc::say!(
        "ready {}: interpreter {:.0} ms, import {:.0} ms, classifier {:.0} ms, open {:.0} ms",
        source.description(),
        t.interpreter_ms,
        t.import_ms,
        t.classifier_ms,
        t.open_ms
    );
    let end = loop {
        match source.next_sample(Duration::from_millis(100)) {
            LiveEvent::Sample(s) => {
                if let Some(w) = record.as_mut() {
                    w.write(&s.affect, None).map_err(|e| e.to_string())?;
                }
                if !args.quiet {
                    let a = &s.affect;
                    let d = a.dominant();
                    println!(
                        "frame {} t {:.3} face {} {} {:.2} status {:?} read {:.1} detect {:.1} classify {:.1} total {:.1} ms",
                        a.step,
                        a.timestamp_ns as f64 / 1e9,
                        a.face,
                        d.name(),
                        a.intensities[d as usize],
                        s.status,
                        s.timing.read_ms,
                        s.timing.detect_ms,
                        s.timing.classify_ms,
                        s.timing.total_ms
                    );
                }
            }
            LiveEvent::Timeout => {}
            LiveEvent::End(end) => break end,
        }
        if stop.load(Ordering::Relaxed) && !source.has_ended() {
            // The frame loop sees the flag between frames; wait for it, but not forever.
            let wait = Duration::from_millis(args.stop_timeout_ms);
            match source.stop(wait) {
                Ok(stats) => summary(&LiveEnd::Stopped, &stats),
                Err(e) => affectrl_ipc::say!("live_run: {e}; exiting anyway"),
            }
            return Ok(ExitCode::from(130));
        }
    };
    summary(&end, &source.stats());
    Ok(match end {
        LiveEnd::Finished => ExitCode::SUCCESS,
        LiveEnd::Stopped => ExitCode::from(130),
        LiveEnd::Failed(e) => return Err(e),
    })
}

fn summary(end: &LiveEnd, stats: &affect_proc::live::LiveStats) {
    affectrl_ipc::say!(
        "end {end:?}: {} frames, {} with a face, {} without, {} invalid, {} exceptions, {} skipped images",
        stats.frames, stats.faces, stats.no_face, stats.invalid, stats.exceptions, stats.skipped_images
    );
}
