//! Recording what a source published, for exact replay (`--record FILE`,
//! `replay:FILE`).
//!
//! # File format `affectrl-affect`, version 2 (written by this build)
//!
//! UTF-8 text, one JSON object per line (JSON Lines), `\n` line ends.
//!
//! Line 1, the header:
//! ```json
//! {"format":"affectrl-affect","version":2,"source":"noisy-oracle","created_unix_s":1765640000,
//!  "expressions":["angry","disgust","fear","happy","sad","surprise","neutral"],"note":"...",
//!  "config":"3f0c2a9d41b7e655"}
//! ```
//! `source` is the spec of the recorded source as given; `expressions` names the
//! entries of every `intensities` array, in order; `note` is free text (may be empty);
//! `config`, when the writer knew it (the affect process always does), is the
//! experiment's config as a results folder records it ([`config_fingerprint`]: 64-bit
//! FNV-1a of `Config::to_results_toml`, 16 hex digits). A file without it reads as
//! before.
//!
//! Every further line is one published sample, in publication order:
//! ```json
//! {"seq":3,"agent":0,"trial":7,"step":33,"timestamp_ns":0,
//!  "intensities":[0,0,0,1,0,0,0],"face":1,"source":"oracle",
//!  "at":{"run":2,"agent":0,"trial":7,"step":35,"seq":1234}}
//! ```
//! The first eight fields are those of `Affect` (`source` by its `SourceKind` name).
//! `at` is the step whose `observe()` call returned the sample: the run it belongs to
//! (`ViewMsg::run` over IPC, the run of the in-process experiment) and the `View`'s
//! agent, trial, step and the world's sequence number. For oracle-like sources it
//! differs from the sample's own `trial`/`step` only when the sample was delayed. A
//! replay matches a view on (run, trial, step); `agent` and `seq` are informational (a
//! run is played by one agent, whose index differs between the process trio and the
//! in-process path). Samples published without a step (a live source's frame stream)
//! have `"at":null`. Intensities are written as the shortest decimal that reads back to
//! the same `f32`, so a replay is bit-exact.
//!
//! Each sample is flushed to the file as it is written, so a crash loses at most the
//! line being written; [`crate::replay::Replay`] reports such a torn last line as an
//! error naming the file and line. An existing file is never overwritten by
//! [`RecordWriter::create`].
//!
//! # Continuing a recording
//! [`RecordWriter::continue_or_create`] (`affect-proc --continue-record`: an affect
//! process restarted by the launcher, a study's run resumed from its checkpoint) goes
//! on with an existing version-2 file made with the same source and config
//! ([`check_made_with`]: one made with another is refused, naming what differs): a torn
//! last line (no line end) is dropped. Every writer, continuing or not, cuts a run
//! back whenever a view of it comes that is not after the last one recorded for that
//! run (a world/agent pair restarted from a checkpoint plays its trials again; a
//! restarted affect process answers again the view its predecessor may not have
//! answered): the samples of that run from that view on are dropped first ([`cut`]:
//! the file is rewritten whole, a temporary file, fsync, rename). So the file holds,
//! per run, the samples of the views the agents were last answered, in order, each
//! once, and a replay of it gives what they received.
//!
//! # Version 1 (read, no longer written)
//!
//! The same, with `"version":1` and an `at` without `run`:
//! `"at":{"agent":0,"trial":7,"step":35,"seq":1234}`. A replay matches a view on
//! (agent, trial, step) and serves the file for any run. A version-1 file of several
//! runs cannot say which sample belongs to which run: opening one in which a key
//! repeats, or in which an agent's `at` goes back to an earlier (trial, step) (a new
//! run, even where the runs' keys happen not to repeat), is an error naming the file,
//! both lines and the keys (record it again with this build). Any other version is
//! refused.

use crate::source::AffectSource;
use affectrl_shared::messages::{Affect, Expression, SourceKind, View, ViewMsg};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The `format` field of the header.
pub const FORMAT_NAME: &str = "affectrl-affect";
/// The `version` field this crate writes (it reads this one and [`FORMAT_VERSION_1`]).
pub const FORMAT_VERSION: u32 = 2;
/// The first version: view keys without the run (read only).
pub const FORMAT_VERSION_1: u32 = 1;

#[derive(Debug, Error)]
pub enum RecordError {
    #[error(
        "record file {path}: already exists (not overwritten; remove it or choose another name)"
    )]
    Exists { path: String },
    #[error("record file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("record file {path}, line {line}: {why}; cannot continue it")]
    Corrupt {
        path: String,
        line: usize,
        why: String,
    },
    #[error("record file {path}: made with {what}; not continued")]
    Mismatch { path: String, what: String },
}

/// The header line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordHeader {
    pub format: String,
    pub version: u32,
    /// Spec of the recorded source.
    pub source: String,
    pub created_unix_s: u64,
    pub expressions: Vec<String>,
    #[serde(default)]
    pub note: String,
    /// [`config_fingerprint`] of the experiment the recording was made in, if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<String>,
}

/// The fingerprint of an experiment's config as a results folder records it
/// (`Config::to_results_toml`, without `[ipc]`, `[supervise]` and `[checkpoint]`):
/// 64-bit FNV-1a, 16 hex digits (the checkpoints' `config` line names the same number).
pub fn config_fingerprint(config: &affectrl_shared::config::Config) -> String {
    let h = config
        .to_results_toml()
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
    format!("{h:016x}")
}

/// The step a sample was published for: the run and the observed `View`'s identity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ViewKey {
    /// The run the view belongs to (always 0 in a version-1 file, which has no run).
    pub run: u32,
    pub agent: u32,
    pub trial: u32,
    pub step: u32,
    /// The world's sequence number of the view (informational; not matched on replay).
    pub seq: u64,
}

impl ViewKey {
    /// The key of `view`, observed in run `run`.
    pub fn new(view: &View, run: u32) -> ViewKey {
        ViewKey {
            run,
            agent: view.agent,
            trial: view.trial,
            step: view.step,
            seq: view.seq,
        }
    }
}

impl From<&ViewMsg> for ViewKey {
    /// The key of a view received over IPC (its run is `ViewMsg::run`).
    fn from(m: &ViewMsg) -> ViewKey {
        ViewKey::new(&m.view, m.run)
    }
}

/// `at` as written: `run` is required in version 2 and absent in version 1 (checked by
/// the reader, which knows the version).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct AtLine {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<u32>,
    pub agent: u32,
    pub trial: u32,
    pub step: u32,
    pub seq: u64,
}

impl From<ViewKey> for AtLine {
    fn from(k: ViewKey) -> AtLine {
        AtLine {
            run: Some(k.run),
            agent: k.agent,
            trial: k.trial,
            step: k.step,
            seq: k.seq,
        }
    }
}

impl AtLine {
    /// The key, if the line's `run` agrees with the file's version.
    pub fn key(&self, version: u32) -> Result<ViewKey, String> {
        let run = match (self.run, version) {
            (Some(run), FORMAT_VERSION) => run,
            (None, FORMAT_VERSION_1) => 0,
            (None, _) => {
                return Err(format!(
                    "\"at\" has no \"run\" (a version {version} file needs it)"
                ))
            }
            (Some(_), _) => {
                return Err(format!(
                    "\"at\" has a \"run\", which a version {version} file does not have"
                ))
            }
        };
        Ok(ViewKey {
            run,
            agent: self.agent,
            trial: self.trial,
            step: self.step,
            seq: self.seq,
        })
    }
}

/// One sample line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SampleLine {
    pub seq: u64,
    pub agent: u32,
    pub trial: u32,
    pub step: u64,
    pub timestamp_ns: u64,
    pub intensities: [f32; Expression::COUNT],
    pub face: u8,
    pub source: String,
    pub at: Option<AtLine>,
}

impl SampleLine {
    fn new(a: &Affect, at: Option<ViewKey>) -> SampleLine {
        SampleLine {
            seq: a.seq,
            agent: a.agent,
            trial: a.trial,
            step: a.step,
            timestamp_ns: a.timestamp_ns,
            intensities: a.intensities,
            face: a.face,
            source: SourceKind::from_u8(a.source)
                .map_or_else(|| format!("unknown-{}", a.source), |k| k.name().to_string()),
            at: at.map(AtLine::from),
        }
    }

    /// The sample, if the line is a valid one.
    pub fn affect(&self) -> Result<Affect, String> {
        let kind = kind_from_name(&self.source)
            .ok_or_else(|| format!("unknown source kind {:?}", self.source))?;
        let a = Affect {
            seq: self.seq,
            agent: self.agent,
            trial: self.trial,
            step: self.step,
            timestamp_ns: self.timestamp_ns,
            intensities: self.intensities,
            face: self.face,
            source: kind as u8,
            _pad: [0; 2],
        };
        a.validate()?;
        Ok(a)
    }
}

pub(crate) fn kind_from_name(name: &str) -> Option<SourceKind> {
    (0..=u8::MAX)
        .map_while(SourceKind::from_u8)
        .find(|k| k.name() == name)
}

/// Writes a record file: the header at creation, then one flushed line per sample.
#[derive(Debug)]
pub struct RecordWriter {
    path: PathBuf,
    out: BufWriter<File>,
    samples: u64,
    /// Continuing ([`RecordWriter::continue_or_create`]): per run, the (trial, step) of
    /// the last view recorded; a view not after it cuts the run back first.
    last: Option<BTreeMap<u32, (u32, u32)>>,
}

/// The run and the (trial, step) of a recorded sample's view.
type RunAt = (u32, (u32, u32));

/// A record file read for continuing: its header line, then per sample line the line
/// (with its `\n`) and its view's run and (trial, step) (None without `at`).
struct Lines {
    header: Vec<u8>,
    made: RecordHeader,
    samples: Vec<(Vec<u8>, Option<RunAt>)>,
}

/// Read `path` for continuing it: None if it does not exist or holds no whole header
/// line (a crash while it was created); a torn last line is left out.
fn read_lines(path: &Path) -> Result<Option<Lines>, RecordError> {
    let shown = path.display().to_string();
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(RecordError::Io {
                path: shown,
                source,
            })
        }
    };
    let corrupt = |line: usize, why: String| RecordError::Corrupt {
        path: shown.clone(),
        line,
        why,
    };
    let mut lines = bytes.split_inclusive(|b| *b == b'\n');
    let Some(first) = lines.next().filter(|l| l.ends_with(b"\n")) else {
        return Ok(None);
    };
    let header: RecordHeader =
        serde_json::from_slice(first).map_err(|e| corrupt(1, format!("not a header line: {e}")))?;
    if header.format != FORMAT_NAME || header.version != FORMAT_VERSION {
        return Err(corrupt(
            1,
            format!(
                "format {:?} version {}, not {FORMAT_NAME:?} version {FORMAT_VERSION}",
                header.format, header.version
            ),
        ));
    }
    let mut samples = Vec::new();
    for (i, line) in lines.enumerate() {
        if !line.ends_with(b"\n") {
            // The line being written when the writer died.
            break;
        }
        let sample: SampleLine = serde_json::from_slice(line)
            .map_err(|e| corrupt(i + 2, format!("not a sample line: {e}")))?;
        let at = match sample.at {
            Some(a) => {
                let k = a.key(FORMAT_VERSION).map_err(|m| corrupt(i + 2, m))?;
                Some((k.run, (k.trial, k.step)))
            }
            None => None,
        };
        samples.push((line.to_vec(), at));
    }
    Ok(Some(Lines {
        header: first.to_vec(),
        made: header,
        samples,
    }))
}

/// Write `lines` to `path` whole: a temporary file, fsync, rename, fsync of the folder.
fn rewrite(path: &Path, lines: &Lines) -> Result<(), RecordError> {
    let io = |source| RecordError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let written = (|| -> std::io::Result<()> {
        let mut f = BufWriter::new(File::create(&tmp)?);
        f.write_all(&lines.header)?;
        for (line, _) in &lines.samples {
            f.write_all(line)?;
        }
        f.into_inner().map_err(|e| e.into_error())?.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    std::fs::rename(&tmp, path).map_err(io)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir).and_then(|d| d.sync_all()).map_err(io)?;
    }
    Ok(())
}

/// What differs between the header `made` and a recording of `source_spec` in the
/// experiment of fingerprint `config` (None: they agree).
fn differs(made: &RecordHeader, source_spec: &str, config: Option<&str>) -> Option<String> {
    if made.source != source_spec {
        return Some(format!("source {}, not {source_spec}", made.source));
    }
    match (made.config.as_deref(), config) {
        (Some(a), Some(b)) if a != b => Some(format!(
            "another experiment config (fingerprint {a}, not {b})"
        )),
        (None, Some(b)) => Some(format!(
            "no config in its header (written by an older build), not config {b}"
        )),
        _ => None,
    }
}

/// Check that the record file `path`, if it exists with a whole header, was made with
/// source `source_spec` in the experiment of fingerprint `config` ([`config_fingerprint`];
/// None: not checked): [`RecordError::Mismatch`] naming what differs otherwise. A file
/// that does not exist, or holds no whole header, passes (it is begun again).
pub fn check_made_with(
    path: &Path,
    source_spec: &str,
    config: Option<&str>,
) -> Result<(), RecordError> {
    match read_lines(path)? {
        Some(lines) => match differs(&lines.made, source_spec, config) {
            Some(what) => Err(RecordError::Mismatch {
                path: path.display().to_string(),
                what,
            }),
            None => Ok(()),
        },
        None => Ok(()),
    }
}

/// Cut the record file `path` back: drop its samples of run `run` whose view is at or
/// after `from` (trial, step), and a torn last line. Returns the samples dropped (a
/// file that does not exist, or holds no whole header, is left as it is: 0).
pub fn cut(path: &Path, run: u32, from: (u32, u32)) -> Result<u64, RecordError> {
    let Some(mut lines) = read_lines(path)? else {
        return Ok(0);
    };
    let before = lines.samples.len();
    lines
        .samples
        .retain(|(_, at)| !at.is_some_and(|(r, key)| r == run && key >= from));
    let dropped = (before - lines.samples.len()) as u64;
    rewrite(path, &lines)?;
    Ok(dropped)
}

impl RecordWriter {
    /// Create `path` (which must not exist) and write the header naming `source_spec`.
    pub fn create(path: &Path, source_spec: &str, note: &str) -> Result<RecordWriter, RecordError> {
        RecordWriter::create_in(path, source_spec, None, note)
    }

    /// [`RecordWriter::create`], the header naming the experiment's config too
    /// ([`config_fingerprint`]).
    pub fn create_in(
        path: &Path,
        source_spec: &str,
        config: Option<&str>,
        note: &str,
    ) -> Result<RecordWriter, RecordError> {
        let shown = path.display().to_string();
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| match source.kind() {
                std::io::ErrorKind::AlreadyExists => RecordError::Exists {
                    path: shown.clone(),
                },
                _ => RecordError::Io {
                    path: shown.clone(),
                    source,
                },
            })?;
        let mut w = RecordWriter {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
            samples: 0,
            last: Some(BTreeMap::new()),
        };
        let header = RecordHeader {
            format: FORMAT_NAME.to_string(),
            version: FORMAT_VERSION,
            source: source_spec.to_string(),
            created_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            expressions: Expression::ALL
                .iter()
                .map(|e| e.name().to_string())
                .collect(),
            note: note.to_string(),
            config: config.map(str::to_string),
        };
        w.write_line(&header)?;
        Ok(w)
    }

    /// Go on with `path` if it exists (see the module's "Continuing a recording"): made
    /// with another source or config ([`check_made_with`]) it is refused; else a torn
    /// last line is dropped and the rest kept. Without it, [`RecordWriter::create_in`]
    /// it. Either way the writer then cuts a run back when a view of it is not after
    /// the last one recorded ([`RecordWriter::view`]).
    pub fn continue_or_create(
        path: &Path,
        source_spec: &str,
        config: Option<&str>,
        note: &str,
    ) -> Result<RecordWriter, RecordError> {
        let mut w = match read_lines(path)? {
            None => {
                // None there, or a header cut short: begin it again.
                if path.exists() {
                    std::fs::remove_file(path).map_err(|source| RecordError::Io {
                        path: path.display().to_string(),
                        source,
                    })?;
                }
                RecordWriter::create_in(path, source_spec, config, note)?
            }
            Some(lines) => {
                if let Some(what) = differs(&lines.made, source_spec, config) {
                    return Err(RecordError::Mismatch {
                        path: path.display().to_string(),
                        what,
                    });
                }
                let mut last = BTreeMap::new();
                for (_, at) in &lines.samples {
                    if let Some((run, key)) = at {
                        let l = last.entry(*run).or_insert(*key);
                        *l = (*l).max(*key);
                    }
                }
                let samples = lines.samples.len() as u64;
                rewrite(path, &lines)?;
                let mut w = RecordWriter::append(path)?;
                w.samples = samples;
                w.last = Some(last);
                return Ok(w);
            }
        };
        w.last = Some(BTreeMap::new());
        Ok(w)
    }

    fn append(path: &Path) -> Result<RecordWriter, RecordError> {
        let file = OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|source| RecordError::Io {
                path: path.display().to_string(),
                source,
            })?;
        Ok(RecordWriter {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
            samples: 0,
            last: None,
        })
    }

    /// A view `at` is being answered: if `at` is not after the last view recorded for
    /// its run, that run's samples from `at` on are dropped first (the file rewritten
    /// whole), so the view's answer, if any, is recorded once and in order. Does
    /// nothing otherwise.
    pub fn view(&mut self, at: ViewKey) -> Result<(), RecordError> {
        let key = (at.trial, at.step);
        let Some(last) = self.last.as_ref().and_then(|l| l.get(&at.run)) else {
            return Ok(());
        };
        if key > *last {
            return Ok(());
        }
        let dropped = cut(&self.path, at.run, key)?;
        let mut w = RecordWriter::append(&self.path)?;
        w.samples = self.samples.saturating_sub(dropped);
        let mut last = self.last.take().unwrap_or_default();
        // What is left of the run: recomputed from the file only when it is cut again.
        last.insert(at.run, (key.0, key.1.saturating_sub(1)));
        if key == (0, 0) {
            last.remove(&at.run);
        }
        w.last = Some(last);
        *self = w;
        Ok(())
    }

    fn write_line<T: Serialize>(&mut self, value: &T) -> Result<(), RecordError> {
        let io = |source| RecordError::Io {
            path: self.path.display().to_string(),
            source,
        };
        serde_json::to_writer(&mut self.out, value).map_err(|e| io(e.into()))?;
        self.out.write_all(b"\n").map_err(io)?;
        self.out.flush().map_err(io)
    }

    /// Append one sample; `at` is the step whose observation returned it, with its run
    /// (`ViewKey::new(&view, run)`, or `ViewKey::from(&view_msg)`; None for a sample
    /// published without a step, e.g. a live frame stream). Flushed at once.
    pub fn write(&mut self, sample: &Affect, at: Option<ViewKey>) -> Result<(), RecordError> {
        if let Some(k) = at {
            self.view(k)?;
        }
        self.write_line(&SampleLine::new(sample, at))?;
        self.samples += 1;
        if let (Some(last), Some(k)) = (self.last.as_mut(), at) {
            let l = last.entry(k.run).or_insert((k.trial, k.step));
            *l = (*l).max((k.trial, k.step));
        }
        Ok(())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Samples written so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }
}

/// Wraps any source and records every sample it returns from `observe()`, keyed by the
/// run it was given (`new`, `create`, changed with [`Recorder::set_run`]).
///
/// A failed write never changes what the source returns: the error is kept (first one
/// only), logged once, and later samples are not written; check it with
/// [`Recorder::check`] (e.g. once per trial) to stop the experiment.
#[derive(Debug)]
pub struct Recorder<S> {
    inner: S,
    writer: RecordWriter,
    run: u32,
    error: Option<RecordError>,
}

impl<S: AffectSource> Recorder<S> {
    /// Record what `inner` returns into `writer`, as observed in run `run`.
    pub fn new(inner: S, writer: RecordWriter, run: u32) -> Recorder<S> {
        Recorder {
            inner,
            writer,
            run,
            error: None,
        }
    }

    /// Record `inner` (observing run `run`) into a new file `path`, whose header names
    /// `source_spec`.
    pub fn create(
        inner: S,
        path: &Path,
        source_spec: &str,
        run: u32,
    ) -> Result<Recorder<S>, RecordError> {
        Ok(Recorder::new(
            inner,
            RecordWriter::create(path, source_spec, "")?,
            run,
        ))
    }

    /// The run the next samples are recorded for.
    pub fn run(&self) -> u32 {
        self.run
    }

    /// Record the next samples for run `run` (e.g. with a new inner source for it, see
    /// [`Recorder::inner_mut`]).
    pub fn set_run(&mut self, run: u32) {
        self.run = run;
    }

    /// Swap the inner source for `inner` and record from now on for run `run`; returns
    /// the previous source. One file can so hold the runs of an experiment in turn.
    pub fn replace(&mut self, inner: S, run: u32) -> S {
        self.run = run;
        std::mem::replace(&mut self.inner, inner)
    }

    pub fn inner(&self) -> &S {
        &self.inner
    }

    pub fn inner_mut(&mut self) -> &mut S {
        &mut self.inner
    }

    pub fn into_inner(self) -> S {
        self.inner
    }

    pub fn writer(&self) -> &RecordWriter {
        &self.writer
    }

    /// The first write error, if any.
    pub fn check(&self) -> Result<(), &RecordError> {
        self.error.as_ref().map_or(Ok(()), Err)
    }
}

impl<S: AffectSource> AffectSource for Recorder<S> {
    fn kind(&self) -> SourceKind {
        self.inner.kind()
    }

    fn observe(&mut self, view: &View) -> Option<Affect> {
        let sample = self.inner.observe(view)?;
        if self.error.is_none() {
            if let Err(e) = self
                .writer
                .write(&sample, Some(ViewKey::new(view, self.run)))
            {
                tracing::error!("{e}; recording stopped");
                self.error = Some(e);
            }
        }
        Some(sample)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_written_with_the_run_they_were_observed_in() {
        let dir = std::env::temp_dir().join(format!("affect-proc-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("runs.jsonl");
        let _ = std::fs::remove_file(&path);
        /// Answers every view.
        struct Always;
        impl AffectSource for Always {
            fn kind(&self) -> SourceKind {
                SourceKind::Oracle
            }
            fn observe(&mut self, v: &View) -> Option<Affect> {
                Some(Affect {
                    seq: v.seq,
                    agent: v.agent,
                    trial: v.trial,
                    step: u64::from(v.step),
                    intensities: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                    face: 1,
                    source: SourceKind::Oracle as u8,
                    ..Default::default()
                })
            }
        }
        let view = View {
            seq: 12,
            agent: 3,
            trial: 4,
            step: 5,
            ..Default::default()
        };
        let mut rec = Recorder::create(Always, &path, "oracle", 2).unwrap();
        rec.observe(&view);
        rec.set_run(7);
        assert_eq!(rec.run(), 7);
        rec.observe(&view);
        let msg = ViewMsg {
            view,
            run: 9,
            ..Default::default()
        };
        assert_eq!(ViewKey::from(&msg), ViewKey::new(&view, 9));
        drop(rec);
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3, "{text}");
        assert!(
            lines[0].starts_with("{\"format\":\"affectrl-affect\",\"version\":2,"),
            "{}",
            lines[0]
        );
        for (line, run) in [(lines[1], 2), (lines[2], 7)] {
            assert!(
                line.ends_with(&format!(
                    ",\"at\":{{\"run\":{run},\"agent\":3,\"trial\":4,\"step\":5,\"seq\":12}}}}"
                )),
                "{line}"
            );
        }
    }

    #[test]
    fn a_recording_made_with_another_source_or_config_is_not_continued() {
        let dir = std::env::temp_dir().join(format!("affect-proc-made-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("made.jsonl");
        let _ = std::fs::remove_file(&path);
        drop(RecordWriter::create_in(&path, "video:/a.mp4", Some("00000000000000aa"), "").unwrap());
        let refused = |spec: &str, config: Option<&str>| -> String {
            let e = check_made_with(&path, spec, config)
                .unwrap_err()
                .to_string();
            let again = RecordWriter::continue_or_create(&path, spec, config, "")
                .unwrap_err()
                .to_string();
            assert_eq!(e, again);
            e
        };
        assert_eq!(
            refused("video:/b.mp4", Some("00000000000000aa")),
            format!(
                "record file {}: made with source video:/a.mp4, not video:/b.mp4; not continued",
                path.display()
            )
        );
        assert!(refused("video:/a.mp4", Some("00000000000000bb")).ends_with(
            "made with another experiment config (fingerprint 00000000000000aa, not 00000000000000bb); not continued"
        ));
        // The same source and config: continued.
        check_made_with(&path, "video:/a.mp4", Some("00000000000000aa")).unwrap();
        drop(
            RecordWriter::continue_or_create(&path, "video:/a.mp4", Some("00000000000000aa"), "")
                .unwrap(),
        );
        // A header without a config (an older build) is not taken for this experiment's.
        std::fs::remove_file(&path).unwrap();
        drop(RecordWriter::create(&path, "video:/a.mp4", "").unwrap());
        assert!(
            refused("video:/a.mp4", Some("00000000000000aa")).contains("no config in its header")
        );
        check_made_with(&path, "video:/a.mp4", None).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn kinds_round_trip_by_name() {
        for v in 0..=6u8 {
            let k = SourceKind::from_u8(v).unwrap();
            assert_eq!(kind_from_name(k.name()), Some(k));
        }
        assert_eq!(kind_from_name("webcam"), None);
    }

    #[test]
    fn f32_intensities_survive_json_bit_exactly() {
        // The format relies on serde_json writing the shortest f32 decimal and reading
        // it back (through f64) to the same bits. Check a dense sweep of [0, 1].
        let mut bits = 0u32;
        let one = 1.0f32.to_bits();
        let mut checked = 0;
        while bits <= one {
            let x = f32::from_bits(bits);
            let text = serde_json::to_string(&x).unwrap();
            let back: f32 = serde_json::from_str(&text).unwrap();
            assert_eq!(back.to_bits(), x.to_bits(), "{x:e} -> {text}");
            bits += 997; // ~1.07e6 values spread over all exponents
            checked += 1;
        }
        assert!(checked > 1_000_000);
    }
}
