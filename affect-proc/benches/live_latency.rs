//! Per-frame latency of the live affect source: read, detect, classify, total, and
//! frame → consumer (until `next_sample()` returns it), p50/p99/max; the interpreter
//! and classifier start times; the cost of `observe()`; and the Rust heap allocations
//! per frame (a counting global allocator: Python's own allocations do not go through
//! it).
//!
//! ```text
//! cargo bench -p affect-proc --bench live_latency            # 300 frames of WolfgangLanger_Pexels.mp4
//! AFFECT_BENCH_FRAMES=100 AFFECT_BENCH_VIDEO=clip.mp4 cargo bench -p affect-proc --bench live_latency
//! ```
//!
//! Frames are read as fast as they classify (no real-time pacing), on the built-in
//! classifier and then through the example user classifier (`python:` path).

use affect_proc::live::{check_python, monotonic_ns, LiveEvent, LiveOptions, LiveSource};
use affect_proc::AffectSource;
use affectrl_shared::messages::View;
use affectrl_shared::source_spec::{FrameSpec, SourceSpec};
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    /// Allocations made by this thread (the bench's main thread is the consumer).
    static MINE: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

fn count() {
    ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    let _ = MINE.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

struct Row {
    name: &'static str,
    values: Vec<f64>,
}

fn print_rows(title: &str, rows: &mut [Row]) {
    println!("\n{title}");
    println!(
        "{:<26} {:>9} {:>9} {:>9} {:>9}",
        "ms per frame", "p50", "p99", "max", "mean"
    );
    for r in rows.iter_mut() {
        r.values.sort_by(|a, b| a.total_cmp(b));
        let mean = r.values.iter().sum::<f64>() / r.values.len().max(1) as f64;
        println!(
            "{:<26} {:>9.3} {:>9.3} {:>9.3} {:>9.3}",
            r.name,
            percentile(&r.values, 50.0),
            percentile(&r.values, 99.0),
            r.values.last().copied().unwrap_or(f64::NAN),
            mean
        );
    }
}

fn default_video() -> PathBuf {
    let venv = affect_proc::live::find_venv(None).unwrap_or_else(|e| panic!("{e}"));
    let out = Command::new(venv.python)
        .args([
            "-c",
            "from affectrl_face import testdata; print(testdata.path('WolfgangLanger_Pexels.mp4'))",
        ])
        .env("PYTHONPATH", concat!(env!("CARGO_MANIFEST_DIR"), "/python"))
        .output()
        .expect("run the venv's python");
    assert!(
        out.status.success(),
        "test video not found: {} (run `bash scripts/setup-python.sh`)",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

fn run(title: &str, spec: &SourceSpec, options: &LiveOptions) {
    let t = Instant::now();
    let mut source = LiveSource::start(spec, options).unwrap_or_else(|e| panic!("{e}"));
    let start_ms = t.elapsed().as_secs_f64() * 1e3;
    let st = source.start_timing();
    let mut rows = [
        Row {
            name: "read",
            values: vec![],
        },
        Row {
            name: "detect",
            values: vec![],
        },
        Row {
            name: "classify",
            values: vec![],
        },
        Row {
            name: "total (read→published)",
            values: vec![],
        },
        Row {
            name: "published→consumer",
            values: vec![],
        },
        Row {
            name: "frame→consumer",
            values: vec![],
        },
    ];
    let allocations_before = ALLOCATIONS.load(Ordering::Relaxed);
    let mine_before = MINE.with(|c| c.get());
    let started = Instant::now();
    let mut frames = 0u64;
    loop {
        match source.next_sample(Duration::from_secs(60)) {
            LiveEvent::Sample(s) => {
                let now = monotonic_ns();
                frames += 1;
                rows[0].values.push(f64::from(s.timing.read_ms));
                rows[1].values.push(f64::from(s.timing.detect_ms));
                rows[2].values.push(f64::from(s.timing.classify_ms));
                rows[3].values.push(f64::from(s.timing.total_ms));
                rows[4].values.push((now - s.ready_ns) as f64 / 1e6);
                rows[5]
                    .values
                    .push((now - s.frame_ns) as f64 / 1e6 + f64::from(s.timing.read_ms));
            }
            LiveEvent::End(end) => {
                println!("\n{title}: ended {end:?}");
                break;
            }
            LiveEvent::Timeout => panic!("no frame within 60 s"),
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - allocations_before;
    let consumer = MINE.with(|c| c.get()) - mine_before;
    let stats = source.stats();
    println!(
        "{}: {frames} frames in {wall:.1} s ({:.1} frames/s), {} with a face; start {start_ms:.0} ms \
         (import {:.0} ms, classifier {:.0} ms, open {:.0} ms)",
        source.description(),
        frames as f64 / wall,
        stats.faces,
        st.import_ms,
        st.classifier_ms,
        st.open_ms
    );
    println!(
        "Rust heap allocations during the run: {} on the frame thread, {consumer} on the \
         consumer ({:.3} per frame on the frame thread)",
        allocations - consumer,
        (allocations - consumer) as f64 / frames.max(1) as f64
    );
    print_rows(title, &mut rows);

    // observe(): the agent's per-step call (a seqlock read).
    let view = View::default();
    let n = 2_000_000;
    let t = Instant::now();
    let mut some = 0;
    for _ in 0..n {
        if source.observe(std::hint::black_box(&view)).is_some() {
            some += 1;
        }
    }
    let observe_ns = t.elapsed().as_secs_f64() * 1e9 / f64::from(n);
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(source.latest());
    }
    let latest_ns = t.elapsed().as_secs_f64() * 1e9 / f64::from(n);
    println!(
        "observe() {observe_ns:.1} ns/call ({some} returned a sample), latest() {latest_ns:.1} ns/call"
    );
}

fn main() {
    let frames: u64 = std::env::var("AFFECT_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let video = std::env::var_os("AFFECT_BENCH_VIDEO")
        .map(PathBuf::from)
        .unwrap_or_else(default_video);

    let t = Instant::now();
    let (info, timing) = check_python(&LiveOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    println!(
        "embedded Python {} from {} (venv {})",
        info.version.split_whitespace().next().unwrap_or(""),
        info.libpython,
        info.venv.display()
    );
    println!(
        "interpreter start {:.1} ms, import affectrl_face (cv2, numpy) {:.0} ms, Classifier() \
         (LiteRT, model) {:.0} ms; total {:.0} ms",
        timing.interpreter_ms,
        timing.import_ms,
        timing.classifier_ms,
        t.elapsed().as_secs_f64() * 1e3
    );

    let options = LiveOptions {
        max_frames: Some(frames),
        stream_capacity: frames as usize + 1,
        ..LiveOptions::default()
    };
    run(
        "built-in classifier",
        &SourceSpec::Video(video.clone()),
        &options,
    );
    let user = LiveOptions {
        frames: Some(FrameSpec::Video(video)),
        ..options
    };
    run(
        "user classifier (python:affectrl_face.example_user_classifier:classify)",
        &SourceSpec::parse("python:affectrl_face.example_user_classifier:classify").unwrap(),
        &user,
    );
}
