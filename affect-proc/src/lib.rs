//! Affect sources behind one trait (`AffectSource`): the scripted oracle of docs/model.md §10
//! (`oracle`), the noisy tutor (`noisy-oracle`), replay of a recorded session
//! (`replay:FILE`) and, with the `python` feature, live sources read by the face
//! classifier of `affect-proc/python` (`camera[:INDEX]`, `video:FILE`, `images:DIR`,
//! `python:MODULE:FUNCTION`), and `faces:DIR`, the oracle's judgements shown to that
//! classifier as real face images (`faces`). Any source can be recorded (`record::Recorder`). The
//! `affect-proc` binary publishes what a source says over iceoryx2; the same sources
//! run in-process.
//!
//! Not here: learning. A source reports expression intensities for the steps it judges;
//! the agent's schedule decides what they are worth.

pub mod confusion;
pub mod faces;
pub mod live;
pub mod noisy;
pub mod oracle;
pub mod preview;
pub mod publish;
pub mod record;
pub mod replay;
pub mod setup_check;
pub mod source;
pub mod source_opener;

pub use affectrl_shared::source_spec::{FrameSpec, SourceSpec};
pub use confusion::{Confusion, FacesTally};
pub use faces::{FaceSet, FacesSource};
pub use live::{LiveOptions, LiveSource};
pub use noisy::{NoiseParams, NoisyOracle};
pub use oracle::Oracle;
pub use record::{RecordWriter, Recorder};
pub use replay::{Recording, Replay};
pub use source::AffectSource;
pub use source_opener::SourceOpener;
