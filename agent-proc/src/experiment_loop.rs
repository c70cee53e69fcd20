//! The one experiment loop (docs/model.md §5-§9), for every path: in-process runs, sweeps and
//! `reproduce`, the agent process over iceoryx2, `affectrl bench` and the criterion
//! bench all step through [`ExperimentLoop`]; nothing else selects, steps and learns.
//!
//! It is a vectorised loop (the Gymnasium `VectorEnv` / EnvPool shape): it advances
//! K slots in lock step, each playing its own run (a learner seeded from (seed, run)),
//! each resetting on its own when its trial ends and taking the next queued run when
//! its run ends. K = 1 is one run after the other. A step of the loop is one
//! [`Environment::step`] for all slots with one [`SlotAct`] each: `Reset` for a slot
//! whose trial starts (a reset is an entry of the batch, so one batched message over
//! IPC carries the resets and the steps of the other slots), `Step(select(s))` for a
//! slot in a trial, `Idle` for a slot without a run; then, per stepped slot, the
//! judgement of the step (asked of the environment only for the steps an affect
//! source judges: those that cross the border of a social cell, in a social setting),
//! `learn`, the counts, and at the end of a trial the divergence check, the record,
//! and the next trial's `begin_trial` (its reset is an entry of the next batch).
//! Every slot's world, affect source and learner are its own, so when a slot resets
//! relative to the others never changes a number.
//!
//! A step has two phases, [`ExperimentLoop::begin_step`] (every slot's act, handed to
//! [`Environment::submit`]) and [`ExperimentLoop::end_step`] (the outcomes, judgements
//! and learning), so that [`run_interleaved`] can take turns between loops on one
//! thread: over IPC one loop's batch is in the world process while the thread learns
//! another's.
//!
//! A run can stop between two trials and go on later ([`ExperimentLoop::pausing_after`],
//! [`PausedRun`], [`ExperimentLoop::resuming`]), in its own setting or, forked, in
//! another: a sweep plays the trials that settings share once
//! ([`Schedule::shared_trials`]: none, a and b before the critical period).
//!
//! The loop knows no transport: in-process the environment is the world library and
//! an affect source, over IPC it is the world process and the affect process's
//! answers. Because this loop is the same, both paths give the same numbers.
//! The per-step path allocates nothing (the slot buffers are made once).

use crate::agent::{new_learner, Experience, Judgement, Learner};
use crate::checkpoint::RunCheckpoint;
use crate::schedule::Schedule;
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::messages::{Percept, PoseMsg, View, ViewMsg};
use affectrl_shared::Action;
use std::collections::VecDeque;
use std::time::Instant;

/// A trial about to start in a slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialStart {
    pub run: u32,
    /// From 1.
    pub trial: u32,
    /// The critical period of the setting is on in this trial.
    pub social_on: bool,
}

/// What one slot does in one [`Environment::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SlotAct {
    /// Nothing (no run left for this slot).
    Idle,
    /// Start this trial: the outcome is the start state (percept and pose, step 0).
    Reset(TrialStart),
    /// Take this action.
    Step(Action),
}

/// What one step (or reset) did in one slot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutcome {
    /// s' (after a reset: s of the trial's first step).
    pub percept: Percept,
    /// The pose after the step.
    pub pose: PoseMsg,
    pub reward: f32,
    /// The step ended at food (the trial is over).
    pub food: bool,
    /// The step cap was reached (the trial is over, censored).
    pub capped: bool,
    /// Steps of the trial so far, this one included.
    pub step: u32,
    /// The step crossed the border of a social cell: the steps a source judges.
    pub crossing: bool,
    /// The step ended in a social cell.
    pub in_social: bool,
    /// The environment's number of this crossing's view (0 when not crossing).
    pub view_seq: u64,
}

/// K worlds and whatever judges their steps, stepped together.
pub trait Environment {
    type Error;
    /// Start `acts` (the loop calls it just before [`Environment::step`] with the same
    /// acts, maybe with other loops' work in between): an environment whose world runs
    /// elsewhere sends them here, so that it works while this thread learns another
    /// loop's slots ([`run_interleaved`]). The default does nothing.
    fn submit(&mut self, acts: &[SlotAct]) -> Result<(), Self::Error> {
        let _ = acts;
        Ok(())
    }
    /// Do `acts[k]` in every slot `k` (reset it or step it) and write its outcome to
    /// `outcomes[k]`; `Idle` slots are left alone. Always follows a
    /// [`Environment::submit`] of the same acts.
    fn step(&mut self, acts: &[SlotAct], outcomes: &mut [StepOutcome]) -> Result<(), Self::Error>;
    /// The judgement of a step that crossed a social border (`view.crossing == 1`)
    /// in a social setting, in step order per slot.
    fn judge(&mut self, slot: usize, view: &ViewMsg) -> Result<Judgement, Self::Error>;
    /// The judgement of `view` if it is there now, else `None`: the loop leaves the
    /// slot idle (its other slots go on) and asks again after the next batch
    /// (`again`), or waits with [`Environment::wait_judge`] once no other slot can
    /// step. An environment whose judge answers at once needs nothing more than the
    /// default, which is [`Environment::judge`].
    fn poll_judge(
        &mut self,
        slot: usize,
        view: &ViewMsg,
        again: bool,
    ) -> Result<Option<Judgement>, Self::Error> {
        let _ = again;
        self.judge(slot, view).map(Some)
    }
    /// Wait for the judgement of a `view` that [`Environment::poll_judge`] did not have.
    fn wait_judge(&mut self, slot: usize, view: &ViewMsg) -> Result<Judgement, Self::Error> {
        self.judge(slot, view)
    }
    /// The state of `slot`'s run after one of its trials (every
    /// [`ExperimentLoop::with_checkpoints`] trials), handed over after that trial's
    /// record went to the sink, to be kept where a rerun finds it. The default drops it.
    fn checkpoint(&mut self, slot: usize, state: RunCheckpoint) -> Result<(), Self::Error> {
        let _ = (slot, state);
        Ok(())
    }
}

/// One trial's row of trials.csv (without the setting and the wall time).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrialOutcome {
    pub steps: u32,
    pub censored: bool,
    /// Steps on which a social reward (given or learned) was applied.
    pub social_steps: u32,
    /// Judged steps whose judgement never arrived (counted as neutral).
    pub missing_affect: u32,
}

/// A finished trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialDone {
    pub slot: usize,
    pub run: u32,
    pub trial: u32,
    pub outcome: TrialOutcome,
    /// Wall time from the trial's reset to its last step.
    pub wall_s: f64,
}

/// Why the loop stopped early.
#[derive(Debug)]
pub enum LoopError<E> {
    /// The environment (or the trial sink) failed.
    Env(E),
    /// A network output is no longer finite after `trial` of `run`.
    Diverged { run: u32, trial: u32 },
}

impl<E: std::fmt::Display> std::fmt::Display for LoopError<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LoopError::Env(e) => e.fmt(f),
            LoopError::Diverged { run, trial } => write!(
                f,
                "the agent diverged in run {run}, trial {trial}: a network output is no longer \
                 finite; lower agent.learning_rate_start or agent.init_range"
            ),
        }
    }
}

impl<E: std::fmt::Debug + std::fmt::Display> std::error::Error for LoopError<E> {}

/// A run stopped between two trials ([`ExperimentLoop::pausing_after`]), to go on
/// from there in a loop of its own setting or, forked, of another
/// ([`ExperimentLoop::resuming`]).
pub struct PausedRun {
    pub run: u32,
    /// Trials played; the run goes on with trial `trials_done + 1`.
    pub trials_done: u32,
    learner: Box<dyn Learner>,
    /// The views the run's source judged so far (kept when the loop records them).
    judged: Vec<View>,
}

impl PausedRun {
    /// A copy of this run that goes on in `setting` of `config` (see [`Learner::fork`]):
    /// the run a loop of `setting` would have played when the settings share the
    /// trials played so far ([`Schedule::shared_trials`]).
    pub fn fork(&self, config: &Config, setting: Setting) -> PausedRun {
        PausedRun {
            run: self.run,
            trials_done: self.trials_done,
            learner: self.learner.fork(config, setting),
            // Setting none shows its source nothing.
            judged: match setting {
                Setting::None => Vec::new(),
                _ => self.judged.clone(),
            },
        }
    }

    /// The run a checkpoint of `config` saved, to go on with its next trial in a loop
    /// of the checkpoint's setting ([`ExperimentLoop::resuming`]); its source must be
    /// shown `state.judged` first. An error says why the state does not fit.
    pub fn from_checkpoint(config: &Config, state: &RunCheckpoint) -> Result<PausedRun, String> {
        if state.trials_done >= config.experiment.trials {
            return Err(format!(
                "it is after trial {} of a run of {} trials",
                state.trials_done, config.experiment.trials
            ));
        }
        let mut learner = new_learner(config, state.setting, config.experiment.seed, state.run);
        learner.restore(&state.learner)?;
        Ok(PausedRun {
            run: state.run,
            trials_done: state.trials_done,
            learner,
            judged: state.judged.clone(),
        })
    }
}

/// A run waiting for a free slot: from its first trial, or from where it was paused.
enum Queued {
    Fresh(u32),
    Paused(PausedRun),
}

/// One slot's run in progress.
struct Slot {
    run: u32,
    learner: Box<dyn Learner>,
    trial: u32,
    s: Percept,
    pose: PoseMsg,
    social_on: bool,
    /// The trial `trial` has begun and its reset is due in the next batch.
    reset_due: bool,
    social_steps: u32,
    missing_affect: u32,
    started: Instant,
    /// The views its source judged in this run, when the loop records them.
    judged: Vec<View>,
    /// A stepped step whose judgement has not come yet: the slot idles until it does.
    awaiting: Option<Awaiting>,
}

/// A step the world did whose judgement the loop still waits for.
#[derive(Clone, Copy)]
struct Awaiting {
    view: ViewMsg,
    action: Action,
    out: StepOutcome,
}

/// The experiment loop over K slots (see the module doc).
pub struct ExperimentLoop {
    config: Config,
    setting: Setting,
    /// Judgements are asked for (a, b, c); setting none ignores them.
    social: bool,
    schedule: Schedule,
    trials: u32,
    /// `View::agent` of slot k is `first_agent + k`.
    first_agent: u32,
    queue: VecDeque<Queued>,
    /// Runs stop after this many trials and wait in `paused` (None: they play all).
    pause_after: Option<u32>,
    paused: Vec<PausedRun>,
    slots: Vec<Option<Slot>>,
    acts: Vec<SlotAct>,
    outcomes: Vec<StepOutcome>,
    steps: u64,
    /// Keep each run's judged views (for its checkpoints).
    record_judged: bool,
    /// Hand each run's state to [`Environment::checkpoint`] after every this many of
    /// its trials (0: never).
    checkpoint_every: u32,
}

impl ExperimentLoop {
    /// Play `runs` (in this order, each in the first free slot) of `config`'s setting
    /// (`setting` overrides it) on `slots` slots.
    pub fn new(config: &Config, setting: Setting, runs: &[u32], slots: usize) -> ExperimentLoop {
        let slots = slots.max(1);
        ExperimentLoop {
            config: config.clone(),
            setting,
            social: setting != Setting::None,
            schedule: Schedule::new(config, setting),
            trials: config.experiment.trials,
            first_agent: 0,
            queue: runs.iter().map(|&run| Queued::Fresh(run)).collect(),
            pause_after: None,
            paused: Vec::new(),
            slots: (0..slots).map(|_| None).collect(),
            acts: vec![SlotAct::Idle; slots],
            outcomes: vec![StepOutcome::default(); slots],
            steps: 0,
            record_judged: false,
            checkpoint_every: 0,
        }
    }

    /// Hand every run's state ([`RunCheckpoint`]) to [`Environment::checkpoint`] after
    /// every `every` of its trials but its last (0: never). Off the per-step path: the
    /// loop keeps each judged view of a run (one push per judged step) and saves the
    /// learner only at those trials' ends.
    pub fn with_checkpoints(mut self, every: u32) -> ExperimentLoop {
        self.checkpoint_every = every;
        self.record_judged = every > 0;
        self
    }

    /// Keep each run's judged views without checkpoints of this loop's own, so that a
    /// run paused here carries them into a loop with checkpoints.
    pub fn recording_judged(mut self) -> ExperimentLoop {
        self.record_judged = true;
        self
    }

    /// Play `runs`, each from where it was paused, in `setting` (see [`PausedRun::fork`]
    /// for going on in another setting). Runs paused after their last trial are done.
    pub fn resuming(
        config: &Config,
        setting: Setting,
        runs: Vec<PausedRun>,
        slots: usize,
    ) -> ExperimentLoop {
        let mut lp = ExperimentLoop::new(config, setting, &[], slots);
        lp.queue = runs
            .into_iter()
            .filter(|p| p.trials_done < lp.trials)
            .map(Queued::Paused)
            .collect();
        lp
    }

    /// Play each of `paused` (runs of this loop, restored from their checkpoints) from
    /// where it was paused instead of from its first trial.
    pub fn going_on_from(mut self, paused: Vec<PausedRun>) -> ExperimentLoop {
        let mut paused: Vec<Option<PausedRun>> = paused.into_iter().map(Some).collect();
        for q in self.queue.iter_mut() {
            let Queued::Fresh(run) = *q else { continue };
            if let Some(p) = paused
                .iter_mut()
                .find(|p| p.as_ref().is_some_and(|p| p.run == run))
                .and_then(Option::take)
            {
                if p.trials_done < self.trials {
                    *q = Queued::Paused(p);
                }
            }
        }
        self
    }

    /// Stop every run after `trials` trials (before the next one begins) and keep it for
    /// [`ExperimentLoop::take_paused`] instead of playing on; the loop is finished when
    /// every run is paused.
    pub fn pausing_after(mut self, trials: u32) -> ExperimentLoop {
        self.pause_after = Some(trials);
        self
    }

    /// The runs paused so far, in the order they paused.
    pub fn take_paused(&mut self) -> Vec<PausedRun> {
        std::mem::take(&mut self.paused)
    }

    /// Number `View::agent` from `first` (the agent process's index).
    pub fn with_first_agent(mut self, first: u32) -> ExperimentLoop {
        self.first_agent = first;
        self
    }

    pub fn setting(&self) -> Setting {
        self.setting
    }

    /// Steps taken so far, over all slots.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The learner of the run in `slot` (for inspection between steps).
    pub fn learner(&self, slot: usize) -> Option<&dyn Learner> {
        self.slots.get(slot)?.as_ref().map(|s| s.learner.as_ref())
    }

    /// Is every run done?
    pub fn finished(&self) -> bool {
        self.queue.is_empty() && self.slots.iter().all(Option::is_none)
    }

    /// Run until every run is done; each finished trial goes to `sink` at once.
    pub fn run<E: Environment>(
        &mut self,
        env: &mut E,
        mut sink: impl FnMut(&TrialDone) -> Result<(), E::Error>,
    ) -> Result<(), LoopError<E::Error>> {
        while self.step(env, &mut sink)? {}
        Ok(())
    }

    /// Begin the next trial of `k`'s run, or take the next queued run when its run is
    /// over (or it has none); its reset goes into the next batch. Allocates only when
    /// a run starts.
    fn begin_next_trial(&mut self, k: usize) {
        let (trials, pause_after) = (self.trials, self.pause_after);
        let over = |s: &mut Slot| s.trial >= trials || pause_after.is_some_and(|p| s.trial >= p);
        if let Some(slot) = self.slots[k].take_if(over) {
            if slot.trial < trials {
                self.paused.push(PausedRun {
                    run: slot.run,
                    trials_done: slot.trial,
                    learner: slot.learner,
                    judged: slot.judged,
                });
            }
        }
        if self.slots[k].is_none() {
            let (run, learner, trial, judged) = match self.queue.pop_front() {
                None => return,
                Some(Queued::Fresh(run)) => (
                    run,
                    new_learner(&self.config, self.setting, self.config.experiment.seed, run),
                    0,
                    Vec::new(),
                ),
                Some(Queued::Paused(p)) => (p.run, p.learner, p.trials_done, p.judged),
            };
            self.slots[k] = Some(Slot {
                run,
                learner,
                trial,
                s: Percept::default(),
                pose: PoseMsg::default(),
                social_on: false,
                reset_due: false,
                social_steps: 0,
                missing_affect: 0,
                started: Instant::now(),
                judged,
                awaiting: None,
            });
        }
        let Some(slot) = self.slots[k].as_mut() else {
            return;
        };
        slot.trial += 1;
        slot.learner.begin_trial(slot.trial);
        slot.social_on = self.schedule.in_critical_period(slot.trial);
        slot.reset_due = true;
    }

    /// One step of the loop: one batch with an entry per slot (a reset where a trial
    /// starts, a step elsewhere). Returns false, having done nothing, when every run
    /// is done.
    pub fn step<E: Environment>(
        &mut self,
        env: &mut E,
        sink: &mut impl FnMut(&TrialDone) -> Result<(), E::Error>,
    ) -> Result<bool, LoopError<E::Error>> {
        if !self.begin_step(env)? {
            return Ok(false);
        }
        self.end_step(env, sink)?;
        Ok(true)
    }

    /// The first half of [`ExperimentLoop::step`]: every slot's act (its selection
    /// from its current state), submitted. Returns false, having submitted nothing,
    /// when every run is done.
    pub fn begin_step<E: Environment>(&mut self, env: &mut E) -> Result<bool, LoopError<E::Error>> {
        let mut any = false;
        for k in 0..self.slots.len() {
            if self.slots[k].is_none() {
                self.begin_next_trial(k);
            }
            self.acts[k] = match self.slots[k].as_mut() {
                None => SlotAct::Idle,
                Some(s) if s.awaiting.is_some() => SlotAct::Idle,
                Some(s) if s.reset_due => SlotAct::Reset(TrialStart {
                    run: s.run,
                    trial: s.trial,
                    social_on: s.social_on,
                }),
                Some(s) => SlotAct::Step(s.learner.select(&s.s)),
            };
            any |= self.acts[k] != SlotAct::Idle;
        }
        if !any {
            return Ok(false);
        }
        env.submit(&self.acts).map_err(LoopError::Env)?;
        Ok(true)
    }

    /// The second half of [`ExperimentLoop::step`], after a [`ExperimentLoop::begin_step`]
    /// that returned true: the acts' outcomes, then per stepped slot its judgement,
    /// learning and (at a trial's end) its record.
    pub fn end_step<E: Environment>(
        &mut self,
        env: &mut E,
        sink: &mut impl FnMut(&TrialDone) -> Result<(), E::Error>,
    ) -> Result<(), LoopError<E::Error>> {
        env.step(&self.acts, &mut self.outcomes)
            .map_err(LoopError::Env)?;
        for k in 0..self.slots.len() {
            let Some(slot) = self.slots[k].as_mut() else {
                continue;
            };
            let out = self.outcomes[k];
            let action = match self.acts[k] {
                SlotAct::Idle => continue,
                SlotAct::Reset(_) => {
                    slot.s = out.percept;
                    slot.pose = out.pose;
                    slot.reset_due = false;
                    slot.social_steps = 0;
                    slot.missing_affect = 0;
                    slot.started = Instant::now();
                    continue;
                }
                SlotAct::Step(action) => action,
            };
            self.steps += 1;
            if !(self.social && out.crossing) {
                self.finish_step(k, action, out, Judgement::NotJudged, env, sink)?;
                continue;
            }
            let view = ViewMsg {
                view: View {
                    seq: out.view_seq,
                    agent: self.first_agent + k as u32,
                    trial: slot.trial,
                    step: out.step,
                    action: action as u8,
                    food: u8::from(out.food),
                    social_on: u8::from(slot.social_on),
                    _pad: 0,
                    before: slot.pose,
                    after: out.pose,
                },
                run: slot.run,
                crossing: 1,
                lineage: 0,
                _pad: [0; 2],
            };
            if self.record_judged {
                slot.judged.push(view.view);
            }
            match env.poll_judge(k, &view, false).map_err(LoopError::Env)? {
                Some(judgement) => self.finish_step(k, action, out, judgement, env, sink)?,
                None => slot.awaiting = Some(Awaiting { view, action, out }),
            }
        }
        self.settle_awaiting(env, sink)
    }

    /// Finish the steps whose judgements have come since; when every slot with a run
    /// waits for one, wait for the first (else the next batch would be empty).
    fn settle_awaiting<E: Environment>(
        &mut self,
        env: &mut E,
        sink: &mut impl FnMut(&TrialDone) -> Result<(), E::Error>,
    ) -> Result<(), LoopError<E::Error>> {
        loop {
            let mut waiting = None;
            for k in 0..self.slots.len() {
                let Some(aw) = self.slots[k].as_ref().and_then(|s| s.awaiting) else {
                    continue;
                };
                match env.poll_judge(k, &aw.view, true).map_err(LoopError::Env)? {
                    Some(judgement) => self.resume_awaiting(k, judgement, env, sink)?,
                    None => {
                        waiting.get_or_insert((k, aw.view));
                    }
                }
            }
            let Some((k, view)) = waiting else {
                return Ok(());
            };
            let can_step = self.slots.iter().flatten().any(|s| s.awaiting.is_none());
            if can_step {
                return Ok(());
            }
            let judgement = env.wait_judge(k, &view).map_err(LoopError::Env)?;
            self.resume_awaiting(k, judgement, env, sink)?;
        }
    }

    /// Finish slot `k`'s awaited step with its judgement.
    fn resume_awaiting<E: Environment>(
        &mut self,
        k: usize,
        judgement: Judgement,
        env: &mut E,
        sink: &mut impl FnMut(&TrialDone) -> Result<(), E::Error>,
    ) -> Result<(), LoopError<E::Error>> {
        let Some(aw) = self.slots[k].as_mut().and_then(|s| s.awaiting.take()) else {
            return Ok(());
        };
        self.finish_step(k, aw.action, aw.out, judgement, env, sink)
    }

    /// The rest of slot `k`'s step once its judgement is known: learning, and at a
    /// trial's end its record, checkpoint and the next trial.
    fn finish_step<E: Environment>(
        &mut self,
        k: usize,
        action: Action,
        out: StepOutcome,
        judgement: Judgement,
        env: &mut E,
        sink: &mut impl FnMut(&TrialDone) -> Result<(), E::Error>,
    ) -> Result<(), LoopError<E::Error>> {
        let Some(slot) = self.slots[k].as_mut() else {
            return Ok(());
        };
        let report = slot.learner.learn(&Experience {
            s: &slot.s,
            action,
            env_reward: out.reward,
            s_next: &out.percept,
            food: out.food,
            judgement,
        });
        slot.social_steps += u32::from(report.social_given);
        slot.missing_affect += u32::from(report.missing);
        slot.s = out.percept;
        slot.pose = out.pose;
        if out.food || out.capped {
            let (run, trial) = (slot.run, slot.trial);
            if slot.learner.diverged(&out.percept) {
                return Err(LoopError::Diverged { run, trial });
            }
            let done = TrialDone {
                slot: k,
                run,
                trial,
                outcome: TrialOutcome {
                    steps: out.step,
                    censored: out.capped,
                    social_steps: slot.social_steps,
                    missing_affect: slot.missing_affect,
                },
                wall_s: slot.started.elapsed().as_secs_f64(),
            };
            sink(&done).map_err(LoopError::Env)?;
            let every = self.checkpoint_every;
            if every > 0 && trial.is_multiple_of(every) && trial < self.trials {
                let mut learner = Vec::new();
                slot.learner.save(&mut learner);
                let state = RunCheckpoint {
                    setting: self.setting,
                    run,
                    trials_done: trial,
                    learner,
                    judged: slot.judged.clone(),
                };
                env.checkpoint(k, state).map_err(LoopError::Env)?;
            }
            self.begin_next_trial(k);
        }
        Ok(())
    }
}

/// Run `loops[i]` against `envs[i]` on this one thread, taking turns: while one loop
/// learns from its outcomes and selects its next acts, the others' submitted acts are
/// in their environments' hands (a world process on another core steps them), so the
/// learner does not wait for the world. Every loop's slots are its own, so the numbers
/// are those of running each loop alone. `sink(i, trial)` gets loop i's trials.
pub fn run_interleaved<E: Environment>(
    loops: &mut [ExperimentLoop],
    envs: &mut [E],
    mut sink: impl FnMut(usize, &TrialDone) -> Result<(), E::Error>,
) -> Result<(), LoopError<E::Error>> {
    // Pairs a loop with an environment; extra ones on either side are left alone.
    let mut in_flight = Vec::with_capacity(loops.len());
    for (lp, env) in loops.iter_mut().zip(envs.iter_mut()) {
        in_flight.push(lp.begin_step(env)?);
    }
    while in_flight.contains(&true) {
        for (i, (lp, env)) in loops.iter_mut().zip(envs.iter_mut()).enumerate() {
            if !in_flight[i] {
                continue;
            }
            lp.end_step(env, &mut |d: &TrialDone| sink(i, d))?;
            in_flight[i] = lp.begin_step(env)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::messages::Expression;
    use std::cell::RefCell;
    use std::rc::Rc;

    /// Submits and steps of several environments, in the order they came.
    type CallLog = Rc<RefCell<Vec<(usize, &'static str)>>>;
    /// How long slot k's trials last.
    type TrialLen = fn(usize, u32) -> u32;

    /// A scripted environment: slot k's trial t lasts `len(k, t)` steps; every third
    /// step crosses a social border. It records every call, like dora's injected
    /// events, so the tests see exactly what the loop asked.
    struct Fake {
        len: fn(usize, u32) -> u32,
        step_in_trial: Vec<u32>,
        view_seq: Vec<u64>,
        calls: Vec<String>,
        judged: Vec<(usize, u32, u32, u32, u64)>,
        judgement: Judgement,
        fail_at_step: Option<u64>,
        steps: u64,
        /// The acts submitted and not yet stepped.
        submitted: Option<Vec<SlotAct>>,
        /// (this environment's name, a log shared by several) of submits and steps.
        log: Option<(usize, CallLog)>,
        checkpoints: Vec<RunCheckpoint>,
        /// Polls of each view that find no judgement yet before it comes.
        defer_polls: u32,
        /// Per slot: polls left before its current view's judgement comes.
        pending: Vec<u32>,
        /// Calls of `wait_judge`.
        waited: u32,
    }

    impl Fake {
        fn new(slots: usize, len: fn(usize, u32) -> u32) -> Fake {
            Fake {
                len,
                step_in_trial: vec![0; slots],
                view_seq: vec![0; slots],
                calls: Vec::new(),
                judged: Vec::new(),
                judgement: Judgement::Expressed(Expression::Happy),
                fail_at_step: None,
                steps: 0,
                submitted: None,
                log: None,
                checkpoints: Vec::new(),
                defer_polls: 0,
                pending: vec![0; slots],
                waited: 0,
            }
        }
    }

    impl Environment for Fake {
        type Error = String;

        fn submit(&mut self, acts: &[SlotAct]) -> Result<(), String> {
            if self.submitted.is_some() {
                return Err("submitted twice".into());
            }
            self.submitted = Some(acts.to_vec());
            if let Some((me, log)) = &self.log {
                log.borrow_mut().push((*me, "submit"));
            }
            Ok(())
        }

        fn step(&mut self, acts: &[SlotAct], outcomes: &mut [StepOutcome]) -> Result<(), String> {
            if self.submitted.take().as_deref() != Some(acts) {
                return Err("stepped acts that were not submitted".into());
            }
            if let Some((me, log)) = &self.log {
                log.borrow_mut().push((*me, "step"));
            }
            self.steps += 1;
            if self.fail_at_step == Some(self.steps) {
                return Err("the world died".into());
            }
            let (mut resets, mut stepped) = (Vec::new(), Vec::new());
            for (k, act) in acts.iter().enumerate() {
                match *act {
                    SlotAct::Idle => {}
                    SlotAct::Reset(start) => {
                        self.calls.push(format!(
                            "reset {k} run {} trial {} social {}",
                            start.run, start.trial, start.social_on
                        ));
                        resets.push(k);
                        self.step_in_trial[k] = 0;
                        outcomes[k] = StepOutcome {
                            percept: [0.5; 24],
                            ..Default::default()
                        };
                    }
                    SlotAct::Step(_) => {
                        stepped.push(k);
                        self.step_in_trial[k] += 1;
                        let step = self.step_in_trial[k];
                        let crossing = step.is_multiple_of(3);
                        if crossing {
                            self.view_seq[k] += 1;
                        }
                        let trial_len = (self.len)(k, 0);
                        outcomes[k] = StepOutcome {
                            percept: [0.25; 24],
                            step,
                            food: step >= trial_len,
                            crossing,
                            view_seq: if crossing { self.view_seq[k] } else { 0 },
                            ..Default::default()
                        };
                    }
                }
            }
            self.calls
                .push(format!("batch resets {resets:?} steps {stepped:?}"));
            Ok(())
        }

        fn judge(&mut self, slot: usize, view: &ViewMsg) -> Result<Judgement, String> {
            self.judged.push((
                slot,
                view.run,
                view.view.trial,
                view.view.step,
                view.view.seq,
            ));
            Ok(self.judgement)
        }

        fn poll_judge(
            &mut self,
            slot: usize,
            view: &ViewMsg,
            again: bool,
        ) -> Result<Option<Judgement>, String> {
            if !again {
                self.judge(slot, view)?;
                self.pending[slot] = self.defer_polls;
            }
            if self.pending[slot] > 0 {
                self.pending[slot] -= 1;
                return Ok(None);
            }
            Ok(Some(self.judgement))
        }

        fn wait_judge(&mut self, slot: usize, _view: &ViewMsg) -> Result<Judgement, String> {
            self.waited += 1;
            self.pending[slot] = 0;
            Ok(self.judgement)
        }

        fn checkpoint(&mut self, slot: usize, state: RunCheckpoint) -> Result<(), String> {
            self.calls
                .push(format!("checkpoint {slot} after {}", state.trials_done));
            self.checkpoints.push(state);
            Ok(())
        }
    }

    fn config(trials: u32) -> Config {
        let mut c = Config::default();
        c.experiment.trials = trials;
        c
    }

    fn collect(
        lp: &mut ExperimentLoop,
        env: &mut Fake,
    ) -> Result<Vec<TrialDone>, LoopError<String>> {
        let mut done = Vec::new();
        lp.run(env, |d| {
            done.push(*d);
            Ok(())
        })?;
        Ok(done)
    }

    #[test]
    fn a_judgement_that_comes_later_idles_its_slot_only_and_changes_no_number() {
        let lens: fn(usize, u32) -> u32 = |k, _| [4, 7, 10][k];
        // Trials 2 and 3 in the critical period: the judgements count.
        let mut c = config(3);
        c.social.b.first = 2;
        c.social.b.last = 3;
        let play = |defer_polls: u32, slots: usize| {
            let mut lp = ExperimentLoop::new(&c, Setting::B, &[1, 2, 3, 4, 5], slots);
            let mut env = Fake::new(slots, lens);
            env.defer_polls = defer_polls;
            let done = collect(&mut lp, &mut env).unwrap();
            let mut rows: Vec<(u32, u32, TrialOutcome)> =
                done.iter().map(|d| (d.run, d.trial, d.outcome)).collect();
            rows.sort_by_key(|r| (r.0, r.1));
            let mut judged: Vec<(u32, u32, u32, u64)> = env
                .judged
                .iter()
                .map(|&(_, run, trial, step, seq)| (run, trial, step, seq))
                .collect();
            judged.sort();
            let batches = env.calls.iter().filter(|c| c.starts_with("batch")).count();
            let idle_batches = env
                .calls
                .iter()
                .filter(|c| *c == "batch resets [] steps []")
                .count();
            (rows, judged, batches, env.waited, idle_batches)
        };
        let at_once = play(0, 1);
        let social: u32 = at_once.0.iter().map(|r| r.2.social_steps).sum();
        assert!(social > 0, "the judgements gave social rewards");
        // One slot: nothing else can step, so the loop waits for each late judgement.
        let one = play(2, 1);
        assert_eq!(one.0, at_once.0);
        assert_eq!(one.1, at_once.1);
        assert_eq!(one.3 as usize, one.1.len(), "waited once per judged step");
        assert_eq!(one.2, at_once.2, "and submitted no extra batch");
        // Three slots: the others step while one waits; same trials, same judged views.
        let three_at_once = play(0, 3);
        let three = play(2, 3);
        assert_eq!(three.0, three_at_once.0);
        assert_eq!(three.1, three_at_once.1);
        assert!(
            three.2 > three_at_once.2,
            "slots idled while their judgement was due: {} batches against {}",
            three.2,
            three_at_once.2
        );
        assert!(
            three.3 < one.3,
            "the loop waited less: {} against {}",
            three.3,
            one.3
        );
        assert_eq!(three.4, 0, "no batch without a step");
    }

    #[test]
    fn every_run_plays_every_trial_in_order_and_resets_on_its_own() {
        let mut lp = ExperimentLoop::new(&config(3), Setting::B, &[4, 5, 6], 2);
        // Slot 0's trials last 4 steps, slot 1's 7: the slots drift apart.
        let mut env = Fake::new(2, |k, _| if k == 0 { 4 } else { 7 });
        let done = collect(&mut lp, &mut env).unwrap();
        assert_eq!(done.len(), 9);
        for run in [4, 5, 6] {
            let trials: Vec<u32> = done
                .iter()
                .filter(|d| d.run == run)
                .map(|d| d.trial)
                .collect();
            assert_eq!(trials, vec![1, 2, 3], "run {run}");
        }
        // Slot 0 is free first and takes run 6.
        assert!(done.iter().filter(|d| d.run == 6).all(|d| d.slot == 0));
        assert!(done
            .iter()
            .all(|d| d.outcome.steps == if d.slot == 0 { 4 } else { 7 }));
        assert_eq!(lp.steps(), 4 * 3 * 2 + 7 * 3);
        assert!(lp.finished());
        // One batch advances all slots together, a reset being an entry of the batch:
        // slot 0 resets every 5 batches (ticks 0, 5, ..., 25), slot 1 every 8 (0, 8,
        // 16) and is idle from tick 24 on, when its run 5 is over; 30 batches in all.
        let batches = |what: &str| {
            env.calls
                .iter()
                .filter(|c| *c == &format!("batch {what}"))
                .count()
        };
        assert_eq!(batches("resets [0, 1] steps []"), 1);
        assert_eq!(batches("resets [] steps [0, 1]"), 17);
        assert_eq!(batches("resets [0] steps [1]"), 4);
        assert_eq!(batches("resets [1] steps [0]"), 2);
        assert_eq!(batches("resets [] steps [0]"), 5);
        assert_eq!(batches("resets [0] steps []"), 1);
        assert_eq!(env.steps, 30);
        assert!(env
            .calls
            .contains(&"reset 1 run 5 trial 3 social false".to_string()));
    }

    #[test]
    fn only_crossing_steps_are_judged_and_only_in_a_social_setting() {
        let mut lp = ExperimentLoop::new(&config(2), Setting::B, &[0], 1);
        let mut env = Fake::new(1, |_, _| 7);
        collect(&mut lp, &mut env).unwrap();
        // Steps 3 and 6 of each trial cross; the views are numbered by the world.
        assert_eq!(
            env.judged,
            vec![
                (0, 0, 1, 3, 1),
                (0, 0, 1, 6, 2),
                (0, 0, 2, 3, 3),
                (0, 0, 2, 6, 4)
            ]
        );
        let mut lp = ExperimentLoop::new(&config(2), Setting::None, &[0], 1);
        let mut env = Fake::new(1, |_, _| 7);
        collect(&mut lp, &mut env).unwrap();
        assert!(env.judged.is_empty(), "setting none asks for no judgement");
    }

    #[test]
    fn missing_judgements_in_the_critical_period_are_counted() {
        let mut c = config(3);
        c.social.b.first = 2;
        c.social.b.last = 2;
        let mut lp = ExperimentLoop::new(&c, Setting::B, &[0], 1);
        let mut env = Fake::new(1, |_, _| 7);
        env.judgement = Judgement::Missing;
        let done = collect(&mut lp, &mut env).unwrap();
        let missing: Vec<u32> = done.iter().map(|d| d.outcome.missing_affect).collect();
        assert_eq!(missing, vec![0, 2, 0]);
    }

    #[test]
    fn one_slot_and_many_slots_give_the_same_trials() {
        let records = |slots: usize| {
            let c = config(4);
            let mut lp = ExperimentLoop::new(&c, Setting::C, &[0, 1, 2, 3, 4], slots);
            let mut env = Fake::new(slots, |_, _| 9);
            let mut done = collect(&mut lp, &mut env).unwrap();
            done.sort_by_key(|d| (d.run, d.trial));
            done.iter()
                .map(|d| (d.run, d.trial, d.outcome))
                .collect::<Vec<_>>()
        };
        assert_eq!(records(1), records(3));
    }

    #[test]
    fn interleaved_loops_submit_before_the_other_learns_and_give_each_loops_trials() {
        let alone = |runs: &[u32], len: TrialLen| {
            let mut lp = ExperimentLoop::new(&config(3), Setting::B, runs, 2);
            let mut env = Fake::new(2, len);
            let done = collect(&mut lp, &mut env).unwrap();
            (done, env.judged)
        };
        let (len_a, len_b): (TrialLen, TrialLen) = (|_, _| 4, |k, _| 6 + k as u32);
        let log = Rc::new(RefCell::new(Vec::new()));
        let mut loops = [
            ExperimentLoop::new(&config(3), Setting::B, &[0, 1, 2], 2),
            ExperimentLoop::new(&config(3), Setting::B, &[3, 4], 2),
        ];
        let mut envs = [Fake::new(2, len_a), Fake::new(2, len_b)];
        for (i, env) in envs.iter_mut().enumerate() {
            env.log = Some((i, log.clone()));
        }
        let mut done: [Vec<TrialDone>; 2] = [Vec::new(), Vec::new()];
        run_interleaved(&mut loops, &mut envs, |i, d| {
            done[i].push(*d);
            Ok(())
        })
        .unwrap();
        // Each loop's trials (and judged steps) are those it gives alone.
        let strip = |v: &[TrialDone]| {
            v.iter()
                .map(|d| (d.slot, d.run, d.trial, d.outcome))
                .collect::<Vec<_>>()
        };
        let (a, judged_a) = alone(&[0, 1, 2], len_a);
        let (b, judged_b) = alone(&[3, 4], len_b);
        assert_eq!(strip(&done[0]), strip(&a));
        assert_eq!(strip(&done[1]), strip(&b));
        assert_eq!(envs[0].judged, judged_a);
        assert_eq!(envs[1].judged, judged_b);
        // Both start, then each loop's batch is submitted before the other loop steps
        // (learns): A's world works while B learns.
        let log = log.borrow();
        assert_eq!(
            log[..4],
            [(0, "submit"), (1, "submit"), (0, "step"), (0, "submit")]
        );
        // While both play, no loop steps right after its own submit.
        let b_last = log.iter().rposition(|e| e.0 == 1).unwrap();
        for w in log[..b_last].windows(2) {
            assert!(
                !(w[0].1 == "submit" && w[1] == (w[0].0, "step")),
                "loop {} stepped right after submitting",
                w[0].0
            );
        }
        let steps = |i: usize| log.iter().filter(|e| **e == (i, "step")).count() as u64;
        assert_eq!(steps(0), envs[0].steps);
        assert_eq!(steps(1), envs[1].steps);
        assert!(envs[0].steps > 10 && envs[1].steps > 10);
    }

    #[test]
    fn a_paused_run_goes_on_from_its_next_trial() {
        let c = config(5);
        let mut lp = ExperimentLoop::new(&c, Setting::A, &[3, 4], 2).pausing_after(2);
        let mut env = Fake::new(2, |_, _| 4);
        let done = collect(&mut lp, &mut env).unwrap();
        let got: Vec<(u32, u32)> = done.iter().map(|d| (d.run, d.trial)).collect();
        assert_eq!(got, vec![(3, 1), (4, 1), (3, 2), (4, 2)]);
        assert!(lp.finished());
        let paused = lp.take_paused();
        let got: Vec<(u32, u32)> = paused.iter().map(|p| (p.run, p.trials_done)).collect();
        assert_eq!(got, vec![(3, 2), (4, 2)]);
        let mut lp = ExperimentLoop::resuming(&c, Setting::A, paused, 1);
        let mut env = Fake::new(1, |_, _| 4);
        let done = collect(&mut lp, &mut env).unwrap();
        let got: Vec<(u32, u32)> = done.iter().map(|d| (d.run, d.trial)).collect();
        assert_eq!(got, vec![(3, 3), (3, 4), (3, 5), (4, 3), (4, 4), (4, 5)]);
        assert!(env
            .calls
            .contains(&"reset 0 run 4 trial 3 social false".to_string()));
        assert!(!env
            .calls
            .iter()
            .any(|c| c.contains("trial 1 ") || c.contains("trial 2 ")));
        assert_eq!(lp.steps(), 6 * 4);
        // A run paused after its last trial is done.
        let mut lp = ExperimentLoop::new(&c, Setting::A, &[0], 1).pausing_after(5);
        collect(&mut lp, &mut Fake::new(1, |_, _| 3)).unwrap();
        let lp = ExperimentLoop::resuming(&c, Setting::A, lp.take_paused(), 1);
        assert!(lp.finished());
    }

    /// The learner of `run` after it played `pause` trials: started in `start`, forked
    /// into `then` after `fork` trials.
    fn learner_after(
        c: &Config,
        start: Setting,
        fork: u32,
        then: Setting,
        pause: u32,
    ) -> PausedRun {
        let mut lp = ExperimentLoop::new(c, start, &[9], 1).pausing_after(fork);
        collect(&mut lp, &mut Fake::new(1, |_, _| 6)).unwrap();
        let forked: Vec<PausedRun> = lp.take_paused().iter().map(|p| p.fork(c, then)).collect();
        let mut lp = ExperimentLoop::resuming(c, then, forked, 1).pausing_after(pause);
        collect(&mut lp, &mut Fake::new(1, |_, _| 6)).unwrap();
        lp.take_paused().pop().unwrap()
    }

    #[test]
    fn a_fork_plays_what_the_other_setting_plays_in_the_trials_they_share() {
        let mut c = config(6);
        c.social.a.first = 5;
        c.social.a.last = 6;
        c.social.b.first = 3;
        c.social.b.last = 6;
        let s = [0.3; 24];
        let values = |p: &PausedRun| (p.learner.values(&s), p.learner.probabilities(&s));
        // A run of b, and one of a forked into b after 2 trials: they share trials 1-2.
        let b = learner_after(&c, Setting::B, 1, Setting::B, 4);
        let a_then_b = learner_after(&c, Setting::A, 2, Setting::B, 4);
        assert_eq!(a_then_b.trials_done, 4);
        assert_eq!(values(&a_then_b), values(&b));
        // Forked after trial 3, b's first social trial, a's run is not b's.
        let a_then_b = learner_after(&c, Setting::A, 3, Setting::B, 4);
        assert_ne!(values(&a_then_b), values(&b));
    }

    #[test]
    fn a_run_restored_from_its_checkpoint_plays_on_as_if_it_never_stopped() {
        let c = config(9);
        let s = [0.3; 24];
        let values = |p: &PausedRun| (p.learner.values(&s), p.learner.probabilities(&s));
        let mut lp = ExperimentLoop::new(&c, Setting::B, &[2], 1)
            .with_checkpoints(3)
            .pausing_after(8);
        let mut env = Fake::new(1, |_, _| 8);
        let whole = collect(&mut lp, &mut env).unwrap();
        let uninterrupted = lp.take_paused().pop().unwrap();
        let after: Vec<u32> = env.checkpoints.iter().map(|c| c.trials_done).collect();
        assert_eq!(after, vec![3, 6]);
        // Handed over after the trial's record and before the next trial's reset.
        let at = env
            .calls
            .iter()
            .position(|c| c == "checkpoint 0 after 3")
            .unwrap();
        assert_eq!(env.calls[at + 1], "reset 0 run 2 trial 4 social false");
        // Steps 3 and 6 of each 8-step trial are judged: 12 views in 6 trials.
        let state = &env.checkpoints[1];
        assert_eq!(state.judged.len(), 12);
        assert_eq!((state.judged[11].trial, state.judged[11].step), (6, 6));
        let state = RunCheckpoint::decode(&state.encode(1, "v"), 1, "v").unwrap();
        let paused = PausedRun::from_checkpoint(&c, &state).unwrap();
        let mut lp = ExperimentLoop::resuming(&c, Setting::B, vec![paused], 1)
            .with_checkpoints(3)
            .pausing_after(8);
        let mut again = Fake::new(1, |_, _| 8);
        let rest = collect(&mut lp, &mut again).unwrap();
        let key = |d: &TrialDone| (d.run, d.trial, d.outcome);
        assert_eq!(
            rest.iter().map(key).collect::<Vec<_>>(),
            whole[6..].iter().map(key).collect::<Vec<_>>()
        );
        let restored = lp.take_paused().pop().unwrap();
        // The same networks and random numbers: its actions, hence its learning, were
        // those of the uninterrupted run.
        assert_eq!(values(&restored), values(&uninterrupted));
        // The same views (the environment numbers them afresh).
        let seen = |p: &PausedRun| {
            p.judged
                .iter()
                .map(|v| (v.trial, v.step, v.action))
                .collect::<Vec<_>>()
        };
        assert_eq!(seen(&restored), seen(&uninterrupted));
        let mut bad = state.clone();
        bad.learner.truncate(10);
        assert!(PausedRun::from_checkpoint(&c, &bad)
            .err()
            .unwrap()
            .contains("cut short"));
        let mut other = c.clone();
        other.agent.hidden = 8;
        let e = PausedRun::from_checkpoint(&other, &state).err().unwrap();
        assert!(e.contains("hidden units"), "{e}");
    }

    #[test]
    fn an_environment_error_stops_the_loop_with_that_error() {
        let mut lp = ExperimentLoop::new(&config(2), Setting::A, &[0], 1);
        let mut env = Fake::new(1, |_, _| 50);
        env.fail_at_step = Some(10);
        let e = collect(&mut lp, &mut env).unwrap_err();
        assert_eq!(e.to_string(), "the world died");
    }

    #[test]
    fn a_diverged_agent_stops_the_loop_with_one_line() {
        let mut c = config(5);
        // A learning rate this large sends the networks to infinity at once.
        c.agent.learning_rate_start = 1e30;
        c.agent.learning_rate_end = 1e30;
        let mut lp = ExperimentLoop::new(&c, Setting::None, &[7], 1);
        let mut env = Fake::new(1, |_, _| 5);
        let mut seen = 0;
        let e = lp
            .run(&mut env, |_| {
                seen += 1;
                Ok(())
            })
            .unwrap_err();
        assert!(matches!(e, LoopError::Diverged { run: 7, .. }), "{e}");
        assert!(e
            .to_string()
            .starts_with("the agent diverged in run 7, trial "));
        assert!(!e.to_string().contains('\n'));
        assert!(seen < 5, "the loop went on after the divergence");
    }
}
