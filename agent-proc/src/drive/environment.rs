//! The world process and the affect process over iceoryx2 as the [`Environment`] of the
//! experiment loop: a loop step is one batch of the step service, a judged step one
//! answer of the slot's affect inbox.

use super::affect_inbox::{AffectInbox, Patience, ViewKey, DETERMINISTIC_STALL};
use super::pending_writer::PendingWriter;
use super::step_client::StepClient;
use super::DriveError;
use crate::agent::Judgement;
use crate::checkpoint::RunCheckpoint;
use crate::experiment_loop::{Environment, SlotAct, StepOutcome};
use affectrl_ipc::{self as ipc, IoxNode};
use affectrl_shared::messages::{Act, ActKind, SourceKind, ViewMsg, LINEAGE_WHOLE};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Where one slot (one agent of the pair) is in its trial, as the world was told.
#[derive(Debug, Clone, Copy, Default)]
struct SlotTrial {
    run: u32,
    trial: u32,
    step: u32,
    social_on: u8,
}

/// The world process and the affect process's answers for the agents of one pair, over
/// iceoryx2: the environment of the experiment loop (one slot per agent). Each loop
/// step is one batch (one request of N acts, one response of N transitions); a slot's
/// judgement is its own agent's affect answer.
pub struct IpcEnvironment<'a, 'n> {
    pub client: &'a mut StepClient<'n>,
    /// One inbox per slot (agent `first + slot`).
    pub inboxes: &'a mut [AffectInbox],
    pub node: &'n IoxNode,
    slots: Vec<SlotTrial>,
    /// The slots in the current batch, in entry order (made once: no allocation).
    entries: Vec<usize>,
    pub affect_timeout: Duration,
    /// Pace of a step in a social cell during a critical period with a live source.
    pub social_step: Duration,
    /// The configured source (`affect.source`) is live: pace from the first step on,
    /// not only once a live sample has arrived.
    pub live_configured: bool,
    /// A social setting: the world publishes the views of crossing steps and the loop
    /// asks for their judgement (in setting none nothing is published or judged).
    pub wants_views: bool,
    /// Which copy of the run's affect source judges the views (`Act::lineage`).
    pub lineage: u8,
    pub crossings: u64,
    /// Steps slowed to `social_step` for a live source.
    pub paced_steps: u64,
    /// Set when another learner thread of the process failed: stop at the next step.
    abort: Option<&'a AtomicBool>,
    /// When the current batch was sent (a paced step lasts `social_step` from it).
    sent_at: Instant,
    /// Where the runs' checkpoints go (none: dropped): the writer thread of the
    /// learner thread, which writes them whole.
    checkpoints: Option<&'a PendingWriter>,
    /// The trials settings share: each checkpoint is written once for each of these
    /// settings (the run is the same run in each; setting none's holds no views, as
    /// its source is shown none). Empty: for the checkpoint's own setting.
    pub checkpoint_as: &'a [affectrl_shared::config::Setting],
}

impl<'a, 'n> IpcEnvironment<'a, 'n> {
    pub fn new(
        client: &'a mut StepClient<'n>,
        inboxes: &'a mut [AffectInbox],
        node: &'n IoxNode,
        affect_timeout: Duration,
        social_step: Duration,
        live_configured: bool,
        wants_views: bool,
    ) -> IpcEnvironment<'a, 'n> {
        let n = inboxes.len();
        IpcEnvironment {
            client,
            inboxes,
            node,
            slots: vec![SlotTrial::default(); n],
            entries: Vec::with_capacity(n),
            affect_timeout,
            social_step,
            live_configured,
            wants_views,
            lineage: LINEAGE_WHOLE,
            crossings: 0,
            paced_steps: 0,
            abort: None,
            sent_at: Instant::now(),
            checkpoints: None,
            checkpoint_as: &[],
        }
    }

    /// Hand each run's checkpoints to `writer`, which writes them as pending
    /// checkpoints (the launcher takes them once their trial's row is on disk).
    pub fn with_checkpoints(mut self, writer: Option<&'a PendingWriter>) -> IpcEnvironment<'a, 'n> {
        self.checkpoints = writer;
        self
    }

    /// Stop (as by a signal) at the next step once `abort` is set.
    pub fn with_abort(mut self, abort: &'a AtomicBool) -> IpcEnvironment<'a, 'n> {
        self.abort = Some(abort);
        self
    }

    fn live(&self, slot: usize) -> bool {
        self.live_configured
            || self.inboxes[slot]
                .last_source
                .is_some_and(SourceKind::is_live)
    }
}

impl Environment for IpcEnvironment<'_, '_> {
    type Error = DriveError;

    fn submit(&mut self, acts: &[SlotAct]) -> Result<(), DriveError> {
        if ipc::stop_requested() || self.abort.is_some_and(|a| a.load(Ordering::Relaxed)) {
            return Err(DriveError::Stopped);
        }
        // A study's pause: between two steps.
        crate::hold::wait_while_held().map_err(|_| DriveError::Stopped)?;
        self.entries.clear();
        for (k, act) in acts.iter().enumerate() {
            let slot = &mut self.slots[k];
            match *act {
                SlotAct::Idle => continue,
                SlotAct::Reset(start) => {
                    *slot = SlotTrial {
                        run: start.run,
                        trial: start.trial,
                        step: 0,
                        social_on: u8::from(start.social_on),
                    };
                }
                SlotAct::Step(_) => slot.step += 1,
            }
            self.entries.push(k);
        }
        if self.entries.is_empty() {
            return Ok(());
        }
        self.sent_at = Instant::now();
        let (entries, slots) = (&self.entries, &self.slots);
        let wants_views = u8::from(self.wants_views);
        let lineage = self.lineage;
        self.client.send(entries.len(), |i| {
            let k = entries[i];
            let s = slots[k];
            let (kind, action) = match acts[k] {
                SlotAct::Step(a) => (ActKind::Step, a as u8),
                _ => (ActKind::Reset, 0),
            };
            (
                k,
                Act {
                    run: s.run,
                    trial: s.trial,
                    step: s.step,
                    kind: kind as u8,
                    action,
                    social_on: s.social_on,
                    wants_views,
                    lineage,
                    ..Default::default()
                },
            )
        })
    }

    fn step(&mut self, _acts: &[SlotAct], outcomes: &mut [StepOutcome]) -> Result<(), DriveError> {
        if self.entries.is_empty() {
            return Ok(());
        }
        let (entries, slots) = (&self.entries, &self.slots);
        let mut pace = false;
        let inboxes = &*self.inboxes;
        let live_configured = self.live_configured;
        let wants_views = self.wants_views;
        let mut paced = 0u64;
        self.client.receive(|i, t| {
            let k = entries[i];
            let s = slots[k];
            if (t.run, t.trial, t.step) != (s.run, s.trial, s.step) {
                return Err(DriveError::Failed(format!(
                    "world answered step {} of run {} trial {} of agent {} with run {} trial {} step {}",
                    s.step, s.run, s.trial, t.agent, t.run, t.trial, t.step
                )));
            }
            if t.crossing == 1 && wants_views && t.view_seq == 0 {
                return Err(DriveError::Failed(format!(
                    "world flagged step {} of agent {} as crossing but published no view",
                    s.step, t.agent
                )));
            }
            // A live source: the world slows while the agent is in a social cell
            // during a critical period, so a person can react (docs/model.md §10 "Live
            // sources"). One paced agent paces its whole batch.
            if s.step > 0
                && s.social_on == 1
                && t.in_social == 1
                && (live_configured || inboxes[k].last_source.is_some_and(SourceKind::is_live))
            {
                paced += 1;
                pace = true;
            }
            outcomes[k] = StepOutcome {
                percept: t.percept,
                pose: t.pose,
                reward: t.reward,
                food: t.food == 1,
                capped: t.capped == 1,
                step: t.step,
                crossing: t.crossing == 1,
                in_social: t.in_social == 1,
                view_seq: t.view_seq,
            };
            Ok(())
        })?;
        self.paced_steps += paced;
        if pace {
            let left = self.social_step.saturating_sub(self.sent_at.elapsed());
            if !left.is_zero() {
                std::thread::sleep(left);
            }
        }
        Ok(())
    }

    fn judge(&mut self, slot: usize, view: &ViewMsg) -> Result<Judgement, DriveError> {
        self.crossings += 1;
        self.wait_judge(slot, view)
    }

    /// A deterministic source's answer is taken when it is there, so the loop's other
    /// agents step while the affect process judges; a live source's is waited for at
    /// once (its patience runs from the step).
    fn poll_judge(
        &mut self,
        slot: usize,
        view: &ViewMsg,
        again: bool,
    ) -> Result<Option<Judgement>, DriveError> {
        if !again {
            self.crossings += 1;
        }
        if self.live(slot) {
            return self.wait_judge(slot, view).map(Some);
        }
        self.inboxes[slot].try_judgement(view_key(view))
    }

    fn wait_judge(&mut self, slot: usize, view: &ViewMsg) -> Result<Judgement, DriveError> {
        let want = view_key(view);
        let patience = if self.live(slot) {
            Patience::Live(self.affect_timeout)
        } else {
            Patience::Deterministic(DETERMINISTIC_STALL.max(self.affect_timeout))
        };
        self.inboxes[slot].judgement(self.node, want, patience)
    }

    /// Every `checkpoint.every_trials` trials, after the trial's record was published:
    /// the run's state as a pending checkpoint (written whole; the launcher makes it the
    /// run's checkpoint once trials.csv holds the trial and is synced).
    fn checkpoint(&mut self, _slot: usize, state: RunCheckpoint) -> Result<(), DriveError> {
        let Some(writer) = self.checkpoints else {
            return Ok(());
        };
        if self.checkpoint_as.is_empty() {
            return writer.write(state);
        }
        for &setting in self.checkpoint_as {
            writer.write(state.as_setting(setting))?;
        }
        Ok(())
    }
}

fn view_key(view: &ViewMsg) -> ViewKey {
    ViewKey {
        view_seq: view.view.seq,
        run: view.run,
        trial: view.view.trial,
        step: view.view.step,
    }
}
