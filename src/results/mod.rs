//! The results folder: `trials.csv` appended and flushed trial by trial, `config.toml`
//! (the full config), `meta.json` (seed, version, git revision, host, command, times).
//! A rerun with the same config resumes it: finished runs are kept, partial ones go on
//! from their last checkpoint ([`checkpoints`]) or, without one, are redone from their
//! start (runs are deterministic, so the numbers are the same).
//! A row is appended whole or not at all; a full or read-only disk, or a folder that
//! disappears, ends the run with one line naming the file ([`disk`]).
//!
//! - [`trials`]: the record of one trial, a row of `trials.csv`.
//! - [`merge`]: join the results folders of the shards of one sweep.
//! - [`shard`]: which runs of a sweep a shard (`--shard I/N`) runs.

pub mod checkpoints;
pub mod disk;
pub mod follow;
pub mod merge;
pub mod shard;
pub mod trials;

pub use shard::Shard;
pub use trials::TrialRecord;

use affectrl_shared::config::{Config, Setting};
use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File, OpenOptions};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// The git revision this binary was built from (`unknown` outside a checkout).
pub const GIT_REVISION: &str = env!("AFFECTRL_GIT_REVISION");

pub const TRIALS_FILE: &str = "trials.csv";
pub const CONFIG_FILE: &str = "config.toml";
pub const META_FILE: &str = "meta.json";

/// meta.json: where a results folder came from. Read back typed; fields a folder's
/// meta.json lacks (an older version, a merge) read as their defaults.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Meta {
    pub seed: u64,
    pub settings: Vec<String>,
    pub runs: u32,
    pub trials: u32,
    pub version: String,
    pub git_revision: String,
    pub host: String,
    pub command: Vec<String>,
    pub started: String,
    pub finished: Option<String>,
    /// Steps of the trials the last session wrote.
    pub total_steps: Option<u64>,
    /// Steps it played: fewer than `total_steps` when settings shared their first
    /// trials (`runs::sweep`); absent in older folders and merges.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub played_steps: Option<u64>,
    /// Played steps per second of `wall_s`.
    pub steps_per_s: Option<f64>,
    pub wall_s: Option<f64>,
    /// The slice of the runs this folder holds (`--shard I/N`); absent when all.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// The revision of the `affectrl merge` that wrote this folder (merges only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub merge_revision: Option<String>,
    /// The folders a merge joined (merges only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub merged_from: Vec<MergedFrom>,
    /// Runs over the process trio: what each waiter of each process did (waits
    /// answered spinning, waits that blocked, the spin budget, the crowd), summed over
    /// the sessions of this command.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub waits: Vec<affectrl_ipc::WaitReport>,
    /// Runs over the process trio: restarts of a dead affect process, summed over the
    /// sessions of this command.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub affect_restarts: Option<u32>,
    /// Runs over the process trio: judged steps without affect in the trials this
    /// command's sessions wrote (the sum of their `missing_affect`; with a live source
    /// the gaps of its restarts among them).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub missing_affect: Option<u64>,
    /// Runs over the process trio: restarts of world/agent process pairs one of whose
    /// processes died, summed over the sessions of this command.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pair_restarts: Option<u32>,
    /// Runs over the process trio: trials the restarted pairs played again from their
    /// runs' last checkpoints (their rows were written once).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replayed_trials: Option<u64>,
}

/// One folder of a merge, as `merged_from` in meta.json records it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MergedFrom {
    pub dir: String,
    pub shard: Option<Shard>,
    pub command: Vec<String>,
    pub git_revision: Option<String>,
    pub host: Option<String>,
    pub started: Option<String>,
    pub finished: Option<String>,
    pub total_steps: Option<u64>,
    pub wall_s: Option<f64>,
    pub complete_runs: usize,
}

impl Meta {
    /// A fresh record of this process working on `settings` of `config`.
    fn for_this_process(config: &Config, settings: &[Setting]) -> Meta {
        Meta {
            seed: config.experiment.seed,
            settings: settings.iter().map(|s| s.name().to_string()).collect(),
            runs: config.experiment.runs,
            trials: config.experiment.trials,
            version: env!("CARGO_PKG_VERSION").to_string(),
            git_revision: GIT_REVISION.to_string(),
            host: hostname(),
            command: std::env::args().collect(),
            started: now_rfc3339(),
            ..Meta::default()
        }
    }
}

/// A folder's meta.json (None if it has none); a file that does not parse is one line
/// naming it.
pub fn read_meta(dir: &Path) -> anyhow::Result<Option<Meta>> {
    let path = dir.join(META_FILE);
    let text = match fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let meta = serde_json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{}: line {}: not a meta.json: {e}",
            path.display(),
            e.line()
        )
    })?;
    Ok(Some(meta))
}

/// Write `meta` as `dir`/meta.json atomically (temp file + rename).
pub fn write_meta(dir: &Path, meta: &Meta) -> anyhow::Result<()> {
    let path = dir.join(META_FILE);
    let tmp = dir.join("meta.json.tmp");
    if let Err(e) = fs::write(&tmp, serde_json::to_string_pretty(meta)? + "\n") {
        let _ = fs::remove_file(&tmp);
        bail!(disk::describe("writing", &tmp, &e));
    }
    fs::rename(&tmp, &path).map_err(|e| anyhow::anyhow!(disk::describe("writing", &path, &e)))?;
    Ok(())
}

pub fn hostname() -> String {
    fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

pub fn now_rfc3339() -> String {
    humantime::format_rfc3339_seconds(SystemTime::now()).to_string()
}

/// Read trials.csv rows; the error names the file and line. A last line without its
/// line end (a crash in the middle of a write) is dropped, never read as data.
pub fn read_trials(path: &Path) -> anyhow::Result<Vec<TrialRecord>> {
    let all = fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let first = all.lines().next().unwrap_or("");
    if first.trim_end() != TrialRecord::CSV_HEADER {
        bail!(
            "{}: line 1 is not the header {:?}",
            path.display(),
            TrialRecord::CSV_HEADER
        );
    }
    let (text, _torn) = disk::whole_rows(&all);
    let mut rows = trials::reader(text.as_bytes(), true);
    let mut out = Vec::new();
    for row in rows.deserialize::<TrialRecord>() {
        match row {
            Ok(r) => out.push(r),
            Err(e) => {
                let line = e.position().map_or(0, |p| p.line());
                bail!("{}: line {line}: {}", path.display(), trials::row_error(e));
            }
        }
    }
    Ok(out)
}

/// Read trials.csv and check every row against the experiment it claims to come from:
/// trial in 1..=trials, run below runs, steps in 1..=max_steps, censored only at the
/// cap, social and missing counts at most the steps, a finite wall time ≥ 0 and, unless
/// `duplicates_allowed`, no (setting, run, trial) twice. The error names file and line.
pub fn read_trials_checked(
    path: &Path,
    config: &Config,
    duplicates_allowed: bool,
) -> anyhow::Result<Vec<TrialRecord>> {
    let records = read_trials(path)?;
    let (trials, runs, cap) = (
        config.experiment.trials,
        config.experiment.runs,
        config.world.max_steps,
    );
    let mut seen: BTreeMap<(Setting, u32, u32), usize> = BTreeMap::new();
    for (i, r) in records.iter().enumerate() {
        let line = i + 2;
        let why = if !(1..=trials).contains(&r.trial) {
            Some(format!("trial {} is outside 1..={trials}", r.trial))
        } else if r.run >= runs {
            Some(format!("run {} is outside 0..{runs}", r.run))
        } else if !(1..=cap).contains(&r.steps) {
            Some(format!("steps {} is outside 1..={cap}", r.steps))
        } else if r.censored && r.steps != cap {
            Some(format!(
                "censored with {} steps, below the cap {cap}",
                r.steps
            ))
        } else if r.social_steps > r.steps || r.missing_affect > r.steps {
            Some(format!(
                "social_steps {} or missing_affect {} exceeds steps {}",
                r.social_steps, r.missing_affect, r.steps
            ))
        } else if !(r.wall_s.is_finite() && r.wall_s >= 0.0) {
            Some(format!("wall_s {} is not a finite time", r.wall_s))
        } else {
            match seen.insert((r.setting, r.run, r.trial), line) {
                Some(first) if !duplicates_allowed => Some(format!(
                    "setting {} run {} trial {} repeats line {first}",
                    r.setting, r.run, r.trial
                )),
                _ => None,
            }
        };
        if let Some(why) = why {
            bail!("{}: line {line}: {why}", path.display());
        }
    }
    Ok(records)
}

/// Runs of which all `trials` trials are present.
pub fn complete_runs(records: &[TrialRecord], trials: u32) -> BTreeSet<(Setting, u32)> {
    let mut seen: BTreeMap<(Setting, u32), BTreeSet<u32>> = BTreeMap::new();
    for r in records {
        seen.entry((r.setting, r.run)).or_default().insert(r.trial);
    }
    seen.into_iter()
        .filter(|(_, t)| t.len() == trials as usize && t.iter().copied().eq(1..=trials))
        .map(|(k, _)| k)
        .collect()
}

/// Write rows sorted by (setting, run, trial) atomically (temp file + rename).
pub fn write_trials_sorted(path: &Path, records: &mut [TrialRecord]) -> anyhow::Result<()> {
    records.sort_by_key(|r| (r.setting, r.run, r.trial));
    let tmp = path.with_extension("csv.tmp");
    let written = (|| -> std::io::Result<()> {
        let mut w = trials::writer(File::create(&tmp)?);
        trials::write_header(&mut w)?;
        for r in records.iter() {
            w.serialize(r)?;
        }
        w.into_inner().map_err(|e| e.into_error())?.sync_all()
    })();
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        bail!(disk::describe("writing", &tmp, &e));
    }
    fs::rename(&tmp, path).map_err(|e| {
        let _ = fs::remove_file(&tmp);
        anyhow::anyhow!(disk::describe("writing", path, &e))
    })?;
    Ok(())
}

/// An open results folder.
pub struct ResultsDir {
    dir: PathBuf,
    trials_path: PathBuf,
    /// trials.csv, opened for appending; `trials_len` bytes of whole rows.
    trials: File,
    trials_len: u64,
    /// Which file trials.csv was when opened (device, inode): a folder removed or
    /// unmounted under a running experiment is noticed at the next row.
    trials_identity: (u64, u64),
    /// The first write that failed: later appends fail with it, writing nothing.
    broken: Option<String>,
    meta: Meta,
    /// The folder holds a finished session's meta.json that this process has not yet
    /// replaced: it is replaced at the first trial this process appends, and kept if it
    /// appends none (a rerun of a finished experiment keeps the record of what ran it).
    keeps_finished_meta: bool,
    /// Runs already complete on disk when the folder was opened.
    pub done: BTreeSet<(Setting, u32)>,
    /// Unfinished runs that go on from a checkpoint (their rows up to it are kept).
    pub resume: BTreeMap<(Setting, u32), agent_proc::RunCheckpoint>,
    /// Runs keep checkpoints (`checkpoint.every_trials` > 0, opened with them).
    pub checkpointing: bool,
    config: Config,
}

impl ResultsDir {
    /// Create `dir`, or resume it if it holds results of the same config: unfinished
    /// runs go on from their checkpoints ([`ResultsDir::resume`]).
    pub fn open(dir: &Path, config: &Config, settings: &[Setting]) -> anyhow::Result<ResultsDir> {
        ResultsDir::open_with(dir, config, settings, true)
    }

    /// [`ResultsDir::open`] for a path that plays every unfinished run from its first
    /// trial (the process trio): checkpoints are not read, and the rows of unfinished
    /// runs are dropped.
    pub fn open_without_checkpoints(
        dir: &Path,
        config: &Config,
        settings: &[Setting],
    ) -> anyhow::Result<ResultsDir> {
        ResultsDir::open_with(dir, config, settings, false)
    }

    fn open_with(
        dir: &Path,
        config: &Config,
        settings: &[Setting],
        use_checkpoints: bool,
    ) -> anyhow::Result<ResultsDir> {
        fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!(disk::describe("creating results folder", dir, &e)))?;
        let config_path = dir.join(CONFIG_FILE);
        let config_text = config.to_results_toml();
        if config_path.exists() {
            let existing = fs::read_to_string(&config_path)
                .with_context(|| format!("reading {}", config_path.display()))?;
            if existing != config_text {
                bail!(
                    "results folder {} holds results of a different config ({}); choose another --out or remove it",
                    dir.display(),
                    config_path.display()
                );
            }
        } else {
            fs::write(&config_path, &config_text)
                .map_err(|e| anyhow::anyhow!(disk::describe("writing", &config_path, &e)))?;
        }
        let trials_path = dir.join(TRIALS_FILE);
        let mut done = BTreeSet::new();
        let mut resume = BTreeMap::new();
        if trials_path.exists() {
            let text = fs::read_to_string(&trials_path)
                .with_context(|| format!("reading {}", trials_path.display()))?;
            let (whole, torn) = disk::whole_rows(&text);
            if !torn.is_empty() {
                affectrl_ipc::say!(
                    "affectrl: {}: dropped a torn last row (line {}, {:?}, cut off by a crash or a full disk); its run is redone",
                    trials_path.display(),
                    whole.lines().count() + 1,
                    torn
                );
            }
            // A crash may have left a partial run that was begun again: repeats allowed.
            let mut records = read_trials_checked(&trials_path, config, true)?;
            done = complete_runs(&records, config.experiment.trials);
            if use_checkpoints && config.checkpoint.every_trials > 0 {
                resume = checkpoints::read_all(dir, config, &records, &done);
            }
            // A run's rows up to its checkpoint are kept, once each (a run redone from
            // its start after a crash may have written some twice, the same but for
            // their wall time).
            let mut seen = BTreeSet::new();
            records.retain(|r| {
                let run = (r.setting, r.run);
                let kept = done.contains(&run)
                    || resume
                        .get(&run)
                        .is_some_and(|c: &agent_proc::RunCheckpoint| r.trial <= c.trials_done);
                kept && seen.insert((r.setting, r.run, r.trial))
            });
            write_trials_sorted(&trials_path, &mut records)?;
        } else {
            write_trials_sorted(&trials_path, &mut [])?;
        }
        let trials = OpenOptions::new()
            .append(true)
            .open(&trials_path)
            .map_err(|e| anyhow::anyhow!(disk::describe("opening", &trials_path, &e)))?;
        let opened = trials
            .metadata()
            .with_context(|| format!("reading {}", trials_path.display()))?;
        let previous = read_meta(dir)?;
        let keeps_finished_meta = previous.is_some_and(|m| m.finished.is_some());
        let results = ResultsDir {
            dir: dir.to_path_buf(),
            trials_path,
            trials,
            trials_len: opened.len(),
            trials_identity: disk::identity(&opened),
            broken: None,
            meta: Meta::for_this_process(config, settings),
            keeps_finished_meta,
            done,
            resume,
            checkpointing: use_checkpoints && config.checkpoint.every_trials > 0,
            config: config.clone(),
        };
        if !keeps_finished_meta {
            results.write_meta()?;
        }
        Ok(results)
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Record in meta.json that this folder holds one shard of the runs.
    pub fn set_shard(&mut self, shard: Option<Shard>) -> anyhow::Result<()> {
        self.meta.shard = shard;
        if self.keeps_finished_meta {
            return Ok(());
        }
        self.write_meta()
    }

    fn write_meta(&self) -> anyhow::Result<()> {
        write_meta(&self.dir, &self.meta)
    }

    /// Append one trial, whole or not at all, handed to the OS before returning. After
    /// a failed write (a full disk, a folder that disappeared) every later append fails
    /// with the same line and writes nothing.
    pub fn append(&mut self, record: &TrialRecord) -> anyhow::Result<()> {
        if let Some(why) = &self.broken {
            bail!("{why}");
        }
        if let Err(e) = self.append_row(record) {
            let why = format!("{e:#}");
            self.broken = Some(why.clone());
            bail!("{why}");
        }
        Ok(())
    }

    fn append_row(&mut self, record: &TrialRecord) -> anyhow::Result<()> {
        if self.keeps_finished_meta {
            self.keeps_finished_meta = false;
            self.write_meta()?;
        }
        // Still the file we opened? (A removed or unmounted folder would swallow rows.)
        let here = fs::metadata(&self.trials_path).map(|m| disk::identity(&m));
        if here.as_ref().ok() != Some(&self.trials_identity) {
            bail!(
                "writing {}: the results folder is gone (removed, moved or unmounted while the experiment ran); rerun the same command to start it again",
                self.trials_path.display()
            );
        }
        let row = record.to_csv() + "\n";
        self.trials_len = disk::append_whole(&mut self.trials, self.trials_len, row.as_bytes())
            .map_err(|e| anyhow::anyhow!(disk::describe("writing", &self.trials_path, &e)))?;
        Ok(())
    }

    /// Drop the rows of `setting`'s run `run` after trial `after` (a run a restarted
    /// pair plays again from its checkpoint with a live source: its rows are then those
    /// of the second play, which the learner goes on from). trials.csv is rewritten
    /// whole (a temporary file, fsync, rename) and reopened. Returns the rows dropped.
    pub fn drop_rows_after(
        &mut self,
        setting: Setting,
        run: u32,
        after: u32,
    ) -> anyhow::Result<Vec<TrialRecord>> {
        if let Some(why) = &self.broken {
            bail!("{why}");
        }
        let (mut records, dropped): (Vec<TrialRecord>, Vec<TrialRecord>) =
            read_trials(&self.trials_path)?
                .into_iter()
                .partition(|r| !(r.setting == setting && r.run == run && r.trial > after));
        if dropped.is_empty() {
            return Ok(dropped);
        }
        write_trials_sorted(&self.trials_path, &mut records)?;
        let trials = OpenOptions::new()
            .append(true)
            .open(&self.trials_path)
            .map_err(|e| anyhow::anyhow!(disk::describe("opening", &self.trials_path, &e)))?;
        let opened = trials
            .metadata()
            .with_context(|| format!("reading {}", self.trials_path.display()))?;
        self.trials = trials;
        self.trials_len = opened.len();
        self.trials_identity = disk::identity(&opened);
        Ok(dropped)
    }

    /// Keep `state` as its run's checkpoint: trials.csv is synced first (its rows up to
    /// that trial are on disk before the checkpoint claims them), then the checkpoint is
    /// written whole ([`checkpoints::write`]).
    pub fn checkpoint(&mut self, state: &agent_proc::RunCheckpoint) -> anyhow::Result<()> {
        self.sync()?;
        if let Err(e) = checkpoints::write(&self.dir, &self.config, state) {
            let why = format!("{e:#}");
            self.broken = Some(why.clone());
            bail!("{why}");
        }
        Ok(())
    }

    /// Make the pending checkpoint an agent process wrote after `setting`'s run `run`'s
    /// trial `trial` the run's checkpoint, once trials.csv holds that trial's row:
    /// trials.csv is synced, then the pending file renamed ([`checkpoints::promote`]).
    /// False if the agent process has not written it (yet).
    pub fn take_pending_checkpoint(
        &mut self,
        setting: Setting,
        run: u32,
        trial: u32,
    ) -> anyhow::Result<bool> {
        let files = checkpoints::files(&self.dir, &self.config);
        if !files.pending_path(setting, run, trial).exists() {
            return Ok(false);
        }
        self.sync()?;
        checkpoints::promote(&files, setting, run, trial)
    }

    /// A run is complete: sync its rows and remove its checkpoint.
    pub fn run_done(&mut self, setting: Setting, run: u32) -> anyhow::Result<()> {
        self.sync()?;
        checkpoints::remove_pending(&checkpoints::files(&self.dir, &self.config), setting, run);
        checkpoints::remove(&self.dir, setting, run)
    }

    /// Make everything written so far durable (called when a run finishes).
    pub fn sync(&mut self) -> anyhow::Result<()> {
        if let Some(why) = &self.broken {
            bail!("{why}");
        }
        self.trials
            .sync_data()
            .map_err(|e| anyhow::anyhow!(disk::describe("syncing", &self.trials_path, &e)))?;
        Ok(())
    }

    /// Record in meta.json what the waiters of this command's sessions did (written at
    /// [`ResultsDir::finish`]).
    pub fn record_waits(&mut self, waits: &[affectrl_ipc::WaitReport]) {
        affectrl_ipc::merge_wait_reports(&mut self.meta.waits, waits);
    }

    /// Record in meta.json the restarts of the affect process in this command's sessions
    /// and the judged steps without affect in their trials.
    pub fn record_affect_restarts(&mut self, restarts: u32, missing_affect: u64) {
        *self.meta.affect_restarts.get_or_insert(0) += restarts;
        *self.meta.missing_affect.get_or_insert(0) += missing_affect;
    }

    /// Record in meta.json the restarts of world/agent process pairs in this command's
    /// sessions and the trials they played again.
    pub fn record_pair_restarts(&mut self, restarts: u32, replayed: u64) {
        *self.meta.pair_restarts.get_or_insert(0) += restarts;
        *self.meta.replayed_trials.get_or_insert(0) += replayed;
    }

    /// The judged steps without affect in trials.csv's rows (the sum of their
    /// `missing_affect`), whichever session wrote them.
    pub fn missing_affect_in_rows(&self) -> anyhow::Result<u64> {
        Ok(read_trials(&self.trials_path)?
            .iter()
            .map(|r| u64::from(r.missing_affect))
            .sum())
    }

    /// Set meta.json's fault counts (written at [`ResultsDir::finish`]) instead of
    /// those of this command's sessions: a study's over all its sittings.
    pub fn set_fault_counts(
        &mut self,
        (affect_restarts, missing_affect): (u32, u64),
        (pair_restarts, replayed_trials): (u32, u64),
    ) {
        self.meta.affect_restarts = Some(affect_restarts);
        self.meta.missing_affect = Some(missing_affect);
        self.meta.pair_restarts = Some(pair_restarts);
        self.meta.replayed_trials = Some(replayed_trials);
    }

    /// Sort trials.csv and record the end of the experiment in meta.json: the steps of
    /// the trials this session wrote, the steps it played (fewer when settings shared
    /// trials) and its wall time, `steps_per_s` being played steps per second (unless
    /// this process appended nothing to a finished folder: its meta.json stays as it
    /// was).
    pub fn finish(
        mut self,
        total_steps: u64,
        played_steps: u64,
        wall_s: f64,
    ) -> anyhow::Result<()> {
        self.sync()?;
        checkpoints::remove_folder_if_empty(&self.dir);
        if self.keeps_finished_meta {
            return Ok(());
        }
        let path = self.dir.join(TRIALS_FILE);
        let mut records = read_trials(&path)?;
        write_trials_sorted(&path, &mut records)?;
        self.meta.finished = Some(now_rfc3339());
        self.meta.total_steps = Some(total_steps);
        self.meta.played_steps = Some(played_steps);
        self.meta.wall_s = Some(wall_s);
        self.meta.steps_per_s = Some(played_steps as f64 / wall_s.max(1e-9));
        self.write_meta()
    }
}

/// One run of a setting: what a sweep is asked for and what the results folder counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Job {
    pub setting: Setting,
    pub run: u32,
}

/// The jobs of `settings` × runs 0..runs.
pub fn all_jobs(settings: &[Setting], runs: u32) -> Vec<Job> {
    settings
        .iter()
        .flat_map(|&setting| (0..runs).map(move |run| Job { setting, run }))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `src/` is layered: the results folder (and the progress bar beside it) below the
    /// runs, the analysis, the benches and the commands, so none of those is named here.
    #[test]
    fn results_and_progress_import_nothing_above_them() {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        let mut files = vec![src.join("progress.rs")];
        for entry in std::fs::read_dir(src.join("results")).unwrap() {
            files.push(entry.unwrap().path());
        }
        assert!(files.len() >= 5, "{files:?}");
        for file in &files {
            let text = std::fs::read_to_string(file).unwrap();
            // The module names are joined here so that this file does not name them.
            for module in ["runs", "analysis", "bench", "cli", "view"] {
                let above = format!("crate::{module}");
                assert!(
                    !text.contains(&above),
                    "{} names {above}: results/ and progress.rs must not import from above them",
                    file.display()
                );
            }
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("affectrl-meta-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_merged_meta_reads_back_as_written() {
        let dir = scratch("roundtrip");
        let meta = Meta {
            seed: 7,
            settings: vec!["a".into(), "none".into()],
            shard: Some(Shard::parse("1/2").unwrap()),
            merge_revision: Some("abc".into()),
            merged_from: vec![MergedFrom {
                dir: "x".into(),
                command: vec!["affectrl".into(), "reproduce".into()],
                wall_s: Some(1.5),
                complete_runs: 3,
                ..MergedFrom::default()
            }],
            ..Meta::for_this_process(&Config::default(), &[Setting::A])
        };
        write_meta(&dir, &meta).unwrap();
        assert_eq!(read_meta(&dir).unwrap(), Some(meta));
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_older_meta_without_newer_keys_reads_with_their_defaults() {
        let dir = scratch("older");
        assert_eq!(read_meta(&dir).unwrap(), None, "no meta.json is None");
        fs::write(
            dir.join(META_FILE),
            r#"{"seed": 3, "git_revision": "r1", "finished": "2026-01-01T00:00:00Z"}"#,
        )
        .unwrap();
        let meta = read_meta(&dir).unwrap().unwrap();
        assert_eq!((meta.seed, meta.git_revision.as_str()), (3, "r1"));
        assert!(meta.shard.is_none() && meta.merged_from.is_empty() && meta.wall_s.is_none());
        fs::write(dir.join(META_FILE), "{\"seed\": -1}").unwrap();
        let err = read_meta(&dir).unwrap_err().to_string();
        assert!(err.contains("meta.json: line 1: not a meta.json"), "{err}");
        fs::remove_dir_all(&dir).unwrap();
    }
}
