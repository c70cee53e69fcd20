//! What every affectrl process agrees on: the map format (SPEC §1 "Map"), poses and
//! headings, the fixed-size messages exchanged over iceoryx2, the one experiment config
//! (every number of SPEC §1-§3 as a field), and how run seeds are derived.
//!
//! This crate holds plain data and parsing only. Behaviour (dynamics, learning, judging)
//! lives in the crate that owns it: `world-proc`, `agent-proc`, `affect-proc`.

pub mod cli;
pub mod config;
pub mod geometry;
pub mod ipc;
pub mod map;
pub mod messages;
pub mod seed;

pub use config::{Config, ConfigError, IpcConfig, OnAffectExit};
pub use geometry::{Action, CellPos, Heading, Pose, ACTIONS};
pub use map::{Cell, Feature, Map, MapError};

/// `eprintln!` in one write(2): the processes of a session share the launcher's stderr
/// pipe, and `eprintln!` writes a formatted line in pieces, so their lines interleaved.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut line = format!($($arg)*);
        line.push('\n');
        let _ = std::io::stderr().lock().write_all(line.as_bytes());
    }};
}
