//! Replaying a recorded session (`replay:FILE`, format in [`crate::record`]).
//!
//! A file is read and checked once into a [`Recording`]; a [`Replay`] serves it for one
//! run, and several replays (one per run, or per (agent, run)) share one `Recording`
//! through an `Arc`. Two ways to read a recording:
//! - As an [`AffectSource`]: `observe(view)` returns the recorded sample of the replay's
//!   run whose `at` matches the view: on (run, trial, step) for a version-2 file, on
//!   (agent, trial, step) for a version-1 file (which has no run and replays the same for
//!   any run; a recording of several runs, in which a key repeats or an agent's views go
//!   back to an earlier trial or step, is refused when opened). A recording made by wrapping a source in a `Recorder` therefore replays
//!   exactly: the same views of the same run get the same samples, delays and misses
//!   included. Samples of other runs are never returned. If several samples share one
//!   key they are returned in file order, one per matching `observe()` call. Samples
//!   recorded without `at` (a live frame stream) are never returned by `observe()`.
//! - As a stream: [`Replay::next_sample`] yields every sample of the file in timestamp
//!   order (file order among equal timestamps), for a recorded live stream; the
//!   timestamps let a caller pace it.
//!
//! Samples are returned exactly as recorded (their `source` is the recorded source's
//! kind; [`Replay::kind`] is `Replay`). `observe()` allocates nothing.
//!
//! A file that is not a version-1 or version-2 recording, or any malformed line (bad
//! JSON, unknown field, an `at` whose `run` does not fit the version, intensity outside
//! [0, 1], unknown source kind, a torn last line) is an error naming the file and the
//! line.

use crate::record::{
    RecordHeader, SampleLine, ViewKey, FORMAT_NAME, FORMAT_VERSION, FORMAT_VERSION_1,
};
use crate::source::AffectSource;
use affectrl_shared::messages::{Affect, Expression, SourceKind, View};
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error("replay file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("replay file {path}, line {line}: {}", one_line(.message))]
    Corrupt {
        path: String,
        line: usize,
        message: String,
    },
    /// A version-1 file of several runs: `why` names lines `first` and `second`.
    #[error(
        "replay file {path}: {why}: a version-1 recording of several runs (its keys have no \
         run, so the runs cannot be told apart); record it again with this build (format \
         version {FORMAT_VERSION})"
    )]
    MultiRunV1 {
        path: String,
        first: usize,
        second: usize,
        why: String,
    },
}

/// `text` with its control characters escaped, so an error that quotes a file's bytes
/// stays one line.
fn one_line(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

/// One recorded sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recorded {
    pub affect: Affect,
    /// The step it was published for, if any (`run` is 0 in a version-1 file).
    pub at: Option<ViewKey>,
    /// Line of the file (from 1; the header is line 1).
    pub line: usize,
}

/// What a view is matched on: (run, trial, step) in version 2, (agent, trial, step) in
/// version 1.
type MatchKey = (u32, u32, u32);

fn match_key(version: u32, k: &ViewKey) -> MatchKey {
    if version == FORMAT_VERSION_1 {
        (k.agent, k.trial, k.step)
    } else {
        (k.run, k.trial, k.step)
    }
}

/// A whole recording, read and checked; shared by the replays of its runs.
#[derive(Debug)]
pub struct Recording {
    path: PathBuf,
    header: RecordHeader,
    samples: Vec<Recorded>,
    /// Indices into `samples` of those with `at`, sorted by (run, match key, file order).
    by_view: Vec<u32>,
    /// Samples of one key: group id; group `g` is `by_view[groups[g].0..groups[g].1]`.
    group_of: HashMap<MatchKey, u32>,
    groups: Vec<(u32, u32)>,
    /// The group ids of each run (contiguous); version 1: every group, under run 0.
    runs: HashMap<u32, (u32, u32)>,
    /// Indices into `samples` in timestamp order.
    by_time: Vec<u32>,
}

impl Recording {
    /// Read and check a whole recording.
    pub fn open(path: &Path) -> Result<Arc<Recording>, ReplayError> {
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
        let mut header: Option<RecordHeader> = None;
        let mut samples = Vec::new();
        for (i, text) in BufReader::new(file).lines().enumerate() {
            let line = i + 1;
            let text = text.map_err(|e| corrupt(line, format!("cannot read: {e}")))?;
            let Some(h) = &header else {
                header = Some(parse_header(&text).map_err(|m| corrupt(line, m))?);
                continue;
            };
            let sample: SampleLine = serde_json::from_str(&text)
                .map_err(|e| corrupt(line, format!("not a sample line: {e}")))?;
            let at = sample
                .at
                .map(|a| a.key(h.version))
                .transpose()
                .map_err(|m| corrupt(line, m))?;
            let affect = sample.affect().map_err(|m| corrupt(line, m))?;
            samples.push(Recorded { affect, at, line });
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
        let version = header.version;

        let key = |i: u32| {
            let k = samples[i as usize]
                .at
                .expect("only samples with `at` are indexed");
            (k.run, match_key(version, &k))
        };
        let mut by_view: Vec<u32> = (0..samples.len() as u32)
            .filter(|&i| samples[i as usize].at.is_some())
            .collect();
        by_view.sort_by_key(|&i| (key(i), i));
        let mut group_of = HashMap::new();
        let mut groups = Vec::new();
        let mut runs: HashMap<u32, (u32, u32)> = HashMap::new();
        // Version 1: the first line that repeats an earlier line's key.
        let mut repeat: Option<(usize, usize, MatchKey)> = None;
        let mut start = 0;
        while start < by_view.len() {
            let (run, k) = key(by_view[start]);
            let mut end = start;
            while end < by_view.len() && key(by_view[end]) == (run, k) {
                end += 1;
            }
            if version == FORMAT_VERSION_1 && end - start > 1 {
                let first = samples[by_view[start] as usize].line;
                let second = samples[by_view[start + 1] as usize].line;
                if repeat.is_none_or(|(_, s, _)| second < s) {
                    repeat = Some((first, second, k));
                }
            }
            let g = groups.len() as u32;
            group_of.insert(k, g);
            groups.push((start as u32, end as u32));
            runs.entry(run).or_insert((g, g)).1 = g + 1;
            start = end;
        }
        if let Some((first, second, (agent, trial, step))) = repeat {
            return Err(ReplayError::MultiRunV1 {
                path: shown,
                first,
                second,
                why: format!(
                    "lines {first} and {second} are both the sample of agent {agent}, \
                     trial {trial}, step {step}"
                ),
            });
        }
        if version == FORMAT_VERSION_1 {
            // Within one run the views of an agent only go forward; a step back is the
            // start of another run, even where the runs' keys happen not to repeat.
            let mut last: HashMap<u32, (u32, u32, usize)> = HashMap::new();
            for r in &samples {
                let Some(k) = r.at else { continue };
                if let Some(&(trial, step, first)) = last.get(&k.agent) {
                    if (k.trial, k.step) < (trial, step) {
                        return Err(ReplayError::MultiRunV1 {
                            path: shown,
                            first,
                            second: r.line,
                            why: format!(
                                "agent {} goes back from trial {trial}, step {step} (line \
                                 {first}) to trial {}, step {} (line {})",
                                k.agent, k.trial, k.step, r.line
                            ),
                        });
                    }
                }
                last.insert(k.agent, (k.trial, k.step, r.line));
            }
        }
        let mut by_time: Vec<u32> = (0..samples.len() as u32).collect();
        by_time.sort_by_key(|&i| (samples[i as usize].affect.timestamp_ns, i));

        Ok(Arc::new(Recording {
            path: path.to_path_buf(),
            header,
            samples,
            by_view,
            group_of,
            groups,
            runs,
            by_time,
        }))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn header(&self) -> &RecordHeader {
        &self.header
    }

    /// The format version of the file (1 or 2).
    pub fn version(&self) -> u32 {
        self.header.version
    }

    /// Every sample of the file, in file order.
    pub fn samples(&self) -> &[Recorded] {
        &self.samples
    }

    /// The runs that have samples tied to views, ascending (version 1: `[0]`, standing
    /// for any run).
    pub fn runs(&self) -> Vec<u32> {
        let mut runs: Vec<u32> = self.runs.keys().copied().collect();
        runs.sort_unstable();
        runs
    }

    /// The group ids of `run`'s samples (version 1: all, for any run).
    fn groups_of_run(&self, run: u32) -> (u32, u32) {
        let run = if self.version() == FORMAT_VERSION_1 {
            0
        } else {
            run
        };
        self.runs.get(&run).copied().unwrap_or((0, 0))
    }
}

/// A recording opened for replay of one run.
#[derive(Debug, Clone)]
pub struct Replay {
    recording: Arc<Recording>,
    run: u32,
    /// The groups of this run: ids `first_group..first_group + next.len()`; `next[j]` is
    /// the position in `by_view` of the next sample of group `first_group + j`.
    first_group: u32,
    next: Vec<u32>,
    /// Samples with a view key in this run.
    keyed: usize,
    next_in_time: usize,
    delivered_by_view: usize,
}

impl Replay {
    /// Read and check a whole recording and serve it for `run`. To serve several runs
    /// from one reading, use [`Recording::open`] and [`Replay::new`].
    pub fn open(path: &Path, run: u32) -> Result<Replay, ReplayError> {
        Ok(Replay::new(Recording::open(path)?, run))
    }

    /// Serve `recording` for `run`.
    pub fn new(recording: Arc<Recording>, run: u32) -> Replay {
        let (first, end) = recording.groups_of_run(run);
        let groups = &recording.groups[first as usize..end as usize];
        let next: Vec<u32> = groups.iter().map(|&(s, _)| s).collect();
        let keyed = groups.iter().map(|&(s, e)| (e - s) as usize).sum();
        Replay {
            recording,
            run,
            first_group: first,
            next,
            keyed,
            next_in_time: 0,
            delivered_by_view: 0,
        }
    }

    /// The recording this replay serves (to open another run from the same reading).
    pub fn recording(&self) -> &Arc<Recording> {
        &self.recording
    }

    /// The run this replay serves.
    pub fn run(&self) -> u32 {
        self.run
    }

    pub fn path(&self) -> &Path {
        self.recording.path()
    }

    pub fn header(&self) -> &RecordHeader {
        self.recording.header()
    }

    /// The format version of the file (1 or 2).
    pub fn version(&self) -> u32 {
        self.recording.version()
    }

    /// The kind of the source that was recorded, if its samples agree on one.
    pub fn recorded_kind(&self) -> Option<SourceKind> {
        let samples = self.recording.samples();
        let first = samples.first()?.affect.source;
        samples
            .iter()
            .all(|r| r.affect.source == first)
            .then(|| SourceKind::from_u8(first))
            .flatten()
    }

    /// Every sample of the file (all runs), in file order.
    pub fn samples(&self) -> &[Recorded] {
        self.recording.samples()
    }

    /// Samples in the file (all runs).
    pub fn len(&self) -> usize {
        self.recording.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.recording.samples.is_empty()
    }

    /// True if the file has samples tied to views (replayable by `observe()`).
    pub fn has_view_keys(&self) -> bool {
        !self.recording.by_view.is_empty()
    }

    /// Samples of this run with a view key.
    pub fn keyed(&self) -> usize {
        self.keyed
    }

    /// Samples of this run with a view key not yet returned by `observe()`.
    pub fn undelivered(&self) -> usize {
        self.keyed - self.delivered_by_view
    }

    /// The next sample of the file (any run, with or without a view key) in timestamp
    /// order, or None after the last.
    pub fn next_sample(&mut self) -> Option<Affect> {
        let i = *self.recording.by_time.get(self.next_in_time)?;
        self.next_in_time += 1;
        Some(self.recording.samples[i as usize].affect)
    }

    /// Start both readings again from the beginning.
    pub fn rewind(&mut self) {
        self.next_in_time = 0;
        self.delivered_by_view = 0;
        let (first, end) = (
            self.first_group as usize,
            self.first_group as usize + self.next.len(),
        );
        for (n, &(s, _)) in self.next.iter_mut().zip(&self.recording.groups[first..end]) {
            *n = s;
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
        Some(v) if v == u64::from(FORMAT_VERSION) || v == u64::from(FORMAT_VERSION_1) => {}
        Some(v) => {
            return Err(format!(
                "format version {v} is not supported (this build reads versions \
                 {FORMAT_VERSION_1} and {FORMAT_VERSION})"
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
    fn fork(&self) -> Option<Box<dyn AffectSource + Send>> {
        Some(Box::new(self.clone()))
    }

    fn kind(&self) -> SourceKind {
        SourceKind::Replay
    }

    fn observe(&mut self, view: &View) -> Option<Affect> {
        let r = &*self.recording;
        let key = ViewKey::new(view, self.run);
        let g = *r.group_of.get(&match_key(r.version(), &key))?;
        // Version 2 keys hold the run, so a found group is one of this run's.
        let j = g.checked_sub(self.first_group)? as usize;
        let next = self.next.get_mut(j)?;
        if *next >= r.groups[g as usize].1 {
            return None;
        }
        let i = r.by_view[*next as usize];
        *next += 1;
        self.delivered_by_view += 1;
        Some(r.samples[i as usize].affect)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noisy::{NoiseParams, NoisyOracle};
    use crate::record::{RecordWriter, Recorder, ViewKey};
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
            Recorder::create(Oracle::new(Map::default_map(), 20.0), &path, "oracle", 0).unwrap();
        let live = run_all(&mut rec, &vs);
        assert!(rec.check().is_ok());
        let n = live.iter().flatten().count();
        assert!(n > 50, "only {n} judged steps");
        assert_eq!(rec.writer().samples(), n as u64);
        drop(rec);

        let mut replay = Replay::open(&path, 0).unwrap();
        assert_eq!(replay.header().source, "oracle");
        assert_eq!(replay.version(), 2);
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
        let mut rec = Recorder::create(tutor, &path, "noisy-oracle", 0).unwrap();
        let live = run_all(&mut rec, &vs);
        assert!(rec.inner().stats().missed > 0 && rec.inner().stats().flipped > 0);
        drop(rec);
        let mut replay = Replay::open(&path, 0).unwrap();
        assert_eq!(run_all(&mut replay, &vs), live);
        // Delayed samples keep their judged step but are keyed by the emitting view.
        let r = replay.samples()[0];
        assert_eq!(u64::from(r.at.unwrap().step), r.affect.step + 3);
    }

    fn tutor(run: u32) -> NoisyOracle {
        NoisyOracle::new(
            Oracle::new(Map::default_map(), 20.0),
            NoiseParams {
                miss_probability: 0.3,
                error_probability: 0.2,
                delay_steps: 2,
            },
            9,
            run,
        )
        .unwrap()
    }

    /// Record `runs` runs of the same views (trial and step numbers repeat across runs)
    /// into one file, each run with its own noisy tutor (seeded per run), as an
    /// experiment does; returns what each run's tutor answered.
    fn record_runs(path: &Path, runs: u32, vs: &[View]) -> Vec<Vec<Option<Affect>>> {
        let mut rec = Recorder::create(tutor(0), path, "noisy-oracle", 0).unwrap();
        let mut live = Vec::new();
        for run in 0..runs {
            if run > 0 {
                rec.replace(tutor(run), run);
            }
            assert_eq!(rec.run(), run);
            live.push(run_all(&mut rec, vs));
            let st = rec.inner().stats();
            assert!(st.missed > 0 && st.flipped > 0 && st.emitted > 0, "{st:?}");
        }
        assert!(rec.check().is_ok());
        live
    }

    /// The file as version 1 would have written it: no run in `at`.
    fn as_version_1(v2: &str) -> String {
        let mut out = String::new();
        for (i, line) in v2.lines().enumerate() {
            let line = if i == 0 {
                line.replace("\"version\":2", "\"version\":1")
            } else {
                let Some(at) = line.find("\"at\":{\"run\":") else {
                    out.push_str(line);
                    out.push('\n');
                    continue;
                };
                let start = at + "\"at\":{".len();
                let end = start + line[start..].find(',').unwrap() + 1;
                format!("{}{}", &line[..start], &line[end..])
            };
            out.push_str(&line);
            out.push('\n');
        }
        assert!(!out.contains("\"run\""), "{out}");
        out
    }

    #[test]
    fn three_runs_of_a_delayed_noisy_tutor_replay_run_by_run() {
        let path = temp("three-runs.jsonl");
        let vs = views(3, 200);
        let live = record_runs(&path, 3, &vs);
        // The runs differ (else a replay ignoring the run could pass).
        assert_ne!(live[0], live[1]);
        assert_ne!(live[1], live[2]);
        assert_ne!(live[0], live[2]);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.lines().next().unwrap().contains("\"version\":2"));
        assert!(
            text.contains(",\"at\":{\"run\":2,\"agent\":1,\"trial\":"),
            "{text}"
        );

        // One reading, one replay per run, in any order.
        let recording = Recording::open(&path).unwrap();
        assert_eq!(recording.version(), 2);
        assert_eq!(recording.runs(), vec![0, 1, 2]);
        for run in [2, 0, 1] {
            let mut replay = Replay::new(recording.clone(), run);
            assert_eq!(replay.run(), run);
            assert_eq!(replay.keyed(), live[run as usize].iter().flatten().count());
            assert_eq!(run_all(&mut replay, &vs), live[run as usize], "run {run}");
            assert_eq!(replay.undelivered(), 0, "run {run}");
            // Nothing more for this run, not even another run's samples.
            assert!(run_all(&mut replay, &vs).iter().all(Option::is_none));
            replay.rewind();
            assert_eq!(run_all(&mut replay, &vs), live[run as usize], "run {run}");
        }
        // Each run also opens on its own (`Replay::open`), and a run not recorded
        // gets nothing.
        let mut replay = Replay::open(&path, 1).unwrap();
        assert_eq!(run_all(&mut replay, &vs), live[1]);
        let mut none = Replay::open(&path, 3).unwrap();
        assert_eq!(none.keyed(), 0);
        assert!(run_all(&mut none, &vs).iter().all(Option::is_none));

        // The agent index is not matched: the trio and the in-process path number the
        // agent of a run differently.
        let other_agent: Vec<View> = vs.iter().map(|v| View { agent: 0, ..*v }).collect();
        let mut replay = Replay::new(recording, 2);
        assert_eq!(run_all(&mut replay, &other_agent), live[2]);
    }

    #[test]
    fn a_version_1_single_run_file_replays_for_any_run() {
        let v2 = temp("v1-single-src.jsonl");
        let vs = views(3, 200);
        let live = record_runs(&v2, 1, &vs).remove(0);
        let path = temp("v1-single.jsonl");
        std::fs::write(&path, as_version_1(&std::fs::read_to_string(&v2).unwrap())).unwrap();
        let recording = Recording::open(&path).unwrap();
        assert_eq!(recording.version(), 1);
        assert!(recording.samples().iter().all(|r| r.at.unwrap().run == 0));
        for run in [0, 1, 7] {
            let mut replay = Replay::new(recording.clone(), run);
            assert_eq!(run_all(&mut replay, &vs), live, "run {run}");
            assert_eq!(replay.undelivered(), 0);
        }
        // Version 1 matches on the agent: another agent's views get nothing.
        let other_agent: Vec<View> = vs.iter().map(|v| View { agent: 0, ..*v }).collect();
        let mut replay = Replay::new(recording, 0);
        assert!(run_all(&mut replay, &other_agent)
            .iter()
            .all(Option::is_none));
    }

    #[test]
    fn a_version_1_multi_run_file_is_refused_naming_both_lines() {
        let v2 = temp("v1-multi-src.jsonl");
        let vs = views(2, 150);
        record_runs(&v2, 3, &vs);
        let v1 = as_version_1(&std::fs::read_to_string(&v2).unwrap());
        // The first line that repeats an earlier line's (agent, trial, step).
        let mut seen = HashMap::new();
        let mut repeat = None;
        for (i, line) in v1.lines().enumerate().skip(1) {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            let at = &v["at"];
            let key = (at["agent"].clone(), at["trial"].clone(), at["step"].clone());
            if let Some(first) = seen.insert(key.clone(), i + 1) {
                repeat = Some((first, i + 1, key));
                break;
            }
        }
        let (first, second, (agent, trial, step)) = repeat.expect("runs repeat keys");
        let path = temp("v1-multi.jsonl");
        std::fs::write(&path, &v1).unwrap();
        let e = Recording::open(&path).unwrap_err().to_string();
        assert_eq!(e.lines().count(), 1, "{e}");
        let want = format!(
            "replay file {}: lines {first} and {second} are both the sample of agent {agent}, \
             trial {trial}, step {step}: a version-1 recording of several runs",
            path.display()
        );
        assert!(e.starts_with(&want), "{e}\nwant {want}");
        assert!(
            e.contains("record it again with this build (format version 2)"),
            "{e}"
        );
        let e = Replay::open(&path, 0).unwrap_err().to_string();
        assert!(e.starts_with(&want), "{e}");
    }

    #[test]
    fn a_version_1_multi_run_file_without_repeated_keys_is_refused() {
        // Two runs whose judged steps happen not to share a key: run 0 on odd steps,
        // run 1 on even ones. Without the run a replay would give each run both.
        let v2 = temp("v1-back-src.jsonl");
        let mut w = RecordWriter::create(&v2, "oracle", "").unwrap();
        let vs = views(1, 6);
        let a = Affect {
            face: 1,
            source: SourceKind::Oracle as u8,
            ..Default::default()
        };
        for (run, first) in [(0, 0), (1, 1)] {
            for v in vs.iter().skip(first).step_by(2) {
                w.write(&a, Some(ViewKey::new(v, run))).unwrap();
            }
        }
        drop(w);
        let path = temp("v1-back.jsonl");
        std::fs::write(&path, as_version_1(&std::fs::read_to_string(&v2).unwrap())).unwrap();
        // Lines 2-4: run 0, steps 1, 3, 5; lines 5-7: run 1, steps 2, 4, 6.
        let e = Recording::open(&path).unwrap_err().to_string();
        assert_eq!(e.lines().count(), 1, "{e}");
        let want = format!(
            "replay file {}: agent 1 goes back from trial 1, step 5 (line 4) to trial 1, \
             step 2 (line 5): a version-1 recording of several runs",
            path.display()
        );
        assert!(e.starts_with(&want), "{e}\nwant {want}");
        assert!(
            e.contains("record it again with this build (format version 2)"),
            "{e}"
        );
        // As version 2 the same file replays run by run.
        let recording = Recording::open(&v2).unwrap();
        for (run, first) in [(0, 0), (1, 1)] {
            let mut replay = Replay::new(recording.clone(), run);
            let got: Vec<bool> = run_all(&mut replay, &vs)
                .iter()
                .map(Option::is_some)
                .collect();
            let want: Vec<bool> = (0..vs.len()).map(|i| i % 2 == first).collect();
            assert_eq!(got, want, "run {run}");
        }
    }

    #[test]
    fn repeated_keys_of_one_run_replay_in_file_order() {
        // A writer cuts a run back where its views go back, so the file of the two
        // passes (as a writer before that cut wrote it) is joined from two.
        let path = temp("repeats.jsonl");
        let second = temp("repeats-second.jsonl");
        let vs = views(1, 100);
        let mut o = Oracle::new(Map::default_map(), 20.0);
        let mut live = Vec::new();
        for (file, note) in [(&path, "twice"), (&second, "")] {
            let mut w = RecordWriter::create(file, "oracle", note).unwrap();
            for v in &vs {
                let a = o.observe(v);
                if let Some(a) = &a {
                    w.write(a, Some(ViewKey::new(v, 4))).unwrap();
                }
                live.push(a);
            }
        }
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        for line in sample_lines(&second) {
            writeln!(f, "{line}").unwrap();
        }
        drop(f);
        let mut replay = Replay::open(&path, 4).unwrap();
        assert_eq!(replay.header().note, "twice");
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
        // The stream form does not depend on the run the replay was opened for.
        assert_eq!(
            std::iter::from_fn({
                let mut r = Replay::open(&path, 5).unwrap();
                move || r.next_sample()
            })
            .count(),
            4
        );
        let mut replay = Replay::open(&path, 0).unwrap();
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

    /// Answer `vs` (of `run`) with `source` into `w` as the affect process does: each
    /// view told to the writer, its answer (if any) written.
    fn answer_into(w: &mut RecordWriter, source: &mut dyn AffectSource, vs: &[View], run: u32) {
        for v in vs {
            let key = ViewKey::new(v, run);
            w.view(key).unwrap();
            if let Some(a) = source.observe(v) {
                w.write(&a, Some(key)).unwrap();
            }
        }
    }

    /// The sample lines of a record file (its header has the time of its creation).
    fn sample_lines(path: &Path) -> Vec<String> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .skip(1)
            .map(str::to_string)
            .collect()
    }

    #[test]
    fn the_first_recording_of_a_session_is_cut_back_where_views_go_back() {
        let vs = views(4, 60);
        let trial = |t: u32| -> Vec<View> { vs.iter().filter(|v| v.trial == t).copied().collect() };
        let map = || Oracle::new(Map::default_map(), 20.0);
        let whole = temp("first-whole.jsonl");
        let mut w = RecordWriter::create(&whole, "oracle", "").unwrap();
        let mut o = map();
        for t in 1..=4 {
            answer_into(&mut w, &mut o, &trial(t), 0);
        }
        drop(w);
        // A plain writer (the affect process of `affectrl run`): trials 1-3, then the
        // pair restarts from its checkpoint after trial 1 and plays trials 2-4 again.
        let path = temp("first-cut.jsonl");
        let mut w = RecordWriter::create(&path, "oracle", "").unwrap();
        let mut o = map();
        for t in 1..=3 {
            answer_into(&mut w, &mut o, &trial(t), 0);
        }
        let mut again = map();
        run_all(&mut again, &trial(1));
        for t in 2..=4 {
            answer_into(&mut w, &mut again, &trial(t), 0);
        }
        drop(w);
        let (got, want) = (sample_lines(&path), sample_lines(&whole));
        assert_eq!(got.len(), want.len(), "samples: cut back or not");
        assert!(
            got == want,
            "the samples differ from the uninterrupted recording's"
        );
    }

    #[test]
    fn a_continued_recording_drops_its_torn_line_and_is_cut_back_where_views_go_back() {
        let vs = views(4, 60);
        let trial = |t: u32| -> Vec<View> { vs.iter().filter(|v| v.trial == t).copied().collect() };
        let map = || Oracle::new(Map::default_map(), 20.0);
        // Uninterrupted: runs 0 and 1, their views interleaved trial by trial.
        let whole = temp("continued-whole.jsonl");
        let mut w = RecordWriter::create(&whole, "oracle", "").unwrap();
        let (mut o0, mut o1) = (map(), map());
        for t in 1..=4 {
            answer_into(&mut w, &mut o0, &trial(t), 0);
            answer_into(&mut w, &mut o1, &trial(t), 1);
        }
        drop(w);
        let expected = sample_lines(&whole);
        assert!(expected.len() > 8, "{expected:?}");

        // Interrupted: trials 1-3 of both runs, then the writer dies in the middle of a
        // line.
        let path = temp("continued.jsonl");
        let mut w = RecordWriter::continue_or_create(&path, "oracle", None, "").unwrap();
        let (mut o0, mut o1) = (map(), map());
        for t in 1..=3 {
            answer_into(&mut w, &mut o0, &trial(t), 0);
            answer_into(&mut w, &mut o1, &trial(t), 1);
        }
        drop(w);
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        f.write_all(b"{\"seq\":9,\"agent\":1,\"tri").unwrap();
        drop(f);
        // A plain writer refuses the file; replay refuses its torn line.
        assert!(RecordWriter::create(&path, "oracle", "").is_err());
        assert!(Recording::open(&path).is_err());
        // Continued (a restarted affect process): the torn line is gone, the rest kept.
        let mut w = RecordWriter::continue_or_create(&path, "oracle", None, "").unwrap();
        let kept = sample_lines(&path);
        assert!(
            expected.starts_with(&kept) && kept.len() < expected.len(),
            "{kept:?}"
        );
        assert_eq!(w.samples(), kept.len() as u64);
        // Run 0's pair restarts from its checkpoint after trial 1: trials 2 and 3 come
        // again (from fresh sources shown trial 1, as the affect process does) and the
        // file is cut back to trial 1 of run 0 first; run 1 is left as it was.
        let mut again = map();
        run_all(&mut again, &trial(1));
        answer_into(&mut w, &mut again, &trial(2), 0);
        let run0: Vec<String> = sample_lines(&path)
            .into_iter()
            .filter(|l| l.contains("\"at\":{\"run\":0,"))
            .collect();
        let left3 = run0
            .iter()
            .filter(|l| l.contains("\"trial\":3,\"step\""))
            .count();
        assert_eq!(left3, 0, "samples of trial 3 of run 0 left after the cut");
        answer_into(&mut w, &mut again, &trial(3), 0);
        // The last view of run 1 is answered again (a restarted affect process answers
        // the view its predecessor may not have): its sample is in the file once.
        let last1 = *trial(3).last().unwrap();
        let mut o1_again = map();
        run_all(
            &mut o1_again,
            &vs.iter()
                .filter(|v| v.seq < last1.seq && v.trial <= 3)
                .copied()
                .collect::<Vec<_>>(),
        );
        answer_into(&mut w, &mut o1_again, &[last1], 1);
        // Trial 4 of both, as uninterrupted.
        answer_into(&mut w, &mut again, &trial(4), 0);
        answer_into(&mut w, &mut o1_again, &trial(4), 1);
        drop(w);
        // Per run, the samples of the uninterrupted recording, in order, each once.
        let of_run = |lines: &[String], run: u32| -> Vec<String> {
            let tag = format!("\"at\":{{\"run\":{run},");
            lines.iter().filter(|l| l.contains(&tag)).cloned().collect()
        };
        let got = sample_lines(&path);
        for run in [0, 1] {
            assert_eq!(of_run(&got, run), of_run(&expected, run), "run {run}");
        }
        assert_eq!(got.len(), expected.len());
        // And it replays as the uninterrupted one.
        let (a, b) = (
            Recording::open(&path).unwrap(),
            Recording::open(&whole).unwrap(),
        );
        for run in [0, 1] {
            let (mut x, mut y) = (Replay::new(a.clone(), run), Replay::new(b.clone(), run));
            assert_eq!(run_all(&mut x, &vs), run_all(&mut y, &vs), "run {run}");
        }

        // A study's run resumed from its checkpoint after trial 2: cut back to it.
        let dropped = crate::record::cut(&path, 0, (3, 0)).unwrap();
        assert!(dropped > 0);
        let left = sample_lines(&path);
        assert_eq!(of_run(&left, 1), of_run(&expected, 1));
        assert!(of_run(&left, 0)
            .iter()
            .all(|l| !l.contains("\"trial\":3,\"step\"") && !l.contains("\"trial\":4,\"step\"")));
        // A file cut short in its header is begun again.
        let short = temp("continued-short.jsonl");
        std::fs::write(&short, "{\"format\":\"affectrl-af").unwrap();
        drop(RecordWriter::continue_or_create(&short, "oracle", None, "").unwrap());
        assert!(Recording::open(&short).unwrap().samples().is_empty());
    }

    fn corrupt_case(name: &str, body: &str) -> String {
        let path = temp(name);
        let mut f = std::fs::File::create(&path).unwrap();
        f.write_all(body.as_bytes()).unwrap();
        Replay::open(&path, 0).unwrap_err().to_string()
    }

    #[test]
    fn corrupt_files_name_file_and_line() {
        let path = temp("good.jsonl");
        let mut w = RecordWriter::create(&path, "oracle", "").unwrap();
        let mut o = Oracle::new(Map::default_map(), 20.0);
        for v in views(1, 50) {
            if let Some(a) = o.observe(&v) {
                w.write(&a, Some(ViewKey::new(&v, 0))).unwrap();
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
        for v in [0, 3] {
            let name = format!("v{v}.jsonl");
            let e = corrupt_case(
                &name,
                &format!(
                    "{}\n{sample}\n",
                    header.replace("\"version\":2", &format!("\"version\":{v}"))
                ),
            );
            assert!(
                e.contains(&format!(
                    "{name}, line 1: format version {v} is not supported (this build reads \
                     versions 1 and 2)"
                )),
                "{e}"
            );
        }
        // `at` must fit the version: version 2 needs the run, version 1 has none.
        let e = corrupt_case(
            "v2-no-run.jsonl",
            &format!(
                "{header}\n{sample}\n{}\n",
                sample.replace("\"at\":{\"run\":0,", "\"at\":{")
            ),
        );
        assert!(
            e.contains(
                "v2-no-run.jsonl, line 3: \"at\" has no \"run\" (a version 2 file needs it)"
            ),
            "{e}"
        );
        let e = corrupt_case(
            "v1-run.jsonl",
            &format!(
                "{}\n{sample}\n",
                header.replace("\"version\":2", "\"version\":1")
            ),
        );
        assert!(
            e.contains("v1-run.jsonl, line 2: \"at\" has a \"run\", which a version 1 file"),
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
        let e = Replay::open(&temp("missing.jsonl"), 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.jsonl: No such file"), "{e}");
    }
}
