//! One learner thread of the agent process, in its steps: open its ports
//! ([`Ports::open`]), wait for its peers ([`Ports::wait_for_peers`]), play its runs
//! phase by phase publishing a record per trial ([`Plan::play_phases`]), then publish each
//! agent's last record, tell the world to quit if it is the last thread, and add up its
//! waits ([`Ports::finish`]).

use super::affect_inbox::AffectInbox;
use super::environment::IpcEnvironment;
use super::options::{split_groups, DriveOptions, Group};
use super::pending_writer::PendingWriter;
use super::step_client::StepClient;
use super::{DriveError, DriveSummary};
use crate::checkpoint::CheckpointFiles;
use crate::experiment_loop::{run_interleaved, ExperimentLoop, LoopError, PausedRun, TrialDone};
use affectrl_ipc::{
    self as ipc, EventService, IoxNode, Notifier, PubSub, Publisher, Rejections, Session,
};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::messages::{
    Act, ActKind, TrialRecordMsg, ViewMsg, LINEAGE_SHARED, LINEAGE_WHOLE, RECORD_DONE, RECORD_TRIAL,
};
use iceoryx2::prelude::PortFactory;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// What the learner threads share: how many are still playing (the last one tells the
/// world to quit) and whether one failed (the others stop).
pub(super) struct LearnerThreads {
    playing: AtomicUsize,
    pub(super) abort: AtomicBool,
}

impl LearnerThreads {
    pub(super) fn new(threads: usize) -> LearnerThreads {
        LearnerThreads {
            playing: AtomicUsize::new(threads),
            abort: AtomicBool::new(false),
        }
    }
}

/// What one learner thread did.
pub(super) struct GroupEnd {
    pub(super) summary: DriveSummary,
    pub(super) rejections: Rejections,
    /// `ipc::allocations()` before its first step.
    pub(super) allocations_at_start: u64,
}

/// One learner thread: play `group.runs` with agents `group.first..` of the pair.
pub(super) fn drive_group(
    session: &Session,
    config: &Config,
    options: &DriveOptions,
    group: &Group,
    threads: &LearnerThreads,
) -> Result<GroupEnd, DriveError> {
    let plan = Plan::new(config, options, group);
    // Every thread's node has the pair's agent name: the world watches that name.
    let node = session.node(&format!("agent{}", options.agent))?;
    let mut ports = Ports::open(&node, session, &plan)?;
    ports.wait_for_peers(session, &plan)?;

    let started = Instant::now();
    let mut tally = Tally::new(plan.count);
    let allocations_at_start = ipc::allocations();
    let played = plan.play_phases(&mut ports, &node, &threads.abort, &mut tally)?;
    for inbox in &mut ports.inboxes {
        inbox.drain_remaining()?;
    }
    let wall_s = started.elapsed().as_secs_f64();
    let (summary, rejections) = ports.finish(&plan, played, &mut tally, wall_s, threads)?;
    Ok(GroupEnd {
        summary,
        rejections,
        allocations_at_start,
    })
}

/// [`ipc::wait_until`], a stop signal meaning [`DriveError::Stopped`].
fn wait_for_peer(
    timeout: Duration,
    what: &str,
    ready: impl FnMut() -> bool,
) -> Result<(), DriveError> {
    ipc::wait_until(timeout, what, ready).map_err(|e| {
        if e.is_stop() || ipc::stop_requested() {
            DriveError::Stopped
        } else {
            DriveError::Ipc(e)
        }
    })
}

/// What one learner thread plays: its agents, the halves they take turns in, and the
/// settings of its phases.
struct Plan<'a> {
    config: &'a Config,
    options: &'a DriveOptions,
    /// The pair's first agent (names its services and nodes).
    pair: u32,
    /// This thread's first agent and their number.
    first: u32,
    count: u32,
    /// Two halves taking turns (`run_interleaved`): one's batch is in the world while
    /// the thread learns the other's (one half without `overlap`).
    halves: Vec<Group>,
    /// The config's setting (the lead's when settings share their first trials).
    setting: Setting,
    /// Settings share their first `shared_trials` trials: phase 0 plays them once.
    sharing: bool,
}

impl<'a> Plan<'a> {
    fn new(config: &'a Config, options: &'a DriveOptions, group: &Group) -> Plan<'a> {
        let count = group.count.max(1);
        let halves = split_groups(
            group.first,
            count,
            if options.overlap { 2 } else { 1 },
            &group.runs,
        );
        Plan {
            config,
            options,
            pair: options.agent,
            first: group.first,
            count,
            halves,
            setting: config.experiment.setting,
            sharing: options.share.len() > 1
                && options.shared_trials > 0
                && options.alone.is_empty(),
        }
    }

    /// A social setting: the affect process is waited for at the start.
    fn social(&self) -> bool {
        self.setting != Setting::None
    }

    /// The phases, each a setting and the lineage of its views. Sharing: the lead plays
    /// the shared trials of every run, recorded under each shared setting, and the runs
    /// pause after them; then each setting plays the rest. A restarted pair of such a
    /// session (`alone`): each setting plays its runs whole. Else one phase.
    fn phases(&self) -> Vec<(Setting, u8)> {
        let mut phases = Vec::new();
        if !self.options.alone.is_empty() {
            // A restarted pair: each setting's runs whole, judged by the copy of each
            // run's source that the rest of the run in that setting has.
            phases.extend(
                self.options
                    .alone
                    .iter()
                    .map(|(s, _)| (*s, s.rest_lineage())),
            );
        } else if self.sharing {
            phases.push((self.setting, LINEAGE_SHARED));
            phases.extend(self.options.share.iter().map(|&s| (s, s.rest_lineage())));
        } else {
            phases.push((self.setting, LINEAGE_WHOLE));
        }
        phases
    }

    /// Play every phase on the thread's halves, publishing a record per trial (one per
    /// recorded setting). A loop error ends the play.
    fn play_phases<'n>(
        &self,
        ports: &mut Ports<'n>,
        node: &'n IoxNode,
        abort: &AtomicBool,
        tally: &mut Tally,
    ) -> Result<Played, DriveError> {
        let config = self.config;
        let social_step = Duration::from_secs_f64(config.affect.social_step_s);
        let live_configured = config.affect.source.is_live();
        let Ports {
            clients,
            inboxes,
            results,
            ..
        } = ports;
        // The checkpoints are written by a thread of their own: the disk's fsyncs do not
        // hold the learner.
        let writer = self
            .checkpoints()
            .map(|f| PendingWriter::start(f.clone()))
            .transpose()?;
        let mut envs = Vec::with_capacity(self.halves.len());
        let mut rest: &mut [AffectInbox] = inboxes;
        for (client, h) in clients.iter_mut().zip(&self.halves) {
            let (mine, others) = std::mem::take(&mut rest).split_at_mut(h.count as usize);
            rest = others;
            envs.push(
                IpcEnvironment::new(
                    client,
                    mine,
                    node,
                    self.options.affect_timeout,
                    social_step,
                    live_configured,
                    self.social(),
                )
                .with_abort(abort)
                .with_checkpoints(writer.as_ref()),
            );
        }
        let mut played = Played::default();
        let phases = self.phases();
        let mut paused: Vec<Vec<PausedRun>> = self.halves.iter().map(|_| Vec::new()).collect();
        let mut result = Ok(());
        for (i, &(phase_setting, lineage)) in phases.iter().enumerate() {
            let first_of_shared = self.sharing && i == 0;
            let mut loops = self.loops(i, phase_setting, &paused);
            for env in envs.iter_mut() {
                env.wants_views = phase_setting != Setting::None;
                env.lineage = lineage;
                // The shared trials' checkpoints are each shared setting's.
                env.checkpoint_as = if first_of_shared {
                    &self.options.share
                } else {
                    &[]
                };
            }
            let record_settings: &[Setting] = if first_of_shared {
                &self.options.share
            } else {
                std::slice::from_ref(&phases[i].0)
            };
            result = run_interleaved(&mut loops, &mut envs, |half, done: &TrialDone| {
                let k = (self.halves[half].first - self.first) as usize + done.slot;
                tally.total_steps[k] += u64::from(done.outcome.steps);
                if done.trial == config.experiment.trials {
                    // The launcher removes a finished run's pending checkpoints at its
                    // last row: they are all on disk before it.
                    if let Some(w) = &writer {
                        w.flush()?;
                    }
                }
                for &record_setting in record_settings {
                    tally.record_seq[k] += 1;
                    results.publish(TrialRecordMsg {
                        seq: tally.record_seq[k],
                        wall_s: done.wall_s,
                        total_steps: tally.total_steps[k],
                        agent: self.first + k as u32,
                        run: done.run,
                        trial: done.trial,
                        steps: done.outcome.steps,
                        social_steps: done.outcome.social_steps,
                        missing_affect: done.outcome.missing_affect,
                        kind: RECORD_TRIAL,
                        setting: setting_index(record_setting),
                        censored: u8::from(done.outcome.censored),
                        _pad: [0; 5],
                    })?;
                    played.trials += 1;
                    played.runs += u32::from(done.trial == config.experiment.trials);
                }
                Ok(())
            });
            if result.is_err() {
                break;
            }
            if first_of_shared {
                for (p, lp) in paused.iter_mut().zip(loops.iter_mut()) {
                    *p = lp.take_paused();
                }
            }
        }
        played.crossings = envs.iter().map(|e| e.crossings).sum();
        played.paced_steps = envs.iter().map(|e| e.paced_steps).sum();
        if let (Ok(()), Some(w)) = (&result, &writer) {
            w.flush()?;
        }
        match result {
            Ok(()) => Ok(played),
            Err(LoopError::Env(e)) => Err(e),
            Err(LoopError::Diverged { run, trial }) => {
                Err(DriveError::Diverged(LoopError::Diverged { run, trial }))
            }
        }
    }

    /// The experiment loops of phase `i`, one per half: fresh runs (or runs going on
    /// from their checkpoints), or (after the shared trials) copies of the paused runs
    /// going on in `phase_setting`.
    fn loops(
        &self,
        i: usize,
        phase_setting: Setting,
        paused: &[Vec<PausedRun>],
    ) -> Vec<ExperimentLoop> {
        let config = self.config;
        let every = self.checkpoints().map_or(0, |f| f.every);
        self.halves
            .iter()
            .zip(paused)
            .map(|(h, p)| {
                let lp = if self.sharing && i > 0 {
                    let forks = p.iter().map(|r| r.fork(config, phase_setting)).collect();
                    ExperimentLoop::resuming(config, phase_setting, forks, h.count as usize)
                        .with_checkpoints(every)
                } else if self.sharing {
                    // The shared trials start afresh (a run with a checkpoint is not
                    // shared); their checkpoints are written for every shared setting.
                    ExperimentLoop::new(config, phase_setting, &h.runs, h.count as usize)
                        .with_checkpoints(every)
                } else {
                    let runs: Vec<u32> = match self.options.alone.get(i) {
                        Some((_, mine)) => h
                            .runs
                            .iter()
                            .copied()
                            .filter(|r| mine.contains(r))
                            .collect(),
                        None => h.runs.clone(),
                    };
                    let lp = ExperimentLoop::new(config, phase_setting, &runs, h.count as usize);
                    match self.checkpoints() {
                        Some(files) => lp
                            .with_checkpoints(files.every)
                            .going_on_from(self.runs_from_checkpoints(files, phase_setting, &runs)),
                        _ => lp,
                    }
                };
                let lp = lp.with_first_agent(h.first);
                if self.sharing && i == 0 {
                    lp.pausing_after(self.options.shared_trials)
                } else {
                    lp
                }
            })
            .collect()
    }
}

impl Plan<'_> {
    /// Where the runs' checkpoints are.
    fn checkpoints(&self) -> Option<&CheckpointFiles> {
        self.options.checkpoints.as_ref()
    }

    /// The runs of `runs` that go on from their checkpoints. One that does not read is
    /// reported in one line and its run plays from its first trial (the launcher takes
    /// the trials it has already as replayed).
    fn runs_from_checkpoints(
        &self,
        files: &CheckpointFiles,
        setting: Setting,
        runs: &[u32],
    ) -> Vec<PausedRun> {
        let mut paused = Vec::new();
        for &run in runs {
            let state = files.read(setting, run).and_then(|state| {
                state
                    .map(|s| PausedRun::from_checkpoint(self.config, &s))
                    .transpose()
            });
            match state {
                Ok(Some(p)) => paused.push(p),
                Ok(None) => {}
                Err(why) => affectrl_ipc::say!(
                    "agent-proc {}: {why}; setting {setting} run {run} starts again from its first trial",
                    self.pair
                ),
            }
        }
        paused
    }
}

/// What the play of a thread's phases counted.
#[derive(Debug, Default)]
struct Played {
    runs: u32,
    trials: u32,
    crossings: u64,
    paced_steps: u64,
}

/// Per agent of the thread: its records' sequence numbers and its steps so far.
struct Tally {
    record_seq: Vec<u64>,
    total_steps: Vec<u64>,
}

impl Tally {
    fn new(count: u32) -> Tally {
        Tally {
            record_seq: vec![0; count as usize],
            total_steps: vec![0; count as usize],
        }
    }
}

fn setting_index(s: Setting) -> u8 {
    Setting::ALL.iter().position(|x| *x == s).unwrap_or(0) as u8
}

/// The session's results service as a learner thread publishes its trial records to it.
struct RecordPublisher {
    service: PubSub<TrialRecordMsg>,
    event: EventService,
    records: Publisher<TrialRecordMsg>,
    notifier: Notifier,
    /// When the publisher existed ([`ipc::monotonic_ns`]): the launcher's
    /// acknowledgement must not be older ([`ipc::records_connected_at`]).
    created_ns: u64,
}

impl RecordPublisher {
    fn open(node: &IoxNode, session: &Session) -> Result<RecordPublisher, DriveError> {
        let service = ipc::results_service(node, session)?;
        let event = ipc::results_event(node, session)?;
        let records = service
            .publisher_builder()
            .create()
            .map_err(ipc::err("creating the results publisher"))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(ipc::err("creating the results notifier"))?;
        Ok(RecordPublisher {
            service,
            event,
            records,
            notifier,
            created_ns: ipc::monotonic_ns(),
        })
    }

    /// Has the launcher subscribed (to the records and to their wake-ups)?
    fn launcher_subscribed(&self) -> bool {
        self.service.dynamic_config().number_of_subscribers() > 0
            && self.event.dynamic_config().number_of_listeners() > 0
    }

    /// Has the launcher connected its subscriber to this publisher? Until then a
    /// record could be lost (`affectrl_ipc::records_ack`).
    fn launcher_connected(&self, session: &Session) -> bool {
        ipc::records_connected_at(session).is_some_and(|at| at >= self.created_ns)
    }

    fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    fn publish(&self, m: TrialRecordMsg) -> Result<(), DriveError> {
        self.records
            .send_copy(m)
            .map_err(DriveError::PublishRecord)?;
        ipc::notify(&self.notifier)?;
        Ok(())
    }
}

/// A learner thread's ports: a step client per half, an affect inbox and a view service
/// per agent, and the results publisher.
struct Ports<'n> {
    clients: Vec<StepClient<'n>>,
    inboxes: Vec<AffectInbox>,
    results: RecordPublisher,
    views: Vec<PubSub<ViewMsg>>,
}

impl<'n> Ports<'n> {
    fn open(
        node: &'n IoxNode,
        session: &Session,
        plan: &Plan<'_>,
    ) -> Result<Ports<'n>, DriveError> {
        let (pair, first, count, wait) = (plan.pair, plan.first, plan.count, plan.options.wait);
        let clients = plan
            .halves
            .iter()
            .map(|h| StepClient::open_in(node, session, pair, h.first, h.count, wait))
            .collect::<Result<Vec<_>, _>>()?;
        let inboxes = (first..first + count)
            .map(|k| {
                AffectInbox::open(node, session, k, wait).map(|mut inbox| {
                    inbox.supervised = plan.config.supervise.max_restarts > 0;
                    inbox
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let results = RecordPublisher::open(node, session)?;
        let views = (first..first + count)
            .map(|k| ipc::view_service(node, session, k))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Ports {
            clients,
            inboxes,
            results,
            views,
        })
    }

    /// Wait for the peers: the world, the launcher (subscribed, and connected to this
    /// thread's record publisher), the clients to hold for, and (social settings) the
    /// affect process, which may also come later.
    fn wait_for_peers(&self, session: &Session, plan: &Plan<'_>) -> Result<(), DriveError> {
        let (options, pair) = (plan.options, plan.pair);
        wait_for_peer(
            options.connect_timeout,
            &format!("world-proc {pair} to connect"),
            // The halves' clients share the one step service: one of them can tell.
            || self.clients[0].world_connected(),
        )?;
        if !options.without_results {
            wait_for_peer(
                options.connect_timeout,
                "the launcher to subscribe to the results",
                || self.results.launcher_subscribed(),
            )?;
            // The launcher acknowledges once every port of the session is connected
            // (and, after a restart of this pair, once it sees its new publisher).
            wait_for_peer(
                options.connect_timeout,
                "the launcher to connect to the results publisher",
                || self.results.launcher_connected(session),
            )?;
        }
        if options.hold_for_clients > 0 {
            let want = options.hold_for_clients as usize + usize::from(!options.without_results);
            if plan.first == pair {
                affectrl_ipc::say!(
                    "agent-proc {pair}: holding the first step until {} clients subscribe to the results",
                    options.hold_for_clients
                );
            }
            wait_for_peer(
                options.connect_timeout,
                &format!(
                    "{} clients to subscribe to the results (--hold-for-clients)",
                    options.hold_for_clients
                ),
                || self.results.subscribers() >= want,
            )?;
        }
        if plan.social() {
            let ok = ipc::wait_until(options.connect_timeout, "an affect process", || {
                self.inboxes.iter().all(|i| i.publishers() > 0)
                    && self
                        .views
                        .iter()
                        .all(|v| v.dynamic_config().number_of_subscribers() > 0)
            });
            if ipc::stop_requested() {
                return Err(DriveError::Stopped);
            }
            if ok.is_err() {
                affectrl_ipc::say!(
                    "agent-proc {pair}: no affect process connected within {:?}; judged steps count as missing until one does",
                    options.connect_timeout
                );
            }
        }
        Ok(())
    }

    /// After the play: each agent's last record (`RECORD_DONE`), the world told to quit
    /// if this is the last of the `threads` to finish, and the thread's summary with its
    /// waits and rejections.
    fn finish(
        &mut self,
        plan: &Plan<'_>,
        played: Played,
        tally: &mut Tally,
        wall_s: f64,
        threads: &LearnerThreads,
    ) -> Result<(DriveSummary, Rejections), DriveError> {
        let mut summary = DriveSummary {
            runs: played.runs,
            trials: played.trials,
            steps: tally.total_steps.iter().sum(),
            crossings: played.crossings,
            paced_steps: played.paced_steps,
            wall_s,
            halves: plan.halves.len() as u32,
            ..Default::default()
        };
        for k in 0..plan.count as usize {
            tally.record_seq[k] += 1;
            self.results.publish(TrialRecordMsg {
                seq: tally.record_seq[k],
                total_steps: tally.total_steps[k],
                agent: plan.first + k as u32,
                kind: RECORD_DONE,
                setting: setting_index(plan.setting),
                wall_s,
                ..Default::default()
            })?;
        }
        // The world ends with its agents: the last learner thread to finish says so.
        if threads.playing.fetch_sub(1, Ordering::AcqRel) == 1 {
            self.clients[0].request(Act {
                kind: ActKind::Quit as u8,
                ..Default::default()
            })?;
        }
        for c in &self.clients {
            summary.step_waits.add(&c.wait_stats());
        }
        let mut rejections = Rejections::new(format!("agent-proc {}", plan.pair));
        for inbox in &self.inboxes {
            summary.affect_waits.add(&inbox.wait_stats());
            summary.affect_timeouts += inbox.timeouts;
            summary.affect_late += inbox.late();
            rejections.absorb(inbox.rejections());
        }
        Ok((summary, rejections))
    }
}
