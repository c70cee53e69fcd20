//! Running experiments: one run in this process (`experiment`), many runs on all cores
//! (`sweep`), the chapter's figure (`reproduce`), and the process trio over iceoryx2
//! (`launcher`).
//!
//! Not here: the results folder (`results`), statistics and figures (`analysis`).

pub mod experiment;
pub mod launcher;
pub mod reproduce;
pub mod sweep;
