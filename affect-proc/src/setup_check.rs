//! The setup check for the person in the loop (`affectrl affect check`): before a
//! session, read frames from a camera, a video or an image folder through the same
//! embedded classifier a live source uses, show per frame the face box, the
//! intensities and the dominant expression, optionally save each frame with its reading
//! drawn on it (`LiveOptions::annotate`), and end with the frame rate and the
//! per-stage latency. No session is needed.

use crate::faces::{NO_FACE, READ_COLUMNS};
use crate::live::{
    LiveEnd, LiveError, LiveEvent, LiveOptions, LiveSample, LiveSource, StartTiming,
};
use affectrl_shared::messages::Expression;
use affectrl_shared::source_spec::SourceSpec;
use std::fmt::Write as _;
use std::time::{Duration, Instant};

/// p50, p95, p99 and the largest of one stage, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StageStats {
    pub p50: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
}

impl StageStats {
    pub fn of(values: &mut [f32]) -> StageStats {
        if values.is_empty() {
            return StageStats::default();
        }
        values.sort_by(f32::total_cmp);
        let at = |q: f64| f64::from(values[((values.len() - 1) as f64 * q).round() as usize]);
        StageStats {
            p50: at(0.5),
            p95: at(0.95),
            p99: at(0.99),
            max: at(1.0),
        }
    }
}

/// What a check saw.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckSummary {
    pub frames: u64,
    pub faces: u64,
    /// Frames by dominant expression (`Expression` order), then no face.
    pub dominant: [u64; READ_COLUMNS],
    /// From the running source (set-up done) to its end.
    pub wall_s: f64,
    pub read: StageStats,
    pub detect: StageStats,
    pub classify: StageStats,
    /// Read → sample ready.
    pub total: StageStats,
    pub start: StartTiming,
    pub end: LiveEnd,
}

impl CheckSummary {
    pub fn frames_per_s(&self) -> f64 {
        self.frames as f64 / self.wall_s.max(1e-9)
    }
}

/// Run the check of `spec` (a live source) with `live`, calling `each` on every
/// classified frame in order; returns when the video or folder ends, after
/// `live.max_frames`, or when `live.stop` is set.
pub fn run_check(
    spec: &SourceSpec,
    live: &LiveOptions,
    mut each: impl FnMut(&LiveSample),
) -> Result<CheckSummary, LiveError> {
    let mut source = LiveSource::start(spec, live)?;
    let started = Instant::now();
    let start = source.start_timing();
    let (mut read, mut detect, mut classify, mut total) = (vec![], vec![], vec![], vec![]);
    let mut dominant = [0u64; READ_COLUMNS];
    let mut frames = 0u64;
    let end = loop {
        match source.next_sample(Duration::from_millis(200)) {
            LiveEvent::Sample(s) => {
                frames += 1;
                read.push(s.timing.read_ms);
                detect.push(s.timing.detect_ms);
                classify.push(s.timing.classify_ms);
                total.push(s.timing.total_ms);
                dominant[if s.affect.face == 1 {
                    s.affect.dominant() as usize
                } else {
                    NO_FACE
                }] += 1;
                each(&s);
            }
            LiveEvent::Timeout => {}
            LiveEvent::End(end) => break end,
        }
    };
    let wall_s = started.elapsed().as_secs_f64();
    let stats = source.stats();
    Ok(CheckSummary {
        frames,
        faces: stats.faces,
        dominant,
        wall_s,
        read: StageStats::of(&mut read),
        detect: StageStats::of(&mut detect),
        classify: StageStats::of(&mut classify),
        total: StageStats::of(&mut total),
        start,
        end,
    })
}

/// One line for a frame: number, face box, dominant expression, intensities, timing.
pub fn frame_line(s: &LiveSample) -> String {
    let a = &s.affect;
    let mut line = format!("frame {:>5}  ", a.step);
    if a.face == 1 {
        let [x, y, w, h] = s.face_box;
        let d = a.dominant();
        let _ = write!(
            line,
            "face {w}x{h} at ({x},{y})  {:<8} {:.2}  |",
            d.name(),
            a.intensities[d as usize]
        );
        for e in Expression::ALL {
            let _ = write!(line, " {} {:.2}", e.name(), a.intensities[e as usize]);
        }
    } else {
        line.push_str("no face                        |");
    }
    let t = &s.timing;
    let _ = write!(
        line,
        "  | read {:.1} detect {:.1} classify {:.1} total {:.1} ms",
        t.read_ms, t.detect_ms, t.classify_ms, t.total_ms
    );
    line
}

/// The lines printed at the end.
pub fn summary_text(s: &CheckSummary) -> String {
    let mut out = String::new();
    let end = match &s.end {
        LiveEnd::Finished => "end of the frames".to_string(),
        LiveEnd::Stopped => "stopped".to_string(),
        LiveEnd::Failed(why) => format!("failed: {why}"),
    };
    let _ = writeln!(
        out,
        "{} frames in {:.2} s: {:.1} frames/s; face found on {} ({end})",
        s.frames,
        s.wall_s,
        s.frames_per_s(),
        s.faces
    );
    let counts: Vec<String> = (0..READ_COLUMNS)
        .filter(|&c| s.dominant[c] > 0)
        .map(|c| {
            let name = if c == NO_FACE {
                "no face"
            } else {
                Expression::ALL[c].name()
            };
            format!("{name} {}", s.dominant[c])
        })
        .collect();
    let _ = writeln!(out, "dominant: {}", counts.join(", "));
    let _ = writeln!(out, "ms per frame      p50     p95     max");
    for (name, st) in [
        ("read", s.read),
        ("detect", s.detect),
        ("classify", s.classify),
        ("total", s.total),
    ] {
        let _ = writeln!(
            out,
            "{name:<14} {:>7.1} {:>7.1} {:>7.1}",
            st.p50, st.p95, st.max
        );
    }
    let st = &s.start;
    let _ = writeln!(
        out,
        "start: interpreter {:.0} ms, import {:.0} ms, classifier {:.0} ms, open {:.0} ms",
        st.interpreter_ms, st.import_ms, st.classifier_ms, st.open_ms
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_stats_are_order_statistics() {
        let mut v: Vec<f32> = (1..=100).rev().map(|x| x as f32).collect();
        let s = StageStats::of(&mut v);
        assert_eq!((s.p50, s.p95, s.p99, s.max), (51.0, 95.0, 99.0, 100.0));
        assert_eq!(StageStats::of(&mut []), StageStats::default());
    }
}
