//! Live affect sources: frames from a camera, a video file or a folder of images,
//! classified by the Python face classifier of `affect-proc/python` (`affectrl_face`)
//! running in an interpreter embedded through PyO3 (cargo feature `python`, on by
//! default).
//!
//! # Specs
//! - `camera[:INDEX]`, `video:FILE`, `images:DIR`: `affectrl_face.FrameSource` reads
//!   the frames and `affectrl_face.Classifier` rates them.
//! - `python:MODULE:FUNCTION`: a user's classifier (contract in
//!   affect-proc/python/README.md), called once per frame; its frames come from
//!   [`LiveOptions::frames`] (default `camera:0`), e.g. `--frames video:clip.mp4`.
//!
//! # Threads
//! All Python runs on one process-wide thread (`affectrl-python`), started by the first
//! live source; it initialises the interpreter (so it is Python's main thread) and
//! then runs one source's frame loop at a time. A second [`LiveSource::start`] while
//! one runs in the same process fails with [`LiveError::Busy`]. The frame loop reads a
//! frame, classifies it, checks the result and publishes a [`LiveSample`] two ways:
//! - the **newest sample** (a lock-free cell): [`LiveSource::observe`] (the
//!   [`AffectSource`] interface) returns the newest sample finished since the previous
//!   `observe()` call, or None if none was, so each sample judges at most one step and a
//!   step ending before any new frame was classified is not judged (docs/model.md §10: the agent
//!   uses the newest sample that arrived before the step ended). The returned sample's
//!   `agent` is the view's; `step` stays the frame number and `trial` 0.
//! - the **stream** of every sample, in frame order: [`LiveSource::next_sample`], for a
//!   process that publishes each frame's sample (the affect process). It holds
//!   `LiveOptions::stream_capacity` samples; when nobody reads it, later samples are
//!   not queued (counted in `LiveStats::stream_dropped`) but still reach `observe()`.
//!
//! Frames never enter Rust: OpenCV decodes them into numpy arrays inside Python and
//! they go from the frame source to the classifier without a copy; Rust only receives
//! the intensities. The frame loop allocates nothing in Rust per frame except the text
//! of a (rate-limited) warning.
//!
//! # What a sample says
//! `Affect`: `seq` from 1 in frame order, `agent` = `ALL_AGENTS`, `trial` 0, `step` = the
//! frame number (from 0), `timestamp_ns` = the frame's time (video: position in the file;
//! images: frame number / `image_fps`; camera: `time.monotonic()` at the read, which is
//! CLOCK_MONOTONIC and comparable with [`monotonic_ns`] in every process of the
//! machine), intensities by name into the `Expression` order, `face` 1 if a face was
//! found (user classifiers: if any intensity is above 0), `source` the spec's kind.
//!
//! # Bad classifier output
//! A result that breaks the contract (not a mapping, a missing happy/fear/neutral,
//! a value that is not a finite number in [0, 1]) or an exception from the classifier
//! gives a *counted* sample with no face and all intensities 0 (neutral), never a
//! crash: `LiveStats::invalid` / `LiveStats::exceptions`, `LiveSample::status`, and a
//! warning (tracing, target `affect_proc::live`) naming the problem, the first at once
//! and then at most one per `LiveOptions::warn_interval` with the count held back.
//!
//! # Stopping
//! The embedded interpreter installs no signal handlers, so the process's own handler
//! (e.g. `ctrlc`) must set a flag: pass it as [`LiveOptions::stop`]. The frame loop
//! checks it (and [`LiveSource::stop`]'s) between frames, and in 50 ms slices while
//! pacing `realtime` playback, so it stops within one frame (≈ 30-130 ms here). A
//! classifier stuck inside one call cannot be interrupted: `stop(timeout)` then returns
//! [`LiveError::StopTimeout`] and the process should exit anyway.

mod check;
mod env;
mod latest;
mod preview;
#[cfg(feature = "python")]
mod worker;

pub use check::{intensities as check_intensities, RateLimit, Value, REQUIRED, TOLERANCE};
pub use env::{find_package_dir, find_venv, Venv, SETUP_HINT};
pub use preview::{PreviewFrame, PreviewPace, PreviewSink};

use crate::source::AffectSource;
use affectrl_shared::config::{Config, FaceDetector};
use affectrl_shared::messages::{Affect, SourceKind, View};
use affectrl_shared::source_spec::{FrameSpec, SourceSpec};
use latest::LatestCell;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;
use thiserror::Error;

/// The line shown when a live source is asked of a build without Python.
pub const NO_PYTHON: &str = "this build has no Python; live sources need the venv build: \
                             `bash scripts/setup-python.sh`, then \
                             `PYO3_PYTHON=.venv/bin/python cargo build --release --features affect-proc/python`";

/// Why a live source could not start (or stop); every message is one line naming the
/// source or the thing to install.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum LiveError {
    /// A live source (or the Python check) asked of a build without the `python`
    /// feature; `what` is e.g. "affect source 'camera:0'".
    #[error("{what}: {NO_PYTHON}")]
    NoPython { what: String },
    #[error("affect source '{spec}' is not a live source (live: camera[:INDEX], video:FILE, images:DIR, python:MODULE:FUNCTION)")]
    NotLive { spec: String },
    #[error("affect source '{spec}': {message}")]
    Options { spec: String, message: String },
    /// No venv, or one that does not fit this build.
    #[error("{0}")]
    Venv(String),
    /// The interpreter did not start.
    #[error("embedded Python: {0}")]
    Interpreter(String),
    /// A Python package the classifier needs is missing.
    #[error("{0}")]
    Packages(String),
    /// The frame source cannot be opened (its `SourceError`, naming the source).
    #[error("{0}")]
    Source(String),
    /// The classifier (built-in or the user's function) cannot be set up.
    #[error("{0}")]
    Classifier(String),
    #[error("a live source ({running}) is already running in this process; stop it first")]
    Busy { running: String },
    #[error("live source {spec}: the Python thread did not return within {waited_ms} ms of the stop request (stuck in a Python call)")]
    StopTimeout { spec: String, waited_ms: u64 },
    #[error("live source {spec}: {message}")]
    Internal { spec: String, message: String },
}

/// How to run a live source.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Frames for a `python:MODULE:FUNCTION` source (default `camera:0`). Must be None
    /// for the other live specs, which name their frames themselves.
    pub frames: Option<FrameSpec>,
    /// `images:DIR`: seconds per image of the timestamps is 1 / `image_fps`.
    pub image_fps: f64,
    /// Video and images: deliver frames at the pace of their timestamps, as a camera
    /// would (for the live experiment); otherwise as fast as they classify (tests,
    /// benchmarks). Ignored for cameras.
    pub realtime: bool,
    /// Stop after this many frames (None: at the end of the video or folder, or never
    /// for a camera).
    pub max_frames: Option<u64>,
    /// The venv to use (else `$AFFECTRL_VENV`, else found; see [`find_venv`]).
    pub venv: Option<PathBuf>,
    /// Directories put on `sys.path` (before `$PYTHONPATH`'s), e.g. where a user's
    /// classifier module lives.
    pub python_path: Vec<PathBuf>,
    /// Capacity of the stream read by [`LiveSource::next_sample`] (at least 1).
    pub stream_capacity: usize,
    /// An external stop flag (set it from the process's SIGINT/SIGTERM handler).
    pub stop: Option<Arc<AtomicBool>>,
    /// Least time between two warnings about bad classifier output.
    pub warn_interval: Duration,
    /// `affectrl_face.Classifier(detector=...)`: the face detector (config
    /// `affect.detector`; see [`LiveOptions::for_config`]).
    pub detector: FaceDetector,
    /// `affectrl_face.Classifier(detect_width=...)` (the Haar detector's).
    pub detect_width: u32,
    /// `affectrl_face.Classifier(num_threads=...)` (LiteRT threads).
    pub num_threads: u32,
    /// Save every classified frame with its face box and reading drawn on it
    /// (`affectrl_face.annotate`) into this folder, as `frame-NNNNNN.jpg` (frame
    /// number); built-in classifier only. A frame that cannot be written ends the
    /// source with [`LiveEnd::Failed`] naming the file.
    pub annotate: Option<PathBuf>,
    /// Send every classified frame, annotated and JPEG-encoded, here (a study's live
    /// preview); a user classifier's frames are drawn without a face box.
    pub preview: Option<PreviewSink>,
}

impl Default for LiveOptions {
    fn default() -> LiveOptions {
        LiveOptions {
            frames: None,
            image_fps: 1.0,
            realtime: false,
            max_frames: None,
            venv: None,
            python_path: Vec::new(),
            stream_capacity: 256,
            stop: None,
            warn_interval: Duration::from_secs(5),
            detector: FaceDetector::default(),
            detect_width: 320,
            num_threads: 1,
            annotate: None,
            preview: None,
        }
    }
}

impl LiveOptions {
    /// The defaults with what the experiment config says about the classifier
    /// (`affect.detector`).
    pub fn for_config(config: &Config) -> LiveOptions {
        LiveOptions {
            detector: config.affect.detector,
            ..LiveOptions::default()
        }
    }
}

/// Per-frame timing, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameTiming {
    /// `FrameSource.read()` (decoding the frame).
    pub read_ms: f32,
    /// Face detection (built-in classifier's `detect_ms`; 0 for user classifiers).
    pub detect_ms: f32,
    /// Expression model (built-in `classify_ms`), or the whole user function call.
    pub classify_ms: f32,
    /// Read plus everything from having the frame to the sample being published
    /// (detection, classification, checking), without any `realtime` pacing wait.
    pub total_ms: f32,
}

/// How a sample came about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum SampleStatus {
    /// The classifier's result, checked (with or without a face).
    Classified = 0,
    /// The result broke the contract: counted, published as no face / neutral.
    Invalid = 1,
    /// The classifier raised: counted, published as no face / neutral.
    Exception = 2,
}

impl SampleStatus {
    fn from_u8(v: u8) -> SampleStatus {
        match v {
            1 => SampleStatus::Invalid,
            2 => SampleStatus::Exception,
            _ => SampleStatus::Classified,
        }
    }
}

/// One classified frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveSample {
    pub affect: Affect,
    pub timing: FrameTiming,
    pub status: SampleStatus,
    /// [`monotonic_ns`] when the frame was in hand (read, and paced if `realtime`).
    pub frame_ns: u64,
    /// [`monotonic_ns`] when the sample was published.
    pub ready_ns: u64,
    /// The face box (x, y, width, height) in frame pixels, clamped to 65535; all 0
    /// without a face or from a user classifier (which reports no box).
    pub face_box: [u16; 4],
}

/// Why a live source ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LiveEnd {
    /// End of the video or folder, or `max_frames` reached.
    Finished,
    /// A stop was requested (flag or [`LiveSource::stop`]).
    Stopped,
    /// The frame source failed (e.g. a camera stopped delivering): the message names it.
    Failed(String),
}

/// What a live source did so far.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LiveStats {
    /// Frames read and classified (= samples published).
    pub frames: u64,
    /// Samples with a face.
    pub faces: u64,
    /// Classified samples without a face.
    pub no_face: u64,
    /// Results that broke the contract (published as no face / neutral).
    pub invalid: u64,
    /// Classifier exceptions (published as no face / neutral).
    pub exceptions: u64,
    /// Samples not queued for `next_sample()` because the stream was full.
    pub stream_dropped: u64,
    /// `images:DIR`: files that did not decode and were skipped.
    pub skipped_images: u64,
    /// The last problem reported about a classifier result.
    pub last_problem: Option<String>,
    /// Set once the frame loop has ended.
    pub end: Option<LiveEnd>,
}

/// What a read of the stream gave.
#[derive(Debug, Clone, PartialEq)]
pub enum LiveEvent {
    Sample(LiveSample),
    /// Nothing within the timeout.
    Timeout,
    /// The source ended and every sample was read.
    End(LiveEnd),
}

/// Facts about the embedded interpreter and the start of a source.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PythonInfo {
    /// `sys.version`.
    pub version: String,
    /// The libpython file loaded (from `dladdr`).
    pub libpython: String,
    /// `sys.prefix` (the venv).
    pub prefix: String,
    pub venv: PathBuf,
    /// `sys.path` after set-up.
    pub sys_path: Vec<String>,
    /// Time to initialise the interpreter (`Py_InitializeFromConfig`, site included).
    pub interpreter_ms: f64,
    /// Warnings from the set-up (e.g. a libpython loaded from another directory than
    /// the one built against).
    pub warnings: Vec<String>,
}

/// Timing of one source's start.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StartTiming {
    /// Interpreter start (0 if it was already running).
    pub interpreter_ms: f64,
    /// `import affectrl_face` (cv2, numpy) or the user's module.
    pub import_ms: f64,
    /// `affectrl_face.Classifier()` (LiteRT and the model; 0 for user classifiers).
    pub classifier_ms: f64,
    /// Opening the frame source.
    pub open_ms: f64,
}

/// State shared by the frame loop and the `LiveSource`.
pub(crate) struct LiveState {
    pub latest: LatestCell,
    pub stop: AtomicBool,
    pub frames: AtomicU64,
    pub faces: AtomicU64,
    pub no_face: AtomicU64,
    pub invalid: AtomicU64,
    pub exceptions: AtomicU64,
    pub stream_dropped: AtomicU64,
    pub skipped_images: AtomicU64,
    /// Written only when a problem occurs and at the end; read by `stats()`.
    pub last_problem: Mutex<Option<String>>,
    pub end: Mutex<Option<LiveEnd>>,
}

impl LiveState {
    #[cfg_attr(not(feature = "python"), allow(dead_code))]
    pub(crate) fn new() -> LiveState {
        LiveState {
            latest: LatestCell::new(),
            stop: AtomicBool::new(false),
            frames: AtomicU64::new(0),
            faces: AtomicU64::new(0),
            no_face: AtomicU64::new(0),
            invalid: AtomicU64::new(0),
            exceptions: AtomicU64::new(0),
            stream_dropped: AtomicU64::new(0),
            skipped_images: AtomicU64::new(0),
            last_problem: Mutex::new(None),
            end: Mutex::new(None),
        }
    }
}

/// CLOCK_MONOTONIC in nanoseconds: the clock of camera timestamps and of
/// `LiveSample::frame_ns` / `ready_ns`, the same in every process of the machine.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given; CLOCK_MONOTONIC exists
    // on every Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A running live source; see the module docs.
pub struct LiveSource {
    spec: SourceSpec,
    description: String,
    shared: Arc<LiveState>,
    stream: mpsc::Receiver<LiveSample>,
    done: mpsc::Receiver<()>,
    finished: bool,
    last_generation: u64,
    python: PythonInfo,
    timing: StartTiming,
}

impl std::fmt::Debug for LiveSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveSource")
            .field("description", &self.description)
            .finish_non_exhaustive()
    }
}

impl LiveSource {
    /// Start a live source: find the venv, start the interpreter (once per process),
    /// import the classifier, open the frames, and start the frame loop. Returns once the
    /// loop runs, or with one clear error line (see [`LiveError`]).
    pub fn start(spec: &SourceSpec, options: &LiveOptions) -> Result<LiveSource, LiveError> {
        let frames = frames_of(spec, options)?;
        #[cfg(feature = "python")]
        {
            worker::start(spec, frames, options)
        }
        #[cfg(not(feature = "python"))]
        {
            let _ = frames;
            Err(LiveError::NoPython {
                what: format!("affect source '{spec}'"),
            })
        }
    }

    /// E.g. "video:clip.mp4 → affectrl_face.Classifier".
    pub fn description(&self) -> &str {
        &self.description
    }

    pub fn spec(&self) -> &SourceSpec {
        &self.spec
    }

    pub fn python(&self) -> &PythonInfo {
        &self.python
    }

    pub fn start_timing(&self) -> StartTiming {
        self.timing
    }

    /// The newest sample, whether or not `observe()` has returned it already.
    pub fn latest(&self) -> Option<LiveSample> {
        self.shared.latest.load().map(|(_, s)| s)
    }

    /// The next sample of the stream, in frame order (see the module docs).
    pub fn next_sample(&mut self, timeout: Duration) -> LiveEvent {
        match self.stream.recv_timeout(timeout) {
            Ok(s) => LiveEvent::Sample(s),
            Err(mpsc::RecvTimeoutError::Timeout) => LiveEvent::Timeout,
            Err(mpsc::RecvTimeoutError::Disconnected) => LiveEvent::End(
                self.stats()
                    .end
                    .unwrap_or_else(|| LiveEnd::Failed("the frame loop vanished".into())),
            ),
        }
    }

    pub fn stats(&self) -> LiveStats {
        let s = &self.shared;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LiveStats {
            frames: get(&s.frames),
            faces: get(&s.faces),
            no_face: get(&s.no_face),
            invalid: get(&s.invalid),
            exceptions: get(&s.exceptions),
            stream_dropped: get(&s.stream_dropped),
            skipped_images: get(&s.skipped_images),
            last_problem: s.last_problem.lock().map(|p| p.clone()).unwrap_or(None),
            end: s.end.lock().map(|e| e.clone()).unwrap_or(None),
        }
    }

    /// True once the frame loop has ended (samples may still wait in the stream).
    pub fn has_ended(&mut self) -> bool {
        self.poll_done();
        self.finished
    }

    fn poll_done(&mut self) {
        if !self.finished && !matches!(self.done.try_recv(), Err(mpsc::TryRecvError::Empty)) {
            self.finished = true;
        }
    }

    /// Ask the frame loop to stop and wait up to `timeout` for it to return from Python.
    ///
    /// After a [`LiveError::StopTimeout`] the Python thread is left in its call (the
    /// process should exit); dropping a `LiveSource` waits up to 2 s the same way.
    pub fn stop(mut self, timeout: Duration) -> Result<LiveStats, LiveError> {
        let result = self.stop_wait(timeout);
        // Do not wait a second time when dropped.
        self.finished = true;
        result.map(|()| self.stats())
    }

    fn stop_wait(&mut self, timeout: Duration) -> Result<(), LiveError> {
        self.shared.stop.store(true, Ordering::Relaxed);
        if self.finished {
            return Ok(());
        }
        match self.done.recv_timeout(timeout) {
            Ok(()) | Err(mpsc::RecvTimeoutError::Disconnected) => {
                self.finished = true;
                Ok(())
            }
            Err(mpsc::RecvTimeoutError::Timeout) => Err(LiveError::StopTimeout {
                spec: self.spec.to_string(),
                waited_ms: timeout.as_millis() as u64,
            }),
        }
    }

    /// Wait (up to `timeout`) for the source to end by itself (end of a video/folder or
    /// `max_frames`), without stopping it. True if it ended.
    pub fn wait_end(&mut self, timeout: Duration) -> bool {
        if !self.finished && self.done.recv_timeout(timeout).is_ok() {
            self.finished = true;
        }
        self.poll_done();
        self.finished
    }
}

impl Drop for LiveSource {
    fn drop(&mut self) {
        if let Err(e) = self.stop_wait(Duration::from_secs(2)) {
            tracing::warn!(target: "affect_proc::live", "{e}; left running");
        }
    }
}

impl AffectSource for LiveSource {
    fn kind(&self) -> SourceKind {
        self.spec.kind()
    }

    /// The newest sample finished since the previous call, or None (see module docs).
    fn observe(&mut self, view: &View) -> Option<Affect> {
        if self.shared.latest.generation() <= self.last_generation {
            return None;
        }
        let (generation, sample) = self.shared.latest.load()?;
        self.last_generation = generation;
        let mut a = sample.affect;
        a.agent = view.agent;
        Some(a)
    }
}

/// Start the interpreter if needed, import `affectrl_face` and build its
/// `Classifier`, without opening frames: one clear error line if live sources cannot work
/// here (no venv, missing packages, a build without Python). Fails with
/// [`LiveError::Busy`] while a live source runs.
pub fn check_python(options: &LiveOptions) -> Result<(PythonInfo, StartTiming), LiveError> {
    #[cfg(feature = "python")]
    {
        worker::check_python(options)
    }
    #[cfg(not(feature = "python"))]
    {
        let _ = options;
        Err(LiveError::NoPython {
            what: "live affect sources".into(),
        })
    }
}

/// What [`classify_files`] read.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassifiedFiles {
    /// Per file, in order: (a face was found, intensities in `Expression` order; all 0
    /// without a face).
    pub readings: Vec<(bool, [f32; affectrl_shared::messages::Expression::COUNT])>,
    /// Seconds Python spent reading and classifying the files (construction of the
    /// classifier excluded).
    pub seconds: f64,
}

/// Classify image files once each with the built-in `affectrl_face.Classifier`
/// (`options.detector`, `options.detect_width`, `options.num_threads`), in one call into the embedded
/// Python: the face set of the `faces:DIR` source. `what` names the set in errors. A
/// file that does not decode is one error naming it; [`LiveError::Busy`] while a live
/// source runs in this process.
pub fn classify_files(
    what: &str,
    paths: &[PathBuf],
    options: &LiveOptions,
) -> Result<ClassifiedFiles, LiveError> {
    #[cfg(feature = "python")]
    {
        worker::classify_files(what, paths, options)
    }
    #[cfg(not(feature = "python"))]
    {
        let _ = (paths, options);
        Err(LiveError::NoPython {
            what: what.to_string(),
        })
    }
}

/// The frames a live spec reads, checking `options.frames`.
fn frames_of(spec: &SourceSpec, options: &LiveOptions) -> Result<FrameSpec, LiveError> {
    let err = |message: String| LiveError::Options {
        spec: spec.to_string(),
        message,
    };
    if !spec.is_live() {
        return Err(LiveError::NotLive {
            spec: spec.to_string(),
        });
    }
    if !(options.image_fps.is_finite() && options.image_fps > 0.0) {
        return Err(err(format!(
            "image fps {} must be a positive number",
            options.image_fps
        )));
    }
    if options.annotate.is_some() && matches!(spec, SourceSpec::Python(_)) {
        return Err(err(
            "annotated frames need the built-in classifier (a user classifier reports no face box)"
                .into(),
        ));
    }
    match (spec.frames(), &options.frames) {
        (Some(f), None) => Ok(f),
        (Some(_), Some(extra)) => Err(err(format!(
            "a separate frame source ({extra}) is only for python:MODULE:FUNCTION sources"
        ))),
        (None, f) => Ok(f.clone().unwrap_or(FrameSpec::Camera(0))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_come_from_the_spec_or_the_option() {
        let o = LiveOptions::default();
        let v = SourceSpec::parse("video:a.mp4").unwrap();
        assert_eq!(frames_of(&v, &o).unwrap(), FrameSpec::Video("a.mp4".into()));
        let p = SourceSpec::parse("python:m:f").unwrap();
        assert_eq!(frames_of(&p, &o).unwrap(), FrameSpec::Camera(0));
        let with = LiveOptions {
            frames: Some(FrameSpec::Images("d".into())),
            ..LiveOptions::default()
        };
        assert_eq!(frames_of(&p, &with).unwrap(), FrameSpec::Images("d".into()));
        let e = frames_of(&v, &with).unwrap_err().to_string();
        assert!(e.contains("only for python:MODULE:FUNCTION"), "{e}");
        let e = frames_of(&SourceSpec::Oracle, &o).unwrap_err().to_string();
        assert!(e.contains("'oracle' is not a live source"), "{e}");
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_ns();
        std::thread::sleep(Duration::from_millis(2));
        assert!(monotonic_ns() >= a + 2_000_000);
    }

    #[cfg(not(feature = "python"))]
    #[test]
    fn without_python_a_live_source_is_one_clear_line() {
        let e = LiveSource::start(&SourceSpec::Camera(0), &LiveOptions::default())
            .unwrap_err()
            .to_string();
        assert_eq!(e, format!("affect source 'camera:0': {NO_PYTHON}"));
        assert!(!e.contains('\n'));
    }
}
