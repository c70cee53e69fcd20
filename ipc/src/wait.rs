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

/// Longest spin of [`WaitMode::Auto`] for an awake peer: a peer whose service takes
/// longer than this (a large batch, a slow classifier) is waited for by blocking.
pub const AUTO_MAX_SPIN: Duration = Duration::from_micros(100);
/// Longest spin of [`WaitMode::Auto`] for a peer that was asleep when this side rang it:
/// its wake-up (4-45 µs on this kind of machine, up to ≈ 160 µs in the tail when the
/// other core idles) plus its service. Spinning through it costs only CPU on a machine
/// with a free core, and it is how a pair that both blocked gets back to spinning: the
/// peer wakes to find this side awake and spins for the next message in turn.
pub const AUTO_MAX_WAKE_SPIN: Duration = Duration::from_micros(250);
/// What a message takes from the sender's send to the receiver's poll seeing it, on top
/// of the peer's service, with margin: added to every spin budget.
const TRANSIT: Duration = Duration::from_micros(2);
/// A wake-up cost assumed before one was seen.
const WAKE_START: Duration = Duration::from_micros(60);
/// Service times [`WaitMode::Auto`] remembers.
const HISTORY: usize = 32;
/// How often [`WaitMode::Auto`] re-reads how many processes want to run.
const CROWD_CHECK: Duration = Duration::from_millis(4);
/// How many of the last checks of the runnable count judge a crowd: the machine is
/// crowded when every one of them saw more runnable processes than cores. The count
/// includes the reader and a peer that answers (or spins): a pair alone on the cores
/// reads 1-2; beside one busy process 3 while the pair spins; beside two at least 3
/// even while the peer sleeps. A process that wakes now and then (a browser drawing a
/// page, a launcher's timer, the affect process) adds 1-3 to single readings but
/// leaves readings of 2 between: an average of the readings called that a crowd and
/// made the pair block beside an idle browser, while a crowd that lasts the whole
/// window (32 ms) means some runnable process waits for a core all along, and a
/// spinning waiter would keep its peer from one.
const CROWD_WINDOW: usize = 8;
/// A waiter that judged its peer's wake-up too slow to spin through still spins
/// through it now and then, so it notices when it is fast again.
const PROBE_EVERY: u32 = 64;

/// What one waiter did, for the done lines of the processes, meta.json and the benches.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WaitStats {
    /// Waits whose message came while spinning (or was there at once).
    pub spun: u64,
    /// Waits that blocked (slept on the listener or bell) before the message came.
    pub blocked: u64,
    /// Waits that found the machine crowded (so blocked at once).
    pub crowded_waits: u64,
    /// The spin budget at the end, ns (for an awake peer).
    pub budget_ns: u64,
    /// Whether the machine was judged crowded at the last check.
    pub crowded: bool,
}

impl WaitStats {
    /// Add another waiter's counts (the clients of one process): counts add up, the
    /// budget is the largest, crowded if either was.
    pub fn add(&mut self, other: &WaitStats) {
        self.spun += other.spun;
        self.blocked += other.blocked;
        self.crowded_waits += other.crowded_waits;
        self.budget_ns = self.budget_ns.max(other.budget_ns);
        self.crowded |= other.crowded;
    }
}

impl std::fmt::Display for WaitStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let total = (self.spun + self.blocked).max(1);
        write!(
            f,
            "{} spun, {} blocked ({:.1} %), {} crowded, budget {:.1} µs{}",
            self.spun,
            self.blocked,
            100.0 * self.blocked as f64 / total as f64,
            self.crowded_waits,
            self.budget_ns as f64 / 1e3,
            if self.crowded { ", crowded now" } else { "" }
        )
    }
}

/// One side's wait state: the mode, and for [`WaitMode::Auto`] what it knows of its
/// peer. One per listener; allocates nothing after [`Waiter::new`].
///
/// [`WaitMode::Auto`] judges the peer by its **service time**: how long the peer took
/// between receiving this side's last message and sending its answer, as the peer
/// reports it in the answer ([`Waiter::note_peer_service`]). That excludes the peer's
/// wake-up, so two sides that both blocked do not each see a slow peer and keep
/// blocking. A wait then spins for:
/// - the peer's recent service (the slowest of the recent ones within
///   [`AUTO_MAX_SPIN`], plus a quarter and [`TRANSIT`]) when the peer was awake when
///   this side rang it ([`Waiter::note_ring`]),
/// - that plus the peer's wake-up when it was asleep, up to [`AUTO_MAX_WAKE_SPIN`],
/// - nothing (it blocks at once) when more than a quarter of the recent services took
///   longer than [`AUTO_MAX_SPIN`], or the machine is crowded (more processes
///   runnable than cores at each of the last [`CROWD_WINDOW`] reads of
///   `/proc/loadavg`, one every 4 ms at most).
///
/// A waiter whose peer reports no service (the affect hops, over iceoryx2 listeners)
/// takes each wait's own time as the service instead.
pub struct Waiter {
    mode: WaitMode,
    /// The peer's recent service times (ns).
    recent: [u32; HISTORY],
    filled: usize,
    next: usize,
    /// Service reports or waits seen.
    seen: u32,
    waits: u32,
    /// The peer reports its service in its messages.
    reported: bool,
    /// The spin that covers an awake peer's service; zero: block.
    budget: Duration,
    /// The peer's estimated wake-up (ns).
    wake_ns: u32,
    /// The peer was asleep when this side last rang it (unknown: assumed asleep).
    peer_asleep: bool,
    /// The last wait that spun through (or tried to spin through) the peer's wake-up:
    /// its time (ns) and whether it spun; settled by the service its message reports.
    wake_wait: Option<(u32, bool)>,
    crowded: bool,
    /// The runnable counts of the last [`CROWD_WINDOW`] checks (a ring).
    running: [u16; CROWD_WINDOW],
    /// Checks made so far.
    running_checks: usize,
    crowd_checked: Option<Instant>,
    cores: u32,
    /// `/proc/loadavg` kept open (read with `pread`, no allocation); `None` if absent.
    loadavg: Option<std::fs::File>,
    stats: WaitStats,
}

impl Waiter {
    pub fn new(mode: WaitMode) -> Waiter {
        Waiter {
            mode,
            recent: [0; HISTORY],
            filled: 0,
            next: 0,
            seen: 0,
            waits: 0,
            reported: false,
            budget: AUTO_MAX_SPIN,
            wake_ns: WAKE_START.as_nanos() as u32,
            peer_asleep: true,
            wake_wait: None,
            crowded: false,
            running: [0; CROWD_WINDOW],
            running_checks: 0,
            crowd_checked: None,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get() as u32),
            loadavg: std::fs::File::open("/proc/loadavg").ok(),
            stats: WaitStats::default(),
        }
    }

    pub fn mode(&self) -> WaitMode {
        self.mode
    }

    /// The current spin budget of [`WaitMode::Auto`] for an awake peer.
    pub fn budget(&self) -> Duration {
        self.budget
    }

    /// Whether more processes wanted to run than there are cores at each of the last
    /// [`CROWD_WINDOW`] checks.
    pub fn crowded(&self) -> bool {
        self.crowded
    }

    /// What this waiter did so far.
    pub fn stats(&self) -> WaitStats {
        WaitStats {
            budget_ns: self.budget.as_nanos() as u64,
            crowded: self.crowded,
            ..self.stats
        }
    }

    /// This side just rang its peer (sent it a message and woke it if it slept):
    /// `peer_was_asleep` is what the ring found.
    pub fn note_ring(&mut self, peer_was_asleep: bool) {
        self.peer_asleep = peer_was_asleep;
    }

    /// The peer's service time for the message just received, as the peer reported it:
    /// from its receiving this side's previous message to its sending this one.
    pub fn note_peer_service(&mut self, service_ns: u32) {
        self.reported = true;
        if let Some((took_ns, spun)) = self.wake_wait.take() {
            self.learn_wake(took_ns, spun, service_ns);
        }
        self.remember(service_ns);
    }

    /// From a wait for a peer that was asleep when rung: if it spun, the peer's wake-up
    /// took at most the wait less the peer's service; if the spin ended first, the
    /// wake-up takes longer than assumed.
    fn learn_wake(&mut self, took_ns: u32, spun: bool, service_ns: u32) {
        let cap = AUTO_MAX_WAKE_SPIN.as_nanos() as u32;
        self.wake_ns = if spun {
            let wake = took_ns.saturating_sub(service_ns);
            // To a longer one at once (with margin), to a shorter one a quarter of the way.
            if wake > self.wake_ns {
                (wake + wake / 4).min(cap)
            } else {
                self.wake_ns - (self.wake_ns - wake) / 4
            }
        } else {
            self.wake_ns.saturating_mul(2).min(cap)
        };
    }

    /// Add a service time to the history and recompute the budget every 8 (each of the
    /// first 8): long enough to catch every recent service within [`AUTO_MAX_SPIN`] (the
    /// slowest plus a quarter and [`TRANSIT`]), or zero (block at once) when more than a
    /// quarter of them took longer.
    ///
    /// Not a percentile: a blocked wait costs 4-45 µs here, more than most spins, so the
    /// services just beyond a 90th percentile (an agent's longer learning steps) would
    /// each pay a wake-up; and one slow service (a trial's end) must not stop the
    /// spinning.
    fn remember(&mut self, service_ns: u32) {
        self.recent[self.next] = service_ns;
        self.next = (self.next + 1) % HISTORY;
        self.filled = (self.filled + 1).min(HISTORY);
        self.seen = self.seen.wrapping_add(1);
        if self.seen.is_multiple_of(8) || self.filled < 8 {
            let cap = AUTO_MAX_SPIN.as_nanos() as u32;
            let recent = &self.recent[..self.filled];
            let fast = recent.iter().filter(|&&t| t <= cap).count();
            let slowest_fast = recent.iter().copied().filter(|&t| t <= cap).max();
            self.budget = match slowest_fast {
                Some(t) if fast * 4 >= self.filled * 3 => {
                    let t = Duration::from_nanos(u64::from(t));
                    (t + t / 4 + TRANSIT).min(AUTO_MAX_SPIN)
                }
                _ => Duration::ZERO,
            };
        }
    }

    /// What blocking costs a waiter on this machine: a wake-up, as learnt from the
    /// peer's (both sides run on the same cores), at most [`AUTO_MAX_WAKE_SPIN`].
    fn block_cost(&self) -> Duration {
        Duration::from_nanos(u64::from(self.wake_ns)).min(AUTO_MAX_WAKE_SPIN)
    }

    /// The spin of the next wait of [`WaitMode::Auto`] (before the crowd check).
    fn plan(&self) -> Duration {
        let probe = self.waits.is_multiple_of(PROBE_EVERY);
        if self.budget.is_zero() {
            // A slow peer: block. A peer without service reports is judged by waits that
            // include its wake-ups, so it is probed with a full spin now and then.
            return if !self.reported && probe {
                AUTO_MAX_SPIN
            } else {
                Duration::ZERO
            };
        }
        if !self.reported {
            return self.budget;
        }
        if !self.peer_asleep {
            // Spin at least as long as a block would cost: a message that comes just
            // after a short spin pays this side's whole wake-up, while spinning on a
            // core no one else wants costs nothing.
            return self.budget.max(self.block_cost());
        }
        let through_wake = self.budget + Duration::from_nanos(u64::from(self.wake_ns));
        if through_wake <= AUTO_MAX_WAKE_SPIN {
            through_wake
        } else if probe {
            AUTO_MAX_WAKE_SPIN
        } else {
            Duration::ZERO
        }
    }

    /// The spin of the next wait of [`WaitMode::Auto`]: none on a crowded machine (as
    /// last checked), else [`Waiter::plan`].
    fn spin_budget(&mut self) -> Duration {
        if self.crowded {
            self.stats.crowded_waits += 1;
            Duration::ZERO
        } else {
            self.plan()
        }
    }

    /// After a wait of [`WaitMode::Auto`] that got its message after `took`, spinning
    /// (`spun`) or not, with a spin of `planned`: a wait that spun through the peer's
    /// wake-up, or tried to, is settled when the message's service is known
    /// ([`Waiter::note_peer_service`]); a waiter without service reports takes `took`
    /// as the service.
    fn finished(&mut self, took: Duration, spun: bool, planned: Duration) {
        self.waits = self.waits.wrapping_add(1);
        let took_ns = took.as_nanos().min(u128::from(u32::MAX)) as u32;
        if !self.reported {
            self.remember(took_ns);
        } else if self.peer_asleep && !planned.is_zero() {
            self.wake_wait = Some((took_ns, spun));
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
        // The count includes this process and a peer that is answering; more now and
        // then is no crowd: every check of the window must exceed the cores.
        if let Some(running) = self.loadavg.as_ref().and_then(read_running) {
            self.note_running(running);
        }
    }

    fn note_running(&mut self, running: u32) {
        self.running[self.running_checks % CROWD_WINDOW] = running.min(u16::MAX as u32) as u16;
        self.running_checks += 1;
        self.crowded = self.running_checks >= CROWD_WINDOW
            && self.running.iter().all(|&r| r as u32 > self.cores);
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
            Err(e) => Err(IpcError::Invalid(format!("waiting on a listener: {e:?}"))),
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
        waiter.stats.spun += 1;
        if waiter.mode == WaitMode::Auto {
            waiter.finished(Duration::ZERO, true, Duration::ZERO);
        }
        return Ok(Ok(v));
    }
    match waiter.mode {
        WaitMode::Poll => {
            let start = Instant::now();
            let mut n = 0u32;
            loop {
                if let Some(v) = poll()? {
                    waiter.stats.spun += 1;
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
                    waiter.stats.spun += 1;
                    return Ok(Ok(v));
                }
            }
            waiter.stats.blocked += 1;
            block(listener, slice, poll)
        }
        WaitMode::Auto => {
            let start = Instant::now();
            waiter.check_crowd(start);
            // Crowded: block at once. Spinning would keep the peer from a core, and
            // yielding hands the core to whatever else runs for a whole time slice
            // (beside two busy processes: p99 12 ms); a blocked waiter is woken with
            // priority instead.
            let budget = waiter.spin_budget();
            let mut now = start;
            while now.duration_since(start) < budget {
                for _ in 0..8 {
                    core::hint::spin_loop();
                }
                if let Some(v) = poll()? {
                    waiter.stats.spun += 1;
                    waiter.finished(start.elapsed(), true, budget);
                    return Ok(Ok(v));
                }
                now = Instant::now();
            }
            waiter.stats.blocked += 1;
            let got = block(listener, slice, poll)?;
            if got.is_ok() {
                waiter.finished(start.elapsed(), false, budget);
            }
            Ok(got)
        }
        WaitMode::Block => {
            waiter.stats.blocked += 1;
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
            return Err(IpcError::Stopped(what.to_string().into()));
        }
        if Instant::now() >= deadline {
            return Err(IpcError::TimedOut {
                what: what.to_string().into(),
                timeout,
            });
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
    fn a_crowd_is_more_runnable_processes_than_cores_at_every_check_of_the_window() {
        let mut w = Waiter::new(WaitMode::Auto);
        w.cores = 2;
        // This process and its peer, now and then one more: no crowd.
        for r in [2, 2, 3, 2, 2, 3, 2, 2, 2, 3, 1, 2, 2, 3, 2] {
            w.note_running(r);
            assert!(!w.crowded(), "{r} after {:?}", w.running);
        }
        // Two busy processes beside the pair: a crowd once the window has seen them.
        for i in 0..CROWD_WINDOW {
            assert!(!w.crowded(), "a crowd after {i} readings of 4");
            w.note_running(4);
        }
        assert!(w.crowded());
        // They stop: no crowd at the first reading of the pair alone.
        w.note_running(2);
        assert!(!w.crowded());
        // Two busy processes and this one, the peer asleep (both sides block there):
        // still a crowd, or the pair would spin again and fight them for the cores.
        for _ in 0..CROWD_WINDOW {
            w.note_running(3);
        }
        assert!(w.crowded());
        for _ in 0..100 {
            w.note_running(3);
            assert!(w.crowded());
        }
    }

    #[test]
    fn a_process_that_wakes_often_beside_the_pair_is_no_crowd() {
        // A browser drawing a page beside the spinning pair: its renderer, compositor
        // and browser processes wake together every frame, so about one check in three
        // reads 3-5 runnable processes, even three in a row; the pair alone reads 2
        // between. The cores are not oversubscribed: the pair must keep spinning.
        let mut w = Waiter::new(WaitMode::Auto);
        w.cores = 2;
        let readings = [2, 4, 2, 2, 5, 3, 2, 2, 3, 4, 5, 2, 2, 2, 4, 2, 3, 2];
        for r in readings.iter().cycle().take(20 * readings.len()) {
            w.note_running(*r);
            assert!(!w.crowded(), "a crowd after {r} in {:?}", w.running);
        }
    }

    #[test]
    fn the_auto_budget_follows_the_peers_reported_service_times() {
        let mut w = Waiter::new(WaitMode::Auto);
        assert_eq!(w.budget(), AUTO_MAX_SPIN, "starts with a full spin");
        for _ in 0..HISTORY {
            w.note_peer_service(4_000);
        }
        // The slowest 4 µs + 1 µs + TRANSIT.
        assert_eq!(w.budget(), Duration::from_micros(7));
        for _ in 0..HISTORY {
            w.note_peer_service(200_000);
        }
        assert_eq!(w.budget(), Duration::ZERO, "a slow peer: block at once");
        for _ in 0..HISTORY {
            w.note_peer_service(10_000);
        }
        assert_eq!(w.budget(), Duration::from_nanos(14_500));
        // Close to the cap: capped, not zero.
        for _ in 0..HISTORY {
            w.note_peer_service(95_000);
        }
        assert_eq!(w.budget(), AUTO_MAX_SPIN);
    }

    #[test]
    fn the_auto_budget_catches_the_peers_slower_services_and_ignores_a_rare_slow_one() {
        let mut w = Waiter::new(WaitMode::Auto);
        // An agent that mostly learns in 3 µs and now and then in 8 µs (fewer than one
        // in ten: beyond a 90th percentile); once a trial's end of 5 ms.
        for i in 0..HISTORY {
            w.note_peer_service(if i % 16 == 3 { 8_000 } else { 3_000 });
        }
        w.note_peer_service(5_000_000);
        for _ in 0..7 {
            w.note_peer_service(3_000);
        }
        // 8 µs + 2 µs + TRANSIT: the 8 µs services are caught spinning, and the 5 ms one
        // does not make it block.
        assert_eq!(w.budget(), Duration::from_micros(12));
        // More than a quarter slow: block at once.
        for i in 0..HISTORY {
            w.note_peer_service(if i % 3 == 0 { 5_000_000 } else { 3_000 });
        }
        assert_eq!(w.budget(), Duration::ZERO);
    }

    #[test]
    fn a_peer_asleep_when_rung_is_spun_through_its_wake_up_and_an_awake_one_is_not() {
        let mut w = Waiter::new(WaitMode::Auto);
        for _ in 0..HISTORY {
            w.note_peer_service(2_000);
        }
        let awake = Duration::from_nanos(2_000 + 500) + TRANSIT;
        w.note_ring(false);
        // An awake peer: its service, but at least what a block would cost (a wake-up).
        assert_eq!(w.plan(), WAKE_START);
        w.note_ring(true);
        assert_eq!(w.plan(), awake + WAKE_START);
        // A spin that caught the answer 40 µs in, of a 2 µs service: the wake-up is
        // learnt as at most 38 µs (a quarter of the way down from 60).
        w.finished(Duration::from_micros(40), true, awake + WAKE_START);
        w.note_peer_service(2_000);
        assert_eq!(w.wake_ns, 60_000 - (60_000 - 38_000) / 4);
        // A spin that ended first: twice as long, at most the cap.
        w.finished(Duration::from_micros(300), false, awake + WAKE_START);
        w.note_peer_service(2_000);
        assert_eq!(w.wake_ns, 2 * (60_000 - (60_000 - 38_000) / 4));
        for _ in 0..4 {
            w.finished(
                Duration::from_micros(900),
                false,
                Duration::from_micros(100),
            );
            w.note_peer_service(2_000);
        }
        assert_eq!(w.wake_ns, AUTO_MAX_WAKE_SPIN.as_nanos() as u32);
        // Too slow a wake-up to spin through: block, but probe now and then.
        let probes = (0..PROBE_EVERY)
            .filter(|_| {
                w.waits = w.waits.wrapping_add(1);
                w.plan() == AUTO_MAX_WAKE_SPIN
            })
            .count();
        assert_eq!(probes, 1);
    }

    /// One side of a simulated pair: its waiter, its service time, and when its current
    /// wait started and how long it spins (ns of simulated time).
    struct Side {
        w: Waiter,
        service_ns: u64,
        wait_start: u64,
        budget: u64,
        /// Per message received: whether it came while spinning.
        spun: Vec<bool>,
        /// Every this many messages sent, the service takes `slow_ns` instead.
        slow_every: usize,
        slow_ns: u64,
        sent: usize,
    }

    impl Side {
        fn new(service_ns: u64) -> Side {
            Side {
                w: Waiter::new(WaitMode::Auto),
                service_ns,
                wait_start: 0,
                // Asleep from the start: both sides begin blocked.
                budget: 0,
                spun: Vec::new(),
                slow_every: 0,
                slow_ns: 0,
                sent: 0,
            }
        }

        /// The service of the message this side sends next.
        fn service(&self) -> u64 {
            if self.slow_every > 0 && self.sent % self.slow_every == self.slow_every - 1 {
                self.slow_ns
            } else {
                self.service_ns
            }
        }

        /// The share of the last `n` messages received while spinning.
        fn spun_share(&self, n: usize) -> f64 {
            let tail = &self.spun[self.spun.len() - n..];
            tail.iter().filter(|s| **s).count() as f64 / n as f64
        }
    }

    /// `from` sends at `t` to `to` (waiting since `to.wait_start`, spinning for
    /// `to.budget`), then waits itself; a sleeping receiver is woken after `wake_ns`.
    /// Drives the waiters' decisions with these times only: no clock is read. Returns
    /// when `to` has the message.
    fn deliver(t: u64, from: &mut Side, to: &mut Side, wake_ns: u64, transit_ns: u64) -> u64 {
        let to_deadline = to.wait_start + to.budget;
        from.w.note_ring(t > to_deadline);
        from.wait_start = t;
        from.budget = from.w.spin_budget().as_nanos() as u64;
        let arrival = t + transit_ns;
        let (got, spun) = if arrival <= to_deadline {
            (arrival, true)
        } else {
            (t.max(to_deadline) + wake_ns, false)
        };
        to.w.finished(
            Duration::from_nanos(got - to.wait_start),
            spun,
            Duration::from_nanos(to.budget),
        );
        to.w.note_peer_service(from.service() as u32);
        from.sent += 1;
        to.spun.push(spun);
        got
    }

    /// An agent and a world taking turns for `steps` round trips.
    fn simulate(agent: &mut Side, world: &mut Side, steps: usize, wake_ns: u64) {
        let transit = 500;
        let mut t = 0;
        for _ in 0..steps {
            let got = deliver(t, agent, world, wake_ns, transit);
            let back = deliver(got + world.service(), world, agent, wake_ns, transit);
            t = back + agent.service();
        }
    }

    #[test]
    fn a_pair_that_starts_blocked_with_fast_services_ends_up_spinning_on_both_sides() {
        // Wake-ups of 40 µs (this machine's idle vCPU), 60 µs and 150 µs (its tail).
        for wake in [40_000, 60_000, 150_000] {
            let mut agent = Side::new(1_700);
            let mut world = Side::new(1_000);
            simulate(&mut agent, &mut world, 300, wake);
            assert!(
                agent.spun_share(100) >= 0.99 && world.spun_share(100) >= 0.99,
                "wake-up {wake} ns: the agent spun for {:.2} and the world for {:.2} of the last 100 messages",
                agent.spun_share(100),
                world.spun_share(100)
            );
            // And it got there within the first few steps.
            assert!(
                agent.spun[10..].iter().all(|s| *s),
                "wake-up {wake} ns: {:?}",
                &agent.spun[..20]
            );
        }
    }

    #[test]
    fn a_service_longer_than_the_recent_ones_but_shorter_than_a_wake_up_is_spun_through() {
        // An agent that learns in 1.7 µs, and every 40th step (a trial's start, a judged
        // step) in 30 µs: rare enough to leave the history of recent services, shorter
        // than a blocked wait's 40 µs wake-up.
        let mut agent = Side::new(1_700);
        agent.slow_every = 40;
        agent.slow_ns = 30_000;
        let mut world = Side::new(1_000);
        simulate(&mut agent, &mut world, 2_000, 40_000);
        let slow_waits: Vec<bool> = world
            .spun
            .iter()
            .enumerate()
            .skip(200)
            .filter(|(i, _)| i % 40 == 39)
            .map(|(_, s)| *s)
            .collect();
        let spun = slow_waits.iter().filter(|s| **s).count();
        assert_eq!(
            spun,
            slow_waits.len(),
            "the world blocked on {} of {} waits for a 30 µs service",
            slow_waits.len() - spun,
            slow_waits.len()
        );
    }

    #[test]
    fn a_side_whose_peer_takes_5_ms_blocks_and_the_peer_still_spins_for_it() {
        let mut agent = Side::new(1_700);
        let mut slow_world = Side::new(5_000_000);
        simulate(&mut agent, &mut slow_world, 300, 40_000);
        // The agent blocks at once (no spin at all), every time.
        assert_eq!(agent.budget, 0);
        assert_eq!(agent.spun_share(100), 0.0);
        assert_eq!(agent.w.budget(), Duration::ZERO);
        // The world's peer (the agent) answers in 1.7 µs: the world spins for it.
        assert!(slow_world.spun_share(100) >= 0.99);
    }

    #[test]
    fn on_a_crowded_machine_both_sides_block_at_once() {
        let mut agent = Side::new(1_700);
        let mut world = Side::new(1_000);
        for side in [&mut agent, &mut world] {
            side.w.cores = 2;
            for _ in 0..16 {
                side.w.note_running(5);
            }
            assert!(side.w.crowded());
        }
        simulate(&mut agent, &mut world, 300, 4_000);
        assert_eq!(agent.spun_share(300), 0.0);
        assert_eq!(world.spun_share(300), 0.0);
        assert_eq!(agent.w.stats().crowded_waits, 300);
        assert_eq!(world.w.stats().crowded_waits, 300);
    }
}
