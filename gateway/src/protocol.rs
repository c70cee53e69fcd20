//! What the study process and the gateway say to each other: one JSON object a line,
//! commands on the gateway's stdin, events on its stdout.

use serde::{Deserialize, Serialize};

/// What the study tells the gateway once, at start (`--plan FILE`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    pub participant: String,
    pub consent_text: String,
    pub instructions_text: String,
    /// Consent was given in an earlier sitting (a resumed study).
    pub consented: bool,
    /// Seconds a paced social step lasts.
    pub social_step_s: f64,
    /// Expected participant time, task and breaks (s).
    pub total_s: f64,
    /// Of which already done in earlier sittings (s).
    pub done_s: f64,
    /// Runs in the study and runs done before this sitting.
    pub runs_total: u32,
    pub runs_done: u32,
    pub break_s: f64,
    pub wait_for_face: bool,
    pub no_face_warning_s: f64,
    /// The face is a set of labelled stills (`faces:DIR`), not a camera or a video: no
    /// frames to calibrate on or to watch, so the participant goes from the
    /// instructions to the task and no step waits for a face.
    #[serde(default)]
    pub no_camera: bool,
}

/// A session the study starts (its agents wait for the gateway: the first step comes
/// once the participant is ready).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionCmd {
    pub id: String,
    pub setting: String,
    pub run: u32,
    /// Index of the run in the study (from 0).
    pub index: u32,
    /// A break comes before this run.
    pub break_before: bool,
    /// Steps of each trial before the critical period, as the study's plan played them
    /// (the run plays the same steps there: no affect counts yet).
    #[serde(default)]
    pub pre_trial_steps: Vec<u32>,
}

/// Study → gateway.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum Command {
    Session(SessionCmd),
    /// A run finished (its trials are in the results folder).
    RunDone {
        index: u32,
    },
    /// The study is over.
    Done,
}

/// Gateway → study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    Listening {
        addr: String,
        participant: String,
        experimenter: String,
    },
    Consent,
    Calibrated {
        smile: f32,
        fear: f32,
    },
    ParticipantConnected,
    ParticipantDisconnected,
    BreakStart,
    BreakEnd,
    Pause,
    Resume,
    Abort,
    Hold {
        why: String,
    },
    Release,
    /// Latencies the pages reported (ms), at the end.
    Latency {
        step_to_drawn_ms: Vec<f64>,
        frame_to_shown_ms: Vec<f64>,
    },
    Rejected {
        count: u64,
    },
}

/// Write one event to stdout (a line), flushed.
pub fn emit(event: &Event) {
    use std::io::Write;
    static OUT: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _g = OUT.lock().unwrap_or_else(|p| p.into_inner());
    let mut out = std::io::stdout().lock();
    let line = serde_json::to_string(event).unwrap_or_default();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}
