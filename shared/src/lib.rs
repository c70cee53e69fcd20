//! What every affectrl process agrees on: the map format (docs/model.md §1), poses and
//! headings, the fixed-size messages exchanged over iceoryx2, the one experiment config
//! (every number of docs/model.md §1-§10 as a field), the affect source spec as a typed value,
//! and how run seeds are derived.
//!
//! This crate holds plain data and parsing only, and one function of arithmetic both
//! the world and the agent compute with (`expf`: the C library's `expf` over lanes).
//! Behaviour (dynamics, learning, judging)
//! lives in the crate that owns it: `world-proc`, `agent-proc`, `affect-proc`.

pub mod config;
pub mod config_docs;
pub mod expf;
pub mod geometry;
pub mod layout;
pub mod map;
pub mod messages;
pub mod run_list;
pub mod seed;
pub mod source_spec;
pub mod study_messages;
pub mod wait_mode;

pub use config::{Config, ConfigError, IpcConfig, OnAffectExit};
pub use geometry::{Action, CellPos, Heading, Pose, ACTIONS};
pub use map::{Cell, Feature, Map, MapError};
pub use source_spec::{FrameSpec, PythonFunction, SourceSpec, SpecError};
pub use wait_mode::WaitMode;
