//! The agent as a process: drive one world over iceoryx2, read the affect process's
//! answers, learn, and publish one `TrialRecordMsg` per trial to the launcher.
//!
//! # The loop (the in-process loop of `affectrl::experiment::RunState::run_trial`, step
//! for step)
//! For each run assigned to this agent: a fresh learner seeded from (seed, run); for each
//! trial t: `begin_trial(t)`, reset the world, then until food or the cap: `select(s)`,
//! send the act, receive the transition, obtain the judgement, `learn`, count.
//!
//! # Judged steps
//! The world flags the steps that cross a social cell's border (`Transition::crossing`),
//! the only steps an affect source is shown, and publishes their view. In a social
//! setting (a, b, c) the agent waits at *every* such step for the affect process's
//! `AffectMsg` answering that view (matched by `view_seq`, run, trial and step), up to
//! `affect_timeout`, whatever the phase of its schedule, so the affect process sees
//! every crossing view in order (the noisy tutor's generator draws per crossing):
//! - `Judgement` → `Judgement::Expressed(dominant)` (in-process: `observe()` gave `Some`),
//! - `Abstain` → `Judgement::NotJudged` (in-process: `observe()` gave `None`),
//! - nothing in time, or no affect process connected → `Judgement::Missing`
//!   (the learner counts it in a critical period: `TrialRecord::missing_affect`).
//!
//! Steps that do not cross are `NotJudged` without waiting. In setting `none` the
//! agent never waits (the learner ignores judgements there).
//!
//! Crossings are rare (≈0.5 % of the steps on the default map), so the wait costs
//! little. Answers arriving after their step (a timeout, or two affect processes during
//! a swap) are dropped as late when they are seen.
//!
//! Every received message is validated (a percept outside [0, 1], an unknown status,
//! another agent's index, a sequence number that does not match): a bad transition ends
//! the run with an error (the world's state is unknown, so no update is made); a bad
//! affect message is counted, logged (rate-limited) and ignored.

use crate::agent::{new_learner, Experience, Judgement, Learner};
use crate::schedule::Schedule;
use affectrl_ipc::{
    self as ipc, Client, EventService, IoxNode, IpcError, Listener, Notifier, PubSub, Publisher,
    Rejections, Session, StepService, Subscriber, WaitEnd, WaitMode,
};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::messages::{
    Act, ActKind, AffectKind, AffectMsg, Percept, SourceKind, Transition, TrialRecordMsg,
    RECORD_DONE, RECORD_TRIAL, STATUS_OK,
};
use affectrl_shared::Action;
use iceoryx2::prelude::PortFactory;
use std::time::{Duration, Instant};

/// Why driving stopped early.
#[derive(Debug)]
pub enum DriveError {
    /// A stop signal arrived.
    Stopped,
    /// The world's process died.
    WorldGone,
    /// Anything else, with a message naming it.
    Failed(String),
}

impl std::fmt::Display for DriveError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DriveError::Stopped => f.write_str("stopped by a signal"),
            DriveError::WorldGone => f.write_str("the world's process died"),
            DriveError::Failed(m) => f.write_str(m),
        }
    }
}

impl From<IpcError> for DriveError {
    fn from(e: IpcError) -> Self {
        DriveError::Failed(e.0)
    }
}

/// The agent side of the step service: send an act, wait for its transition.
pub struct StepClient<'n> {
    node: &'n IoxNode,
    session: Session,
    agent: u32,
    service: StepService,
    request_event: EventService,
    client: Client,
    requests: Notifier,
    responses: Listener,
    wait: WaitMode,
    next_seq: u64,
    /// After this long without an answer, check that the world is alive.
    pub idle_check: Duration,
}

impl<'n> StepClient<'n> {
    /// Open the step services of agent `agent` on `node`.
    pub fn open(
        node: &'n IoxNode,
        session: &Session,
        agent: u32,
        wait: WaitMode,
    ) -> Result<StepClient<'n>, IpcError> {
        let service = ipc::step_service(node, session, agent)?;
        let request_event = ipc::step_request_event(node, session, agent)?;
        let resp_event = ipc::step_response_event(node, session, agent)?;
        let client = service
            .client_builder()
            .create()
            .map_err(ipc::err("creating the step client"))?;
        let requests = request_event
            .notifier_builder()
            .create()
            .map_err(ipc::err("creating the request notifier"))?;
        let responses = resp_event
            .listener_builder()
            .create()
            .map_err(ipc::err("creating the response listener"))?;
        Ok(StepClient {
            node,
            session: session.clone(),
            agent,
            service,
            request_event,
            client,
            requests,
            responses,
            wait,
            next_seq: 1,
            idle_check: Duration::from_secs(1),
        })
    }

    /// Are the world's server and its request listener there?
    pub fn world_connected(&self) -> bool {
        self.service.dynamic_config().number_of_servers() > 0
            && self.request_event.dynamic_config().number_of_listeners() > 0
    }

    /// Send `act` (its `seq`, `agent` and `t_send_ns` are set here) and wait for the
    /// answer. The answer is checked: same seq and agent, status OK, every field valid.
    pub fn request(&mut self, mut act: Act) -> Result<Transition, DriveError> {
        act.seq = self.next_seq;
        act.agent = self.agent;
        act.t_send_ns = ipc::monotonic_ns();
        let answer = self.round_trip(act)?;
        if answer.seq != act.seq || answer.agent != self.agent {
            return Err(DriveError::Failed(format!(
                "world answered seq {} agent {} to act seq {} of agent {}",
                answer.seq, answer.agent, act.seq, self.agent
            )));
        }
        if answer.status != STATUS_OK {
            return Err(DriveError::Failed(format!(
                "world-proc {} rejected act seq {} (see its log)",
                self.agent, act.seq
            )));
        }
        answer.validate().map_err(|why| {
            DriveError::Failed(format!("bad transition for act seq {}: {why}", act.seq))
        })?;
        Ok(answer)
    }

    /// Send `act` exactly as given and wait for whatever answer comes (no checks; for
    /// tests that inject bad acts).
    pub fn round_trip(&mut self, act: Act) -> Result<Transition, DriveError> {
        let pending = self
            .client
            .send_copy(act)
            .map_err(|e| DriveError::Failed(format!("sending an act: {e:?}")))?;
        if pending.number_of_server_connections() == 0 {
            return Err(DriveError::Failed(format!(
                "no world-proc {} is connected to the step service",
                self.agent
            )));
        }
        ipc::notify(&self.requests)?;
        self.next_seq = self.next_seq.max(act.seq + 1);
        let slice = Duration::from_millis(100).min(self.idle_check);
        let mut waited = Instant::now();
        let answer = loop {
            let got = ipc::wait_for(self.wait, &self.responses, slice, || {
                pending
                    .receive()
                    .map(|r| r.map(|r| *r.payload()))
                    .map_err(ipc::err("receiving a transition"))
            })?;
            match got {
                Ok(t) => break t,
                Err(WaitEnd::Stopped) => return Err(DriveError::Stopped),
                Err(WaitEnd::Slice) => {
                    if waited.elapsed() >= self.idle_check {
                        let world = format!("world{}", self.agent);
                        if !ipc::node_alive(self.session.iox_config(), &world) {
                            self.node.try_cleanup_dead_nodes();
                            return Err(DriveError::WorldGone);
                        }
                        waited = Instant::now();
                    }
                }
            }
        };
        drop(pending);
        Ok(answer)
    }
}

/// What the agent expects an answer for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewKey {
    pub view_seq: u64,
    pub run: u32,
    pub trial: u32,
    pub step: u32,
}

/// The checks on received affect messages.
struct InboxState {
    agent: u32,
    subscriber: Subscriber<AffectMsg>,
    rejections: Rejections,
    late: u64,
}

impl InboxState {
    /// Take every waiting message; return the answer to `want` if one is among them.
    fn drain(&mut self, want: ViewKey) -> Result<Option<AffectMsg>, IpcError> {
        let mut found = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(ipc::err("receiving affect"))?
        {
            let m: AffectMsg = *sample;
            drop(sample);
            if let Err(why) = m.validate() {
                let vs = m.view_seq;
                self.rejections
                    .reject("affect", || format!("view_seq {vs}: {why}"));
                continue;
            }
            if m.agent != self.agent {
                let (a, me) = (m.agent, self.agent);
                self.rejections
                    .reject("affect", || format!("for agent {a}, this is agent {me}"));
                continue;
            }
            if m.view_seq > want.view_seq {
                let (vs, w) = (m.view_seq, want.view_seq);
                self.rejections.reject("affect", || {
                    format!("view_seq {vs} answers a view not yet published (latest {w})")
                });
                continue;
            }
            if m.view_seq < want.view_seq || found.is_some() {
                self.late += 1;
                continue;
            }
            if (m.run, m.trial, m.step) != (want.run, want.trial, want.step) {
                let (r, t, s) = (m.run, m.trial, m.step);
                self.rejections.reject("affect", || {
                    format!(
                        "view_seq {} names run {r} trial {t} step {s}; the view was run {} trial {} step {}",
                        want.view_seq, want.run, want.trial, want.step
                    )
                });
                continue;
            }
            found = Some(m);
        }
        Ok(found)
    }
}

/// The affect side of the agent: receives the `AffectMsg`s for this agent.
pub struct AffectInbox {
    service: PubSub<AffectMsg>,
    listener: Listener,
    state: InboxState,
    /// Crossing steps that got no answer in time (or found no affect process).
    pub timeouts: u64,
    /// Source kind of the last accepted judgement.
    pub last_source: Option<SourceKind>,
}

impl AffectInbox {
    pub fn open(node: &IoxNode, session: &Session, agent: u32) -> Result<AffectInbox, IpcError> {
        let service = ipc::affect_service(node, session, agent)?;
        let event = ipc::affect_event(node, session, agent)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(ipc::err("creating the affect subscriber"))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(ipc::err("creating the affect listener"))?;
        Ok(AffectInbox {
            service,
            listener,
            state: InboxState {
                agent,
                subscriber,
                rejections: Rejections::new(format!("agent-proc {agent}")),
                late: 0,
            },
            timeouts: 0,
            last_source: None,
        })
    }

    /// Affect processes connected (publishers on this agent's affect service).
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    pub fn rejections(&self) -> &Rejections {
        &self.state.rejections
    }

    /// Answers that arrived after their step was done.
    pub fn late(&self) -> u64 {
        self.state.late
    }

    /// The judgement of the view `want`: wait for its answer up to `timeout`.
    pub fn judgement(
        &mut self,
        node: &IoxNode,
        want: ViewKey,
        timeout: Duration,
    ) -> Result<Judgement, DriveError> {
        let started = Instant::now();
        let mut cleaned = false;
        loop {
            if self.publishers() == 0 {
                // No affect process (killed and cleaned up, or not yet started): neutral.
                if let Some(m) = self.state.drain(want)? {
                    return Ok(self.accept(&m));
                }
                self.timeouts += 1;
                return Ok(Judgement::Missing);
            }
            let left = timeout.saturating_sub(started.elapsed());
            if left.is_zero() {
                self.timeouts += 1;
                // A dead affect process counts as a publisher until someone cleans up:
                // do it, so the next crossings do not wait for it.
                node.try_cleanup_dead_nodes();
                return Ok(Judgement::Missing);
            }
            let slice = left.min(Duration::from_millis(100));
            let state = &mut self.state;
            let got = ipc::wait_for(WaitMode::Block, &self.listener, slice, || state.drain(want))?;
            match got {
                Ok(m) => return Ok(self.accept(&m)),
                Err(WaitEnd::Stopped) => return Err(DriveError::Stopped),
                Err(WaitEnd::Slice) => {
                    if !cleaned && started.elapsed() >= Duration::from_millis(200) {
                        // Waited long: maybe the affect process died; let iceoryx2 remove
                        // it so `publishers()` tells.
                        node.try_cleanup_dead_nodes();
                        cleaned = true;
                    }
                }
            }
        }
    }

    fn accept(&mut self, m: &AffectMsg) -> Judgement {
        match AffectKind::from_u8(m.kind) {
            Some(AffectKind::Judgement) => {
                self.last_source = SourceKind::from_u8(m.affect.source);
                Judgement::Expressed(m.affect.dominant())
            }
            _ => Judgement::NotJudged,
        }
    }
}

/// What one step did, as the agent loop needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// s'.
    pub percept: Percept,
    pub reward: f32,
    /// The step ended at food (the trial is over).
    pub food: bool,
    /// The step cap was reached (the trial is over, censored).
    pub capped: bool,
    /// Steps of the trial so far, this one included.
    pub step: u32,
    /// What the affect source said of this step.
    pub judgement: Judgement,
}

/// The agent's side of one trial: the world and whatever judges its steps. The IPC path
/// implements it over iceoryx2 ([`IpcEnvironment`]); the in-process path can implement
/// it over `World` and an `AffectSource`, so both run the very same [`play_trial`].
pub trait Environment {
    type Error;
    /// Start `trial` (`social_on`: a critical period is on); returns s.
    fn reset(&mut self, trial: u32, social_on: bool) -> Result<Percept, Self::Error>;
    /// Take `action`.
    fn step(&mut self, action: Action) -> Result<Outcome, Self::Error>;
}

/// One trial's row of trials.csv (without the wall time).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialOutcome {
    pub steps: u32,
    pub censored: bool,
    pub social_steps: u32,
    pub missing_affect: u32,
}

/// One trial of SPEC §2-3: `begin_trial`, reset, then select → step → learn until food
/// or the cap. Allocates nothing.
pub fn play_trial<E: Environment>(
    learner: &mut dyn Learner,
    schedule: &Schedule,
    trial: u32,
    env: &mut E,
) -> Result<TrialOutcome, E::Error> {
    learner.begin_trial(trial);
    let mut s = env.reset(trial, schedule.in_critical_period(trial))?;
    let mut social_steps = 0u32;
    let mut missing_affect = 0u32;
    loop {
        let action = learner.select(&s);
        let out = env.step(action)?;
        let report = learner.learn(&Experience {
            s: &s,
            action,
            env_reward: out.reward,
            s_next: &out.percept,
            food: out.food,
            judgement: out.judgement,
        });
        social_steps += u32::from(report.social_given);
        missing_affect += u32::from(report.missing);
        s = out.percept;
        if out.food || out.capped {
            return Ok(TrialOutcome {
                steps: out.step,
                censored: out.capped,
                social_steps,
                missing_affect,
            });
        }
    }
}

/// The world and the affect process of one pair, over iceoryx2, for one trial.
pub struct IpcEnvironment<'a, 'n> {
    pub client: &'a mut StepClient<'n>,
    pub inbox: &'a mut AffectInbox,
    pub node: &'n IoxNode,
    pub run: u32,
    pub trial: u32,
    pub step: u32,
    /// The setting is social: wait for the judgement of every crossing step.
    pub social: bool,
    pub social_on: u8,
    pub affect_timeout: Duration,
    /// Pace of a step in a social cell during a critical period with a live source.
    pub social_step: Duration,
    /// The configured source (`affect.source`) is live: pace from the first step on,
    /// not only once a live sample has arrived.
    pub live_configured: bool,
    pub crossings: &'a mut u64,
}

impl Environment for IpcEnvironment<'_, '_> {
    type Error = DriveError;

    fn reset(&mut self, trial: u32, social_on: bool) -> Result<Percept, DriveError> {
        let (run, step) = (self.run, 0);
        self.trial = trial;
        self.step = 0;
        self.social_on = u8::from(social_on);
        let reset = self.client.request(Act {
            run,
            trial,
            step,
            kind: ActKind::Reset as u8,
            social_on: self.social_on,
            ..Default::default()
        })?;
        if (reset.run, reset.trial, reset.step) != (run, trial, 0) {
            return Err(DriveError::Failed(format!(
                "world answered a reset of run {run} trial {trial} with run {} trial {} step {}",
                reset.run, reset.trial, reset.step
            )));
        }
        Ok(reset.percept)
    }

    fn step(&mut self, action: Action) -> Result<Outcome, DriveError> {
        if ipc::stop_requested() {
            return Err(DriveError::Stopped);
        }
        let started = Instant::now();
        self.step += 1;
        let (run, trial, step) = (self.run, self.trial, self.step);
        let t = self.client.request(Act {
            run,
            trial,
            step,
            kind: ActKind::Step as u8,
            action: action as u8,
            social_on: self.social_on,
            ..Default::default()
        })?;
        if (t.run, t.trial, t.step) != (run, trial, step) {
            return Err(DriveError::Failed(format!(
                "world answered step {step} of run {run} trial {trial} with run {} trial {} step {}",
                t.run, t.trial, t.step
            )));
        }
        let judgement = if self.social && t.crossing == 1 {
            *self.crossings += 1;
            if t.view_seq == 0 {
                return Err(DriveError::Failed(format!(
                    "world flagged step {step} as crossing but published no view"
                )));
            }
            let want = ViewKey {
                view_seq: t.view_seq,
                run,
                trial,
                step,
            };
            self.inbox.judgement(self.node, want, self.affect_timeout)?
        } else {
            Judgement::NotJudged
        };
        // A live source: the world slows while the agent is in a social cell during a
        // critical period, so a person can react (SPEC §3 "Live source").
        if self.social_on == 1
            && t.in_social == 1
            && (self.live_configured || is_live(self.inbox.last_source))
        {
            let left = self.social_step.saturating_sub(started.elapsed());
            if !left.is_zero() {
                std::thread::sleep(left);
            }
        }
        Ok(Outcome {
            percept: t.percept,
            reward: t.reward,
            food: t.food == 1,
            capped: t.capped == 1,
            step: t.step,
            judgement,
        })
    }
}

/// Options of the agent process.
#[derive(Debug, Clone)]
pub struct DriveOptions {
    pub agent: u32,
    /// The runs this agent plays, in order.
    pub runs: Vec<u32>,
    pub wait: WaitMode,
    /// Longest wait for the answer to a crossing view.
    pub affect_timeout: Duration,
    /// Longest wait for the world, the launcher and the affect process at the start.
    pub connect_timeout: Duration,
    /// Start even if no launcher subscribes to the results (records are then lost).
    pub without_results: bool,
}

/// What the agent did.
#[derive(Debug, Clone, Default)]
pub struct DriveSummary {
    pub runs: u32,
    pub trials: u32,
    pub steps: u64,
    pub crossings: u64,
    pub affect_timeouts: u64,
    pub affect_late: u64,
    pub affect_rejected: u64,
    pub rejections: String,
    pub wall_s: f64,
    /// Heap allocations per step (0 unless the binary counts allocations).
    pub allocations_per_step: f64,
}

fn setting_index(s: Setting) -> u8 {
    Setting::ALL.iter().position(|x| *x == s).unwrap_or(0) as u8
}

/// Live sources are paced (SPEC §3 "Live source").
fn is_live(kind: Option<SourceKind>) -> bool {
    matches!(
        kind,
        Some(SourceKind::Camera | SourceKind::Video | SourceKind::Images | SourceKind::Python)
    )
}

/// Play `options.runs` of `config`'s setting against world `options.agent` of `session`.
pub fn drive(
    session: &Session,
    config: &Config,
    options: &DriveOptions,
) -> Result<DriveSummary, DriveError> {
    let k = options.agent;
    let setting = config.experiment.setting;
    let social = setting != Setting::None;
    let node_owned = session.node(&format!("agent{k}"))?;
    let node = &node_owned;
    let mut steps_client = StepClient::open(node, session, k, options.wait)?;
    let mut inbox = AffectInbox::open(node, session, k)?;
    let results = ipc::results_service(node, session)?;
    let results_event = ipc::results_event(node, session)?;
    let records: Publisher<TrialRecordMsg> = results
        .publisher_builder()
        .create()
        .map_err(ipc::err("creating the results publisher"))?;
    let records_notifier = results_event
        .notifier_builder()
        .create()
        .map_err(ipc::err("creating the results notifier"))?;
    let views = ipc::view_service(node, session, k)?;

    // Wait for the peers: the world, the launcher, and (social settings) the affect process.
    ipc::wait_until(
        options.connect_timeout,
        &format!("world-proc {k} to connect"),
        || steps_client.world_connected(),
    )
    .map_err(|e| match e {
        _ if ipc::stop_requested() => DriveError::Stopped,
        e => DriveError::Failed(e.0),
    })?;
    if !options.without_results {
        ipc::wait_until(
            options.connect_timeout,
            "the launcher to subscribe to the results",
            || {
                results.dynamic_config().number_of_subscribers() > 0
                    && results_event.dynamic_config().number_of_listeners() > 0
            },
        )
        .map_err(|e| {
            if ipc::stop_requested() {
                DriveError::Stopped
            } else {
                DriveError::Failed(e.0)
            }
        })?;
    }
    if social {
        let ok = ipc::wait_until(options.connect_timeout, "an affect process", || {
            inbox.publishers() > 0 && views.dynamic_config().number_of_subscribers() > 0
        });
        if ipc::stop_requested() {
            return Err(DriveError::Stopped);
        }
        if ok.is_err() {
            affectrl_ipc::say!(
                "agent-proc {k}: no affect process connected within {:?}; judged steps count as missing until one does",
                options.connect_timeout
            );
        }
    }

    let started = Instant::now();
    let mut summary = DriveSummary::default();
    let mut record_seq = 0u64;
    let mut total_steps = 0u64;
    let social_step = Duration::from_secs_f64(config.affect.social_step_s);
    let live_configured = config.affect.source_spec().is_ok_and(|s| s.is_live());
    let allocations_at_start = ipc::allocations();
    let publish = |m: TrialRecordMsg| -> Result<(), DriveError> {
        records
            .send_copy(m)
            .map_err(|e| DriveError::Failed(format!("publishing a trial record: {e:?}")))?;
        ipc::notify(&records_notifier)?;
        Ok(())
    };
    for &run in &options.runs {
        let mut learner = new_learner(config, setting, config.experiment.seed, run);
        let schedule = Schedule::new(config, setting);
        for trial in 1..=config.experiment.trials {
            let trial_started = Instant::now();
            let mut env = IpcEnvironment {
                client: &mut steps_client,
                inbox: &mut inbox,
                node,
                run,
                trial,
                step: 0,
                social,
                social_on: 0,
                affect_timeout: options.affect_timeout,
                social_step,
                live_configured,
                crossings: &mut summary.crossings,
            };
            let outcome = play_trial(learner.as_mut(), &schedule, trial, &mut env)?;
            total_steps += u64::from(outcome.steps);
            record_seq += 1;
            publish(TrialRecordMsg {
                seq: record_seq,
                wall_s: trial_started.elapsed().as_secs_f64(),
                total_steps,
                agent: k,
                run,
                trial,
                steps: outcome.steps,
                social_steps: outcome.social_steps,
                missing_affect: outcome.missing_affect,
                kind: RECORD_TRIAL,
                setting: setting_index(setting),
                censored: u8::from(outcome.censored),
                _pad: [0; 5],
            })?;
            summary.trials += 1;
        }
        summary.runs += 1;
    }
    summary.steps = total_steps;
    summary.wall_s = started.elapsed().as_secs_f64();
    let allocations = ipc::allocations() - allocations_at_start;
    summary.allocations_per_step = allocations as f64 / total_steps.max(1) as f64;
    record_seq += 1;
    publish(TrialRecordMsg {
        seq: record_seq,
        total_steps,
        agent: k,
        kind: RECORD_DONE,
        setting: setting_index(setting),
        wall_s: summary.wall_s,
        ..Default::default()
    })?;
    // The world ends with its agent.
    steps_client.request(Act {
        kind: ActKind::Quit as u8,
        ..Default::default()
    })?;
    summary.affect_timeouts = inbox.timeouts;
    summary.affect_late = inbox.late();
    summary.affect_rejected = inbox.rejections().total();
    summary.rejections = inbox.rejections().summary();
    Ok(summary)
}
