//! The agent process's checkpoint writer: a thread of its own writes each pending
//! checkpoint whole (temporary file, fsync, rename), so the learner thread that handed
//! it over does not wait for the disk. The files are written in the order given; a
//! failed write is reported at the next hand-over or [`PendingWriter::flush`].

use super::DriveError;
use crate::checkpoint::{CheckpointFiles, RunCheckpoint};
use std::sync::mpsc::{self, Sender};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

/// Handed over and not yet written, and the first failure's line.
#[derive(Default)]
struct State {
    queued: usize,
    failed: Option<String>,
}

type Shared = Arc<(Mutex<State>, Condvar)>;

pub struct PendingWriter {
    tx: Option<Sender<RunCheckpoint>>,
    shared: Shared,
    thread: Option<JoinHandle<()>>,
}

impl PendingWriter {
    /// A writer of pending checkpoints into `files`.
    pub fn start(files: CheckpointFiles) -> Result<PendingWriter, DriveError> {
        let (tx, rx) = mpsc::channel::<RunCheckpoint>();
        let shared: Shared = Arc::default();
        let mine = shared.clone();
        let thread = std::thread::Builder::new()
            .name("checkpoints".into())
            .spawn(move || {
                for state in rx {
                    let written = files.write_pending(&state).map_err(|e| {
                        format!(
                            "writing the checkpoint of setting {} run {} after trial {} into {}: {e}",
                            state.setting,
                            state.run,
                            state.trials_done,
                            files.dir.display()
                        )
                    });
                    let (lock, changed) = &*mine;
                    let mut s = lock.lock().unwrap_or_else(|p| p.into_inner());
                    s.queued -= 1;
                    if let Err(why) = written {
                        s.failed.get_or_insert(why);
                    }
                    changed.notify_all();
                }
            })
            .map_err(|e| DriveError::Failed(format!("starting the checkpoint writer: {e}")))?;
        Ok(PendingWriter {
            tx: Some(tx),
            shared,
            thread: Some(thread),
        })
    }

    fn failed(s: &State) -> Result<(), DriveError> {
        match &s.failed {
            Some(why) => Err(DriveError::Failed(why.clone())),
            None => Ok(()),
        }
    }

    /// Hand `state` over to be written (an earlier write that failed is the error).
    pub fn write(&self, state: RunCheckpoint) -> Result<(), DriveError> {
        let (lock, _) = &*self.shared;
        {
            let mut s = lock.lock().unwrap_or_else(|p| p.into_inner());
            Self::failed(&s)?;
            s.queued += 1;
        }
        let sent = self.tx.as_ref().map(|tx| tx.send(state));
        if !matches!(sent, Some(Ok(()))) {
            return Err(DriveError::Failed(
                "the checkpoint writer has stopped".into(),
            ));
        }
        Ok(())
    }

    /// Wait until everything handed over is written (or one write failed: the error).
    pub fn flush(&self) -> Result<(), DriveError> {
        let (lock, changed) = &*self.shared;
        let mut s = lock.lock().unwrap_or_else(|p| p.into_inner());
        while s.queued > 0 && s.failed.is_none() {
            s = changed.wait(s).unwrap_or_else(|p| p.into_inner());
        }
        Self::failed(&s)
    }
}

impl Drop for PendingWriter {
    fn drop(&mut self) {
        drop(self.tx.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::config::Setting;

    fn state(run: u32, trials_done: u32) -> RunCheckpoint {
        RunCheckpoint {
            setting: Setting::A,
            run,
            trials_done,
            learner: vec![1, 2, 3],
            judged: Vec::new(),
        }
    }

    #[test]
    fn it_writes_what_it_is_handed_and_reports_a_failed_write() {
        let dir = std::env::temp_dir().join(format!("pending-writer-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let files = CheckpointFiles {
            dir: dir.clone(),
            every: 5,
            config: 7,
            version: "v".into(),
        };
        let w = PendingWriter::start(files.clone()).unwrap();
        w.write(state(0, 5)).unwrap();
        w.write(state(1, 10)).unwrap();
        w.flush().unwrap();
        assert!(files.pending_path(Setting::A, 0, 5).exists());
        assert!(files.pending_path(Setting::A, 1, 10).exists());
        drop(w);
        // A folder that is gone: the failure comes back at the flush, in one line.
        let gone = CheckpointFiles {
            dir: dir.join("gone"),
            ..files
        };
        let w = PendingWriter::start(gone).unwrap();
        w.write(state(0, 5)).unwrap();
        let e = w.flush().unwrap_err().to_string();
        assert!(
            e.starts_with("writing the checkpoint of setting a run 0 after trial 5 into "),
            "{e}"
        );
        assert!(w.write(state(0, 10)).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
