//! Affect sources behind one trait (`AffectSource`): the scripted oracle of SPEC §3
//! (`oracle`), and later a noisy tutor, replay of a recorded session and live sources
//! read by a face classifier. The `affect-proc` binary publishes what a source says over
//! iceoryx2; the same sources run in-process.
//!
//! Not here: learning. A source reports expression intensities for the steps it judges;
//! the agent's schedule decides what they are worth.

pub mod oracle;
pub mod source;

pub use oracle::Oracle;
pub use source::AffectSource;
