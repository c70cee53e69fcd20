//! What each waiter of a session's processes did ([`WaitStats`]), written by each
//! process at its end into the session folder (`BASE/ID/waits/NAME.json`) and read back
//! by the launcher for meta.json and the benches.

use crate::{IpcError, Result, Session, WaitMode, WaitStats};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// One waiter of one process, as reported.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WaitReport {
    /// The process ("agent-proc 0", "world-proc 0", "affect-proc").
    pub process: String,
    /// What it waits for ("step answers", "acts", "affect", "views").
    pub waiter: String,
    /// The wait mode (`auto`, `block`, `spin:N`, `poll`).
    pub mode: String,
    /// Waits answered while spinning (or at once).
    pub spun: u64,
    /// Waits that blocked.
    pub blocked: u64,
    /// Waits that found the machine crowded.
    pub crowded_waits: u64,
    /// The spin budget at the end (µs).
    pub budget_us: f64,
    /// Judged crowded at the last check.
    pub crowded: bool,
}

impl WaitReport {
    pub fn new(process: &str, waiter: &str, mode: WaitMode, stats: WaitStats) -> WaitReport {
        WaitReport {
            process: process.to_string(),
            waiter: waiter.to_string(),
            mode: mode.to_string(),
            spun: stats.spun,
            blocked: stats.blocked,
            crowded_waits: stats.crowded_waits,
            budget_us: stats.budget_ns as f64 / 1e3,
            crowded: stats.crowded,
        }
    }

    /// Fold another report of the same process and waiter into this one (sessions of a
    /// sweep): counts add up, the budget and the crowd are the last one's.
    pub fn absorb(&mut self, other: &WaitReport) {
        self.spun += other.spun;
        self.blocked += other.blocked;
        self.crowded_waits += other.crowded_waits;
        self.budget_us = other.budget_us;
        self.crowded = other.crowded;
    }

    /// The share of waits that blocked.
    pub fn blocked_share(&self) -> f64 {
        self.blocked as f64 / (self.spun + self.blocked).max(1) as f64
    }
}

impl std::fmt::Display for WaitReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({}, {}): {} spun, {} blocked ({:.1} %), {} crowded, budget {:.1} µs{}",
            self.process,
            self.waiter,
            self.mode,
            self.spun,
            self.blocked,
            100.0 * self.blocked_share(),
            self.crowded_waits,
            self.budget_us,
            if self.crowded { ", crowded now" } else { "" }
        )
    }
}

fn reports_dir(session: &Session) -> PathBuf {
    session.dir().join("waits")
}

/// Write `reports` of process `process` into the session folder (replacing an earlier
/// file of the same process). Written to a temporary name and renamed, so a reader
/// never sees half a file.
pub fn write_wait_reports(session: &Session, process: &str, reports: &[WaitReport]) -> Result<()> {
    let dir = reports_dir(session);
    std::fs::create_dir_all(&dir).map_err(|e| IpcError::io("creating", &dir, e))?;
    let name: String = process
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect();
    let path = dir.join(format!("{name}.json"));
    let tmp = dir.join(format!(".{name}.json.tmp"));
    let text = serde_json::to_string_pretty(reports)
        .map_err(|e| IpcError::Invalid(format!("writing wait reports: {e}")))?;
    std::fs::write(&tmp, text).map_err(|e| IpcError::io("writing", &tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| {
        IpcError::Invalid(format!(
            "renaming {} to {}: {e}",
            tmp.display(),
            path.display()
        ))
    })
}

/// Every wait report in the session folder, sorted by process and waiter; a file that
/// does not parse is an error naming it.
pub fn read_wait_reports(session: &Session) -> Result<Vec<WaitReport>> {
    let dir = reports_dir(session);
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(IpcError::Invalid(format!("reading {}: {e}", dir.display()))),
    };
    let mut all = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| IpcError::io("reading", &dir, e))?.path();
        if path.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let text = std::fs::read_to_string(&path).map_err(|e| IpcError::io("reading", &path, e))?;
        let reports: Vec<WaitReport> = serde_json::from_str(&text).map_err(|e| {
            IpcError::Invalid(format!("{}: not a wait report: {e}", path.display()))
        })?;
        all.extend(reports);
    }
    all.sort_by(|a, b| (&a.process, &a.waiter).cmp(&(&b.process, &b.waiter)));
    Ok(all)
}

/// Fold `more` into `into`, by process and waiter.
pub fn merge_wait_reports(into: &mut Vec<WaitReport>, more: &[WaitReport]) {
    for r in more {
        match into
            .iter_mut()
            .find(|x| x.process == r.process && x.waiter == r.waiter)
        {
            Some(x) => x.absorb(r),
            None => into.push(r.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_written_by_processes_read_back_and_merge() {
        let s = Session::new(&format!("wr{}", std::process::id() % 100_000)).unwrap();
        s.create_dir().unwrap();
        let stats = WaitStats {
            spun: 90,
            blocked: 10,
            crowded_waits: 3,
            budget_ns: 4_500,
            crowded: false,
        };
        let a = WaitReport::new("agent-proc 0", "step answers", WaitMode::Auto, stats);
        let w = WaitReport::new("world-proc 0", "acts", WaitMode::Auto, stats);
        write_wait_reports(&s, "agent-proc 0", std::slice::from_ref(&a)).unwrap();
        write_wait_reports(&s, "world-proc 0", std::slice::from_ref(&w)).unwrap();
        let back = read_wait_reports(&s).unwrap();
        assert_eq!(back, vec![a.clone(), w.clone()]);
        assert_eq!(a.budget_us, 4.5);
        assert!((a.blocked_share() - 0.1).abs() < 1e-12);
        let mut all = back.clone();
        merge_wait_reports(&mut all, &back);
        assert_eq!(all.len(), 2);
        assert_eq!(
            (all[0].spun, all[0].blocked, all[0].crowded_waits),
            (180, 20, 6)
        );
        // A torn file is an error naming it.
        std::fs::write(s.dir().join("waits/bad.json"), "[{").unwrap();
        let e = read_wait_reports(&s).unwrap_err().to_string();
        assert!(
            e.contains("bad.json") && e.contains("not a wait report"),
            "{e}"
        );
        std::fs::remove_dir_all(s.dir()).unwrap();
    }
}
