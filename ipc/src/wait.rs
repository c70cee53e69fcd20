//! Waiting for a peer: the wait strategies ([`WaitMode`]), the receive side of "data
//! first, then notify" ([`wait_for`]), [`notify`] and [`wait_until`].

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

/// Wait for `poll` to yield a value: the receive side of the protocol "data first, then
/// notify". `poll` is called before every wait; the listener is only waited on when it
/// returned `None`. Returns `Err(WaitEnd)` after one `slice` without data or on a stop
/// signal. Allocates nothing.
pub fn wait_for<T>(
    mode: WaitMode,
    listener: &Listener,
    slice: Duration,
    mut poll: impl FnMut() -> Result<Option<T>>,
) -> Result<std::result::Result<T, WaitEnd>> {
    if let Some(v) = poll()? {
        return Ok(Ok(v));
    }
    match mode {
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
                    return Ok(Ok(v));
                }
            }
            block(listener, slice, poll)
        }
        WaitMode::Block => block(listener, slice, poll),
    }
}

fn block<T>(
    listener: &Listener,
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
        match listener.timed_wait(|_| {}, left) {
            Ok(_) => {}
            // A signal interrupted the wait: the loop checks the stop flag.
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(IpcError(format!("waiting on a listener: {e:?}"))),
        }
        if let Some(v) = poll()? {
            return Ok(Ok(v));
        }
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
