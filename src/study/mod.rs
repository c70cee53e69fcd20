//! `affectrl study`: the chapter's study with a person in the loop. A study file
//! ([`file`]) names the participant, the settings and runs in order, the face source,
//! the pacing, the breaks and the texts; [`budget`] plans the participant's time;
//! [`session`] runs it: one session of the process trio per run (as `affectrl run`
//! starts it, `runs::launcher`), held until the participant is ready, plus the web
//! gateway (`affectrl-gateway`) that serves the participant's and the experimenter's
//! pages, and one results folder per participant.

pub mod budget;
pub mod file;
pub mod record;
pub mod rehearsal;
pub mod session;

pub use file::{StudyFile, StudyFileError, INIT_TEXT};
