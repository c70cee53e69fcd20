//! Rejection counting: malformed messages from a peer are counted by kind and logged at
//! a limited rate.

use std::time::{Duration, Instant};

/// Counted, rate-limited rejections of malformed messages: the first few are logged at
/// once, then at most one line a second with the number held back.
#[derive(Debug)]
pub struct Rejections {
    who: String,
    counts: Vec<(&'static str, u64)>,
    total: u64,
    logged: u64,
    last_log: Option<Instant>,
    held_back: u64,
}

impl Rejections {
    pub fn new(who: impl Into<String>) -> Rejections {
        Rejections {
            who: who.into(),
            counts: Vec::with_capacity(8),
            total: 0,
            logged: 0,
            last_log: None,
            held_back: 0,
        }
    }

    /// Count one rejected message of kind `what` (e.g. "view"); `why` is only formatted
    /// when the line is logged.
    pub fn reject(&mut self, what: &'static str, why: impl FnOnce() -> String) {
        self.total += 1;
        match self.counts.iter_mut().find(|(w, _)| *w == what) {
            Some((_, n)) => *n += 1,
            None => self.counts.push((what, 1)),
        }
        let now = Instant::now();
        let log = self.logged < 5
            || self
                .last_log
                .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1));
        if log {
            let held = if self.held_back > 0 {
                format!(" ({} more since the last line)", self.held_back)
            } else {
                String::new()
            };
            crate::say!("{}: rejected {what}: {}{held}", self.who, why());
            self.logged += 1;
            self.last_log = Some(now);
            self.held_back = 0;
        } else {
            self.held_back += 1;
        }
    }

    /// Add `other`'s counts to these (one summary over several counters).
    pub fn absorb(&mut self, other: &Rejections) {
        self.total += other.total;
        for &(what, n) in &other.counts {
            match self.counts.iter_mut().find(|(w, _)| *w == what) {
                Some((_, m)) => *m += n,
                None => self.counts.push((what, n)),
            }
        }
    }

    pub fn total(&self) -> u64 {
        self.total
    }

    pub fn count(&self, what: &str) -> u64 {
        self.counts
            .iter()
            .find(|(w, _)| *w == what)
            .map_or(0, |(_, n)| *n)
    }

    /// "rejected 3 messages (view 2, affect 1)", or "rejected 0 messages".
    pub fn summary(&self) -> String {
        if self.total == 0 {
            return "rejected 0 messages".into();
        }
        let parts: Vec<String> = self
            .counts
            .iter()
            .map(|(w, n)| format!("{w} {n}"))
            .collect();
        format!("rejected {} messages ({})", self.total, parts.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejections_count_by_kind() {
        let mut r = Rejections::new("test");
        for _ in 0..20 {
            r.reject("view", || "bad".into());
        }
        r.reject("affect", || "bad".into());
        assert_eq!(r.total(), 21);
        assert_eq!(r.count("view"), 20);
        assert_eq!(r.summary(), "rejected 21 messages (view 20, affect 1)");
        let mut other = Rejections::new("other");
        other.reject("act", || "bad".into());
        other.reject("view", || "bad".into());
        r.absorb(&other);
        assert_eq!(
            r.summary(),
            "rejected 23 messages (view 21, affect 1, act 1)"
        );
    }
}
