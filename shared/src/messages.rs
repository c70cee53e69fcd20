//! The fixed-size messages exchanged between the processes (docs/ipc.md "Messages and the
//! judged-step protocol"). Every payload is `#[repr(C)]`, plain data and `ZeroCopySend`, so it crosses
//! iceoryx2 shared memory without serialization. Receivers validate every field
//! (`validate()`): another process may be buggy or hostile.

use crate::geometry::{CellPos, Heading, Pose};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Values in a percept (3 features × 8 sample points).
pub const PERCEPT_LEN: usize = 24;

/// A percept: 24 values in [0, 1] (docs/model.md §3).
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
    /// Face images of the oracle's expressions, read by the classifier (`faces:DIR`).
    Faces = 7,
}

impl SourceKind {
    pub fn from_u8(v: u8) -> Option<SourceKind> {
        use SourceKind::*;
        [
            Oracle,
            NoisyOracle,
            Replay,
            Camera,
            Video,
            Images,
            Python,
            Faces,
        ]
        .into_iter()
        .find(|k| *k as u8 == v)
    }

    /// The sources that read frames through the embedded Python classifier at a
    /// person's pace: paced in a critical period, newest sample per step (docs/model.md §10
    /// "Live sources"). `faces` uses the classifier too but judges at full speed, like the
    /// oracle.
    pub fn is_live(self) -> bool {
        matches!(
            self,
            SourceKind::Camera | SourceKind::Video | SourceKind::Images | SourceKind::Python
        )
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
            SourceKind::Faces => "faces",
        }
    }
}

/// `Affect::agent` value addressing every agent.
pub const ALL_AGENTS: u32 = u32::MAX;

/// An affect sample (docs/model.md §10 "Affect sample").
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
    /// are neutral (docs/model.md §10).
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

impl PoseMsg {
    /// x, y and heading, little-endian, in 12 bytes (the files that keep views).
    fn to_le_bytes(self) -> [u8; 12] {
        let mut b = [0u8; 12];
        b[0..4].copy_from_slice(&self.x.to_le_bytes());
        b[4..8].copy_from_slice(&self.y.to_le_bytes());
        b[8] = self.heading;
        b
    }

    fn from_le_bytes(b: &[u8; 12]) -> PoseMsg {
        PoseMsg {
            x: f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            y: f32::from_le_bytes([b[4], b[5], b[6], b[7]]),
            heading: b[8],
            _pad: [0; 3],
        }
    }
}

/// Bytes of a [`View`] in the files that keep views (checkpoints, the affect journal).
pub const VIEW_FILE_BYTES: usize = 48;

impl View {
    /// The view's fields, little-endian: seq, agent, trial, step, action, food,
    /// social_on, a zero, then the poses before and after.
    pub fn to_le_bytes(&self) -> [u8; VIEW_FILE_BYTES] {
        let mut b = [0u8; VIEW_FILE_BYTES];
        b[0..8].copy_from_slice(&self.seq.to_le_bytes());
        b[8..12].copy_from_slice(&self.agent.to_le_bytes());
        b[12..16].copy_from_slice(&self.trial.to_le_bytes());
        b[16..20].copy_from_slice(&self.step.to_le_bytes());
        b[20] = self.action;
        b[21] = self.food;
        b[22] = self.social_on;
        b[24..36].copy_from_slice(&self.before.to_le_bytes());
        b[36..48].copy_from_slice(&self.after.to_le_bytes());
        b
    }

    /// The view [`View::to_le_bytes`] wrote.
    pub fn from_le_bytes(b: &[u8; VIEW_FILE_BYTES]) -> View {
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let pose_at = |i: usize| {
            let mut p = [0u8; 12];
            p.copy_from_slice(&b[i..i + 12]);
            PoseMsg::from_le_bytes(&p)
        };
        View {
            seq: u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
            agent: u32_at(8),
            trial: u32_at(12),
            step: u32_at(16),
            action: b[20],
            food: b[21],
            social_on: b[22],
            _pad: 0,
            before: pose_at(24),
            after: pose_at(36),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Messages of the process trio (docs/ipc.md "Messages and the judged-step protocol"). Service names and
// limits are in `ipc`. Every flag is a `u8` (0 or 1), never a `bool` or an enum: any bit
// pattern of these types is a valid value, so reading one another process wrote is never
// undefined behaviour, and `validate()` decides what is acceptable.
// ---------------------------------------------------------------------------------------

/// What an [`Act`] asks the world to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ActKind {
    /// Start a new trial at the start pose; the answer carries its percept (step 0).
    Reset = 0,
    /// Take `Act::action`.
    Step = 1,
    /// The agent is done: answer, then exit.
    Quit = 2,
}

impl ActKind {
    pub fn from_u8(v: u8) -> Option<ActKind> {
        [ActKind::Reset, ActKind::Step, ActKind::Quit]
            .into_iter()
            .find(|k| *k as u8 == v)
    }
}

/// Agent → world (request of the `step` request-response service).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::Act")]
pub struct Act {
    /// 1, 2, 3, … over the agent's session; the world accepts only the next one.
    pub seq: u64,
    /// Sender's CLOCK_MONOTONIC at send, ns (echoed in the answer; for latency).
    pub t_send_ns: u64,
    /// The agent index of the pair (must be the world's own).
    pub agent: u32,
    /// The run (informational for the world; copied into views).
    pub run: u32,
    /// The trial, from 1.
    pub trial: u32,
    /// The step this act makes (1, 2, …; 0 for a reset).
    pub step: u32,
    /// An [`ActKind`].
    pub kind: u8,
    /// The action index (0..5) for `Step`, else 0.
    pub action: u8,
    /// 1 if the agent's schedule has a critical period on (copied into `View::social_on`).
    pub social_on: u8,
    /// 1 if the agent asks for a judgement of the steps that cross a social cell's
    /// border (a social setting): only then does the world publish their views.
    pub wants_views: u8,
    /// The agent's service time for this act, ns: from its receiving the answer to its
    /// previous act to sending this one (0 for the first); the world's wait judges the
    /// agent by it (`affectrl_ipc::Waiter::note_peer_service`).
    pub service_ns: u32,
    /// Which copy of the run's affect source judges this step's view (copied into
    /// `ViewMsg::lineage`): [`LINEAGE_WHOLE`], [`LINEAGE_SHARED`] or a setting's
    /// `Setting::rest_lineage`.
    pub lineage: u8,
    pub _pad: [u8; 7],
}

/// A run played whole in one setting: its views are judged by the run's source.
pub const LINEAGE_WHOLE: u8 = 0;
/// The trials several settings share, played once: judged by the run's shared source.
pub const LINEAGE_SHARED: u8 = 1;

/// The largest lineage value (`Setting::rest_lineage` of the last setting).
pub const LINEAGE_MAX: u8 = 2 + 3;

/// `Transition::status` of a served act.
pub const STATUS_OK: u8 = 0;
/// `Transition::status` of an act the world rejected (nothing was changed).
pub const STATUS_REJECTED: u8 = 1;

/// World → agent (response of the `step` service): what one act did.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::Transition")]
pub struct Transition {
    /// The `Act::seq` answered.
    pub seq: u64,
    /// `Act::t_send_ns` echoed.
    pub t_send_ns: u64,
    /// `View::seq` of the view published for this step (0 if none was published).
    pub view_seq: u64,
    pub agent: u32,
    pub run: u32,
    pub trial: u32,
    /// Steps taken in this trial, this one included (0 after a reset).
    pub step: u32,
    /// The percept at the pose after the step (s').
    pub percept: Percept,
    /// The environment reward.
    pub reward: f32,
    /// The pose after the step.
    pub pose: PoseMsg,
    /// [`STATUS_OK`] or [`STATUS_REJECTED`].
    pub status: u8,
    /// 1 if the step ended inside a food cell (the trial is over).
    pub food: u8,
    /// 1 if the step cap was reached without food (the trial is over, censored).
    pub capped: u8,
    /// 1 if the step crossed the border of a social (`E`) cell: the only steps an affect
    /// source judges, and the steps for which the world published a view.
    pub crossing: u8,
    /// 1 if the step ended inside a social cell.
    pub in_social: u8,
    /// 1 if a move was attempted and carried out.
    pub moved: u8,
    pub _pad: [u8; 2],
    /// The world's service time for the batch this answer is in, ns: from its receiving
    /// the batch of acts to sending the answers; the agent's wait judges the world by it.
    pub service_ns: u32,
    pub _pad_end: [u8; 4],
}

/// World → affect process (`view` pub-sub service): a view the affect source is asked
/// to judge, with the run it belongs to.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::ViewMsg")]
pub struct ViewMsg {
    pub view: View,
    /// The run of the agent's schedule (sources seeded per run, e.g. the noisy tutor,
    /// start afresh when it changes).
    pub run: u32,
    /// 1 if the step crossed a social cell's border (always 1 for views the world
    /// publishes in this version).
    pub crossing: u8,
    /// `Act::lineage` of the step: which copy of the run's source judges it.
    pub lineage: u8,
    pub _pad: [u8; 2],
}

/// What an [`AffectMsg`] says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum AffectKind {
    /// The source judged the view: `affect` holds the sample (its dominant expression
    /// decides). In-process this is `observe()` returning `Some`.
    Judgement = 1,
    /// The source was shown the view and gave no judgement (a noisy tutor's miss, a live
    /// source with no new frame). In-process this is `observe()` returning `None`.
    Abstain = 2,
}

impl AffectKind {
    pub fn from_u8(v: u8) -> Option<AffectKind> {
        [AffectKind::Judgement, AffectKind::Abstain]
            .into_iter()
            .find(|k| *k as u8 == v)
    }
}

/// Affect process → agent (`affect` pub-sub service): the answer to one view.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::AffectMsg")]
pub struct AffectMsg {
    /// The sample (all zero for `Abstain`). Its own `trial`/`step` are those of the step
    /// it judges, which a delayed tutor may have seen earlier.
    pub affect: Affect,
    /// `View::seq` of the view answered.
    pub view_seq: u64,
    /// Affect process CLOCK_MONOTONIC at publish, ns (for latency).
    pub t_publish_ns: u64,
    /// The view answered: agent, run, trial, step.
    pub agent: u32,
    pub run: u32,
    pub trial: u32,
    pub step: u32,
    /// An [`AffectKind`].
    pub kind: u8,
    pub _pad: [u8; 7],
}

/// `TrialRecordMsg::kind` of a finished trial.
pub const RECORD_TRIAL: u8 = 0;
/// `TrialRecordMsg::kind` sent once after the agent's last trial.
pub const RECORD_DONE: u8 = 1;

/// Agent → launcher (`results` pub-sub service): one row of trials.csv, or "done".
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::TrialRecordMsg")]
pub struct TrialRecordMsg {
    /// 1, 2, 3, … per agent: a gap means a lost record.
    pub seq: u64,
    /// Wall time of the trial, seconds.
    pub wall_s: f64,
    /// Steps of all trials this agent finished so far (for throughput).
    pub total_steps: u64,
    pub agent: u32,
    pub run: u32,
    pub trial: u32,
    pub steps: u32,
    pub social_steps: u32,
    pub missing_affect: u32,
    /// [`RECORD_TRIAL`] or [`RECORD_DONE`].
    pub kind: u8,
    /// Index of the setting in `Setting::ALL` (none, a, b, c).
    pub setting: u8,
    /// 1 if the trial hit the step cap.
    pub censored: u8,
    pub _pad: [u8; 5],
}

/// What a [`Control`] message asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ControlKind {
    /// Every affect process of the session ends (the launcher at the end of a session).
    Stop = 1,
    /// Every affect process started before the sender ends: a replacement has taken over.
    RetireAffect = 2,
}

impl ControlKind {
    pub fn from_u8(v: u8) -> Option<ControlKind> {
        [ControlKind::Stop, ControlKind::RetireAffect]
            .into_iter()
            .find(|k| *k as u8 == v)
    }
}

/// Launcher / affect process → affect processes (`control` pub-sub service).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::Control")]
pub struct Control {
    pub seq: u64,
    /// When the sender started (CLOCK_MONOTONIC ns): of two affect processes the one
    /// started later is the replacement, whatever order they connected in.
    pub generation: u64,
    /// The sender's process id.
    pub sender_pid: u32,
    /// A [`ControlKind`].
    pub kind: u8,
    pub _pad: [u8; 3],
}

fn flag(v: u8, name: &str) -> Result<(), String> {
    if v > 1 {
        Err(format!("{name} flag is {v}, not 0 or 1"))
    } else {
        Ok(())
    }
}

fn pose_ok(p: &PoseMsg, name: &str) -> Result<(), String> {
    if !(p.x.is_finite() && p.y.is_finite()) {
        return Err(format!("{name} position ({}, {}) is not finite", p.x, p.y));
    }
    if Heading::new(p.heading).is_none() {
        return Err(format!("{name} heading {} is not in 0..=15", p.heading));
    }
    Ok(())
}

impl Act {
    /// Field checks that need no context (the world also checks seq, agent and trial).
    pub fn validate(&self) -> Result<ActKind, String> {
        let kind =
            ActKind::from_u8(self.kind).ok_or_else(|| format!("unknown act kind {}", self.kind))?;
        if kind == ActKind::Step && usize::from(self.action) >= crate::ACTIONS {
            return Err(format!(
                "action {} is out of range 0..{}",
                self.action,
                crate::ACTIONS
            ));
        }
        flag(self.social_on, "social_on")?;
        flag(self.wants_views, "wants_views")?;
        if self.lineage > LINEAGE_MAX {
            return Err(format!("lineage {} is above {LINEAGE_MAX}", self.lineage));
        }
        if kind != ActKind::Quit && self.trial == 0 {
            return Err("trial 0 (trials count from 1)".into());
        }
        Ok(kind)
    }
}

impl Transition {
    /// Field checks that need no context (the agent also matches seq, trial and step).
    /// Every step's transition is checked: the common case is one pass without branches
    /// (a comparison fails for NaN, so a value in [0, 1] is also finite); only a bad
    /// message takes the slow path that names what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        let percept_ok = self
            .percept
            .iter()
            .fold(true, |ok, v| ok & (0.0..=1.0).contains(v));
        let flags = self.food | self.capped | self.crossing | self.in_social | self.moved;
        if percept_ok
            & self.reward.is_finite()
            & self.pose.x.is_finite()
            & self.pose.y.is_finite()
            & (Heading::new(self.pose.heading).is_some())
            & (self.status <= STATUS_REJECTED)
            & (flags <= 1)
            & !(self.food == 1 && self.capped == 1)
        {
            return Ok(());
        }
        self.explain()
    }

    /// What [`Transition::validate`] refused, in one line.
    fn explain(&self) -> Result<(), String> {
        if let Some(i) = self
            .percept
            .iter()
            .position(|v| !(v.is_finite() && (0.0..=1.0).contains(v)))
        {
            return Err(format!(
                "percept value {i} is {}, not a number in [0, 1]",
                self.percept[i]
            ));
        }
        if !self.reward.is_finite() {
            return Err(format!("reward {} is not finite", self.reward));
        }
        pose_ok(&self.pose, "pose")?;
        if self.status > STATUS_REJECTED {
            return Err(format!("unknown status {}", self.status));
        }
        for (v, name) in [
            (self.food, "food"),
            (self.capped, "capped"),
            (self.crossing, "crossing"),
            (self.in_social, "in_social"),
            (self.moved, "moved"),
        ] {
            flag(v, name)?;
        }
        if self.food == 1 && self.capped == 1 {
            return Err("food and capped both set".into());
        }
        Ok(())
    }
}

impl ViewMsg {
    pub fn validate(&self) -> Result<(), String> {
        let v = &self.view;
        pose_ok(&v.before, "before")?;
        pose_ok(&v.after, "after")?;
        if usize::from(v.action) >= crate::ACTIONS {
            return Err(format!("action {} is out of range", v.action));
        }
        flag(v.food, "food")?;
        flag(v.social_on, "social_on")?;
        flag(self.crossing, "crossing")?;
        if self.lineage > LINEAGE_MAX {
            return Err(format!("lineage {} is above {LINEAGE_MAX}", self.lineage));
        }
        if v.trial == 0 || v.step == 0 {
            return Err(format!(
                "trial {} step {}: both count from 1",
                v.trial, v.step
            ));
        }
        Ok(())
    }
}

impl AffectMsg {
    pub fn validate(&self) -> Result<AffectKind, String> {
        let kind = AffectKind::from_u8(self.kind)
            .ok_or_else(|| format!("unknown affect kind {}", self.kind))?;
        if kind == AffectKind::Judgement {
            self.affect.validate()?;
        }
        Ok(kind)
    }
}

impl TrialRecordMsg {
    /// Field checks that need no context (the launcher also checks agent, run and seq).
    pub fn validate(&self, trials: u32, max_steps: u32) -> Result<(), String> {
        if self.kind > RECORD_DONE {
            return Err(format!("unknown record kind {}", self.kind));
        }
        if self.kind == RECORD_DONE {
            return Ok(());
        }
        if usize::from(self.setting) >= 4 {
            return Err(format!("setting index {} is not 0..=3", self.setting));
        }
        if !(1..=trials).contains(&self.trial) {
            return Err(format!("trial {} is not in 1..={trials}", self.trial));
        }
        if !(1..=max_steps).contains(&self.steps) {
            return Err(format!("steps {} is not in 1..={max_steps}", self.steps));
        }
        flag(self.censored, "censored")?;
        if self.censored == 1 && self.steps != max_steps {
            return Err(format!(
                "censored with {} steps, not the cap {max_steps}",
                self.steps
            ));
        }
        if self.social_steps > self.steps || self.missing_affect > self.steps {
            return Err(format!(
                "social_steps {} / missing_affect {} exceed steps {}",
                self.social_steps, self.missing_affect, self.steps
            ));
        }
        if !(self.wall_s.is_finite() && self.wall_s >= 0.0) {
            return Err(format!(
                "wall_s {} is not a finite number >= 0",
                self.wall_s
            ));
        }
        Ok(())
    }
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

    #[test]
    fn trio_messages_have_fixed_layouts_without_implicit_padding() {
        use std::mem::size_of;
        assert_eq!(size_of::<Act>(), 48);
        assert_eq!(size_of::<Transition>(), 168);
        assert_eq!(size_of::<View>(), 48);
        assert_eq!(size_of::<ViewMsg>(), 56);
        assert_eq!(size_of::<Affect>(), 64);
        assert_eq!(size_of::<AffectMsg>(), 104);
        assert_eq!(size_of::<TrialRecordMsg>(), 56);
        assert_eq!(size_of::<Control>(), 24);
        // SAFETY: type_name only reads the derive's constant.
        let name = unsafe { <Transition as ZeroCopySend>::type_name() };
        assert_eq!(name, "affectrl::Transition");
    }

    #[test]
    fn trio_messages_reject_bad_fields() {
        let act = Act {
            seq: 1,
            trial: 1,
            step: 1,
            kind: ActKind::Step as u8,
            ..Default::default()
        };
        assert_eq!(act.validate(), Ok(ActKind::Step));
        assert!(Act { action: 5, ..act }
            .validate()
            .unwrap_err()
            .contains("action 5"));
        assert!(Act { kind: 3, ..act }.validate().is_err());
        assert!(Act { trial: 0, ..act }.validate().is_err());

        let t = Transition::default();
        assert!(t.validate().is_ok());
        let mut bad = t;
        bad.percept[3] = f32::NAN;
        assert!(bad.validate().unwrap_err().contains("percept value 3"));
        bad = t;
        bad.percept[0] = 1.5;
        assert!(bad.validate().is_err());
        assert!(Transition {
            reward: f32::INFINITY,
            ..t
        }
        .validate()
        .is_err());
        assert!(Transition { food: 2, ..t }.validate().is_err());
        assert!(Transition {
            food: 1,
            capped: 1,
            ..t
        }
        .validate()
        .is_err());
        let mut p = t;
        p.pose.heading = 16;
        assert!(p.validate().unwrap_err().contains("heading"));

        // Every single bad field is refused, and named, whatever its place.
        let mut cases: Vec<(Transition, &str)> = Vec::new();
        for i in 0..t.percept.len() {
            for v in [f32::NAN, -0.01, 1.01, f32::INFINITY, f32::NEG_INFINITY] {
                let mut b = t;
                b.percept[i] = v;
                cases.push((b, "percept value"));
            }
        }
        for v in [f32::NAN, f32::NEG_INFINITY] {
            cases.push((Transition { reward: v, ..t }, "reward"));
            let mut b = t;
            b.pose.x = v;
            cases.push((b, "position"));
            b = t;
            b.pose.y = v;
            cases.push((b, "position"));
        }
        cases.push((Transition { status: 200, ..t }, "status"));
        cases.push((Transition { capped: 2, ..t }, "capped"));
        cases.push((Transition { crossing: 3, ..t }, "crossing"));
        cases.push((
            Transition {
                in_social: 255,
                ..t
            },
            "in_social",
        ));
        cases.push((Transition { moved: 2, ..t }, "moved"));
        for (b, what) in cases {
            let e = b.validate().expect_err(what);
            assert!(e.contains(what), "{e} should name {what}");
        }
        let edge = Transition {
            percept: [1.0; PERCEPT_LEN],
            food: 1,
            ..t
        };
        assert!(edge.validate().is_ok());

        let v = ViewMsg {
            view: View {
                trial: 1,
                step: 1,
                ..Default::default()
            },
            crossing: 1,
            ..Default::default()
        };
        assert!(v.validate().is_ok());
        let mut w = v;
        w.view.after.x = f32::NAN;
        assert!(w.validate().is_err());
        w = v;
        w.view.action = 7;
        assert!(w.validate().is_err());

        let mut a = AffectMsg {
            kind: AffectKind::Judgement as u8,
            affect: Affect {
                face: 1,
                intensities: Expression::Happy.one_hot(),
                ..Default::default()
            },
            ..Default::default()
        };
        assert_eq!(a.validate(), Ok(AffectKind::Judgement));
        a.affect.intensities[0] = -1.0;
        assert!(a.validate().is_err());
        a.kind = AffectKind::Abstain as u8;
        assert_eq!(a.validate(), Ok(AffectKind::Abstain));
        a.kind = 0;
        assert!(a.validate().is_err());

        let r = TrialRecordMsg {
            seq: 1,
            trial: 3,
            steps: 100,
            ..Default::default()
        };
        assert!(r.validate(10, 100).is_ok());
        assert!(TrialRecordMsg { trial: 11, ..r }.validate(10, 100).is_err());
        assert!(TrialRecordMsg { steps: 101, ..r }
            .validate(10, 100)
            .is_err());
        assert!(TrialRecordMsg {
            censored: 1,
            steps: 99,
            ..r
        }
        .validate(10, 100)
        .is_err());
        assert!(TrialRecordMsg {
            social_steps: 101,
            ..r
        }
        .validate(10, 100)
        .is_err());
        assert!(TrialRecordMsg {
            wall_s: f64::NAN,
            ..r
        }
        .validate(10, 100)
        .is_err());
        assert!(TrialRecordMsg { setting: 4, ..r }
            .validate(10, 100)
            .is_err());
    }
}
