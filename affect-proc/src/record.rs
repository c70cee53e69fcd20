//! Recording what a source published, for exact replay (`--record FILE`,
//! `replay:FILE`).
//!
//! # File format `affectrl-affect`, version 1
//!
//! UTF-8 text, one JSON object per line (JSON Lines), `\n` line ends.
//!
//! Line 1, the header:
//! ```json
//! {"format":"affectrl-affect","version":1,"source":"noisy-oracle","created_unix_s":1765640000,
//!  "expressions":["angry","disgust","fear","happy","sad","surprise","neutral"],"note":"..."}
//! ```
//! `source` is the spec of the recorded source as given; `expressions` names the
//! entries of every `intensities` array, in order; `note` is free text (may be empty).
//!
//! Every further line is one published sample, in publication order:
//! ```json
//! {"seq":3,"agent":0,"trial":7,"step":33,"timestamp_ns":0,
//!  "intensities":[0,0,0,1,0,0,0],"face":1,"source":"oracle",
//!  "at":{"agent":0,"trial":7,"step":35,"seq":1234}}
//! ```
//! The first eight fields are those of `Affect` (`source` by its `SourceKind` name).
//! `at` is the `View` whose `observe()` call returned the sample (agent, trial, step
//! and the world's sequence number): for oracle-like sources it differs from the
//! sample's own `trial`/`step` only when the sample was delayed. Samples published
//! without a step (a live source's frame stream) have `"at":null`. Intensities are
//! written as the shortest decimal that reads back to the same `f32`, so a replay is
//! bit-exact.
//!
//! Each sample is flushed to the file as it is written, so a crash loses at most the
//! line being written; [`crate::replay::Replay`] reports such a torn last line as an
//! error naming the file and line. An existing file is never overwritten.

use crate::source::AffectSource;
use affectrl_shared::messages::{Affect, Expression, SourceKind, View};
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The `format` field of the header.
pub const FORMAT_NAME: &str = "affectrl-affect";
/// The `version` field this crate writes and reads.
pub const FORMAT_VERSION: u32 = 1;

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
}

/// The step a sample was published for: the observed `View`'s identity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewKey {
    pub agent: u32,
    pub trial: u32,
    pub step: u32,
    /// The world's sequence number of the view (informational; not matched on replay).
    pub seq: u64,
}

impl From<&View> for ViewKey {
    fn from(v: &View) -> ViewKey {
        ViewKey {
            agent: v.agent,
            trial: v.trial,
            step: v.step,
            seq: v.seq,
        }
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
    pub at: Option<ViewKey>,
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
            at,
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
}

impl RecordWriter {
    /// Create `path` (which must not exist) and write the header naming `source_spec`.
    pub fn create(path: &Path, source_spec: &str, note: &str) -> Result<RecordWriter, RecordError> {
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
        };
        w.write_line(&header)?;
        Ok(w)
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

    /// Append one sample; `at` is the view whose observation returned it (None for a
    /// sample published without a step, e.g. a live frame stream). Flushed at once.
    pub fn write(&mut self, sample: &Affect, at: Option<&View>) -> Result<(), RecordError> {
        self.write_line(&SampleLine::new(sample, at.map(ViewKey::from)))?;
        self.samples += 1;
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

/// Wraps any source and records every sample it returns from `observe()`.
///
/// A failed write never changes what the source returns: the error is kept (first one
/// only), logged once, and later samples are not written; check it with
/// [`Recorder::check`] (e.g. once per trial) to stop the experiment.
#[derive(Debug)]
pub struct Recorder<S> {
    inner: S,
    writer: RecordWriter,
    error: Option<RecordError>,
}

impl<S: AffectSource> Recorder<S> {
    pub fn new(inner: S, writer: RecordWriter) -> Recorder<S> {
        Recorder {
            inner,
            writer,
            error: None,
        }
    }

    /// Record `inner` into a new file `path`, whose header names `source_spec`.
    pub fn create(inner: S, path: &Path, source_spec: &str) -> Result<Recorder<S>, RecordError> {
        Ok(Recorder::new(
            inner,
            RecordWriter::create(path, source_spec, "")?,
        ))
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
            if let Err(e) = self.writer.write(&sample, Some(view)) {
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
