//! Replaying a recorded session (`replay:FILE`, format in [`crate::record`]).
//!
//! Two ways to read a recording:
//! - As an [`AffectSource`]: `observe(view)` returns the recorded sample whose `at`
//!   matches the view's (agent, trial, step). A recording made by wrapping a source in
//!   a `Recorder` therefore replays exactly: the same views get the same samples,
//!   delays and misses included. If several samples share one (agent, trial, step) (a
//!   recording of several runs, whose views repeat trial and step numbers), they are
//!   returned in file order, one per matching `observe()` call. Samples recorded
//!   without `at` (a live frame stream) are never returned by `observe()`.
//! - As a stream: [`Replay::next_sample`] yields every sample in timestamp order
//!   (file order among equal timestamps), for a recorded live stream; the timestamps
//!   let a caller pace it.
//!
//! Samples are returned exactly as recorded (their `source` is the recorded source's
//! kind; [`Replay::kind`] is `Replay`). `observe()` allocates nothing.
//!
//! A file that is not a version-1 recording, or any malformed line (bad JSON, unknown
//! field, intensity outside [0, 1], unknown source kind, a torn last line) is an error
//! naming the file and the line.

use crate::record::{RecordHeader, SampleLine, ViewKey, FORMAT_NAME, FORMAT_VERSION};
use crate::source::AffectSource;
use affectrl_shared::messages::{Affect, Expression, SourceKind, View};
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error("replay file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("replay file {path}, line {line}: {message}")]
    Corrupt {
        path: String,
        line: usize,
        message: String,
    },
}

/// One recorded sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recorded {
    pub affect: Affect,
    /// The view it was published for, if any.
    pub at: Option<ViewKey>,
    /// Line of the file (from 1; the header is line 1).
    pub line: usize,
}

/// Samples of one (agent, trial, step): `by_view[start..end]`, next one at `next`.
#[derive(Debug, Clone, Copy)]
struct Group {
    start: u32,
    next: u32,
    end: u32,
}

/// A recording opened for replay.
#[derive(Debug, Clone)]
pub struct Replay {
    path: PathBuf,
    header: RecordHeader,
    samples: Vec<Recorded>,
    /// Indices into `samples` of those with `at`, sorted by (key, file order).
    by_view: Vec<u32>,
    groups: HashMap<(u32, u32, u32), Group>,
    /// Indices into `samples` in timestamp order.
    by_time: Vec<u32>,
    next_in_time: usize,
    delivered_by_view: usize,
}

impl Replay {
    /// Read and check a whole recording.
    pub fn open(path: &Path) -> Result<Replay, ReplayError> {
        let shown = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|source| ReplayError::Io {
            path: shown.clone(),
            source,
        })?;
        let corrupt = |line: usize, message: String| ReplayError::Corrupt {
            path: shown.clone(),
            line,
            message,
        };
        let mut header = None;
        let mut samples = Vec::new();
        for (i, text) in BufReader::new(file).lines().enumerate() {
            let line = i + 1;
            let text = text.map_err(|e| corrupt(line, format!("cannot read: {e}")))?;
            if header.is_none() {
                header = Some(parse_header(&text).map_err(|m| corrupt(line, m))?);
                continue;
            }
            let sample: SampleLine = serde_json::from_str(&text)
                .map_err(|e| corrupt(line, format!("not a sample line: {e}")))?;
            let affect = sample.affect().map_err(|m| corrupt(line, m))?;
            samples.push(Recorded {
                affect,
                at: sample.at,
                line,
            });
        }
        let header = header.ok_or_else(|| {
            corrupt(
                1,
                format!("empty file, expected the {FORMAT_NAME} header line"),
            )
        })?;
        if samples.len() > u32::MAX as usize {
            return Err(corrupt(samples.len(), "more than 2^32 samples".into()));
        }

        let key = |r: &Recorded| r.at.map(|k| (k.agent, k.trial, k.step));
        let mut by_view: Vec<u32> = (0..samples.len() as u32)
            .filter(|&i| samples[i as usize].at.is_some())
            .collect();
        by_view.sort_by_key(|&i| (key(&samples[i as usize]), i));
        let mut groups = HashMap::new();
        let mut start = 0;
        while start < by_view.len() {
            let k = key(&samples[by_view[start] as usize]);
            let mut end = start;
            while end < by_view.len() && key(&samples[by_view[end] as usize]) == k {
                end += 1;
            }
            groups.insert(
                k.expect("only samples with `at` are indexed"),
                Group {
                    start: start as u32,
                    next: start as u32,
                    end: end as u32,
                },
            );
            start = end;
        }
        let mut by_time: Vec<u32> = (0..samples.len() as u32).collect();
        by_time.sort_by_key(|&i| (samples[i as usize].affect.timestamp_ns, i));

        Ok(Replay {
            path: path.to_path_buf(),
            header,
            samples,
            by_view,
            groups,
            by_time,
            next_in_time: 0,
            delivered_by_view: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn header(&self) -> &RecordHeader {
        &self.header
    }

    /// The kind of the source that was recorded, if its samples agree on one.
    pub fn recorded_kind(&self) -> Option<SourceKind> {
        let first = self.samples.first()?.affect.source;
        self.samples
            .iter()
            .all(|r| r.affect.source == first)
            .then(|| SourceKind::from_u8(first))
            .flatten()
    }

    pub fn samples(&self) -> &[Recorded] {
        &self.samples
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// True if the recording has samples tied to views (replayable by `observe()`).
    pub fn has_view_keys(&self) -> bool {
        !self.by_view.is_empty()
    }

    /// Samples with a view key not yet returned by `observe()`.
    pub fn undelivered(&self) -> usize {
        self.by_view.len() - self.delivered_by_view
    }

    /// The next sample in timestamp order, or None after the last.
    pub fn next_sample(&mut self) -> Option<Affect> {
        let i = *self.by_time.get(self.next_in_time)?;
        self.next_in_time += 1;
        Some(self.samples[i as usize].affect)
    }

    /// Start both readings again from the beginning.
    pub fn rewind(&mut self) {
        self.next_in_time = 0;
        self.delivered_by_view = 0;
        for g in self.groups.values_mut() {
            g.next = g.start;
        }
    }
}

fn parse_header(text: &str) -> Result<RecordHeader, String> {
    let value: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| format!("not a {FORMAT_NAME} header line (bad JSON: {e})"))?;
    match value.get("format").and_then(|f| f.as_str()) {
        Some(FORMAT_NAME) => {}
        Some(other) => {
            return Err(format!(
                "format {other:?} is not {FORMAT_NAME:?}; not an affect recording"
            ))
        }
        None => return Err(format!("not a {FORMAT_NAME} header line (no \"format\")")),
    }
    match value.get("version").and_then(|v| v.as_u64()) {
        Some(v) if v == u64::from(FORMAT_VERSION) => {}
        Some(v) => {
            return Err(format!(
                "format version {v} is not supported (this build reads version {FORMAT_VERSION})"
            ))
        }
        None => return Err("header has no numeric \"version\"".into()),
    }
    let header: RecordHeader =
        serde_json::from_value(value).map_err(|e| format!("bad header: {e}"))?;
    let want: Vec<&str> = Expression::ALL.iter().map(|e| e.name()).collect();
    if header.expressions != want {
        return Err(format!(
            "header expressions {:?} are not {want:?}",
            header.expressions
        ));
    }
    Ok(header)
}

impl AffectSource for Replay {
    fn kind(&self) -> SourceKind {
        SourceKind::Replay
    }

    fn observe(&mut self, view: &View) -> Option<Affect> {
        let g = self.groups.get_mut(&(view.agent, view.trial, view.step))?;
        if g.next >= g.end {
            return None;
        }
        let i = self.by_view[g.next as usize];
        g.next += 1;
        self.delivered_by_view += 1;
        Some(self.samples[i as usize].affect)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noisy::{NoiseParams, NoisyOracle};
    use crate::record::{RecordWriter, Recorder};
    use crate::Oracle;
    use affectrl_shared::messages::PoseMsg;
    use affectrl_shared::Map;
    use std::io::Write;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("affect-proc-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        let _ = std::fs::remove_file(&p);
        p
    }

    fn pose(x: f32, y: f32) -> PoseMsg {
        PoseMsg {
            x,
            y,
            heading: 0,
            _pad: [0; 3],
        }
    }

    /// A deterministic walk that crosses the border of E (4,3) in every direction.
    fn views(trials: u32, steps: u32) -> Vec<View> {
        let spots = [
            pose(90.0, 90.0),  // G, south of E
            pose(90.0, 70.0),  // E
            pose(110.0, 70.0), // east of E
            pose(90.0, 70.0),  // E
            pose(90.0, 50.0),  // north of E
            pose(90.0, 70.0),  // E
            pose(90.0, 72.0),  // E
        ];
        let mut out = Vec::new();
        let mut seq = 0;
        for trial in 1..=trials {
            for step in 1..=steps {
                seq += 1;
                let i = (step as usize * 5 + trial as usize) % spots.len();
                out.push(View {
                    seq,
                    agent: 1,
                    trial,
                    step,
                    before: spots[i],
                    after: spots[(i + 1) % spots.len()],
                    ..Default::default()
                });
            }
        }
        out
    }

    fn run_all(source: &mut dyn AffectSource, views: &[View]) -> Vec<Option<Affect>> {
        views.iter().map(|v| source.observe(v)).collect()
    }

    #[test]
    fn a_recorded_oracle_run_replays_identically() {
        let path = temp("oracle.jsonl");
        let vs = views(3, 200);
        let mut rec =
            Recorder::create(Oracle::new(Map::default_map(), 20.0), &path, "oracle").unwrap();
        let live = run_all(&mut rec, &vs);
        assert!(rec.check().is_ok());
        let n = live.iter().flatten().count();
        assert!(n > 50, "only {n} judged steps");
        assert_eq!(rec.writer().samples(), n as u64);
        drop(rec);

        let mut replay = Replay::open(&path).unwrap();
        assert_eq!(replay.header().source, "oracle");
        assert_eq!(replay.len(), n);
        assert_eq!(replay.recorded_kind(), Some(SourceKind::Oracle));
        assert_eq!(replay.kind(), SourceKind::Replay);
        let again = run_all(&mut replay, &vs);
        assert_eq!(live, again);
        assert_eq!(replay.undelivered(), 0);
        // A second pass gives nothing more; after rewind it gives the same again.
        assert!(run_all(&mut replay, &vs).iter().all(Option::is_none));
        replay.rewind();
        assert_eq!(run_all(&mut replay, &vs), live);
    }

    #[test]
    fn a_delayed_noisy_run_replays_identically() {
        let path = temp("noisy.jsonl");
        let vs = views(4, 300);
        let tutor = NoisyOracle::new(
            Oracle::new(Map::default_map(), 20.0),
            NoiseParams {
                miss_probability: 0.3,
                error_probability: 0.2,
                delay_steps: 3,
            },
            9,
            2,
        )
        .unwrap();
        let mut rec = Recorder::create(tutor, &path, "noisy-oracle").unwrap();
        let live = run_all(&mut rec, &vs);
        assert!(rec.inner().stats().missed > 0 && rec.inner().stats().flipped > 0);
        drop(rec);
        let mut replay = Replay::open(&path).unwrap();
        assert_eq!(run_all(&mut replay, &vs), live);
        // Delayed samples keep their judged step but are keyed by the emitting view.
        let r = replay.samples()[0];
        assert_eq!(u64::from(r.at.unwrap().step), r.affect.step + 3);
    }

    #[test]
    fn repeated_view_keys_replay_in_file_order() {
        // Two runs of the same views (trial/step numbers repeat) in one recording.
        let path = temp("two-runs.jsonl");
        let vs = views(1, 100);
        let mut w = RecordWriter::create(&path, "oracle", "two runs").unwrap();
        let mut o = Oracle::new(Map::default_map(), 20.0);
        let mut live = Vec::new();
        for _ in 0..2 {
            for v in &vs {
                let a = o.observe(v);
                if let Some(a) = &a {
                    w.write(a, Some(v)).unwrap();
                }
                live.push(a);
            }
        }
        drop(w);
        let mut replay = Replay::open(&path).unwrap();
        assert_eq!(replay.header().note, "two runs");
        let mut again = run_all(&mut replay, &vs);
        again.extend(run_all(&mut replay, &vs));
        assert_eq!(again, live);
    }

    #[test]
    fn a_stream_recording_yields_samples_in_timestamp_order() {
        let path = temp("stream.jsonl");
        let mut w = RecordWriter::create(&path, "video:x.mp4", "").unwrap();
        for (seq, ts) in [(1, 30u64), (2, 10), (3, 20), (4, 20)] {
            let a = Affect {
                seq,
                agent: affectrl_shared::messages::ALL_AGENTS,
                step: seq,
                timestamp_ns: ts,
                intensities: [0.1, 0.0, 0.2, 0.6, 0.05, 0.0, 0.05],
                face: 1,
                source: SourceKind::Video as u8,
                ..Default::default()
            };
            w.write(&a, None).unwrap();
        }
        drop(w);
        let mut replay = Replay::open(&path).unwrap();
        assert!(!replay.has_view_keys());
        let order: Vec<u64> = std::iter::from_fn(|| replay.next_sample())
            .map(|a| a.seq)
            .collect();
        assert_eq!(order, vec![2, 3, 4, 1]);
        assert_eq!(replay.samples()[0].affect.intensities[3], 0.6);
        assert!(replay.observe(&views(1, 1)[0]).is_none());
    }

    #[test]
    fn the_recorder_never_overwrites() {
        let path = temp("exists.jsonl");
        std::fs::write(&path, "precious\n").unwrap();
        let e = RecordWriter::create(&path, "oracle", "").unwrap_err();
        assert!(e.to_string().contains("already exists"), "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "precious\n");
    }

    fn corrupt_case(name: &str, body: &str) -> String {
        let path = temp(name);
        let mut f = std::fs::File::create(&path).unwrap();
        f.write_all(body.as_bytes()).unwrap();
        Replay::open(&path).unwrap_err().to_string()
    }

    #[test]
    fn corrupt_files_name_file_and_line() {
        let path = temp("good.jsonl");
        let mut w = RecordWriter::create(&path, "oracle", "").unwrap();
        let mut o = Oracle::new(Map::default_map(), 20.0);
        for v in views(1, 50) {
            if let Some(a) = o.observe(&v) {
                w.write(&a, Some(&v)).unwrap();
            }
        }
        drop(w);
        let good = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = good.lines().collect();
        assert!(lines.len() >= 4);
        let header = lines[0];
        let sample = lines[1];

        let e = corrupt_case("empty.jsonl", "");
        assert!(e.contains("empty.jsonl, line 1: empty file"), "{e}");
        let e = corrupt_case("csv.jsonl", "setting,run,trial\n");
        assert!(
            e.contains("csv.jsonl, line 1: not a affectrl-affect header"),
            "{e}"
        );
        let e = corrupt_case(
            "v2.jsonl",
            &header.replace("\"version\":1", "\"version\":2"),
        );
        assert!(
            e.contains("line 1: format version 2 is not supported"),
            "{e}"
        );
        let e = corrupt_case(
            "torn.jsonl",
            &format!("{header}\n{sample}\n{}\n", &sample[..sample.len() / 2]),
        );
        assert!(e.contains("torn.jsonl, line 3: not a sample line"), "{e}");
        let e = corrupt_case(
            "nan.jsonl",
            &format!(
                "{header}\n{sample}\n{}\n",
                sample.replace("\"face\":1", "\"face\":3")
            ),
        );
        assert!(e.contains("line 3: face flag 3"), "{e}");
        let bad = sample
            .replacen("[0.0,", "[-0.5,", 1)
            .replacen("[0,", "[-0.5,", 1);
        assert_ne!(bad, sample, "{sample}");
        let e = corrupt_case("neg.jsonl", &format!("{header}\n{bad}\n"));
        assert!(e.contains("line 2: intensity of angry is -0.5"), "{e}");
        let e = corrupt_case(
            "kind.jsonl",
            &format!("{header}\n{}\n", sample.replace("\"oracle\"", "\"webcam\"")),
        );
        assert!(e.contains("line 2: unknown source kind \"webcam\""), "{e}");
        let e = corrupt_case(
            "extra.jsonl",
            &format!(
                "{header}\n{}\n",
                sample.replace("{\"seq\"", "{\"bogus\":1,\"seq\"")
            ),
        );
        assert!(
            e.contains("line 2: not a sample line: unknown field `bogus`"),
            "{e}"
        );
        let e = Replay::open(&temp("missing.jsonl"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.jsonl: No such file"), "{e}");
    }
}
