//! The gateway's side of the session, on a thread of its own (iceoryx2 ports stay on
//! the thread that made them): join the session the study named once its `ready` file
//! exists, follow agent 0's every step (`watch`), its judged steps and their answers
//! (`view`, `affect`), the camera preview (`preview`) and the trial records
//! (`results`), and publish the `hold` and how often a camera preview is wanted
//! (`affect/preview-pace`). Everything is polled every 2 ms without
//! blocking; what the pages need goes out as a JSON snapshot at most every
//! [`SNAPSHOT_EVERY`] (and at once for a new pose during paced steps), previews as
//! binary frames; while the robot explores, snapshots to the participant's page go at
//! most every [`EXPLORING_EVERY`], and a snapshot with a preview to the experimenter's
//! about every [`EXPERIMENTER_EXPLORING_EVERY`].
//!
//! The session's agents wait (the study starts them with `--hold-for-clients 1`) until
//! a client subscribes to the results: the gateway does that only when the
//! participant is ready (calibrated, not on a break), which starts the run.

use crate::flow::Phase;
use crate::protocol::{emit, Event, SessionCmd};
use crate::{AppState, Audience};
use affectrl_ipc::{self as ipc, IoxNode, IpcError, PubSub, Publisher, Session, Subscriber};
use affectrl_shared::config::{Config, ConfigError};
use affectrl_shared::messages::{
    AffectKind, AffectMsg, Control, ControlKind, Expression, TrialRecordMsg, ViewMsg, RECORD_DONE,
};
use affectrl_shared::study_messages::{HoldKind, HoldMsg, PreviewMsg, PreviewPaceMsg};
use affectrl_shared::CellPos;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{ReceiveError, SendError};
use iceoryx2::prelude::{IceoryxSend, ServiceName, ZeroCopySend};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use serde_json::json;
use std::collections::VecDeque;
use std::fmt::Debug;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Least time between two snapshots to the pages (fast steps are thinned to this; a
/// paced step goes at once). Each snapshot costs the browser a repaint of both pages,
/// which on the study's own machine competes with the session for the CPU: ten a
/// second keep the pages live while the robot explores at thousands of steps a second.
pub const SNAPSHOT_EVERY: Duration = Duration::from_millis(100);
/// Least time between two snapshots to the participant's page while the robot
/// explores (steps fast and unpaced): the page then says "the robot is exploring" and
/// the robot jumps to its newest pose, and nothing the camera reads counts, so one a
/// second (the clock of time used and left ticks in seconds) keeps it live. Four a
/// second made a headless Chromium on a 2-core machine take 0.05-0.06 CPU s a second
/// from the session's pair against 0.03 with one: with pages the session kept 0.91-0.92
/// of its steps/s with four, 0.93-0.99 with one (docs/study.md). Calibration, paced
/// social steps and holds keep [`SNAPSHOT_EVERY`] and every preview frame, for both
/// pages.
pub const EXPLORING_EVERY: Duration = Duration::from_millis(1000);
/// Time between two snapshots, and between two camera previews, to the experimenter's
/// page while the robot explores (a preview may come up to `PREVIEW_EARLY` sooner).
/// The preview and the snapshot go out in the same pass, so the page repaints for both
/// at once; without camera frames the snapshot goes alone after this and
/// [`EXPLORING_EVERY`]. Rendering each costs a browser on the session's own machine far
/// more than the gateway spends, and while the robot explores nothing the camera reads
/// counts: once a second keeps the experimenter's step count, times and preview live.
pub const EXPERIMENTER_EXPLORING_EVERY: Duration = Duration::from_millis(1000);
/// The least time between two camera previews the affect process draws and encodes
/// while the robot explores (`affect/preview-pace`): the experimenter's page is then
/// sent one a second ([`EXPERIMENTER_EXPLORING_EVERY`]) and the participant's none, and
/// encoding every camera frame took the affect process CPU the session's pair could
/// use. Otherwise (calibration, paced social steps, holds, before the run) every frame.
pub const PREVIEW_EXPLORING_EVERY: Duration = EXPERIMENTER_EXPLORING_EVERY;
/// How much sooner than [`EXPERIMENTER_EXPLORING_EVERY`] after the last one a preview
/// still goes to the experimenter's page while the robot explores: the affect process
/// paces its previews by the frames' times, so one paced a second after the last may
/// arrive a little sooner than a second after the gateway forwarded that one (and
/// waiting for the next would leave two seconds between them).
const PREVIEW_EARLY: Duration = Duration::from_millis(100);
const POLL: Duration = Duration::from_millis(2);
/// Judged steps the pages list.
const JUDGED_SHOWN: usize = 12;

struct Ports {
    watch: Subscriber<ViewMsg>,
    view: Subscriber<ViewMsg>,
    affect: Subscriber<AffectMsg>,
    preview: Subscriber<PreviewMsg>,
    control: Subscriber<Control>,
    results: Option<Subscriber<TrialRecordMsg>>,
    hold: Publisher<HoldMsg>,
    preview_pace: Publisher<PreviewPaceMsg>,
}

/// The session's services the gateway holds open while it is joined.
type Services = (
    PubSub<ViewMsg>,
    PubSub<ViewMsg>,
    PubSub<AffectMsg>,
    PubSub<PreviewMsg>,
    PubSub<Control>,
    PubSub<HoldMsg>,
    PubSub<PreviewPaceMsg>,
);

/// One joined session. Field order is drop order: ports before services before node.
struct Joined {
    cmd: SessionCmd,
    ports: Ports,
    results_service: PubSub<TrialRecordMsg>,
    _services: Services,
    session: Session,
    _node: IoxNode,
}

/// A step of agent 0 as the gateway saw it: (seq, trial, step, x, y, heading,
/// social_on, arrival).
type StepSeen = (u64, u32, u32, f32, f32, u8, u8, Instant);

/// What the pages are shown of the session.
#[derive(Default)]
struct Live {
    setting: String,
    run: u32,
    index: u32,
    trials: u32,
    period: Option<(u32, u32)>,
    social: Vec<(i32, i32)>,
    cell_size: f32,
    /// Newest step: (seq, trial, step, x, y, heading, social_on), and when it arrived.
    step: Option<StepSeen>,
    judged: VecDeque<serde_json::Value>,
    judged_count: u64,
    last_trial: Option<(u32, u32, bool)>,
    /// Newest preview reading and when the last face was seen.
    reading: Option<(u8, [f32; 7], [u16; 4], u64)>,
    last_face: Option<Instant>,
    frames: u64,
    no_face_frames: u64,
    hold: HoldKind,
    hold_seq: u64,
    ended: bool,
    /// Arrival times of steps by seq, for the draw-time reports.
    arrivals: VecDeque<(u64, u64)>,
    /// Steps of each trial before the critical period (the study's plan).
    pre_trial_steps: Vec<u32>,
    /// When the run started (the gateway subscribed to the results), the time since
    /// then the agents were held, and the last poll (to add to it).
    started: Option<Instant>,
    held: Duration,
    last_poll: Option<Instant>,
    /// The first step seen before the critical period: when, the time held by then,
    /// and the steps played by then (the start-up before it is not the pace).
    pace_from: Option<(Instant, Duration, u64)>,
    /// Seconds a step took before the critical period: measured in this run, or carried
    /// over from the sitting's previous run until this one stepped.
    pace_s: Option<f64>,
    /// `pace_s` was measured from the steps seen in this run (else it is carried over,
    /// or from the trial records: a run whose steps before the period all came within
    /// a poll or two has no measure of its own).
    pace_measured: bool,
    /// Wall seconds and steps of this run's trials before the period, from their records.
    pre_record: (f64, u64),
    /// When the last preview went to the experimenter's page.
    preview_sent: Option<Instant>,
    /// A preview went to the experimenter's page while the robot explores: the next
    /// snapshot goes to it too, at once.
    experimenter_due: bool,
    /// The preview pace last published (`affect/preview-pace`), and its seq.
    preview_pace: Option<Duration>,
    preview_pace_seq: u64,
    /// When the pace's publisher last looked for new subscribers.
    pace_connected: Option<Instant>,
    /// Publishing the pace failed in this session (told once).
    pace_failed: bool,
}

/// How far the feedback is while the robot explores before the critical period: the
/// trial it counts from, the steps still to play before it, and their expected time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedbackAhead {
    pub trial: u32,
    pub steps: u64,
    /// `steps` times the measured seconds a step (none before any pace is known).
    pub seconds: Option<f64>,
}

/// Steps played and still to play before the critical period at step `step` of trial
/// `trial` (both from 1; step 0: the trial has not stepped yet), from the steps of each
/// trial before it; none once the period started.
pub fn steps_before_period(pre: &[u32], trial: u32, step: u32) -> Option<(u64, u64)> {
    let t = trial.max(1) as usize;
    if t > pre.len() {
        return None;
    }
    let played: u64 = pre[..t - 1].iter().map(|&s| u64::from(s)).sum::<u64>() + u64::from(step);
    let total: u64 = pre.iter().map(|&s| u64::from(s)).sum();
    Some((played, total.saturating_sub(played)))
}

impl Live {
    /// Whether the robot explores: a step arrived within the last [`SNAPSHOT_EVERY`],
    /// it is not a paced social step, and nothing holds the agents.
    fn exploring(&self, now: Instant) -> bool {
        self.hold == HoldKind::Release
            && self.step.is_some_and(|s| {
                now.duration_since(s.7) < SNAPSHOT_EVERY && !(s.6 == 1 && in_social(self, s.3, s.4))
            })
    }

    /// The newest step's (trial, step), or trial 1 step 0 before the first.
    fn position(&self) -> (u32, u32) {
        self.step.map_or((1, 0), |s| (s.1, s.2))
    }

    /// Measure the pace from the steps played before the period since the first one
    /// seen, over the time since then (holds excluded).
    fn measure_pace(&mut self, now: Instant) {
        let (trial, step) = self.position();
        let Some((played, _)) = steps_before_period(&self.pre_trial_steps, trial, step) else {
            return;
        };
        if self.started.is_none() || played == 0 {
            return;
        }
        let Some((t0, held0, played0)) = self.pace_from else {
            self.pace_from = Some((now, self.held, played));
            return;
        };
        let stepping = now
            .duration_since(t0)
            .saturating_sub(self.held.saturating_sub(held0));
        if played > played0 && !stepping.is_zero() {
            self.pace_s = Some(stepping.as_secs_f64() / (played - played0) as f64);
            self.pace_measured = true;
        }
    }

    /// A trial record of agent 0: one before the period gives the pace (its wall time
    /// over its steps, holds included) while the steps seen gave none.
    fn note_record(&mut self, trial: u32, steps: u32, wall_s: f64) {
        let before_period = self.period.is_some_and(|(first, _)| trial < first);
        if !before_period
            || steps == 0
            || !wall_s.is_finite()
            || wall_s <= 0.0
            || self.pace_measured
        {
            return;
        }
        self.pre_record.0 += wall_s;
        self.pre_record.1 += u64::from(steps);
        self.pace_s = Some(self.pre_record.0 / self.pre_record.1 as f64);
    }

    fn feedback_ahead(&self) -> Option<FeedbackAhead> {
        let (trial, step) = self.position();
        let (_, steps) = steps_before_period(&self.pre_trial_steps, trial, step)?;
        Some(FeedbackAhead {
            trial: self.period?.0,
            steps,
            seconds: self.pace_s.map(|p| p * steps as f64),
        })
    }
}

/// Why joining or following a session failed: the text of the gateway's line.
#[derive(Debug, thiserror::Error)]
pub enum ReaderError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The session's config has no map the pages can draw.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The service (named) is not there yet.
    #[error("{0} does not exist yet")]
    NotYet(String),
    #[error("opening {name}: {source:?}")]
    Open {
        name: String,
        source: PublishSubscribeOpenError,
    },
    /// Subscribing to `what` ("watch", "the results") failed.
    #[error("subscribing to {what}: {source:?}")]
    Subscribe {
        what: &'static str,
        source: SubscriberCreateError,
    },
    #[error("publishing the hold: {0:?}")]
    HoldPort(#[source] PublisherCreateError),
    #[error("publishing the hold: {0:?}")]
    Hold(#[source] SendError),
    #[error("creating the preview pace's publisher: {0:?}")]
    PacePort(#[source] PublisherCreateError),
    #[error("publishing the preview pace: {0:?}")]
    Pace(#[source] SendError),
    #[error("handing the preview pace to a new subscriber: {0:?}")]
    PaceConnections(#[source] iceoryx2::port::update_connections::ConnectionFailure),
    /// Receiving `what` ("a step", "control") failed.
    #[error("receiving {what}: {source:?}")]
    Receive {
        what: &'static str,
        source: ReceiveError,
    },
}

fn open<T: Debug + ZeroCopySend + IceoryxSend + 'static>(
    node: &IoxNode,
    name: ipc::Result<ServiceName>,
) -> Result<PubSub<T>, ReaderError> {
    let name = name?;
    match node.service_builder(&name).publish_subscribe::<T>().open() {
        Ok(s) => Ok(s),
        Err(PublishSubscribeOpenError::DoesNotExist) => {
            Err(ReaderError::NotYet(name.as_str().to_string()))
        }
        Err(source) => Err(ReaderError::Open {
            name: name.as_str().to_string(),
            source,
        }),
    }
}

/// `map_err` for subscribing to `what`.
fn subscribing(what: &'static str) -> impl FnOnce(SubscriberCreateError) -> ReaderError {
    move |source| ReaderError::Subscribe { what, source }
}

fn join(cmd: &SessionCmd) -> Result<Joined, ReaderError> {
    let session = Session::new(&cmd.id)?;
    let node = session.node("gateway")?;
    let watch_s = open::<ViewMsg>(&node, session.watch_name(0))?;
    let view_s = open::<ViewMsg>(&node, session.view_name(0))?;
    let affect_s = open::<AffectMsg>(&node, session.affect_name(0))?;
    let control_s = open::<Control>(&node, session.control_name())?;
    let results_s = open::<TrialRecordMsg>(&node, session.results_name())?;
    let preview_s = ipc::preview_service(&node, &session)?;
    let hold_s = ipc::hold_service(&node, &session)?;
    let pace_s = ipc::preview_pace_service(&node, &session)?;
    let ports = Ports {
        watch: watch_s
            .subscriber_builder()
            .buffer_size(64)
            .create()
            .map_err(subscribing("watch"))?,
        view: view_s
            .subscriber_builder()
            .buffer_size(16)
            .create()
            .map_err(subscribing("view"))?,
        affect: affect_s
            .subscriber_builder()
            .buffer_size(16)
            .create()
            .map_err(subscribing("affect"))?,
        preview: preview_s
            .subscriber_builder()
            .create()
            .map_err(subscribing("preview"))?,
        control: control_s
            .subscriber_builder()
            .create()
            .map_err(subscribing("control"))?,
        results: None,
        hold: hold_s
            .publisher_builder()
            .create()
            .map_err(ReaderError::HoldPort)?,
        preview_pace: pace_s
            .publisher_builder()
            .create()
            .map_err(ReaderError::PacePort)?,
    };
    Ok(Joined {
        cmd: cmd.clone(),
        ports,
        results_service: results_s,
        _services: (
            watch_s, view_s, affect_s, preview_s, control_s, hold_s, pace_s,
        ),
        session,
        _node: node,
    })
}

fn world_json(config: &Config, cmd: &SessionCmd) -> Result<(String, Live), ReaderError> {
    let map = config.map()?;
    let setting = config.experiment.setting;
    let period = config.period(setting).map(|p| (p.first, p.last));
    let social: Vec<(i32, i32)> = map.social_cells().iter().map(|c| (c.col, c.row)).collect();
    let rows: Vec<String> = map.to_text().lines().map(str::to_string).collect();
    let world = json!({
        "type": "world",
        "rows": rows,
        "cell_size": config.world.cell_size,
        "body_radius": config.world.body_radius,
        "setting": cmd.setting,
        "run": cmd.run,
        "index": cmd.index,
        "trials": config.experiment.trials,
        "period": period,
        "social": social,
    });
    let live = Live {
        setting: cmd.setting.clone(),
        run: cmd.run,
        index: cmd.index,
        trials: config.experiment.trials,
        period,
        social,
        cell_size: config.world.cell_size,
        pre_trial_steps: if period.is_some() {
            cmd.pre_trial_steps.clone()
        } else {
            Vec::new()
        },
        ..Default::default()
    };
    Ok((world.to_string(), live))
}

/// Run until the gateway quits.
pub fn run(state: Arc<AppState>) {
    let mut joined: Option<Joined> = None;
    let mut live = Live::default();
    let mut last_snapshot = Instant::now() - SNAPSHOT_EVERY;
    let mut last_experimenter_snapshot = last_snapshot;
    let mut last_error: Option<(String, Instant)> = None;
    let mut last_check = Instant::now();
    let mut sent_seq = 0u64;
    let mut left: Option<String> = None;
    while !state.quit.load(Ordering::Relaxed) {
        let now = Instant::now();
        let wanted = state
            .session
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        // A new session named by the study: leave the old one, join the new when ready.
        if joined.as_ref().map(|j| &j.cmd) != wanted.as_ref() {
            if joined.take().is_some() {
                live = Live {
                    pace_s: live.pace_s,
                    ..Live::default()
                };
            }
            if let Some(cmd) = wanted
                .as_ref()
                .filter(|c| left.as_deref() != Some(c.id.as_str()))
            {
                let session = Session::new(&cmd.id);
                let ready = session.as_ref().is_ok_and(|s| s.ready_file().exists());
                if ready {
                    match join(cmd).and_then(|j| {
                        let config = ipc::load_config(&j.session, None)?;
                        let (world, l) = world_json(&config, cmd)?;
                        Ok((j, world, l))
                    }) {
                        Ok((j, world, l)) => {
                            *state.world.lock().unwrap_or_else(|p| p.into_inner()) =
                                Some(world.clone());
                            state.broadcast(world);
                            live = Live {
                                pace_s: live.pace_s,
                                ..l
                            };
                            if cmd.break_before {
                                let length = Duration::from_secs_f64(state.plan.break_s);
                                state
                                    .flow
                                    .lock()
                                    .unwrap_or_else(|p| p.into_inner())
                                    .start_break(length, now);
                            }
                            joined = Some(j);
                        }
                        Err(e) => {
                            let e = e.to_string();
                            if last_error.as_ref().is_none_or(|(m, t)| {
                                *m != e && now.duration_since(*t) > Duration::from_secs(5)
                            }) {
                                last_error = Some((e, now));
                            }
                        }
                    }
                }
            }
        }
        if let Some(j) = joined.as_mut() {
            if let Err(e) = poll(j, &mut live, &state, now) {
                ipc::say!("affectrl-gateway: session {}: {e}; leaving it", j.cmd.id);
                live.ended = true;
            }
            let gone = live.ended
                || (now.duration_since(last_check) > Duration::from_millis(500) && {
                    last_check = now;
                    !j.session.info_file().exists()
                });
            if gone {
                // Never join an ended session again (its files stay until its launcher
                // removes them, after its clients left).
                left = Some(j.cmd.id.clone());
                joined = None;
            }
        }
        // Snapshots: thinned, but every new paced step (a social step during the
        // period, slowed to `social_step_s`) goes at once.
        let paced = live
            .step
            .is_some_and(|s| s.0 != sent_seq && s.6 == 1 && in_social(&live, s.3, s.4));
        let exploring = live.exploring(now);
        if let Some(j) = joined.as_mut() {
            // The pace only saves the affect process work: a failure to publish it is
            // told once a session and the session goes on (the affect process then
            // keeps the pace it has, every frame by default).
            if let Err(e) = publish_preview_pace(j, &mut live, exploring, now) {
                if !live.pace_failed {
                    live.pace_failed = true;
                    ipc::say!(
                        "affectrl-gateway: session {}: {e}; previews go on unpaced (later failures not shown)",
                        j.cmd.id
                    );
                }
            }
        }
        let every = if exploring {
            EXPLORING_EVERY
        } else {
            SNAPSHOT_EVERY
        };
        // While exploring, the experimenter's page gets the snapshot of the pass that
        // sent it a preview (or, without frames, one after a while); else every one.
        let experimenter = !exploring
            || live.experimenter_due
            || now.duration_since(last_experimenter_snapshot)
                >= EXPERIMENTER_EXPLORING_EVERY + EXPLORING_EVERY;
        if now.duration_since(last_snapshot) >= every
            || paced
            || (exploring && live.experimenter_due)
        {
            last_snapshot = now;
            if let Some(s) = live.step {
                sent_seq = s.0;
            }
            let snap = snapshot(&live, &state, now, joined.is_some());
            *state.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = snap.clone();
            if experimenter {
                last_experimenter_snapshot = now;
                live.experimenter_due = false;
                state.broadcast(snap);
            } else {
                state.send_text(snap, Audience::Participants);
            }
        }
        std::thread::sleep(POLL);
    }
}

fn in_social(live: &Live, x: f32, y: f32) -> bool {
    let c = CellPos::containing(x, y, live.cell_size.max(1e-3));
    live.social.contains(&(c.col, c.row))
}

fn poll(
    j: &mut Joined,
    live: &mut Live,
    state: &AppState,
    now: Instant,
) -> Result<(), ReaderError> {
    let e = |what: &'static str| move |source: ReceiveError| ReaderError::Receive { what, source };
    while let Some(s) = j.ports.control.receive().map_err(e("control"))? {
        if ControlKind::from_u8(s.kind) == Some(ControlKind::Stop) {
            live.ended = true;
        }
    }
    while let Some(s) = j.ports.watch.receive().map_err(e("a step"))? {
        let m: ViewMsg = *s;
        drop(s);
        if m.validate().is_err() || m.view.agent != 0 {
            continue;
        }
        let v = m.view;
        live.step = Some((
            v.seq,
            v.trial,
            v.step,
            v.after.x,
            v.after.y,
            v.after.heading,
            v.social_on,
            now,
        ));
        live.arrivals.push_back((v.seq, ipc::monotonic_ns()));
        if live.arrivals.len() > 512 {
            live.arrivals.pop_front();
        }
    }
    while let Some(s) = j.ports.view.receive().map_err(e("a judged step"))? {
        drop(s);
    }
    while let Some(s) = j.ports.affect.receive().map_err(e("affect"))? {
        let m: AffectMsg = *s;
        drop(s);
        let Ok(kind) = m.validate() else { continue };
        live.judged_count += 1;
        let read = match kind {
            AffectKind::Judgement => m.affect.dominant().name(),
            AffectKind::Abstain => "not judged",
        };
        live.judged
            .push_front(json!({"trial": m.trial, "step": m.step, "read": read,
            "value": m.affect.intensities[m.affect.dominant() as usize]}));
        live.judged.truncate(JUDGED_SHOWN);
    }
    let mut newest_preview = None;
    let mut newest_self_view = None;
    while let Some(s) = j.ports.preview.receive().map_err(e("a preview"))? {
        let m: &PreviewMsg = &s;
        let Ok(jpeg) = m.validate() else { continue };
        live.frames += 1;
        if m.affect.face == 0 {
            live.no_face_frames += 1;
        } else {
            live.last_face = Some(now);
        }
        live.reading = Some((m.affect.face, m.affect.intensities, m.face_box, m.frame));
        let calibrating = {
            let mut flow = state.flow.lock().unwrap_or_else(|p| p.into_inner());
            let calibrating = matches!(flow.phase, Phase::CalibrateSmile | Phase::CalibrateFear);
            // A reading counts only while the participant's page asks for it.
            if state.participants.load(Ordering::Relaxed) > 0 {
                flow.reading(&m.affect, now);
            }
            calibrating
        };
        // Binary frame: 8 bytes frame number, 8 bytes frame_ns, then the JPEG.
        let mut bytes = Vec::with_capacity(16 + jpeg.len());
        bytes.extend_from_slice(&m.frame.to_le_bytes());
        bytes.extend_from_slice(&m.frame_ns.to_le_bytes());
        bytes.extend_from_slice(jpeg);
        let bytes: Arc<[u8]> = Arc::from(bytes);
        if calibrating {
            newest_self_view = Some(bytes.clone());
        }
        newest_preview = Some(bytes);
    }
    if let Some(bytes) = newest_preview {
        let exploring = live.exploring(now);
        let due = !exploring
            || live.preview_sent.is_none_or(|t| {
                now.duration_since(t) >= EXPERIMENTER_EXPLORING_EVERY.saturating_sub(PREVIEW_EARLY)
            });
        if due && state.experimenters.load(Ordering::Relaxed) > 0 {
            live.preview_sent = Some(now);
            live.experimenter_due = exploring;
            let _ = state.preview.send(bytes);
        }
    }
    // The participant sees the camera only while calibrating (a frame read then).
    if let Some(bytes) = newest_self_view {
        if state.participants.load(Ordering::Relaxed) > 0 {
            let _ = state.self_view.send(bytes);
        }
    }
    // Start the run (subscribe to the results) once the participant is ready.
    let ready = state.flow.lock().unwrap_or_else(|p| p.into_inner()).ready();
    if ready && j.ports.results.is_none() {
        live.started = Some(now);
        j.ports.results = Some(
            j.results_service
                .subscriber_builder()
                .buffer_size(64)
                .create()
                .map_err(subscribing("the results"))?,
        );
    }
    if let Some(results) = &j.ports.results {
        while let Some(s) = results.receive().map_err(e("a record"))? {
            let m: TrialRecordMsg = *s;
            drop(s);
            if m.agent == 0 && m.kind != RECORD_DONE {
                live.last_trial = Some((m.trial, m.steps, m.censored == 1));
                live.note_record(m.trial, m.steps, m.wall_s);
            }
        }
    }
    // The hold: paused, or a paced social step without the participant or a face.
    let paced = live
        .step
        .is_some_and(|s| s.6 == 1 && in_social(live, s.3, s.4));
    let no_face_s = live
        .last_face
        .map_or(f64::INFINITY, |t| now.duration_since(t).as_secs_f64());
    let kind = hold_kind(
        state.paused.load(Ordering::Relaxed),
        paced,
        state.participants.load(Ordering::Relaxed),
        // Without a camera (stills) there is no face to wait for.
        (state.plan.wait_for_face && !state.plan.no_camera).then_some(state.plan.no_face_warning_s),
        no_face_s,
    );
    if live.started.is_some() && live.hold != HoldKind::Release {
        if let Some(t) = live.last_poll {
            live.held += now.duration_since(t);
        }
    }
    live.last_poll = Some(now);
    live.measure_pace(now);
    if kind != live.hold || live.hold_seq == 0 {
        live.hold_seq += 1;
        j.ports
            .hold
            .send_copy(HoldMsg {
                seq: live.hold_seq,
                sent_ns: ipc::monotonic_ns(),
                kind: kind as u8,
                _pad: [0; 7],
            })
            .map_err(ReaderError::Hold)?;
        if kind != live.hold {
            match kind {
                HoldKind::Release => emit(&Event::Release),
                HoldKind::Pause => {}
                k => emit(&Event::Hold {
                    why: k.name().into(),
                }),
            }
        }
        live.hold = kind;
    }
    Ok(())
}

/// Tell the affect process how often a preview is wanted, when that changed: every
/// frame, or one per [`PREVIEW_EXPLORING_EVERY`] while the robot explores.
/// An affect process that starts later (a restarted one) is handed the newest from the
/// history within half a second.
fn publish_preview_pace(
    j: &mut Joined,
    live: &mut Live,
    exploring: bool,
    now: Instant,
) -> Result<(), ReaderError> {
    let every = if exploring {
        PREVIEW_EXPLORING_EVERY
    } else {
        Duration::ZERO
    };
    if live.preview_pace == Some(every) {
        if live
            .pace_connected
            .is_none_or(|t| now.duration_since(t) >= Duration::from_millis(500))
        {
            live.pace_connected = Some(now);
            j.ports
                .preview_pace
                .update_connections()
                .map_err(ReaderError::PaceConnections)?;
        }
        return Ok(());
    }
    live.preview_pace_seq += 1;
    j.ports
        .preview_pace
        .send_copy(PreviewPaceMsg {
            seq: live.preview_pace_seq,
            sent_ns: ipc::monotonic_ns(),
            every_ms: every.as_millis() as u32,
            _pad: [0; 4],
        })
        .map_err(ReaderError::Pace)?;
    live.preview_pace = Some(every);
    Ok(())
}

/// Whether the agents wait: the experimenter paused; or the newest step is a paced
/// social step (its answer counts) and no participant page is connected, or (with
/// `face_wait_s`, the study's `wait_for_face`) no face was seen for that long.
pub fn hold_kind(
    paused: bool,
    paced: bool,
    participants: usize,
    face_wait_s: Option<f64>,
    no_face_s: f64,
) -> HoldKind {
    if paused {
        HoldKind::Pause
    } else if paced && participants == 0 {
        HoldKind::NoParticipant
    } else if paced && face_wait_s.is_some_and(|w| no_face_s >= w) {
        HoldKind::NoFace
    } else {
        HoldKind::Release
    }
}

/// Arrival (CLOCK_MONOTONIC ns) of step `seq` at the gateway, if still remembered.
pub fn arrival_of(arrivals: &VecDeque<(u64, u64)>, seq: u64) -> Option<u64> {
    arrivals
        .iter()
        .rev()
        .find(|(s, _)| *s == seq)
        .map(|(_, t)| *t)
}

fn snapshot(live: &Live, state: &AppState, now: Instant, joined: bool) -> String {
    let flow = state.flow.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let used = state.plan.done_s + flow.task_time(now).as_secs_f64();
    let step = live.step.map(|s| {
        json!({"seq": s.0, "trial": s.1, "step": s.2, "x": s.3, "y": s.4, "heading": s.5,
               "social_on": s.6 == 1, "in_social": in_social(live, s.3, s.4),
               "arrived_ns": arrival_of(&live.arrivals, s.0)})
    });
    let no_face_s = live.last_face.map(|t| now.duration_since(t).as_secs_f64());
    let reading = live.reading.map(|(face, v, b, frame)| {
        let names: Vec<&str> = Expression::ALL.iter().map(|e| e.name()).collect();
        json!({"face": face == 1, "intensities": v, "names": names, "box": b, "frame": frame})
    });
    let calib = json!({"smile": flow.smile, "fear": flow.fear, "min": crate::flow::CALIBRATION_MIN,
        "reading": flow.reading.map(|(e, v)| json!({"name": e.name(), "value": v}))});
    let break_left = flow
        .break_until
        .map(|t| t.saturating_duration_since(now).as_secs_f64());
    let feedback = if joined { live.feedback_ahead() } else { None };
    json!({
        "type": "state",
        "phase": flow.phase,
        "joined": joined,
        "participant": state.plan.participant,
        "setting": live.setting,
        "run": live.run,
        "index": live.index,
        "runs_total": state.plan.runs_total,
        "trials": live.trials,
        "period": live.period,
        "step": step,
        "last_trial": live.last_trial.map(|(t, s, c)| json!({"trial": t, "steps": s, "censored": c})),
        "judged": live.judged,
        "judged_count": live.judged_count,
        "reading": reading,
        "no_face_s": no_face_s,
        "no_face_rate": if live.frames > 0 { live.no_face_frames as f64 / live.frames as f64 } else { 0.0 },
        "no_face_warning_s": state.plan.no_face_warning_s,
        "hold": live.hold.name(),
        "paused": state.paused.load(Ordering::Relaxed),
        "participants": state.participants.load(Ordering::Relaxed),
        "experimenters": state.experimenters.load(Ordering::Relaxed),
        "used_s": used,
        "left_s": (state.plan.total_s - used).max(0.0),
        "planned_s": state.plan.total_s,
        "next_feedback": feedback.map(|f| json!({"trial": f.trial, "steps": f.steps, "s": f.seconds})),
        "break_left_s": break_left,
        "calibration": calib,
        "rejected": state.rejected.load(Ordering::Relaxed),
        "social_step_s": state.plan.social_step_s,
        "consent_text": if flow.phase == Phase::Consent { Some(&state.plan.consent_text) } else { None },
        "instructions_text": if matches!(flow.phase, Phase::Instructions) { Some(&state.plan.instructions_text) } else { None },
    })
    .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_steps_before_the_critical_period_are_counted_from_the_plan() {
        // Trials 1-3 before the period, of 10, 20 and 30 steps.
        let pre = [10, 20, 30];
        assert_eq!(
            steps_before_period(&pre, 1, 0),
            Some((0, 60)),
            "not stepped yet"
        );
        assert_eq!(steps_before_period(&pre, 1, 4), Some((4, 56)));
        assert_eq!(steps_before_period(&pre, 2, 1), Some((11, 49)));
        assert_eq!(steps_before_period(&pre, 3, 30), Some((60, 0)));
        assert_eq!(steps_before_period(&pre, 4, 1), None, "the period started");
        assert_eq!(steps_before_period(&[], 1, 0), None, "no period");
        let mut live = Live {
            pre_trial_steps: pre.to_vec(),
            period: Some((4, 6)),
            ..Default::default()
        };
        let f = live.feedback_ahead().unwrap();
        assert_eq!((f.trial, f.steps, f.seconds), (4, 60, None), "no pace yet");
        // The first step seen (trial 1 step 4) starts the clock; 130 ms later, 20 of
        // them held, trial 2's first step: 7 steps in 110 ms.
        let t0 = Instant::now();
        live.started = Some(t0 - Duration::from_secs(1));
        live.held = Duration::from_millis(500);
        live.step = Some((4, 1, 4, 0.0, 0.0, 0, 0, t0));
        live.measure_pace(t0);
        assert_eq!(
            live.feedback_ahead().unwrap().seconds,
            None,
            "one step, no pace"
        );
        live.held += Duration::from_millis(20);
        live.step = Some((11, 2, 1, 0.0, 0.0, 0, 0, t0));
        live.measure_pace(t0 + Duration::from_millis(130));
        let f = live.feedback_ahead().unwrap();
        assert_eq!(f.steps, 49);
        let s = f.seconds.unwrap();
        assert!((s - 49.0 * 0.110 / 7.0).abs() < 1e-9, "{s}");
    }

    #[test]
    fn the_pace_comes_from_the_trial_records_when_the_steps_seen_gave_none() {
        let mut live = Live {
            pre_trial_steps: vec![600, 400],
            period: Some((3, 5)),
            pace_s: Some(1.0),
            ..Default::default()
        };
        // A trial of the period, or a torn record, says nothing of the pace before it.
        live.note_record(3, 50, 2.0);
        live.note_record(1, 0, 0.5);
        live.note_record(1, 600, f64::NAN);
        assert_eq!(live.pace_s, Some(1.0), "the carried-over pace stays");
        live.note_record(1, 600, 0.006);
        assert!((live.pace_s.unwrap() - 1e-5).abs() < 1e-15);
        live.note_record(2, 400, 0.008);
        assert!((live.pace_s.unwrap() - 0.014 / 1000.0).abs() < 1e-15);
        // Measured from the steps seen: the records no longer change it.
        let t0 = Instant::now();
        live.started = Some(t0);
        live.step = Some((1, 1, 1, 0.0, 0.0, 0, 0, t0));
        live.measure_pace(t0);
        live.step = Some((2, 1, 11, 0.0, 0.0, 0, 0, t0));
        live.measure_pace(t0 + Duration::from_millis(10));
        let measured = live.pace_s.unwrap();
        assert!((measured - 0.010 / 10.0).abs() < 1e-12, "{measured}");
        live.note_record(2, 400, 4.0);
        assert_eq!(live.pace_s, Some(measured));
    }

    #[test]
    fn a_paced_step_waits_for_a_participant_and_a_face_and_nothing_else_does() {
        let inf = f64::INFINITY;
        // Exploring (not paced): nobody and no face are needed.
        assert_eq!(
            hold_kind(false, false, 0, Some(5.0), inf),
            HoldKind::Release
        );
        // Paced: a page must be connected ...
        assert_eq!(
            hold_kind(false, true, 0, Some(5.0), 0.0),
            HoldKind::NoParticipant
        );
        assert_eq!(hold_kind(false, true, 2, Some(5.0), 0.0), HoldKind::Release);
        // ... and a face seen within the warning time, if the study waits for one.
        assert_eq!(hold_kind(false, true, 1, Some(5.0), 4.9), HoldKind::Release);
        assert_eq!(hold_kind(false, true, 1, Some(5.0), 5.0), HoldKind::NoFace);
        assert_eq!(hold_kind(false, true, 1, Some(5.0), inf), HoldKind::NoFace);
        assert_eq!(hold_kind(false, true, 1, None, inf), HoldKind::Release);
        // A pause holds whatever else.
        assert_eq!(hold_kind(true, false, 1, None, 0.0), HoldKind::Pause);
        assert_eq!(hold_kind(true, true, 0, Some(5.0), inf), HoldKind::Pause);
    }
}
