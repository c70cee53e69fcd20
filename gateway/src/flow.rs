//! Where the participant is: consent → instructions → calibration (a smile, then a
//! fearful face, each read by the classifier) → the task, with breaks between runs →
//! the end. Kept in the gateway, not in a page, so a reloaded page shows the same.
//! Without a camera (`Plan::no_camera`: a set of stills) there is no calibration: the
//! instructions lead to the task.

use crate::protocol::{emit, Event, Plan};
use affectrl_shared::messages::{Affect, Expression};
use serde::Serialize;
use std::time::{Duration, Instant};

/// Least intensity of the asked expression (and it must be the dominant one) for a
/// calibration step to pass.
pub const CALIBRATION_MIN: f32 = 0.5;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Consent,
    Instructions,
    CalibrateSmile,
    CalibrateFear,
    Task,
    Break,
    End,
}

#[derive(Debug, Clone)]
pub struct Flow {
    pub phase: Phase,
    pub smile: Option<f32>,
    pub fear: Option<f32>,
    /// The newest reading shown during calibration: (expression, intensity).
    pub reading: Option<(Expression, f32)>,
    pub break_until: Option<Instant>,
    pub task_started: Option<Instant>,
    /// Time spent in breaks this sitting.
    pub break_time: Duration,
    break_started: Option<Instant>,
    /// The face comes from frames to calibrate on (not `Plan::no_camera`).
    calibrate: bool,
}

impl Flow {
    pub fn new(plan: &Plan) -> Flow {
        let calibrate = !plan.no_camera;
        let phase = match (plan.consented, calibrate) {
            (false, _) => Phase::Consent,
            (true, true) => Phase::CalibrateSmile,
            (true, false) => Phase::Task,
        };
        Flow {
            phase,
            smile: None,
            fear: None,
            reading: None,
            break_until: None,
            task_started: (phase == Phase::Task).then(Instant::now),
            break_time: Duration::ZERO,
            break_started: None,
            calibrate,
        }
    }

    /// A page's action; false if it does not apply now (ignored, not an error: a
    /// second tab may have done it already).
    pub fn act(&mut self, action: &str, now: Instant) -> bool {
        match (self.phase, action) {
            (Phase::Consent, "consent") => {
                self.phase = Phase::Instructions;
                emit(&Event::Consent);
                true
            }
            (Phase::Instructions, "instructions_done") => {
                if self.calibrate {
                    self.phase = Phase::CalibrateSmile;
                } else {
                    self.phase = Phase::Task;
                    self.task_started.get_or_insert(now);
                }
                true
            }
            (Phase::Break, "continue") if self.break_until.is_none_or(|t| now >= t) => {
                self.end_break(now);
                true
            }
            _ => false,
        }
    }

    /// A classified frame during calibration.
    pub fn reading(&mut self, affect: &Affect, now: Instant) {
        if !matches!(self.phase, Phase::CalibrateSmile | Phase::CalibrateFear) {
            return;
        }
        let dominant = affect.dominant();
        let value = affect.intensities[dominant as usize];
        self.reading = Some((dominant, if affect.face == 1 { value } else { 0.0 }));
        if affect.face == 0 {
            return;
        }
        match self.phase {
            Phase::CalibrateSmile if dominant == Expression::Happy && value >= CALIBRATION_MIN => {
                self.smile = Some(value);
                self.phase = Phase::CalibrateFear;
            }
            Phase::CalibrateFear if dominant == Expression::Fear && value >= CALIBRATION_MIN => {
                self.fear = Some(value);
                self.phase = Phase::Task;
                self.task_started.get_or_insert(now);
                emit(&Event::Calibrated {
                    smile: self.smile.unwrap_or(0.0),
                    fear: value,
                });
            }
            _ => {}
        }
    }

    /// The study started a run with a break before it.
    pub fn start_break(&mut self, length: Duration, now: Instant) {
        if self.phase == Phase::Task {
            self.phase = Phase::Break;
            self.break_until = Some(now + length);
            self.break_started = Some(now);
            emit(&Event::BreakStart);
        }
    }

    fn end_break(&mut self, now: Instant) {
        self.phase = Phase::Task;
        self.break_until = None;
        if let Some(t) = self.break_started.take() {
            self.break_time += now.duration_since(t);
        }
        emit(&Event::BreakEnd);
    }

    /// The participant is ready for the agents to step.
    pub fn ready(&self) -> bool {
        self.phase == Phase::Task
    }

    /// Task time of this sitting (breaks excluded).
    pub fn task_time(&self, now: Instant) -> Duration {
        let Some(t) = self.task_started else {
            return Duration::ZERO;
        };
        let breaks = self.break_time
            + self
                .break_started
                .map_or(Duration::ZERO, |b| now.duration_since(b));
        now.duration_since(t).saturating_sub(breaks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn face(e: Expression, v: f32) -> Affect {
        let mut a = Affect {
            face: 1,
            ..Default::default()
        };
        a.intensities[e as usize] = v;
        a.intensities[Expression::Neutral as usize] = 1.0 - v;
        a
    }

    #[test]
    fn calibration_needs_a_smile_then_a_fearful_face() {
        let mut f = Flow::new(&Plan::default());
        let now = Instant::now();
        assert!(!f.act("instructions_done", now), "consent comes first");
        assert!(f.act("consent", now));
        assert!(f.act("instructions_done", now));
        f.reading(&face(Expression::Fear, 0.9), now);
        assert_eq!(
            f.phase,
            Phase::CalibrateSmile,
            "fear before the smile does not count"
        );
        f.reading(&face(Expression::Happy, 0.4), now);
        assert_eq!(
            f.phase,
            Phase::CalibrateSmile,
            "a weak smile does not count"
        );
        f.reading(&face(Expression::Happy, 0.9), now);
        assert_eq!(f.phase, Phase::CalibrateFear);
        let mut none = face(Expression::Fear, 0.9);
        none.face = 0;
        f.reading(&none, now);
        assert_eq!(f.phase, Phase::CalibrateFear, "no face, no reading");
        f.reading(&face(Expression::Fear, 0.8), now);
        assert_eq!(f.phase, Phase::Task);
        assert!(f.ready());
    }

    #[test]
    fn without_a_camera_the_instructions_lead_to_the_task() {
        let stills = Plan {
            no_camera: true,
            ..Default::default()
        };
        let mut f = Flow::new(&stills);
        let now = Instant::now();
        assert!(f.act("consent", now));
        assert!(f.act("instructions_done", now));
        assert_eq!(f.phase, Phase::Task);
        assert!(f.ready());
        assert!(f.task_started.is_some());
        // A resumed study of stills: consent given, no calibration.
        let f = Flow::new(&Plan {
            consented: true,
            ..stills
        });
        assert!(f.ready());
    }

    #[test]
    fn a_break_ends_only_when_its_time_is_up() {
        let mut f = Flow::new(&Plan {
            consented: true,
            ..Default::default()
        });
        f.phase = Phase::Task;
        let now = Instant::now();
        f.start_break(Duration::from_secs(60), now);
        assert!(!f.ready());
        assert!(!f.act("continue", now + Duration::from_secs(10)));
        assert!(f.act("continue", now + Duration::from_secs(61)));
        assert!(f.ready());
    }
}
