//! A single-writer, many-reader "newest value" cell without locks (a seqlock over
//! atomic words): the frame thread stores each classified sample, the agent's step
//! reads the newest one, neither ever blocks the other, nothing allocates.
// Without the `python` feature nothing stores into the cell (only its tests do).
#![cfg_attr(not(feature = "python"), allow(dead_code))]

use super::{FrameTiming, LiveSample, SampleStatus};
use affectrl_shared::messages::{Affect, Expression};
use std::sync::atomic::{fence, AtomicU64, Ordering};

const WORDS: usize = 13;

pub(crate) struct LatestCell {
    /// 2 × number of stores completed; odd while a store is in progress.
    version: AtomicU64,
    words: [AtomicU64; WORDS],
}

fn pack2(a: f32, b: f32) -> u64 {
    u64::from(a.to_bits()) | (u64::from(b.to_bits()) << 32)
}

fn unpack2(w: u64) -> (f32, f32) {
    (f32::from_bits(w as u32), f32::from_bits((w >> 32) as u32))
}

fn encode(s: &LiveSample) -> [u64; WORDS] {
    let a = &s.affect;
    let i = &a.intensities;
    [
        a.seq,
        u64::from(a.agent) | (u64::from(a.trial) << 32),
        a.step,
        a.timestamp_ns,
        pack2(i[0], i[1]),
        pack2(i[2], i[3]),
        pack2(i[4], i[5]),
        u64::from(i[6].to_bits())
            | (u64::from(a.face) << 32)
            | (u64::from(a.source) << 40)
            | ((s.status as u64) << 48),
        pack2(s.timing.read_ms, s.timing.detect_ms),
        pack2(s.timing.classify_ms, s.timing.total_ms),
        s.frame_ns,
        s.ready_ns,
        s.face_box
            .iter()
            .enumerate()
            .fold(0u64, |w, (k, &v)| w | (u64::from(v) << (16 * k))),
    ]
}

fn decode(w: [u64; WORDS]) -> LiveSample {
    let (i0, i1) = unpack2(w[4]);
    let (i2, i3) = unpack2(w[5]);
    let (i4, i5) = unpack2(w[6]);
    let i6 = f32::from_bits(w[7] as u32);
    let intensities: [f32; Expression::COUNT] = [i0, i1, i2, i3, i4, i5, i6];
    let (read_ms, detect_ms) = unpack2(w[8]);
    let (classify_ms, total_ms) = unpack2(w[9]);
    LiveSample {
        affect: Affect {
            seq: w[0],
            agent: w[1] as u32,
            trial: (w[1] >> 32) as u32,
            step: w[2],
            timestamp_ns: w[3],
            intensities,
            face: (w[7] >> 32) as u8,
            source: (w[7] >> 40) as u8,
            _pad: [0; 2],
        },
        timing: FrameTiming {
            read_ms,
            detect_ms,
            classify_ms,
            total_ms,
        },
        status: SampleStatus::from_u8((w[7] >> 48) as u8),
        frame_ns: w[10],
        ready_ns: w[11],
        face_box: std::array::from_fn(|k| (w[12] >> (16 * k)) as u16),
    }
}

impl LatestCell {
    pub(crate) fn new() -> LatestCell {
        LatestCell {
            version: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }

    /// Store a new value. Only one thread may call this.
    pub(crate) fn store(&self, s: &LiveSample) {
        let v = self.version.load(Ordering::Relaxed);
        self.version.store(v + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        for (w, x) in self.words.iter().zip(encode(s)) {
            w.store(x, Ordering::Relaxed);
        }
        self.version.store(v + 2, Ordering::Release);
    }

    /// The newest value and its generation (1 for the first store, then 2, ...), or
    /// None before the first store.
    pub(crate) fn load(&self) -> Option<(u64, LiveSample)> {
        loop {
            let v1 = self.version.load(Ordering::Acquire);
            if v1 == 0 {
                return None;
            }
            if v1 & 1 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let words: [u64; WORDS] =
                std::array::from_fn(|i| self.words[i].load(Ordering::Relaxed));
            fence(Ordering::Acquire);
            if self.version.load(Ordering::Relaxed) == v1 {
                return Some((v1 / 2, decode(words)));
            }
        }
    }

    /// Generation of the newest value (0 before the first store).
    pub(crate) fn generation(&self) -> u64 {
        self.version.load(Ordering::Acquire) / 2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::messages::{SourceKind, ALL_AGENTS};
    use std::sync::Arc;

    fn sample(n: u64) -> LiveSample {
        let x = n as f32 / 1e6;
        LiveSample {
            affect: Affect {
                seq: n,
                agent: ALL_AGENTS,
                trial: 0,
                step: n * 3,
                timestamp_ns: n * 33_000_000,
                intensities: [x, x, x, x, x, x, x],
                face: (n % 2) as u8,
                source: SourceKind::Video as u8,
                _pad: [0; 2],
            },
            timing: FrameTiming {
                read_ms: x,
                detect_ms: 2.0 * x,
                classify_ms: 3.0 * x,
                total_ms: 6.0 * x,
            },
            status: if n.is_multiple_of(3) {
                SampleStatus::Invalid
            } else {
                SampleStatus::Classified
            },
            frame_ns: n + 1,
            ready_ns: n + 2,
            face_box: [n as u16, (n >> 3) as u16, 640, u16::MAX],
        }
    }

    #[test]
    fn round_trips_every_field() {
        let c = LatestCell::new();
        assert!(c.load().is_none());
        assert_eq!(c.generation(), 0);
        for n in [1, 2, 3, 1_000_003] {
            c.store(&sample(n));
            let (_, got) = c.load().unwrap();
            assert_eq!(got, sample(n));
        }
        assert_eq!(c.generation(), 4);
    }

    #[test]
    fn readers_never_see_a_torn_value() {
        let c = Arc::new(LatestCell::new());
        let writer = {
            let c = Arc::clone(&c);
            std::thread::spawn(move || {
                for n in 1..=200_000 {
                    c.store(&sample(n));
                }
            })
        };
        let mut last = 0;
        let mut reads = 0;
        while !writer.is_finished() || reads == 0 {
            if let Some((generation, s)) = c.load() {
                assert_eq!(s, sample(s.affect.seq), "torn read");
                assert_eq!(generation, s.affect.seq);
                assert!(generation >= last);
                last = generation;
                reads += 1;
            }
        }
        writer.join().unwrap();
        assert_eq!(c.load().unwrap().1, sample(200_000));
    }
}
