//! Checkpoints within a run (`[checkpoint] every_trials`): `checkpoints/SETTING-RUN.ckpt`
//! in the results folder holds the state of an unfinished run after its last
//! checkpointed trial ([`agent_proc::RunCheckpoint`]). Each is written whole (a
//! temporary file, fsync, rename, fsync of the folder) after trials.csv holds that
//! trial's row and is synced, so a checkpoint never claims a row the disk lacks. A
//! rerun goes on from it, keeping the run's rows up to that trial; a checkpoint that
//! does not fit (cut short, changed, of another config or version, or ahead of
//! trials.csv) is refused in one line and its run starts again from its first trial.
//! The checkpoint of a finished run is removed.

use super::{disk, TrialRecord, GIT_REVISION};
use affectrl_shared::config::{Config, Setting};
use agent_proc::checkpoint::{fnv1a, is_pending_name, CheckpointFiles};
use agent_proc::RunCheckpoint;
use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The folder of a results folder's checkpoints.
pub const CHECKPOINT_DIR: &str = "checkpoints";

/// What a checkpoint must have been written by: this version at this revision.
pub fn version() -> String {
    format!("{} {GIT_REVISION}", env!("CARGO_PKG_VERSION"))
}

/// The fingerprint of an experiment: its config as the results folder records it.
pub fn fingerprint(config: &Config) -> u64 {
    fnv1a(config.to_results_toml().as_bytes())
}

/// The file of `setting`'s run `run` in results folder `dir`.
pub fn path(dir: &Path, setting: Setting, run: u32) -> PathBuf {
    dir.join(CHECKPOINT_DIR)
        .join(format!("{}-{run}.ckpt", setting.name()))
}

/// Write `state` into `dir` whole: a temporary file, fsync, rename, fsync of the folder.
pub fn write(dir: &Path, config: &Config, state: &RunCheckpoint) -> anyhow::Result<()> {
    let folder = dir.join(CHECKPOINT_DIR);
    fs::create_dir_all(&folder)
        .map_err(|e| anyhow::anyhow!(disk::describe("creating", &folder, &e)))?;
    let target = path(dir, state.setting, state.run);
    let tmp = target.with_extension("ckpt.tmp");
    let bytes = state.encode(fingerprint(config), &version());
    let written = (|| -> std::io::Result<()> {
        let mut f = File::create(&tmp)?;
        f.write_all(&bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        anyhow::bail!(disk::describe("writing", &tmp, &e));
    }
    fs::rename(&tmp, &target).map_err(|e| {
        let _ = fs::remove_file(&tmp);
        anyhow::anyhow!(disk::describe("writing", &target, &e))
    })?;
    // The rename is durable once the folder's entry is.
    File::open(&folder)
        .and_then(|d| d.sync_all())
        .map_err(|e| anyhow::anyhow!(disk::describe("syncing", &folder, &e)))?;
    Ok(())
}

/// Where the agent processes of the process trio keep the checkpoints of results
/// folder `dir` (`agent-proc --checkpoints`).
pub fn files(dir: &Path, config: &Config) -> CheckpointFiles {
    CheckpointFiles {
        dir: dir.join(CHECKPOINT_DIR),
        every: config.checkpoint.every_trials,
        config: fingerprint(config),
        version: version(),
    }
}

/// Make the pending checkpoint after trial `trial` of `setting`'s run `run` (written
/// whole by an agent process) the run's checkpoint: rename, then fsync of the folder.
/// Call it once trials.csv holds that trial's row and is synced. False if there is no
/// such pending file.
pub fn promote(
    files: &CheckpointFiles,
    setting: Setting,
    run: u32,
    trial: u32,
) -> anyhow::Result<bool> {
    let pending = files.pending_path(setting, run, trial);
    let target = files.path(setting, run);
    match fs::rename(&pending, &target) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => anyhow::bail!(disk::describe("writing", &target, &e)),
    }
    File::open(&files.dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| anyhow::anyhow!(disk::describe("syncing", &files.dir, &e)))?;
    Ok(true)
}

/// Remove the pending checkpoints of `setting`'s run `run` (a finished run, or one
/// whose agent process died before its row arrived).
pub fn remove_pending(files: &CheckpointFiles, setting: Setting, run: u32) {
    let prefix = format!("{}-{run}.", setting.name());
    let Ok(entries) = fs::read_dir(&files.dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with(&prefix) && is_pending_name(&name) {
            let _ = fs::remove_file(e.path());
        }
    }
}

/// Remove the checkpoint of a finished run (none is fine).
pub fn remove(dir: &Path, setting: Setting, run: u32) -> anyhow::Result<()> {
    let p = path(dir, setting, run);
    match fs::remove_file(&p) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            anyhow::bail!(disk::describe("removing", &p, &e))
        }
        _ => Ok(()),
    }
}

/// Remove the checkpoint folder if nothing is left in it.
pub fn remove_folder_if_empty(dir: &Path) {
    let _ = fs::remove_dir(dir.join(CHECKPOINT_DIR));
}

/// The checkpoints of `dir` a rerun can go on from, by (setting, run), given the rows
/// of trials.csv (`records`) and the runs complete in it (`done`): checkpoints of
/// complete runs are removed; one that does not read, is of another config or
/// version, or claims a trial whose row is missing is refused with one line on stderr
/// and removed (its run is redone from its first trial).
pub fn read_all(
    dir: &Path,
    config: &Config,
    records: &[TrialRecord],
    done: &BTreeSet<(Setting, u32)>,
) -> BTreeMap<(Setting, u32), RunCheckpoint> {
    let mut found = BTreeMap::new();
    let Ok(entries) = fs::read_dir(dir.join(CHECKPOINT_DIR)) else {
        return found;
    };
    let mut rows: BTreeMap<(Setting, u32), BTreeSet<u32>> = BTreeMap::new();
    for r in records {
        rows.entry((r.setting, r.run)).or_default().insert(r.trial);
    }
    let (fp, version) = (fingerprint(config), version());
    for entry in entries.flatten() {
        let p = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let key = name.strip_suffix(".ckpt").and_then(|stem| {
            let (setting, run) = stem.split_once('-')?;
            Some((Setting::parse(setting)?, run.parse::<u32>().ok()?))
        });
        let refuse = |why: &str| {
            affectrl_ipc::say!(
                "affectrl: {}: refused ({why}); its run starts again from its first trial",
                p.display()
            );
            let _ = fs::remove_file(&p);
        };
        let Some(key) = key else {
            if is_pending_name(&name) {
                // A write cut short by a crash, or an agent process's checkpoint whose
                // trial's row never reached the disk: the checkpoint before it stands.
                let _ = fs::remove_file(&p);
            }
            continue;
        };
        if done.contains(&key) {
            let _ = fs::remove_file(&p);
            continue;
        }
        let state = match fs::read(&p) {
            Ok(bytes) => RunCheckpoint::decode(&bytes, fp, &version),
            Err(e) => Err(e.to_string()),
        };
        match state {
            Err(why) => refuse(&why),
            Ok(s) if (s.setting, s.run) != key => refuse("it holds another run"),
            Ok(s) if s.trials_done >= config.experiment.trials || s.trials_done == 0 => {
                refuse(&format!(
                    "it is after trial {} of a run of {} trials",
                    s.trials_done, config.experiment.trials
                ))
            }
            Ok(s) => {
                let have = rows.get(&key);
                if (1..=s.trials_done).all(|t| have.is_some_and(|h| h.contains(&t))) {
                    found.insert(key, s);
                } else {
                    refuse(&format!(
                        "it is after trial {}, but {} lacks some of those rows",
                        s.trials_done,
                        dir.join(super::TRIALS_FILE).display()
                    ));
                }
            }
        }
    }
    found
}
