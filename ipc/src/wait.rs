//! Waiting for a peer: the wait strategies ([`WaitMode`]) and their state ([`Waiter`]),
//! the receive side of "data first, then notify" ([`wait_for`]), [`notify`] and
//! [`wait_until`].

use crate::bell::{Bell, Direction};
use crate::{err, stop_requested, IpcError, Listener, Notifier, Result};
use std::time::{Duration, Instant};

pub use affectrl_shared::wait_mode::WaitMode;

/// Why a wait ended without the awaited message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitEnd {
    /// `slice` passed without a message (check the peer and the stop flag, then retry).
    Slice,
    /// A stop signal arrived.
    Stopped,
}

/// Longest spin of [`WaitMode::Auto`]: a blocking wake-up costs 4-45 µs on this kind of
/// machine (the most when the other core idles), so spinning longer than that for a
/// peer that may not answer soon buys nothing.
pub const AUTO_MAX_SPIN: Duration = Duration::from_micros(50);
/// Answer times [`WaitMode::Auto`] remembers.
const HISTORY: usize = 32;
/// How often [`WaitMode::Auto`] re-reads how many processes want to run.
const CROWD_CHECK: Duration = Duration::from_millis(4);
/// A peer slower than the cap is still probed with a full spin now and then, so the
/// waiter notices when it becomes fast again.
const PROBE_EVERY: u32 = 64;

/// One side's wait state: the mode, and for [`WaitMode::Auto`] the peer's recent answer
/// times, the spin budget they give, and whether the machine is crowded (on average more
/// processes runnable than cores + 1, read from `/proc/loadavg` every 4 ms: then it
/// blocks at once). One per
/// listener; allocates nothing after [`Waiter::new`].
pub struct Waiter {
    mode: WaitMode,
    /// The peer's recent answer times (ns, from the start of a wait to the data).
    recent: [u32; HISTORY],
    filled: usize,
    next: usize,
    waits: u32,
    budget: Duration,
    crowded: bool,
    /// Runnable processes, averaged over the last checks (weight 1/8 each).
    running_avg: Option<f32>,
    crowd_checked: Option<Instant>,
    cores: u32,
    /// `/proc/loadavg` kept open (read with `pread`, no allocation); `None` if absent.
    loadavg: Option<std::fs::File>,
    /// Counters for reports and tests: waits answered while spinning, waits that blocked.
    pub spun: u64,
    pub blocked: u64,
}

impl Waiter {
    pub fn new(mode: WaitMode) -> Waiter {
        Waiter {
            mode,
            recent: [0; HISTORY],
            filled: 0,
            next: 0,
            waits: 0,
            budget: AUTO_MAX_SPIN,
            crowded: false,
            running_avg: None,
            crowd_checked: None,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get() as u32),
            loadavg: std::fs::File::open("/proc/loadavg").ok(),
            spun: 0,
            blocked: 0,
        }
    }

    pub fn mode(&self) -> WaitMode {
        self.mode
    }

    /// The current spin budget of [`WaitMode::Auto`].
    pub fn budget(&self) -> Duration {
        self.budget
    }

    /// Whether on average more processes wanted to run than cores + 1 at the last checks.
    pub fn crowded(&self) -> bool {
        self.crowded
    }

    /// Remember one answer time and recompute the budget every 8 waits: long enough to
    /// have caught every recent answer that came within [`AUTO_MAX_SPIN`] (the slowest
    /// of them plus a quarter and 1 µs), or 0 (block at once) when more than a quarter
    /// of the recent answers took longer, except for a full probe every 64th wait.
    ///
    /// Not a percentile: a blocked wait costs 4-45 µs here, more than any spin within
    /// the cap, so the answers just beyond a 90th percentile (an agent's longer learning
    /// steps) would each pay a wake-up; and one slow answer (a trial's end) must not
    /// stop the spinning.
    fn record(&mut self, took: Duration) {
        self.recent[self.next] = took.as_nanos().min(u128::from(u32::MAX)) as u32;
        self.next = (self.next + 1) % HISTORY;
        self.filled = (self.filled + 1).min(HISTORY);
        self.waits = self.waits.wrapping_add(1);
        if self.waits.is_multiple_of(8) || self.filled < 8 {
            let cap = AUTO_MAX_SPIN.as_nanos() as u32;
            let recent = &self.recent[..self.filled];
            let fast = recent.iter().filter(|&&t| t <= cap).count();
            let slowest_fast = recent.iter().copied().filter(|&t| t <= cap).max();
            self.budget = match slowest_fast {
                Some(t) if fast * 4 >= self.filled * 3 => {
                    let t = Duration::from_nanos(u64::from(t));
                    (t + t / 4 + Duration::from_micros(1)).min(AUTO_MAX_SPIN)
                }
                _ => Duration::ZERO,
            };
        }
    }

    fn budget_now(&self) -> Duration {
        if self.budget.is_zero() && self.waits.is_multiple_of(PROBE_EVERY) {
            AUTO_MAX_SPIN
        } else {
            self.budget
        }
    }

    /// Re-read the number of runnable processes (`/proc/loadavg`'s 4th field) at most
    /// every [`CROWD_CHECK`].
    fn check_crowd(&mut self, now: Instant) {
        if self
            .crowd_checked
            .is_some_and(|t| now.duration_since(t) < CROWD_CHECK)
        {
            return;
        }
        self.crowd_checked = Some(now);
        // The count includes this process and a peer that is answering; one more now
        // and then (a launcher's timer, a shell) is no crowd: the average over ~30 ms
        // must exceed cores + 1.
        if let Some(running) = self.loadavg.as_ref().and_then(read_running) {
            self.note_running(running);
        }
    }
}

impl Waiter {
    fn note_running(&mut self, running: u32) {
        let avg = match self.running_avg {
            None => running as f32,
            Some(a) => a + (running as f32 - a) / 8.0,
        };
        self.running_avg = Some(avg);
        self.crowded = avg > (self.cores + 1) as f32;
    }
}

/// The running-process count of `/proc/loadavg` ("0.52 0.58 0.59 3/178 4242").
fn read_running(f: &std::fs::File) -> Option<u32> {
    use std::os::unix::fs::FileExt;
    let mut buf = [0u8; 128];
    let n = f.read_at(&mut buf, 0).ok()?;
    parse_running(&buf[..n])
}

fn parse_running(text: &[u8]) -> Option<u32> {
    let field = text.split(|&b| b == b' ').nth(3)?;
    let running = field.split(|&b| b == b'/').next()?;
    std::str::from_utf8(running).ok()?.parse().ok()
}

/// What a blocked wait sleeps on: an iceoryx2 listener, or one direction of a step
/// service's [`Bell`].
pub trait Wake {
    /// What the sleep compares against (read before looking for the data).
    type Mark: Copy;
    fn mark(&self) -> Self::Mark;
    /// Sleep until woken after `mark`, a signal, or `left` (spurious returns are fine).
    fn sleep(&self, mark: Self::Mark, left: Duration) -> Result<()>;
}

impl Wake for Listener {
    type Mark = ();
    fn mark(&self) {}
    fn sleep(&self, _: (), left: Duration) -> Result<()> {
        match self.timed_wait(|_| {}, left) {
            Ok(_) => Ok(()),
            // A signal interrupted the wait: the caller checks the stop flag.
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(IpcError(format!("waiting on a listener: {e:?}"))),
        }
    }
}

/// One direction of a [`Bell`], to wait on.
pub struct BellSide<'a>(pub &'a Bell, pub Direction);

impl Wake for BellSide<'_> {
    type Mark = u32;
    fn mark(&self) -> u32 {
        self.0.mark(self.1)
    }
    fn sleep(&self, mark: u32, left: Duration) -> Result<()> {
        self.0.sleep(self.1, mark, left);
        Ok(())
    }
}

/// Wait for `poll` to yield a value: the receive side of the protocol "data first, then
/// notify". `poll` is called before every wait; `wake` is only slept on when it
/// returned `None`. Returns `Err(WaitEnd)` after one `slice` without data or on a stop
/// signal. Allocates nothing.
pub fn wait_for<T>(
    waiter: &mut Waiter,
    listener: &impl Wake,
    slice: Duration,
    mut poll: impl FnMut() -> Result<Option<T>>,
) -> Result<std::result::Result<T, WaitEnd>> {
    if let Some(v) = poll()? {
        if waiter.mode == WaitMode::Auto {
            waiter.record(Duration::ZERO);
        }
        return Ok(Ok(v));
    }
    match waiter.mode {
        WaitMode::Poll => {
            let start = Instant::now();
            let mut n = 0u32;
            loop {
                if let Some(v) = poll()? {
                    return Ok(Ok(v));
                }
                n = n.wrapping_add(1);
                if n.is_multiple_of(1024) {
                    if stop_requested() {
                        return Ok(Err(WaitEnd::Stopped));
                    }
                    if start.elapsed() >= slice {
                        return Ok(Err(WaitEnd::Slice));
                    }
                }
                core::hint::spin_loop();
            }
        }
        WaitMode::Spin(tries) => {
            for i in 0..tries {
                // Yield now and then: with more runnable processes than cores the peer
                // may need this core to answer.
                if i % 8 == 7 {
                    std::thread::yield_now();
                } else {
                    core::hint::spin_loop();
                }
                if let Some(v) = poll()? {
                    waiter.spun += 1;
                    return Ok(Ok(v));
                }
            }
            waiter.blocked += 1;
            block(listener, slice, poll)
        }
        WaitMode::Auto => {
            let start = Instant::now();
            waiter.check_crowd(start);
            // Crowded: block at once. Spinning would keep the peer from a core, and
            // yielding hands the core to whatever else runs for a whole time slice
            // (beside two busy processes: p99 12 ms); a blocked waiter is woken with
            // priority instead.
            let budget = if waiter.crowded {
                Duration::ZERO
            } else {
                waiter.budget_now()
            };
            let mut now = start;
            while now.duration_since(start) < budget {
                for _ in 0..8 {
                    core::hint::spin_loop();
                }
                if let Some(v) = poll()? {
                    waiter.spun += 1;
                    waiter.record(start.elapsed());
                    return Ok(Ok(v));
                }
                now = Instant::now();
            }
            waiter.blocked += 1;
            let got = block(listener, slice, poll)?;
            if got.is_ok() {
                waiter.record(start.elapsed());
            }
            Ok(got)
        }
        WaitMode::Block => {
            waiter.blocked += 1;
            block(listener, slice, poll)
        }
    }
}

fn block<T, W: Wake>(
    wake: &W,
    slice: Duration,
    mut poll: impl FnMut() -> Result<Option<T>>,
) -> Result<std::result::Result<T, WaitEnd>> {
    let deadline = Instant::now() + slice;
    loop {
        if stop_requested() {
            return Ok(Err(WaitEnd::Stopped));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(Err(WaitEnd::Slice));
        }
        // Mark, look, sleep: a ring between the look and the sleep ends the sleep at once;
        // the next turn looks again.
        let mark = wake.mark();
        if let Some(v) = poll()? {
            return Ok(Ok(v));
        }
        wake.sleep(mark, left)?;
    }
}

/// Notify, mapping the error.
pub fn notify(notifier: &Notifier) -> Result<()> {
    notifier
        .notify()
        .map(|_| ())
        .map_err(err("notifying a listener"))
}

/// Wait until `ready()` holds, polling every 2 ms, for at most `timeout`.
pub fn wait_until(timeout: Duration, what: &str, mut ready: impl FnMut() -> bool) -> Result<()> {
    let deadline = Instant::now() + timeout;
    while !ready() {
        if stop_requested() {
            return Err(IpcError(format!("stopped while waiting for {what}")));
        }
        if Instant::now() >= deadline {
            return Err(IpcError(format!(
                "{what} did not happen within {timeout:?}"
            )));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_running_count_is_read_from_loadavg_text() {
        assert_eq!(parse_running(b"0.52 0.58 0.59 3/178 4242\n"), Some(3));
        assert_eq!(parse_running(b"0.52 0.58 0.59 17/178 4242"), Some(17));
        assert_eq!(parse_running(b"garbage"), None);
        // This machine has a /proc/loadavg, and at least this process runs.
        let f = std::fs::File::open("/proc/loadavg").unwrap();
        assert!(read_running(&f).unwrap() >= 1);
    }

    #[test]
    fn a_crowd_is_more_runnable_processes_than_cores_plus_one_on_average() {
        let mut w = Waiter::new(WaitMode::Auto);
        w.cores = 2;
        // This process and its peer, now and then one more: no crowd.
        for r in [2, 2, 3, 2, 2, 3, 2, 2, 2, 3] {
            w.note_running(r);
        }
        assert!(!w.crowded());
        // Two busy processes beside the pair: a crowd within a few checks.
        for _ in 0..12 {
            w.note_running(4);
        }
        assert!(w.crowded());
        for _ in 0..30 {
            w.note_running(2);
        }
        assert!(!w.crowded());
    }

    #[test]
    fn the_auto_budget_follows_the_peers_recent_answer_times() {
        let mut w = Waiter::new(WaitMode::Auto);
        assert_eq!(w.budget(), AUTO_MAX_SPIN, "starts with a full spin");
        for _ in 0..HISTORY {
            w.record(Duration::from_micros(4));
        }
        // The slowest 4 µs + 1 µs + 1 µs.
        assert_eq!(w.budget(), Duration::from_micros(6));
        for _ in 0..HISTORY {
            w.record(Duration::from_micros(200));
        }
        assert_eq!(w.budget(), Duration::ZERO, "a slow peer: block at once");
        // ... except a full spin every PROBE_EVERY waits, to notice a fast peer again.
        let probes = (0..PROBE_EVERY)
            .filter(|_| {
                w.waits = w.waits.wrapping_add(1);
                w.budget_now() == AUTO_MAX_SPIN
            })
            .count();
        assert_eq!(probes, 1);
        for _ in 0..HISTORY {
            w.record(Duration::from_micros(10));
        }
        assert_eq!(w.budget(), Duration::from_nanos(13_500));
        // Close to the cap: capped, not zero.
        for _ in 0..HISTORY {
            w.record(Duration::from_micros(45));
        }
        assert_eq!(w.budget(), AUTO_MAX_SPIN);
    }

    #[test]
    fn the_auto_budget_catches_the_peers_slower_answers_and_ignores_a_rare_slow_one() {
        let mut w = Waiter::new(WaitMode::Auto);
        // An agent that mostly answers in 3 µs and now and then, learning more, in
        // 8 µs (fewer than one in ten: beyond a 90th percentile); once a trial's end of
        // 5 ms.
        for i in 0..HISTORY {
            w.record(Duration::from_micros(if i % 16 == 3 { 8 } else { 3 }));
        }
        w.record(Duration::from_millis(5));
        for _ in 0..7 {
            w.record(Duration::from_micros(3));
        }
        // 8 µs + 2 µs + 1 µs: the 8 µs answers are caught spinning, and the 5 ms one
        // does not make it block.
        assert_eq!(w.budget(), Duration::from_micros(11));
        // More than a quarter slow: block at once.
        for i in 0..HISTORY {
            w.record(if i % 3 == 0 {
                Duration::from_millis(5)
            } else {
                Duration::from_micros(3)
            });
        }
        assert_eq!(w.budget(), Duration::ZERO);
    }
}
