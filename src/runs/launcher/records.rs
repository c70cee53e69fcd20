//! Accepting the trial records of a session: each is checked against what the session
//! expects next of its agent and its run before it goes to the results folder.

use super::LaunchOptions;
use crate::results::TrialRecord;
use affectrl_shared::config::Setting;
use affectrl_shared::messages::{TrialRecordMsg, RECORD_DONE};
use std::collections::{BTreeMap, BTreeSet};

/// Expected next record of one agent.
pub(super) struct AgentTrack {
    /// Its pair (index into `pairs`).
    pub(super) pair: usize,
    pub(super) next_seq: u64,
    pub(super) done: bool,
}

/// What the session still expects of its runs: the next trial of each (setting, run)
/// begun and not finished, with the pair playing it, and per pair the (setting, run)s
/// not begun. A run belongs to a pair, not to one agent: a run whose first trials
/// settings share goes on in whichever agent of its pair is free.
pub(super) struct RunBook {
    pub(super) next_trial: BTreeMap<(Setting, u32), (usize, u32)>,
    pub(super) unstarted: Vec<BTreeSet<(Setting, u32)>>,
    /// Per pair: it was restarted, so trials its runs have rows of come again.
    pub(super) replaying: Vec<bool>,
}

/// The settings a session plays: those it shares, else the config's one.
pub(super) fn session_settings(options: &LaunchOptions) -> Vec<Setting> {
    if options.share.len() > 1 {
        options.share.clone()
    } else {
        vec![options.config.experiment.setting]
    }
}

/// What an accepted record is.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Accepted {
    /// The next trial of its run: a row for the results folder.
    Trial(TrialRecord),
    /// A trial its run has a row of already, played again by a pair that went on from
    /// an earlier checkpoint (or from the run's first trial) after a restart.
    Replayed,
    /// An agent's last record.
    Done,
}

/// Check a record against what the session expects next: a trial of a (setting, run)
/// its pair plays, in order, from trial 1 of one not begun (or one it plays again after
/// a restart: [`Accepted::Replayed`]).
pub(super) fn accept(
    m: &TrialRecordMsg,
    tracks: &mut [AgentTrack],
    book: &mut RunBook,
    trials: u32,
    max_steps: u32,
    settings: &[Setting],
) -> Result<Accepted, String> {
    m.validate(trials, max_steps)
        .map_err(|why| format!("agent {} seq {}: {why}", m.agent, m.seq))?;
    let Some(track) = tracks.get_mut(m.agent as usize) else {
        return Err(format!("record from unknown agent {}", m.agent));
    };
    if m.seq != track.next_seq {
        return Err(format!(
            "agent {}: record seq {}, expected {} (a record was lost or forged)",
            m.agent, m.seq, track.next_seq
        ));
    }
    if track.done {
        return Err(format!("agent {}: record after its last", m.agent));
    }
    let pair = track.pair;
    if m.kind == RECORD_DONE {
        track.next_seq += 1;
        track.done = true;
        if tracks.iter().filter(|t| t.pair == pair).all(|t| t.done) {
            if let Some(((setting, run), (_, trial))) =
                book.next_trial.iter().find(|(_, (p, _))| *p == pair)
            {
                return Err(format!(
                    "agent {}: its pair is done in setting {setting} run {run} before trial {trial}",
                    m.agent
                ));
            }
            if !book.unstarted[pair].is_empty() {
                let left: Vec<String> = book.unstarted[pair]
                    .iter()
                    .map(|(s, r)| format!("{s} {r}"))
                    .collect();
                return Err(format!(
                    "agent {}: its pair is done with runs {} not played",
                    m.agent,
                    left.join(", ")
                ));
            }
        }
        return Ok(Accepted::Done);
    }
    let setting = Setting::ALL[usize::from(m.setting)];
    if !settings.contains(&setting) {
        let names: Vec<&str> = settings.iter().map(|s| s.name()).collect();
        return Err(format!(
            "agent {}: setting {setting} is not the session's {}",
            m.agent,
            names.join(", ")
        ));
    }
    let key = (setting, m.run);
    match book.next_trial.get(&key) {
        Some(&(p, next)) if p == pair && next == m.trial => {}
        Some(&(p, next)) if p == pair && m.trial < next && book.replaying[pair] => {
            track.next_seq += 1;
            return Ok(Accepted::Replayed);
        }
        Some(&(_, next)) => {
            return Err(format!(
                "agent {}: setting {setting} run {} trial {}, expected trial {next}",
                m.agent, m.run, m.trial
            ))
        }
        None if m.trial == 1 && book.unstarted[pair].remove(&key) => {}
        None if m.trial == 1 => {
            return Err(format!(
                "agent {}: setting {setting} run {} is not one its pair has still to play",
                m.agent, m.run
            ))
        }
        None => {
            return Err(format!(
                "agent {}: setting {setting} run {} starts with trial {}",
                m.agent, m.run, m.trial
            ))
        }
    }
    if m.trial < trials {
        book.next_trial.insert(key, (pair, m.trial + 1));
    } else {
        book.next_trial.remove(&key);
    }
    track.next_seq += 1;
    Ok(Accepted::Trial(TrialRecord {
        setting,
        run: m.run,
        trial: m.trial,
        steps: m.steps,
        censored: m.censored == 1,
        social_steps: m.social_steps,
        missing_affect: m.missing_affect,
        wall_s: m.wall_s,
    }))
}
