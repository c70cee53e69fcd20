//! A run's state between two of its trials, as the experiment loop hands it out every
//! `checkpoint.every_trials` trials ([`crate::ExperimentLoop::with_checkpoints`]) and
//! takes it back ([`crate::PausedRun::from_checkpoint`]): the learner's networks,
//! random generator and trial number, and the views its affect source was shown (the
//! judged steps of the run so far, in order). A deterministic source (oracle, noisy
//! tutor, faces, replay) is in the state they leave it in once a fresh one has been
//! shown them again, as a restarted affect process does with its journal; the world
//! keeps nothing between trials (every trial starts at the start pose).
//!
//! The file: a text header (format, version, the config's fingerprint, setting, run,
//! trials done), the learner's bytes, the views, and a checksum of everything before
//! it. A file of another format, version or config, or one that is cut short or
//! changed, is refused with one line saying which.

use affectrl_shared::config::Setting;
use affectrl_shared::messages::{View, VIEW_FILE_BYTES};
use std::io::Write;
use std::path::PathBuf;

/// The first line of every checkpoint file.
const MAGIC: &str = "affectrl-checkpoint 1";
/// Bytes of one view in the file.
const VIEW_BYTES: usize = VIEW_FILE_BYTES;

/// A run's state after `trials_done` trials (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct RunCheckpoint {
    pub setting: Setting,
    pub run: u32,
    pub trials_done: u32,
    /// [`crate::Learner::save`]'s bytes.
    pub learner: Vec<u8>,
    /// The views the run's affect source judged so far, in order.
    pub judged: Vec<View>,
}

/// 64-bit FNV-1a: the checksum of a file and the fingerprint of a config's text.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

impl RunCheckpoint {
    /// The file's bytes; `config` names the experiment (the fingerprint of the results
    /// folder's config.toml) and `version` the program that wrote it.
    pub fn encode(&self, config: u64, version: &str) -> Vec<u8> {
        let header = format!(
            "{MAGIC}\nversion {version}\nconfig {config:016x}\nsetting {} run {} trials {}\nlearner {} views {}\n",
            self.setting.name(),
            self.run,
            self.trials_done,
            self.learner.len(),
            self.judged.len()
        );
        let mut out = Vec::with_capacity(
            header.len() + self.learner.len() + VIEW_BYTES * self.judged.len() + 8,
        );
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(&self.learner);
        for v in &self.judged {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let sum = fnv1a(&out);
        out.extend_from_slice(&sum.to_le_bytes());
        out
    }

    /// The same run's state in `setting`, which shares the trials played so far with
    /// this one's (`Schedule::shared_trials`): the learner's bytes are the same (a fork
    /// changes only its schedule, which is not saved); setting none's source is shown
    /// no views.
    pub fn as_setting(&self, setting: Setting) -> RunCheckpoint {
        RunCheckpoint {
            setting,
            run: self.run,
            trials_done: self.trials_done,
            learner: self.learner.clone(),
            judged: match setting {
                Setting::None => Vec::new(),
                _ => self.judged.clone(),
            },
        }
    }

    /// Read a file [`RunCheckpoint::encode`] wrote for this `config` and `version`; the
    /// error says in a few words why it is refused.
    pub fn decode(bytes: &[u8], config: u64, version: &str) -> Result<RunCheckpoint, String> {
        let (body, sum) = bytes.split_last_chunk::<8>().ok_or("it is cut short")?;
        if fnv1a(body) != u64::from_le_bytes(*sum) {
            return Err("its checksum does not match (cut short or changed)".into());
        }
        let mut lines = Vec::new();
        let mut at = 0;
        for _ in 0..5 {
            let end = body[at..]
                .iter()
                .position(|&b| b == b'\n')
                .ok_or("its header is cut short")?;
            lines.push(
                std::str::from_utf8(&body[at..at + end]).map_err(|_| "its header is not text")?,
            );
            at += end + 1;
        }
        if lines[0] != MAGIC {
            return Err(format!(
                "it is not a checkpoint of this format ({:?})",
                lines[0]
            ));
        }
        let theirs = lines[1].strip_prefix("version ").unwrap_or(lines[1]);
        if theirs != version {
            return Err(format!(
                "it was written by version {theirs}, this is {version}"
            ));
        }
        if lines[2] != format!("config {config:016x}") {
            return Err("it was written for another config".into());
        }
        let bad = || format!("its header does not read ({:?})", lines[3]);
        let words: Vec<&str> = lines[3].split(' ').collect();
        let [_, setting, _, run, _, trials] = words[..] else {
            return Err(bad());
        };
        let setting = Setting::parse(setting).ok_or_else(bad)?;
        let run: u32 = run.parse().map_err(|_| bad())?;
        let trials_done: u32 = trials.parse().map_err(|_| bad())?;
        let words: Vec<usize> = lines[4]
            .split(' ')
            .skip(1)
            .step_by(2)
            .map(|w| {
                w.parse()
                    .map_err(|_| format!("its header does not read ({:?})", lines[4]))
            })
            .collect::<Result<_, _>>()?;
        let [learner_len, views] = words[..] else {
            return Err(format!("its header does not read ({:?})", lines[4]));
        };
        let rest = &body[at..];
        if rest.len() != learner_len + VIEW_BYTES * views {
            return Err("its length does not match its header".into());
        }
        let (learner, judged) = rest.split_at(learner_len);
        Ok(RunCheckpoint {
            setting,
            run,
            trials_done,
            learner: learner.to_vec(),
            judged: judged
                .chunks_exact(VIEW_BYTES)
                .map(|b| View::from_le_bytes(b.try_into().expect("48 bytes")))
                .collect(),
        })
    }
}

/// Where an agent process keeps its runs' checkpoints, and what they must have been
/// written for (the results folder's config and the program's version).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckpointFiles {
    /// The results folder's `checkpoints` folder.
    pub dir: PathBuf,
    pub every: u32,
    /// The fingerprint of the results folder's config.
    pub config: u64,
    pub version: String,
}

impl CheckpointFiles {
    /// `SETTING-RUN.ckpt`: the checkpoint a run goes on from.
    pub fn path(&self, setting: Setting, run: u32) -> PathBuf {
        self.dir.join(format!("{}-{run}.ckpt", setting.name()))
    }

    /// `SETTING-RUN.TRIAL.pending`: a checkpoint written by an agent process after
    /// trial TRIAL, which becomes the run's checkpoint once trials.csv holds that
    /// trial's row and is synced (the launcher renames it).
    pub fn pending_path(&self, setting: Setting, run: u32, trial: u32) -> PathBuf {
        self.dir
            .join(format!("{}-{run}.{trial}.pending", setting.name()))
    }

    /// The checkpoint `setting`'s run `run` goes on from, if it has one that reads;
    /// `Err` says why one is refused.
    pub fn read(&self, setting: Setting, run: u32) -> Result<Option<RunCheckpoint>, String> {
        let p = self.path(setting, run);
        let bytes = match std::fs::read(&p) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(format!("{}: {e}", p.display())),
        };
        let state = RunCheckpoint::decode(&bytes, self.config, &self.version)
            .map_err(|why| format!("{}: refused ({why})", p.display()))?;
        if (state.setting, state.run) != (setting, run) {
            return Err(format!("{}: refused (it holds another run)", p.display()));
        }
        Ok(Some(state))
    }

    /// Write `state` whole as a pending checkpoint: a temporary file, fsync, rename.
    pub fn write_pending(&self, state: &RunCheckpoint) -> std::io::Result<PathBuf> {
        let target = self.pending_path(state.setting, state.run, state.trials_done);
        let tmp = target.with_extension("pending.tmp");
        let bytes = state.encode(self.config, &self.version);
        let written = (|| {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()?;
            std::fs::rename(&tmp, &target)
        })();
        if written.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        written.map(|()| target)
    }
}

/// Is `name` a file an agent process leaves in a checkpoint folder that is not (yet) a
/// checkpoint (a pending one, or a write cut short)?
pub fn is_pending_name(name: &str) -> bool {
    name.ends_with(".pending") || name.ends_with(".pending.tmp") || name.ends_with(".ckpt.tmp")
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::messages::PoseMsg;

    fn sample() -> RunCheckpoint {
        let view = |i: u32| View {
            seq: 7 + u64::from(i),
            agent: 2,
            trial: 3 + i,
            step: 40,
            action: 4,
            food: 1,
            social_on: 1,
            _pad: 0,
            before: PoseMsg {
                x: 1.5,
                y: -2.25,
                heading: 3,
                _pad: [0; 3],
            },
            after: PoseMsg {
                x: 1.75,
                y: f32::MIN_POSITIVE,
                heading: 7,
                _pad: [0; 3],
            },
        };
        RunCheckpoint {
            setting: Setting::B,
            run: 5,
            trials_done: 20,
            learner: (0..=255).collect(),
            judged: vec![view(0), view(1)],
        }
    }

    #[test]
    fn a_pending_checkpoint_is_written_whole_and_read_once_renamed() {
        let dir = std::env::temp_dir().join(format!("ckpt-pending-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let files = CheckpointFiles {
            dir: dir.clone(),
            every: 5,
            config: 0xabc,
            version: "0.1.0 x".into(),
        };
        let c = sample();
        assert_eq!(files.read(c.setting, c.run), Ok(None));
        let pending = files.write_pending(&c).unwrap();
        assert_eq!(pending, dir.join("b-5.20.pending"));
        assert!(is_pending_name("b-5.20.pending"));
        assert_eq!(files.read(c.setting, c.run), Ok(None));
        std::fs::rename(&pending, files.path(c.setting, c.run)).unwrap();
        assert_eq!(files.read(c.setting, c.run), Ok(Some(c.clone())));
        let e = files.read(c.setting, c.run + 1);
        assert_eq!(e, Ok(None));
        std::fs::copy(files.path(c.setting, c.run), files.path(c.setting, 6)).unwrap();
        assert!(files
            .read(c.setting, 6)
            .unwrap_err()
            .contains("another run"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_checkpoint_reads_back_as_written() {
        let c = sample();
        let bytes = c.encode(0xabc, "0.1.0");
        assert_eq!(RunCheckpoint::decode(&bytes, 0xabc, "0.1.0").unwrap(), c);
    }

    #[test]
    fn another_config_version_or_a_changed_or_cut_file_is_refused_in_words() {
        let bytes = sample().encode(0xabc, "0.1.0");
        let e = RunCheckpoint::decode(&bytes, 0xabd, "0.1.0").unwrap_err();
        assert!(e.contains("another config"), "{e}");
        let e = RunCheckpoint::decode(&bytes, 0xabc, "0.2.0").unwrap_err();
        assert!(e.contains("version 0.1.0, this is 0.2.0"), "{e}");
        let e = RunCheckpoint::decode(&bytes[..bytes.len() - 30], 0xabc, "0.1.0").unwrap_err();
        assert!(e.contains("checksum"), "{e}");
        let mut changed = bytes.clone();
        changed[150] ^= 1;
        let e = RunCheckpoint::decode(&changed, 0xabc, "0.1.0").unwrap_err();
        assert!(e.contains("checksum"), "{e}");
        let e = RunCheckpoint::decode(b"", 0xabc, "0.1.0").unwrap_err();
        assert!(e.contains("cut short"), "{e}");
        assert!(!e.contains('\n'));
    }
}
