//! The Python side of the live sources (feature `python`), all of it on one
//! process-wide Python thread that runs jobs:
//! - `interpreter`: the thread, the interpreter started through `PyConfig`, `sys.path`;
//! - `imports`: importing `affectrl_face`, and Python errors told in one line;
//! - `start`: a live source's classifier and frames set up, its frame loop started, and
//!   the check that the classifier loads;
//! - `frame_loop`: read, pace, classify and publish each frame;
//! - `convert`: the classifier's Python answer checked into an outcome;
//! - `classify_files`: a set of image files classified once each.

mod classify_files;
mod convert;
mod frame_loop;
mod imports;
mod interpreter;
mod start;

pub(super) use classify_files::classify_files;
pub(super) use start::{check_python, start};
