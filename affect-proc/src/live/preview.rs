//! The live preview of a study: each classified frame, scaled down, annotated (face
//! box, dominant expression, a bar per expression) and JPEG-encoded by OpenCV in the
//! frame loop, handed to the affect process's preview thread, which publishes it on the
//! session's `preview` service ([`crate::publish`]). A preview that cannot be handed
//! over at once (the publisher is busy) is dropped: the frame loop never waits for it.
//! A frame is drawn and encoded only when a preview is due ([`PreviewPace::due`]): the
//! gateway asks for fewer while nobody is shown each one (the robot explores).

use affectrl_shared::messages::Affect;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::Arc;

/// One annotated frame.
#[derive(Debug, Clone)]
pub struct PreviewFrame {
    pub frame: u64,
    /// When the frame was in hand (CLOCK_MONOTONIC ns).
    pub frame_ns: u64,
    pub affect: Affect,
    /// The face box in the encoded image's pixels.
    pub face_box: [u16; 4],
    pub width: u16,
    pub height: u16,
    pub jpeg: Vec<u8>,
    /// How long the drawing and encoding took.
    pub encode_ms: f32,
}

/// Where the frame loop sends previews.
#[derive(Debug, Clone)]
pub struct PreviewSink {
    tx: mpsc::SyncSender<PreviewFrame>,
    /// Width of the preview image (the frame is never enlarged).
    pub width: u32,
    pub quality: u32,
    dropped: Arc<AtomicU64>,
    pace: PreviewPace,
}

/// The least time between two previews, set by the preview thread from the gateway's
/// newest `PreviewPaceMsg` and read by the frame loop (0: every frame).
#[derive(Debug, Clone, Default)]
pub struct PreviewPace {
    every_ns: Arc<AtomicU64>,
    /// When the last preview was due (CLOCK_MONOTONIC ns; 0 before the first).
    last_ns: Arc<AtomicU64>,
    skipped: Arc<AtomicU64>,
}

impl PreviewPace {
    /// Ask for at most one preview per `every` from now on (zero: every frame).
    pub fn set_every(&self, every: std::time::Duration) {
        let ns = u64::try_from(every.as_nanos()).unwrap_or(u64::MAX);
        self.every_ns.store(ns, Ordering::Relaxed);
    }

    /// The least time between two previews asked for now.
    pub fn every(&self) -> std::time::Duration {
        std::time::Duration::from_nanos(self.every_ns.load(Ordering::Relaxed))
    }

    /// Whether the frame in hand at `now_ns` gets a preview; if so it counts as the
    /// last one. Frames that do not are counted as skipped.
    pub fn due(&self, now_ns: u64) -> bool {
        let every = self.every_ns.load(Ordering::Relaxed);
        let last = self.last_ns.load(Ordering::Relaxed);
        if every == 0 || last == 0 || now_ns.saturating_sub(last) >= every {
            self.last_ns.store(now_ns.max(1), Ordering::Relaxed);
            true
        } else {
            self.skipped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Frames that went without a preview because none was due.
    pub fn skipped(&self) -> u64 {
        self.skipped.load(Ordering::Relaxed)
    }
}

impl PreviewSink {
    /// A sink and the receiving end of its previews.
    pub fn channel(width: u32, quality: u32) -> (PreviewSink, mpsc::Receiver<PreviewFrame>) {
        let (tx, rx) = mpsc::sync_channel(2);
        (
            PreviewSink {
                tx,
                width: width.max(16),
                quality: quality.clamp(10, 95),
                dropped: Arc::new(AtomicU64::new(0)),
                pace: PreviewPace::default(),
            },
            rx,
        )
    }

    /// Hand a preview over without waiting (dropped and counted if the receiver lags).
    pub fn offer(&self, frame: PreviewFrame) {
        if self.tx.try_send(frame).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// How often a preview is due (shared with the preview thread).
    pub fn pace(&self) -> &PreviewPace {
        &self.pace
    }

    /// Previews dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    const MS: u64 = 1_000_000;

    #[test]
    fn every_frame_gets_a_preview_until_a_pace_is_asked_for() {
        let (sink, _rx) = PreviewSink::channel(320, 70);
        let pace = sink.pace();
        // A camera at 30 frames a second, one frame every 33 ms.
        let frames = |from: u64, n: u64| (0..n).map(move |i| from + i * 33 * MS);
        assert!(frames(1_000 * MS, 30).all(|t| pace.due(t)));
        assert_eq!(pace.skipped(), 0);

        pace.set_every(Duration::from_millis(500));
        // 43 ms after the last preview: none yet.
        assert!(!pace.due(2_000 * MS));
        assert_eq!(pace.skipped(), 1);
        let shown = frames(3_000 * MS, 60).filter(|&t| pace.due(t)).count();
        // Two seconds of frames at one preview per 500 ms: 4 (the first at once).
        assert_eq!(shown, 4);
        assert_eq!(pace.skipped(), 1 + 56);

        // Back to every frame: the next frame gets one at once.
        pace.set_every(Duration::ZERO);
        assert!(frames(4_000 * MS, 5).all(|t| pace.due(t)));
        assert_eq!(pace.every(), Duration::ZERO);
    }

    #[test]
    fn the_pace_is_shared_by_the_sinks_clones() {
        let (sink, _rx) = PreviewSink::channel(320, 70);
        let other = sink.clone();
        other.pace().set_every(Duration::from_secs(1));
        assert_eq!(sink.pace().every(), Duration::from_secs(1));
        assert!(sink.pace().due(10 * MS));
        assert!(!other.pace().due(20 * MS));
        assert_eq!(sink.pace().skipped(), 1);
    }
}
