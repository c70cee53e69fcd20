//! Live sources on real faces, in the embedded interpreter of the venv: the photos
//! and videos that ship inside the installed PyPI packages (see
//! affect-proc/python/README.md for what each reads), user classifiers, garbage, errors,
//! the newest-sample `observe()`, pacing, stopping, record and replay.
//!
//! The tests of this binary share one interpreter and run one live source at a time
//! (a process runs one live source at a time), serialised by `LOCK`. Without the venv
//! they fail with what to run.

mod common;

use affect_proc::live::{
    check_python, LiveEnd, LiveError, LiveEvent, LiveOptions, LiveSample, LiveSource, LiveStats,
    SampleStatus,
};
use affect_proc::record::{RecordWriter, Recorder};
use affect_proc::replay::Replay;
use affect_proc::AffectSource;
use affectrl_shared::messages::{Expression, SourceKind, View, ALL_AGENTS};
use affectrl_shared::source_spec::{FrameSpec, SourceSpec};
use common::{fixtures, image_dir, scratch, testdata, venv};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

static LOCK: Mutex<()> = Mutex::new(());

fn lock() -> MutexGuard<'static, ()> {
    venv();
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

fn spec(s: &str) -> SourceSpec {
    SourceSpec::parse(s).unwrap()
}

fn video(name: &str) -> SourceSpec {
    SourceSpec::Video(testdata(name))
}

/// Every sample of a source that ends by itself, and its stats.
fn collect(spec: &SourceSpec, options: &LiveOptions) -> (Vec<LiveSample>, LiveStats) {
    let mut source =
        LiveSource::start(spec, options).unwrap_or_else(|e| panic!("{spec} did not start: {e}"));
    let mut samples = Vec::new();
    loop {
        match source.next_sample(Duration::from_secs(60)) {
            LiveEvent::Sample(s) => samples.push(s),
            LiveEvent::End(LiveEnd::Finished) => break,
            other => panic!(
                "{spec}: unexpected {other:?} after {} samples",
                samples.len()
            ),
        }
    }
    let stats = source.stats();
    assert_eq!(stats.end, Some(LiveEnd::Finished));
    assert_eq!(stats.frames, samples.len() as u64);
    assert_eq!(
        stats.frames,
        stats.faces + stats.no_face + stats.invalid + stats.exceptions
    );
    (samples, stats)
}

fn dominant(s: &LiveSample) -> Expression {
    s.affect.dominant()
}

fn assert_well_formed(samples: &[LiveSample], kind: SourceKind) {
    for (i, s) in samples.iter().enumerate() {
        let a = &s.affect;
        assert!(a.validate().is_ok(), "{:?}", a.validate());
        assert_eq!(a.seq, i as u64 + 1);
        assert_eq!(a.step, i as u64, "frame numbers count from 0");
        assert_eq!((a.agent, a.trial), (ALL_AGENTS, 0));
        assert_eq!(a.source, kind as u8);
        assert!(s.ready_ns >= s.frame_ns);
        assert!(s.timing.total_ms >= s.timing.read_ms);
    }
}

#[test]
fn happy_stills_read_happy() {
    let _g = lock();
    let dir = image_dir(
        "happy",
        &[
            "single_face.jpg",
            "0-f15-hao-ph.jpg",
            "astronaut.png",
            "multi_face.jpg",
        ],
    );
    let (samples, stats) = collect(&SourceSpec::Images(dir), &LiveOptions::default());
    assert_eq!(samples.len(), 4);
    assert_well_formed(&samples, SourceKind::Images);
    for s in &samples {
        assert_eq!(s.affect.face, 1, "frame {}", s.affect.step);
        assert_eq!(
            dominant(s),
            Expression::Happy,
            "frame {}: {:?}",
            s.affect.step,
            s.affect.intensities
        );
        // The group photo (frame 3): the default detector (BlazeFace) picks another of
        // its smiling faces than Haar did, read happy at 0.80 (Haar's: 0.999).
        let least = if s.affect.step == 3 { 0.75 } else { 0.9 };
        assert!(
            s.affect.intensities[Expression::Happy as usize] > least,
            "frame {}: {:?}",
            s.affect.step,
            s.affect.intensities
        );
        assert!(s.timing.detect_ms > 0.0 && s.timing.classify_ms > 0.0);
    }
    // images: timestamps are frame number / image_fps (1 per second by default).
    let ts: Vec<u64> = samples.iter().map(|s| s.affect.timestamp_ns).collect();
    assert_eq!(ts, vec![0, 1_000_000_000, 2_000_000_000, 3_000_000_000]);
    assert_eq!(stats.faces, 4);
}

#[test]
fn grace_hopper_reads_neutral() {
    let _g = lock();
    let dir = image_dir("neutral", &["grace_hopper.jpg"]);
    let (samples, _) = collect(&SourceSpec::Images(dir), &LiveOptions::default());
    assert_eq!(samples.len(), 1);
    let s = &samples[0];
    assert_eq!(s.affect.face, 1);
    assert_eq!(
        dominant(s),
        Expression::Neutral,
        "{:?}",
        s.affect.intensities
    );
    assert!(s.affect.intensities[Expression::Neutral as usize] > 0.9);
}

#[test]
fn the_fearful_frames_of_the_wolfgang_langer_video_read_fear() {
    let _g = lock();
    let options = LiveOptions {
        max_frames: Some(201),
        ..LiveOptions::default()
    };
    let (samples, _) = collect(&video("WolfgangLanger_Pexels.mp4"), &options);
    assert_eq!(samples.len(), 201);
    assert_well_formed(&samples, SourceKind::Video);
    let window = &samples[188..=200];
    let fear = window
        .iter()
        .filter(|s| dominant(s) == Expression::Fear)
        .count();
    assert!(
        fear * 2 > window.len(),
        "only {fear} of 13 frames 188-200 read fear"
    );
    assert!(window.iter().all(|s| s.affect.face == 1));
    // Video timestamps: the position in the file (23.976 fps).
    let t200 = samples[200].affect.timestamp_ns as f64 / 1e9;
    assert!(
        (t200 - 200.0 / 23.976).abs() < 0.05,
        "frame 200 at {t200} s"
    );
    assert!(samples
        .windows(2)
        .all(|w| w[0].affect.timestamp_ns < w[1].affect.timestamp_ns));
}

#[test]
fn a_video_without_faces_gives_no_face() {
    let _g = lock();
    let (samples, stats) = collect(&video("no_face.mp4"), &LiveOptions::default());
    assert!(samples.len() >= 90, "{} frames", samples.len());
    assert_eq!(stats.no_face, samples.len() as u64);
    for s in &samples {
        assert_eq!(s.affect.face, 0);
        assert_eq!(s.affect.intensities, [0.0; 7]);
        assert_eq!(dominant(s), Expression::Neutral);
        assert_eq!(s.status, SampleStatus::Classified);
    }
}

#[test]
fn the_example_user_classifier_works() {
    let _g = lock();
    let dir = image_dir("user-happy", &["single_face.jpg", "astronaut.png"]);
    let options = LiveOptions {
        frames: Some(FrameSpec::Images(dir)),
        ..LiveOptions::default()
    };
    let (samples, stats) = collect(
        &spec("python:affectrl_face.example_user_classifier:classify"),
        &options,
    );
    assert_eq!(samples.len(), 2);
    assert_well_formed(&samples, SourceKind::Python);
    for s in &samples {
        assert_eq!(s.affect.face, 1);
        assert_eq!(dominant(s), Expression::Happy);
        assert_eq!(s.status, SampleStatus::Classified);
    }
    assert_eq!((stats.invalid, stats.exceptions), (0, 0));
}

#[test]
fn a_user_classifier_gets_contiguous_bgr_uint8_frames() {
    let _g = lock();
    let options = LiveOptions {
        frames: Some(FrameSpec::Video(testdata("single_face.mp4"))),
        python_path: vec![fixtures()],
        max_frames: Some(5),
        ..LiveOptions::default()
    };
    let (samples, _) = collect(&spec("python:garbage_classifier:shape"), &options);
    assert!(samples.iter().all(|s| dominant(s) == Expression::Happy));
}

#[test]
fn garbage_from_a_user_classifier_gives_counted_neutral_samples() {
    let _g = lock();
    // garbage_classifier.cycle returns, in turn: good, NaN, negative, > 1, a missing
    // key, a str and a None, a bool, a list, None, an exception, numpy scalars (valid),
    // all zero (valid, no face); 24 frames = two rounds.
    let options = LiveOptions {
        frames: Some(FrameSpec::Video(testdata("no_face.mp4"))),
        python_path: vec![fixtures()],
        max_frames: Some(24),
        warn_interval: Duration::ZERO,
        ..LiveOptions::default()
    };
    let (samples, stats) = collect(&spec("python:garbage_classifier:cycle"), &options);
    assert_eq!(samples.len(), 24);
    assert_eq!(stats.faces, 4, "{stats:?}");
    assert_eq!(stats.no_face, 2, "{stats:?}");
    assert_eq!(stats.invalid, 16, "{stats:?}");
    assert_eq!(stats.exceptions, 2, "{stats:?}");
    let status: Vec<SampleStatus> = samples[..12].iter().map(|s| s.status).collect();
    use SampleStatus::*;
    assert_eq!(
        status,
        [
            Classified, Invalid, Invalid, Invalid, Invalid, Invalid, Invalid, Invalid, Invalid,
            Exception, Classified, Classified
        ]
    );
    for s in samples.iter().filter(|s| s.status != Classified) {
        assert_eq!(s.affect.face, 0);
        assert_eq!(s.affect.intensities, [0.0; 7]);
        assert_eq!(dominant(s), Expression::Neutral);
        assert!(s.affect.validate().is_ok());
    }
    let numpy = &samples[10].affect;
    assert_eq!(numpy.intensities[Expression::Happy as usize], 0.8);
    assert_eq!(dominant(&samples[0]), Expression::Happy);
    // The last problem is named (frame 23 is the all-zero one, 21 the exception).
    let last = stats.last_problem.unwrap();
    assert!(
        last.contains("python:garbage_classifier:cycle")
            && last.contains("frame 21")
            && last.contains("RuntimeError: model exploded")
            && last.contains("garbage_classifier.py"),
        "{last}"
    );
}

#[test]
fn each_kind_of_garbage_is_named() {
    let _g = lock();
    for (function, needle) in [
        ("nan", "'happy' is NaN, not a finite number"),
        ("negative", "'fear' is -0.3, not in [0, 1]"),
        ("too_big", "'neutral' is 1.5, not in [0, 1]"),
        ("missing_key", "missing key 'fear'"),
        ("wrong_type", "'happy' is str '0.5', not a number"),
        ("boolean", "'happy' is bool True, not a number"),
        (
            "not_mapping",
            "returned list [0.1, 0.2, 0.7], not a mapping",
        ),
        ("none", "returned NoneType None, not a mapping"),
        ("raises", "raised RuntimeError: model exploded"),
        ("writes_frame", "read-only"),
    ] {
        let options = LiveOptions {
            frames: Some(FrameSpec::Video(testdata("no_face.mp4"))),
            python_path: vec![fixtures()],
            max_frames: Some(1),
            ..LiveOptions::default()
        };
        let (samples, stats) = collect(
            &spec(&format!("python:garbage_classifier:{function}")),
            &options,
        );
        assert_eq!(samples[0].affect.face, 0, "{function}");
        assert_eq!(stats.invalid + stats.exceptions, 1, "{function}");
        let problem = stats.last_problem.unwrap_or_default();
        assert!(problem.contains(needle), "{function}: {problem}");
        assert!(!problem.contains('\n'), "{function}: {problem}");
    }
}

fn start_err(spec: &SourceSpec, options: &LiveOptions) -> LiveError {
    match LiveSource::start(spec, options) {
        Ok(_) => panic!("{spec} started"),
        Err(e) => e,
    }
}

#[test]
fn missing_or_unreadable_sources_are_one_clear_error() {
    let _g = lock();
    let o = LiveOptions::default();
    let empty = scratch("empty-dir");
    let not_video = scratch("not-video").join("notes.mp4");
    std::fs::write(&not_video, "this is not a video\n").unwrap();
    let only_text = scratch("only-text");
    std::fs::write(only_text.join("readme.txt"), "no images here\n").unwrap();
    let cases = [
        (
            spec("video:/nonexistent/clip.mp4"),
            "video:/nonexistent/clip.mp4: no such file",
        ),
        (SourceSpec::Video(not_video.clone()), "cannot decode"),
        (
            SourceSpec::Video(empty.clone()),
            "is a directory, not a video file",
        ),
        (
            spec("images:/nonexistent/dir"),
            "images:/nonexistent/dir: no such directory",
        ),
        (SourceSpec::Images(empty.clone()), "contains no image files"),
        (
            SourceSpec::Images(only_text.clone()),
            "contains no image files",
        ),
        (spec("camera:7"), "camera:7: cannot open camera 7"),
    ];
    for (s, needle) in cases {
        let e = start_err(&s, &o);
        assert!(matches!(e, LiveError::Source(_)), "{s}: {e:?}");
        let msg = e.to_string();
        assert!(msg.contains(needle), "{s}: {msg}");
        assert!(!msg.contains('\n'), "{s}: {msg}");
    }
    // A folder whose image files all fail to decode ends with the error at the first read.
    let broken = scratch("broken-images");
    std::fs::write(broken.join("a.jpg"), "not a jpeg").unwrap();
    let mut src = LiveSource::start(&SourceSpec::Images(broken.clone()), &o).unwrap();
    match src.next_sample(Duration::from_secs(30)) {
        LiveEvent::End(LiveEnd::Failed(msg)) => {
            assert!(msg.contains("none of the 1 image files"), "{msg}")
        }
        other => panic!("{other:?}"),
    }
    // Undecodable files among good ones are skipped and counted.
    let mixed = image_dir("mixed", &["single_face.jpg"]);
    std::fs::write(mixed.join("zz.png"), "not a png").unwrap();
    let (samples, stats) = collect(&SourceSpec::Images(mixed), &o);
    assert_eq!((samples.len(), stats.skipped_images), (1, 1));
}

#[test]
fn bad_user_classifiers_are_one_clear_error() {
    let _g = lock();
    let options = LiveOptions {
        frames: Some(FrameSpec::Video(testdata("no_face.mp4"))),
        python_path: vec![fixtures()],
        ..LiveOptions::default()
    };
    for (s, needle) in [
        (
            "python:no_such_module:classify",
            "no module named 'no_such_module' on sys.path",
        ),
        (
            "python:garbage_classifier:not_there",
            "module garbage_classifier has no attribute 'not_there'",
        ),
        (
            "python:garbage_classifier:not_callable",
            "is a int, not a function",
        ),
        (
            "python:broken_module:classify",
            "importing broken_module failed: ImportError: broken_module cannot be imported",
        ),
    ] {
        let e = start_err(&spec(s), &options);
        assert!(matches!(e, LiveError::Classifier(_)), "{s}: {e:?}");
        let msg = e.to_string();
        assert!(msg.starts_with(s) && msg.contains(needle), "{s}: {msg}");
    }
    let e = start_err(
        &spec("python:garbage_classifier:good"),
        &LiveOptions {
            frames: Some(FrameSpec::Video("/nonexistent.mp4".into())),
            python_path: vec![fixtures()],
            ..LiveOptions::default()
        },
    );
    assert!(
        e.to_string()
            .contains("video:/nonexistent.mp4: no such file"),
        "{e}"
    );
    // The frames option belongs to python: sources only.
    let e = start_err(
        &video("no_face.mp4"),
        &LiveOptions {
            frames: Some(FrameSpec::Camera(0)),
            ..LiveOptions::default()
        },
    );
    assert!(
        e.to_string().contains("only for python:MODULE:FUNCTION"),
        "{e}"
    );
}

#[test]
fn a_missing_venv_is_one_line_saying_what_to_run() {
    let _g = lock();
    let e = start_err(
        &spec("camera"),
        &LiveOptions {
            venv: Some("/nonexistent/venv".into()),
            ..LiveOptions::default()
        },
    );
    let msg = e.to_string();
    assert!(matches!(e, LiveError::Venv(_)), "{e:?}");
    assert!(
        msg.contains("/nonexistent/venv") && msg.contains("bash scripts/setup-python.sh"),
        "{msg}"
    );
    assert!(!msg.contains('\n'));
}

#[test]
fn observe_returns_the_newest_sample_once() {
    let _g = lock();
    let options = LiveOptions {
        max_frames: Some(12),
        ..LiveOptions::default()
    };
    let mut src = LiveSource::start(&video("no_face.mp4"), &options).unwrap();
    assert_eq!(src.kind(), SourceKind::Video);
    assert!(src.wait_end(Duration::from_secs(60)));
    let view = View {
        agent: 3,
        trial: 9,
        step: 40,
        ..Default::default()
    };
    let a = src.observe(&view).expect("a sample");
    assert_eq!(a.seq, 12, "the newest of the 12 frames");
    assert_eq!((a.agent, a.trial, a.step), (3, 0, 11));
    assert!(
        src.observe(&view).is_none(),
        "each sample judges one step only"
    );
    assert_eq!(src.latest().unwrap().affect.seq, 12);
    // The stream still has all of them, in order.
    let mut n = 0;
    while let LiveEvent::Sample(s) = src.next_sample(Duration::from_secs(1)) {
        n += 1;
        assert_eq!(s.affect.seq, n);
    }
    assert_eq!(n, 12);
}

#[test]
fn realtime_paces_frames_and_observe_keeps_up() {
    let _g = lock();
    // single_face.mp4 is 30 fps; in real time 15 frames take about half a second.
    let options = LiveOptions {
        realtime: true,
        max_frames: Some(15),
        ..LiveOptions::default()
    };
    let started = Instant::now();
    let mut src = LiveSource::start(&video("single_face.mp4"), &options).unwrap();
    let view = View::default();
    let mut seen = Vec::new();
    while !src.has_ended() {
        if let Some(a) = src.observe(&view) {
            seen.push(a.step);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if let Some(a) = src.observe(&view) {
        seen.push(a.step);
    }
    let elapsed = started.elapsed();
    assert!(
        elapsed >= Duration::from_millis(440),
        "15 frames in {elapsed:?}"
    );
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    assert_eq!(seen.last(), Some(&14));
    // Images at 5 per second: 3 images take at least 0.4 s.
    let dir = image_dir(
        "paced",
        &["single_face.jpg", "astronaut.png", "grace_hopper.jpg"],
    );
    let t = Instant::now();
    let (samples, _) = collect(
        &SourceSpec::Images(dir),
        &LiveOptions {
            realtime: true,
            image_fps: 5.0,
            ..LiveOptions::default()
        },
    );
    assert_eq!(samples.len(), 3);
    assert!(
        t.elapsed() >= Duration::from_millis(400),
        "{:?}",
        t.elapsed()
    );
    assert_eq!(samples[2].affect.timestamp_ns, 400_000_000);
}

#[test]
fn stop_is_prompt_and_a_second_source_waits_its_turn() {
    let _g = lock();
    let options = LiveOptions {
        realtime: true,
        ..LiveOptions::default()
    };
    let mut src = LiveSource::start(&video("WolfgangLanger_Pexels.mp4"), &options).unwrap();
    assert!(matches!(
        src.next_sample(Duration::from_secs(30)),
        LiveEvent::Sample(_)
    ));
    let e = start_err(&video("no_face.mp4"), &LiveOptions::default());
    assert!(matches!(e, LiveError::Busy { .. }), "{e:?}");
    assert!(e.to_string().contains("already running"), "{e}");
    let t = Instant::now();
    let stats = src.stop(Duration::from_secs(2)).unwrap();
    assert!(
        t.elapsed() < Duration::from_secs(1),
        "stop took {:?}",
        t.elapsed()
    );
    assert_eq!(stats.end, Some(LiveEnd::Stopped));
    assert!(stats.frames < 400);
    // Now the next one may start; an external stop flag ends it the same way.
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut src = LiveSource::start(
        &video("WolfgangLanger_Pexels.mp4"),
        &LiveOptions {
            realtime: true,
            stop: Some(flag.clone()),
            ..LiveOptions::default()
        },
    )
    .unwrap();
    flag.store(true, std::sync::atomic::Ordering::Relaxed);
    let t = Instant::now();
    assert!(src.wait_end(Duration::from_secs(2)));
    assert!(t.elapsed() < Duration::from_secs(1));
    loop {
        match src.next_sample(Duration::from_secs(1)) {
            LiveEvent::Sample(_) => {}
            LiveEvent::End(end) => break assert_eq!(end, LiveEnd::Stopped),
            LiveEvent::Timeout => panic!("no end"),
        }
    }
}

#[test]
fn a_recorded_live_session_replays_exactly() {
    let _g = lock();
    let dir = scratch("record");
    // The stream: every sample, replayed in timestamp order.
    let stream_file = dir.join("stream.jsonl");
    let spec = video("single_face.mp4");
    let options = LiveOptions {
        max_frames: Some(25),
        ..LiveOptions::default()
    };
    let (samples, _) = collect(&spec, &options);
    let mut w = RecordWriter::create(&stream_file, &spec.to_string(), "test").unwrap();
    for s in &samples {
        w.write(&s.affect, None).unwrap();
    }
    drop(w);
    let mut replay = Replay::open(&stream_file, 0).unwrap();
    let replayed: Vec<_> = std::iter::from_fn(|| replay.next_sample()).collect();
    let live: Vec<_> = samples.iter().map(|s| s.affect).collect();
    assert_eq!(replayed, live);
    assert_eq!(replay.recorded_kind(), Some(SourceKind::Video));

    // Through observe(): what each step got is what it gets again on replay.
    let keyed_file = dir.join("steps.jsonl");
    let src = LiveSource::start(&spec, &options).unwrap();
    let mut rec = Recorder::create(src, &keyed_file, &spec.to_string(), 0).unwrap();
    let mut views = Vec::new();
    let mut got = Vec::new();
    for step in 1..=400u32 {
        let view = View {
            seq: u64::from(step),
            agent: 0,
            trial: 1,
            step,
            ..Default::default()
        };
        std::thread::sleep(Duration::from_millis(5));
        got.push(rec.observe(&view));
        views.push(view);
        if rec.inner_mut().has_ended() && got.last().unwrap().is_none() {
            break;
        }
    }
    assert!(rec.check().is_ok());
    let judged = got.iter().flatten().count();
    assert!(judged >= 5, "only {judged} steps got a sample");
    drop(rec);
    let mut replay = Replay::open(&keyed_file, 0).unwrap();
    let again: Vec<_> = views.iter().map(|v| replay.observe(v)).collect();
    assert_eq!(again, got);
}

#[test]
fn the_python_check_reports_the_venv_and_its_libpython() {
    let _g = lock();
    let (info, timing) = check_python(&LiveOptions::default()).unwrap();
    assert!(info.version.starts_with("3."), "{}", info.version);
    assert!(info.libpython.contains("libpython3"), "{}", info.libpython);
    assert_eq!(
        std::fs::canonicalize(&info.prefix).unwrap(),
        std::fs::canonicalize(venv()).unwrap()
    );
    assert!(info.warnings.is_empty(), "{:?}", info.warnings);
    let package = common::repo().join("affect-proc").join("python");
    assert!(info.sys_path[..3]
        .iter()
        .any(|p| *p == package.to_string_lossy()));
    assert!(info
        .sys_path
        .iter()
        .any(|p| p.ends_with("site-packages") && p.starts_with(&*venv().to_string_lossy())));
    assert!(timing.import_ms > 0.0 && timing.classifier_ms > 0.0);
}
