//! The step service's doorbell: how the agent wakes its world for a batch of acts and the
//! world wakes the agent for the answers, in place of iceoryx2 0.10's event (a Unix
//! datagram per notification, sent even when the peer is spinning).
//!
//! A bell is two counters in a 64-byte file of the session folder (`BASE/ID/step-G.bell`,
//! mode 0600, mapped shared by both processes), one per direction, each with a count of
//! the threads asleep on it. Ringing adds one to the counter and, only if someone sleeps,
//! wakes them with `futex(FUTEX_WAKE)`; a waiter reads the counter (its mark), looks for
//! the data, and sleeps with `futex(FUTEX_WAIT)` only while the counter still has its
//! mark. Both sides use sequentially consistent atomics, so a ring between the mark and
//! the sleep is never lost: either the ringer sees the sleeper, or the sleeper sees the
//! new count. A peer that spins costs no system call at all.
//!
//! The data itself still goes through iceoryx2's request-response service; the bell only
//! says "look now". The file goes with the session folder.

use crate::{IpcError, Result, Session};
use std::fs::OpenOptions;
use std::os::fd::AsRawFd;
use std::os::unix::fs::OpenOptionsExt;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

/// Bytes of a bell file: two directions of two words, padded to a cache line.
const BELL_BYTES: usize = 64;

/// Which way a ring goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Agent → world: a batch of acts is waiting.
    Request = 0,
    /// World → agent: a batch of transitions is waiting.
    Response = 1,
}

/// A mapped bell file.
pub struct Bell {
    words: *mut AtomicU32,
}

impl Bell {
    /// Open (or create) the bell of the pair whose first agent is `pair`.
    pub fn open(session: &Session, pair: u32) -> Result<Bell> {
        let path = session.dir().join(format!("step-{pair}.bell"));
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o600)
            .open(&path)
            .map_err(|e| IpcError::io("opening the step bell", &path, e))?;
        // Both sides may create it at once: growing to the same size twice is harmless.
        let len = file
            .metadata()
            .map_err(|e| IpcError::io("reading the step bell", &path, e))?
            .len();
        if len < BELL_BYTES as u64 {
            file.set_len(BELL_BYTES as u64)
                .map_err(|e| IpcError::io("sizing the step bell", &path, e))?;
        }
        // SAFETY: a fresh shared mapping of BELL_BYTES of an open file; the fd may close
        // after mmap.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                BELL_BYTES,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(IpcError::Invalid(format!(
                "mapping the step bell {}: {}",
                path.display(),
                std::io::Error::last_os_error()
            )));
        }
        Ok(Bell {
            words: ptr.cast::<AtomicU32>(),
        })
    }

    fn counter(&self, d: Direction) -> &AtomicU32 {
        // SAFETY: the mapping holds 16 words, aligned to a page; AtomicU32 has the layout
        // of u32.
        unsafe { &*self.words.add(2 * d as usize) }
    }

    fn sleepers(&self, d: Direction) -> &AtomicU32 {
        // SAFETY: as in `counter`.
        unsafe { &*self.words.add(2 * d as usize + 1) }
    }

    /// Say "look now" in direction `d`: a system call only if someone sleeps. Returns
    /// whether someone slept (then the answer waits for their wake-up).
    pub fn ring(&self, d: Direction) -> bool {
        let counter = self.counter(d);
        counter.fetch_add(1, Ordering::SeqCst);
        let asleep = self.sleepers(d).load(Ordering::SeqCst) > 0;
        if asleep {
            // SAFETY: futex(2) on a word of the shared mapping.
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    counter.as_ptr(),
                    libc::FUTEX_WAKE,
                    i32::MAX,
                );
            }
        }
        asleep
    }

    /// The counter of direction `d`, read before looking for the data.
    pub fn mark(&self, d: Direction) -> u32 {
        self.counter(d).load(Ordering::SeqCst)
    }

    /// Sleep until direction `d` rings after `mark` was read, a signal arrives, or
    /// `timeout` passes (the caller looks for the data again in every case).
    pub fn sleep(&self, d: Direction, mark: u32, timeout: Duration) {
        let counter = self.counter(d);
        let sleepers = self.sleepers(d);
        sleepers.fetch_add(1, Ordering::SeqCst);
        if counter.load(Ordering::SeqCst) == mark {
            let ts = libc::timespec {
                tv_sec: timeout.as_secs() as libc::time_t,
                tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
            };
            // SAFETY: futex(2) on a word of the shared mapping; it returns at once if the
            // word no longer holds `mark`. EINTR, EAGAIN and ETIMEDOUT all mean "look".
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    counter.as_ptr(),
                    libc::FUTEX_WAIT,
                    mark,
                    &ts as *const libc::timespec,
                );
            }
        }
        sleepers.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Drop for Bell {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `open`, unmapped once.
        unsafe {
            libc::munmap(self.words.cast(), BELL_BYTES);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn scratch_session(tag: &str) -> Session {
        let s = Session::new(&format!("bell{tag}{}", std::process::id() % 10_000)).unwrap();
        s.create_dir().unwrap();
        s
    }

    #[test]
    fn a_ring_wakes_a_sleeper_in_another_mapping_and_a_stale_mark_does_not_sleep() {
        let s = scratch_session("a");
        let world = Bell::open(&s, 0).unwrap();
        let agent = Bell::open(&s, 0).unwrap();
        // A ring after the mark: the sleep returns at once.
        let mark = world.mark(Direction::Request);
        agent.ring(Direction::Request);
        let t = Instant::now();
        world.sleep(Direction::Request, mark, Duration::from_secs(5));
        assert!(t.elapsed() < Duration::from_secs(4), "{:?}", t.elapsed());
        assert_eq!(world.mark(Direction::Request), mark + 1);
        // A sleeper in another thread, with its own mapping, is woken by a ring.
        let mark = agent.mark(Direction::Response);
        let dir = s.dir().to_path_buf();
        let sid = s.id().to_string();
        let sleeper = std::thread::spawn(move || {
            let s = Session::new(&sid).unwrap();
            let b = Bell::open(&s, 0).unwrap();
            let t = Instant::now();
            b.sleep(Direction::Response, mark, Duration::from_secs(5));
            t.elapsed()
        });
        // Wait until it sleeps, then ring the other direction (no wake) and this one.
        while agent.sleepers(Direction::Response).load(Ordering::SeqCst) == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
        world.ring(Direction::Request);
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(
            agent.sleepers(Direction::Response).load(Ordering::SeqCst),
            1
        );
        world.ring(Direction::Response);
        let slept = sleeper.join().unwrap();
        assert!(
            slept >= Duration::from_millis(50) && slept < Duration::from_secs(4),
            "{slept:?}"
        );
        assert_eq!(
            agent.sleepers(Direction::Response).load(Ordering::SeqCst),
            0
        );
        // Nobody rings: the sleep ends at its timeout.
        let t = Instant::now();
        agent.sleep(
            Direction::Request,
            agent.mark(Direction::Request),
            Duration::from_millis(30),
        );
        assert!(
            t.elapsed() >= Duration::from_millis(25),
            "{:?}",
            t.elapsed()
        );
        assert!(dir.join("step-0.bell").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
