//! The error every IPC function returns: one line saying what was being done.

use std::fmt::Debug;
use thiserror::Error;

/// An IPC failure, with what was being done.
#[derive(Debug, Error)]
#[error("{0}")]
pub struct IpcError(pub String);

pub type Result<T> = std::result::Result<T, IpcError>;

/// `map_err` helper: "what: error". Allocates only when there is an error (it is on
/// the per-step path with a `&'static str`).
pub fn err<E: Debug, W: Into<String>>(what: W) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError(format!("{}: {e:?}", what.into()))
}
