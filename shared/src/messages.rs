//! The fixed-size messages exchanged between the processes (ARCHITECTURE "Processes and
//! messages"). Every payload is `#[repr(C)]`, plain data and `ZeroCopySend`, so it crosses
//! iceoryx2 shared memory without serialization. Receivers validate every field
//! (`validate()`): another process may be buggy or hostile.

use crate::geometry::{CellPos, Heading, Pose};
use iceoryx2::prelude::ZeroCopySend;

/// Values in a percept (3 features × 8 sample points).
pub const PERCEPT_LEN: usize = 24;

/// A percept: 24 values in [0, 1] (SPEC §1 "Percept").
pub type Percept = [f32; PERCEPT_LEN];

/// A pose as it travels in messages.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
pub struct PoseMsg {
    pub x: f32,
    pub y: f32,
    pub heading: u8,
    pub _pad: [u8; 3],
}

impl From<Pose> for PoseMsg {
    fn from(p: Pose) -> Self {
        PoseMsg {
            x: p.x,
            y: p.y,
            heading: p.heading.index(),
            _pad: [0; 3],
        }
    }
}

impl PoseMsg {
    /// The pose, if its fields are valid (finite position, heading < 16).
    pub fn pose(&self) -> Option<Pose> {
        (self.x.is_finite() && self.y.is_finite())
            .then_some(())
            .and_then(|_| Heading::new(self.heading))
            .map(|heading| Pose {
                x: self.x,
                y: self.y,
                heading,
            })
    }

    pub fn cell(&self, cell_size: f32) -> CellPos {
        CellPos::containing(self.x, self.y, cell_size)
    }
}

/// The facial expressions a source may report, in the order of `Affect::intensities`
/// (the FER2013 order of the bundled model).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Expression {
    Angry = 0,
    Disgust = 1,
    Fear = 2,
    Happy = 3,
    Sad = 4,
    Surprise = 5,
    Neutral = 6,
}

impl Expression {
    pub const COUNT: usize = 7;
    pub const ALL: [Expression; 7] = [
        Expression::Angry,
        Expression::Disgust,
        Expression::Fear,
        Expression::Happy,
        Expression::Sad,
        Expression::Surprise,
        Expression::Neutral,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Expression::Angry => "angry",
            Expression::Disgust => "disgust",
            Expression::Fear => "fear",
            Expression::Happy => "happy",
            Expression::Sad => "sad",
            Expression::Surprise => "surprise",
            Expression::Neutral => "neutral",
        }
    }

    pub fn from_name(name: &str) -> Option<Expression> {
        Expression::ALL.into_iter().find(|e| e.name() == name)
    }

    /// One-hot intensities of this expression.
    pub fn one_hot(self) -> [f32; Expression::COUNT] {
        let mut v = [0.0; Expression::COUNT];
        v[self as usize] = 1.0;
        v
    }
}

/// Where an affect sample came from.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceKind {
    Oracle = 0,
    NoisyOracle = 1,
    Replay = 2,
    Camera = 3,
    Video = 4,
    Images = 5,
    Python = 6,
}

impl SourceKind {
    pub fn from_u8(v: u8) -> Option<SourceKind> {
        use SourceKind::*;
        [Oracle, NoisyOracle, Replay, Camera, Video, Images, Python]
            .into_iter()
            .find(|k| *k as u8 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            SourceKind::Oracle => "oracle",
            SourceKind::NoisyOracle => "noisy-oracle",
            SourceKind::Replay => "replay",
            SourceKind::Camera => "camera",
            SourceKind::Video => "video",
            SourceKind::Images => "images",
            SourceKind::Python => "python",
        }
    }
}

/// `Affect::agent` value addressing every agent.
pub const ALL_AGENTS: u32 = u32::MAX;

/// An affect sample (SPEC §3 "Affect message").
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::Affect")]
pub struct Affect {
    /// Sequence number of this sample from its source (strictly increasing).
    pub seq: u64,
    /// The agent it is for, or `ALL_AGENTS`.
    pub agent: u32,
    /// The trial of the step it judges (oracle sources; 0 for live sources).
    pub trial: u32,
    /// The step it judges (oracle sources) or the frame number (live sources).
    pub step: u64,
    /// Source clock, nanoseconds (frame time for live sources).
    pub timestamp_ns: u64,
    /// Expression intensities in [0, 1], in `Expression` order.
    pub intensities: [f32; Expression::COUNT],
    /// 1 if a face was seen (always 1 for oracles).
    pub face: u8,
    /// A `SourceKind`.
    pub source: u8,
    pub _pad: [u8; 2],
}

impl Affect {
    /// The dominant expression: the largest intensity; ties, an empty frame and no face
    /// are neutral (SPEC §3).
    pub fn dominant(&self) -> Expression {
        if self.face == 0 {
            return Expression::Neutral;
        }
        dominant_of(&self.intensities)
    }

    /// Why this sample is malformed, if it is.
    pub fn validate(&self) -> Result<(), String> {
        for (e, v) in Expression::ALL.iter().zip(self.intensities) {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(format!("intensity of {} is {v}, not in [0, 1]", e.name()));
            }
        }
        if SourceKind::from_u8(self.source).is_none() {
            return Err(format!("unknown source kind {}", self.source));
        }
        if self.face > 1 {
            return Err(format!("face flag {} is not 0 or 1", self.face));
        }
        Ok(())
    }
}

/// The dominant of a set of intensities: the unique maximum, else neutral.
pub fn dominant_of(intensities: &[f32; Expression::COUNT]) -> Expression {
    let mut best = Expression::Neutral;
    let mut best_value = 0.0f32;
    let mut tie = true;
    for (e, &v) in Expression::ALL.iter().zip(intensities) {
        if v > best_value {
            best = *e;
            best_value = v;
            tie = false;
        } else if v == best_value && v > 0.0 {
            tie = true;
        }
    }
    if tie || best_value <= 0.0 {
        Expression::Neutral
    } else {
        best
    }
}

/// What a person watching the screen (or the oracle) sees of one step.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::View")]
pub struct View {
    /// Sequence number of the world's steps (strictly increasing over the session).
    pub seq: u64,
    pub agent: u32,
    pub trial: u32,
    /// Step within the trial, from 1.
    pub step: u32,
    /// The action taken (0..5).
    pub action: u8,
    /// 1 if the step ended the trial at food.
    pub food: u8,
    /// 1 if a critical period is on (set by the agent's schedule; informational).
    pub social_on: u8,
    pub _pad: u8,
    pub before: PoseMsg,
    pub after: PoseMsg,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dominant_is_the_largest_ties_and_empty_are_neutral() {
        assert_eq!(dominant_of(&Expression::Happy.one_hot()), Expression::Happy);
        assert_eq!(dominant_of(&Expression::Fear.one_hot()), Expression::Fear);
        assert_eq!(dominant_of(&[0.0; 7]), Expression::Neutral);
        let mut tie = [0.0; 7];
        tie[Expression::Happy as usize] = 0.4;
        tie[Expression::Fear as usize] = 0.4;
        assert_eq!(dominant_of(&tie), Expression::Neutral);
        tie[Expression::Sad as usize] = 0.5;
        assert_eq!(dominant_of(&tie), Expression::Sad);
    }

    #[test]
    fn no_face_is_neutral_and_bad_intensities_are_rejected() {
        let mut a = Affect {
            intensities: Expression::Happy.one_hot(),
            face: 0,
            ..Default::default()
        };
        assert_eq!(a.dominant(), Expression::Neutral);
        a.face = 1;
        assert_eq!(a.dominant(), Expression::Happy);
        assert!(a.validate().is_ok());
        a.intensities[2] = f32::NAN;
        assert!(a.validate().unwrap_err().contains("fear"));
        a.intensities[2] = -0.1;
        assert!(a.validate().is_err());
    }
}
