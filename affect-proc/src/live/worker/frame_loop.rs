//! The frame loop of a live source on the Python thread: read a frame, pace it (files
//! played in real time), classify it, publish the sample, and offer the frame to the
//! preview and the annotation directory, until the frames end or a stop is asked for.

use super::convert::{builtin_result, mapping_values, Outcome};
use super::imports::describe;
use crate::live::check::{self, shorten, RateLimit};
use crate::live::{
    monotonic_ns, FrameTiming, LiveEnd, LiveOptions, LiveSample, LiveState, PreviewFrame,
    PreviewSink, SampleStatus, StartTiming,
};
use affectrl_shared::messages::{Affect, Expression, SourceKind, ALL_AGENTS};
use affectrl_shared::source_spec::{FrameSpec, SourceSpec};
use pyo3::intern;
use pyo3::prelude::*;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// How frames are classified.
pub(super) enum Classify<'py> {
    Builtin(Bound<'py, PyAny>),
    User(Bound<'py, PyAny>),
}

/// A live source set up: what the frame loop runs with.
pub(super) struct Setup<'py> {
    /// The opened `affectrl_face.FrameSource`.
    pub(super) frames: Bound<'py, PyAny>,
    pub(super) classify: Classify<'py>,
    /// "frames → classifier", for the source's description.
    pub(super) description: String,
    /// The classifier, for warnings.
    pub(super) who: String,
    pub(super) timing: StartTiming,
}

pub(super) struct FrameLoop<'py, 'a> {
    py: Python<'py>,
    options: &'a LiveOptions,
    shared: &'a LiveState,
    s: Setup<'py>,
    stream: mpsc::SyncSender<LiveSample>,
    kind: SourceKind,
    frames_spec: String,
    images: bool,
    paced: bool,
    limit: RateLimit,
    seq: u64,
    pace_origin: Option<(Instant, f64)>,
}

impl<'py, 'a> FrameLoop<'py, 'a> {
    pub(super) fn new(
        py: Python<'py>,
        spec: &SourceSpec,
        frames: &FrameSpec,
        options: &'a LiveOptions,
        shared: &'a LiveState,
        s: Setup<'py>,
        stream: mpsc::SyncSender<LiveSample>,
    ) -> FrameLoop<'py, 'a> {
        FrameLoop {
            py,
            options,
            shared,
            s,
            stream,
            kind: spec.kind(),
            frames_spec: frames.to_string(),
            images: matches!(frames, FrameSpec::Images(_)),
            paced: options.realtime && !matches!(frames, FrameSpec::Camera(_)),
            limit: RateLimit::new(options.warn_interval),
            seq: 0,
            pace_origin: None,
        }
    }

    fn stop_requested(&self) -> bool {
        self.shared.stop.load(Ordering::Relaxed)
            || self
                .options
                .stop
                .as_ref()
                .is_some_and(|f| f.load(Ordering::Relaxed))
    }

    /// Run to the end, and record why before the stream closes (so a reader that sees
    /// it closed finds the reason).
    pub(super) fn run(mut self) {
        let end = self.frames();
        let _ = self.s.frames.call_method0(intern!(self.py, "close"));
        *self.shared.end.lock().unwrap_or_else(|p| p.into_inner()) = Some(end);
    }

    fn frames(&mut self) -> LiveEnd {
        let py = self.py;
        loop {
            if self.stop_requested() {
                return LiveEnd::Stopped;
            }
            if self.options.max_frames.is_some_and(|m| self.seq >= m) {
                return LiveEnd::Finished;
            }
            let read_start = monotonic_ns();
            let item = match self.s.frames.call_method0(intern!(py, "read")) {
                Ok(item) => item,
                Err(e) => return LiveEnd::Failed(self.read_error(&e)),
            };
            let read_ms = (monotonic_ns() - read_start) as f32 / 1e6;
            if self.images {
                if let Ok(n) = self
                    .s
                    .frames
                    .getattr(intern!(py, "skipped"))
                    .and_then(|n| n.extract::<u64>())
                {
                    self.shared.skipped_images.store(n, Ordering::Relaxed);
                }
            }
            if item.is_none() {
                return LiveEnd::Finished;
            }
            let Ok((frame_number, timestamp_s, frame)) =
                item.extract::<(u64, f64, Bound<'py, PyAny>)>()
            else {
                return LiveEnd::Failed(format!(
                    "{}: FrameSource.read() returned {}, not (frame_number, timestamp_s, frame)",
                    self.frames_spec,
                    shorten(&item.to_string(), 80)
                ));
            };
            if self.paced && !self.pace(timestamp_s) {
                return LiveEnd::Stopped;
            }
            let frame_ns = monotonic_ns();
            let (outcome, result) = self.classify(&frame);
            let sample = self.publish(frame_number, timestamp_s, read_ms, frame_ns, outcome);
            if let Some(sink) = self
                .options
                .preview
                .as_ref()
                .filter(|s| s.pace().due(frame_ns))
            {
                self.preview(sink, &frame, result.as_ref(), &sample);
            }
            // After publishing: drawing and writing the frame is not part of its latency.
            if let (Some(dir), Some(r)) = (&self.options.annotate, result) {
                if let Err(why) = self.annotate(dir, frame_number, &frame, &r) {
                    return LiveEnd::Failed(why);
                }
            }
        }
    }

    /// Offer `frame`, scaled, with the result `r` drawn on it, as JPEG to the preview
    /// (`affectrl_face.annotate.preview_jpeg`). A failure is warned about (rate-limited)
    /// and the frame goes without a preview.
    fn preview(
        &self,
        sink: &PreviewSink,
        frame: &Bound<'py, PyAny>,
        r: Option<&Bound<'py, PyAny>>,
        sample: &LiveSample,
    ) {
        let py = self.py;
        let t = Instant::now();
        let encoded = py.import("affectrl_face.annotate").and_then(|m| {
            let result = match r {
                Some(r) => r.clone(),
                None => pyo3::types::PyDict::new(py).into_any(),
            };
            m.call_method1(
                intern!(py, "preview_jpeg"),
                (frame, result, sink.width, sink.quality),
            )?
            .extract::<(Vec<u8>, u16, u16, (u16, u16, u16, u16))>()
        });
        match encoded {
            Ok((jpeg, width, height, (x, y, w, h))) => sink.offer(PreviewFrame {
                frame: sample.affect.step,
                frame_ns: sample.frame_ns,
                affect: sample.affect,
                face_box: [x, y, w, h],
                width,
                height,
                jpeg,
                encode_ms: t.elapsed().as_secs_f32() * 1e3,
            }),
            Err(e) => {
                static WARNED: std::sync::atomic::AtomicBool =
                    std::sync::atomic::AtomicBool::new(false);
                if !WARNED.swap(true, Ordering::Relaxed) {
                    tracing::warn!(
                        target: "affect_proc::live",
                        "{}: frame {}: encoding the preview failed (later failures not shown): {}",
                        self.frames_spec,
                        sample.affect.step,
                        describe(py, &e)
                    );
                }
            }
        }
    }

    /// Save `frame` with the classifier's result `r` drawn on it into `dir`.
    fn annotate(
        &self,
        dir: &Path,
        frame_number: u64,
        frame: &Bound<'py, PyAny>,
        r: &Bound<'py, PyAny>,
    ) -> Result<(), String> {
        let py = self.py;
        let path = dir.join(format!("frame-{frame_number:06}.jpg"));
        py.import("affectrl_face.annotate")
            .and_then(|m| {
                m.call_method1(
                    intern!(py, "save"),
                    (frame, r, path.to_string_lossy().as_ref()),
                )
            })
            .map(|_| ())
            .map_err(|e| {
                format!(
                    "{}: saving the annotated frame {}: {}",
                    self.frames_spec,
                    path.display(),
                    describe(py, &e)
                )
            })
    }

    fn read_error(&self, e: &PyErr) -> String {
        let py = self.py;
        let is_source_error = py
            .import("affectrl_face")
            .and_then(|m| m.getattr("SourceError"))
            .ok()
            .and_then(|cls| e.value(py).is_instance(&cls).ok())
            .unwrap_or(false);
        if is_source_error {
            e.value(py).to_string()
        } else {
            format!(
                "{}: reading a frame failed: {}",
                self.frames_spec,
                describe(py, e)
            )
        }
    }

    /// Wait until the frame's time relative to the first frame, in slices that watch
    /// the stop flags, without holding the GIL. False if stopped.
    fn pace(&mut self, timestamp_s: f64) -> bool {
        let now = Instant::now();
        let (origin, t0) = *self.pace_origin.get_or_insert((now, timestamp_s));
        let offset = (timestamp_s - t0).max(0.0);
        let due = origin + Duration::from_secs_f64(offset.min(1e6));
        let options = self.options;
        let shared = self.shared;
        self.py.detach(|| loop {
            if shared.stop.load(Ordering::Relaxed)
                || options
                    .stop
                    .as_ref()
                    .is_some_and(|f| f.load(Ordering::Relaxed))
            {
                return false;
            }
            let now = Instant::now();
            if now >= due {
                return true;
            }
            std::thread::sleep((due - now).min(Duration::from_millis(50)));
        })
    }

    /// The outcome, and the built-in classifier's result dict (for annotating).
    fn classify(&self, frame: &Bound<'py, PyAny>) -> (Outcome, Option<Bound<'py, PyAny>>) {
        let py = self.py;
        let outcome = match &self.s.classify {
            Classify::Builtin(clf) => {
                let t = Instant::now();
                return match clf.call_method1(intern!(py, "classify"), (frame,)) {
                    Ok(r) => (builtin_result(py, &r), Some(r)),
                    Err(e) => (
                        Outcome::Exception(describe(py, &e), t.elapsed().as_secs_f32() * 1e3),
                        None,
                    ),
                };
            }
            Classify::User(f) => {
                // The contract: the frame is read-only for the user's function.
                let _ = frame
                    .getattr(intern!(py, "flags"))
                    .and_then(|flags| flags.setattr(intern!(py, "writeable"), false));
                let t = Instant::now();
                let r = f.call1((frame,));
                let ms = t.elapsed().as_secs_f32() * 1e3;
                match r {
                    Err(e) => Outcome::Exception(describe(py, &e), ms),
                    Ok(r) => match mapping_values(py, &r).and_then(|v| check::intensities(&v)) {
                        Ok(intensities) => Outcome::Classified {
                            face: intensities.iter().any(|&x| x > 0.0),
                            intensities,
                            detect_ms: 0.0,
                            classify_ms: ms,
                            face_box: [0; 4],
                        },
                        Err(problem) => Outcome::Invalid(problem, ms),
                    },
                }
            }
        };
        (outcome, None)
    }

    fn publish(
        &mut self,
        frame_number: u64,
        timestamp_s: f64,
        read_ms: f32,
        frame_ns: u64,
        outcome: Outcome,
    ) -> LiveSample {
        self.seq += 1;
        let mut affect = Affect {
            seq: self.seq,
            agent: ALL_AGENTS,
            trial: 0,
            step: frame_number,
            timestamp_ns: if timestamp_s.is_finite() && timestamp_s > 0.0 {
                (timestamp_s * 1e9).round().min(u64::MAX as f64) as u64
            } else {
                0
            },
            intensities: [0.0; Expression::COUNT],
            face: 0,
            source: self.kind as u8,
            _pad: [0; 2],
        };
        let mut sample_box = [0u16; 4];
        let (status, detect_ms, classify_ms) = match outcome {
            Outcome::Classified {
                face,
                intensities,
                detect_ms,
                classify_ms,
                face_box,
            } => {
                if face {
                    affect.face = 1;
                    affect.intensities = intensities;
                    sample_box = face_box;
                    self.shared.faces.fetch_add(1, Ordering::Relaxed);
                } else {
                    self.shared.no_face.fetch_add(1, Ordering::Relaxed);
                }
                (SampleStatus::Classified, detect_ms, classify_ms)
            }
            Outcome::Invalid(problem, ms) => {
                self.shared.invalid.fetch_add(1, Ordering::Relaxed);
                self.warn(frame_number, &format!("invalid result: {problem}"));
                (SampleStatus::Invalid, 0.0, ms)
            }
            Outcome::Exception(problem, ms) => {
                self.shared.exceptions.fetch_add(1, Ordering::Relaxed);
                self.warn(frame_number, &format!("raised {problem}"));
                (SampleStatus::Exception, 0.0, ms)
            }
        };
        let ready_ns = monotonic_ns();
        let sample = LiveSample {
            affect,
            timing: FrameTiming {
                read_ms,
                detect_ms,
                classify_ms,
                total_ms: read_ms + (ready_ns - frame_ns) as f32 / 1e6,
            },
            status,
            frame_ns,
            ready_ns,
            face_box: sample_box,
        };
        self.shared.latest.store(&sample);
        self.shared.frames.fetch_add(1, Ordering::Relaxed);
        if let Err(mpsc::TrySendError::Full(_)) = self.stream.try_send(sample) {
            self.shared.stream_dropped.fetch_add(1, Ordering::Relaxed);
        }
        sample
    }

    fn warn(&mut self, frame_number: u64, problem: &str) {
        let message = format!(
            "{} on {}: frame {frame_number}: {problem}; counted as a no-face (neutral) sample",
            self.s.who, self.frames_spec
        );
        if let Some(held) = self.limit.allow(Instant::now()) {
            if held > 0 {
                tracing::warn!(target: "affect_proc::live", "{message} ({held} similar warnings held back)");
            } else {
                tracing::warn!(target: "affect_proc::live", "{message}");
            }
        }
        *self
            .shared
            .last_problem
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = Some(message);
    }
}
