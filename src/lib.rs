//! The `affectrl` command's library: in-process experiments (`experiment`), sweeps over
//! many runs on all cores (`sweep`), the results folder (`results`), and the text views
//! of the world (`show`). The command-line shell in `main.rs` only parses and calls.
//!
//! Not here: the world, the learner or the affect sources themselves (their own crates).

pub mod bench;
pub mod experiment;
pub mod launcher;
pub mod merge;
pub mod plot;
pub mod progress;
pub mod report;
pub mod reproduce;
pub mod results;
pub mod shard;
pub mod show;
pub mod stats;
pub mod sweep;
pub mod view;
