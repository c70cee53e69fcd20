//! The web gateway of a study (`affectrl study`): one process that reads the running
//! session over iceoryx2 like any client ([`reader`]) and serves two pages to browsers
//! ([`server`]): the participant's (consent, instructions, calibration, the task,
//! breaks, the end) and the experimenter's (camera preview, progress, pause / resume /
//! abort). It decides nothing about learning: what it sends the session is only the
//! `hold` (agents wait between two steps) and, by subscribing to the results, the
//! start of a held session.
//!
//! It talks to the study process over its stdin and stdout, one JSON object a line
//! ([`protocol`]): the study names each session as it starts; the gateway reports
//! what the participant and the experimenter did.
//!
//! Not here: the study's plan, the results folder, the processes of a session.

pub mod flow;
pub mod protocol;
pub mod reader;
pub mod server;

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;

pub use flow::{Flow, Phase};
pub use protocol::{Command, Event, Plan};

/// Largest message a page may send (bytes); larger ones are rejected and counted.
pub const MAX_CLIENT_MESSAGE: usize = 1024;

/// What every part of the gateway shares.
pub struct AppState {
    /// The secret every request must carry (`?t=TOKEN`).
    pub token: String,
    pub plan: Plan,
    pub flow: Mutex<Flow>,
    /// The session the study runs now, as it named it.
    pub session: Mutex<Option<protocol::SessionCmd>>,
    /// The newest snapshot of the state (JSON), sent at once to a page that connects.
    pub snapshot: Mutex<String>,
    /// The world of the current session (JSON), likewise.
    pub world: Mutex<Option<String>>,
    /// Text frames, each to every page or to the participant's only.
    pub text: broadcast::Sender<(Arc<str>, Audience)>,
    /// Preview JPEGs to the experimenter pages.
    pub preview: broadcast::Sender<Arc<[u8]>>,
    /// The same, of the frames read during the calibration, to the participant pages
    /// (their self-view: the face being read).
    pub self_view: broadcast::Sender<Arc<[u8]>>,
    pub participants: AtomicUsize,
    pub experimenters: AtomicUsize,
    pub paused: AtomicBool,
    /// Messages from pages rejected (too large, malformed, unknown).
    pub rejected: AtomicU64,
    /// Latencies reported back by the pages (ns), for `bench`.
    pub latency: Mutex<Latency>,
    /// Set when the gateway is to end.
    pub quit: AtomicBool,
}

/// Who a text frame is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Audience {
    /// Every page.
    All,
    /// The participant's pages only (a snapshot the experimenter's page skips while
    /// the robot explores).
    Participants,
}

/// Latencies measured through the pages.
#[derive(Debug, Default, Clone)]
pub struct Latency {
    /// Gateway received a step's view → the page drew it.
    pub step_to_drawn_ns: Vec<u64>,
    /// Camera frame in hand → the preview shown on the page.
    pub frame_to_shown_ns: Vec<u64>,
}

impl AppState {
    pub fn new(token: String, plan: Plan) -> Arc<AppState> {
        let (text, _) = broadcast::channel(64);
        let (preview, _) = broadcast::channel(4);
        let (self_view, _) = broadcast::channel(4);
        let flow = Flow::new(&plan);
        Arc::new(AppState {
            token,
            plan,
            flow: Mutex::new(flow),
            session: Mutex::new(None),
            snapshot: Mutex::new("{}".into()),
            world: Mutex::new(None),
            text,
            preview,
            self_view,
            participants: AtomicUsize::new(0),
            experimenters: AtomicUsize::new(0),
            paused: AtomicBool::new(false),
            rejected: AtomicU64::new(0),
            latency: Mutex::new(Latency::default()),
            quit: AtomicBool::new(false),
        })
    }

    /// Send a text frame to every connected page (none connected: dropped).
    pub fn broadcast(&self, json: String) {
        self.send_text(json, Audience::All);
    }

    /// Send a text frame to the pages of `to` (none connected: dropped).
    pub fn send_text(&self, json: String, to: Audience) {
        let _ = self.text.send((Arc::from(json), to));
    }

    pub fn reject(&self) {
        self.rejected.fetch_add(1, Ordering::Relaxed);
    }
}

/// A fresh random token: 128 bits from the kernel, as 32 hex digits.
pub fn new_token() -> std::io::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Compare two tokens in time independent of where they differ.
pub fn token_matches(given: &str, token: &str) -> bool {
    let (a, b) = (given.as_bytes(), token.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_32_hex_digits_and_differ() {
        let a = new_token().unwrap();
        let b = new_token().unwrap();
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, b);
        assert!(token_matches(&a, &a));
        assert!(!token_matches(&b, &a));
        assert!(!token_matches("", &a));
    }
}
