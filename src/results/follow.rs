//! Following a running session's trial records: `affectrl session records ID` prints
//! each as a CSV line the moment its agent finishes the trial, until the session ends.
//! A results client anyone can attach (a shell pipe, a notebook reading a subprocess,
//! `bench soak`'s client), beside the launcher, which writes the same records to
//! `trials.csv`.

use affectrl_ipc::{self as ipc, Session};
use affectrl_shared::config::Setting;
use affectrl_shared::messages::{TrialRecordMsg, RECORD_DONE};
use anyhow::Context;
use std::fmt::Write as _;
use std::io::Write;
use std::time::{Duration, Instant};

/// The columns of each line: trials.csv's, then the agent that played the trial.
pub const HEADER: &str =
    "setting,run,trial,steps,censored,social_steps,missing_affect,wall_s,agent";

/// How long an empty subscriber sleeps before it looks again.
const IDLE: Duration = Duration::from_millis(20);
/// How often it checks that the launcher is still there.
const CHECK_EVERY: Duration = Duration::from_millis(250);

/// `r` as one line of [`HEADER`]'s columns into `line` (cleared first; no allocation
/// once `line` has grown to a line's length).
pub fn format_record(line: &mut String, r: &TrialRecordMsg) {
    line.clear();
    let setting = Setting::ALL
        .get(usize::from(r.setting))
        .map_or("?", |s| s.name());
    // Writing into a String cannot fail.
    let _ = writeln!(
        line,
        "{setting},{},{},{},{},{},{},{},{}",
        r.run, r.trial, r.steps, r.censored, r.social_steps, r.missing_affect, r.wall_s, r.agent
    );
}

/// What [`follow`] saw.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Followed {
    /// Trial records written.
    pub records: u64,
    /// Records the subscriber's buffer lost (gaps in an agent's sequence numbers).
    pub lost: u64,
    /// Why it stopped.
    pub ended: String,
}

/// Wait for session `id` to run (or fail at once when `wait` is false and it does not).
pub fn wait_for(session: &Session, wait: bool) -> anyhow::Result<()> {
    let id = session.id();
    if session.is_running() {
        return Ok(());
    }
    if !wait {
        anyhow::bail!(
            "session {id} is not running; start it with `affectrl run --session {id} …`, or pass --wait to wait for it"
        );
    }
    while !session.is_running() {
        if ipc::stop_requested() {
            anyhow::bail!("session {id}: stopped while waiting for it to start");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

/// Write `text` and flush; Ok(false) when the reader has closed the output.
fn emit(out: &mut impl Write, text: &[u8]) -> anyhow::Result<bool> {
    match out.write_all(text).and_then(|()| out.flush()) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(false),
        Err(e) => Err(e).context("writing the records"),
    }
}

/// Write the header, then every trial record of the running `session` to `out`, each
/// flushed as it comes, until the launcher is gone, a stop is requested (SIGINT,
/// SIGTERM, SIGHUP with the stop handler installed), or `out` is closed (a reader
/// that went away ends it quietly).
pub fn follow(session: &Session, out: &mut impl Write) -> anyhow::Result<Followed> {
    let id = session.id().to_string();
    let node = session.node("records")?;
    let service = ipc::results_service(&node, session)?;
    let subscriber = service
        .subscriber_builder()
        .buffer_size(ipc::RESULTS_BUFFER)
        .create()
        .map_err(ipc::err("creating the results subscriber"))?;
    let mut seen = Followed::default();
    // Per agent, the last sequence number seen (a gap is a record lost).
    let mut last_seq: Vec<u64> = Vec::new();
    let mut line = String::with_capacity(96);
    if !emit(out, format!("{HEADER}\n").as_bytes())? {
        seen.ended = "the reader closed the output".into();
        return Ok(seen);
    }
    let mut last_check = Instant::now();
    let mut over = false;
    loop {
        let mut got = false;
        while let Some(sample) = subscriber
            .receive()
            .map_err(ipc::err("receiving a trial record"))?
        {
            got = true;
            let r = *sample;
            drop(sample);
            let agent = r.agent as usize;
            if last_seq.len() <= agent {
                last_seq.resize(agent + 1, 0);
            }
            seen.lost += r.seq.saturating_sub(last_seq[agent] + 1);
            last_seq[agent] = r.seq;
            if r.kind == RECORD_DONE {
                continue;
            }
            format_record(&mut line, &r);
            if !emit(out, line.as_bytes())? {
                seen.ended = "the reader closed the output".into();
                return Ok(seen);
            }
            seen.records += 1;
        }
        // The launcher gone was noticed before the drain above: its last records are
        // out.
        if over {
            seen.ended = format!("session {id} ended");
            return Ok(seen);
        }
        if ipc::stop_requested() {
            seen.ended = "stopped".into();
            return Ok(seen);
        }
        let now = Instant::now();
        if now - last_check >= CHECK_EVERY {
            last_check = now;
            over = !session.is_running();
        }
        if !got && !over {
            std::thread::sleep(IDLE);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_is_one_line_of_the_header_columns() {
        let r = TrialRecordMsg {
            seq: 3,
            wall_s: 0.25,
            total_steps: 900,
            agent: 2,
            run: 7,
            trial: 12,
            steps: 31,
            social_steps: 5,
            missing_affect: 1,
            kind: 0,
            setting: 3,
            censored: 0,
            _pad: [0; 5],
        };
        let mut line = String::from("left over");
        format_record(&mut line, &r);
        assert_eq!(line, "c,7,12,31,0,5,1,0.25,2\n");
        assert_eq!(
            line.trim_end().split(',').count(),
            HEADER.split(',').count()
        );
        assert_eq!(
            HEADER.strip_suffix(",agent"),
            Some(crate::results::TrialRecord::CSV_HEADER)
        );
    }
}
