//! The affect process: show each crossing view of every agent of a session to an affect
//! source and publish its answer (`AffectMsg`) to that agent.
//!
//! # What is published for a view
//! The world publishes a `ViewMsg` on `affectrl/ID/K/view` for every step of agent K
//! that crosses a social cell's border (and wakes this process through
//! `affectrl/ID/affect/wake`). For each such view, in order, this process calls the
//! source's `observe(view)` exactly once and publishes exactly one `AffectMsg` on
//! `affectrl/ID/K/affect`, naming the view (`view_seq`, run, trial, step):
//! - `kind = Judgement` with the sample if `observe` returned one (the oracle always
//!   does for a crossing step; a delayed tutor may return an earlier step's sample,
//!   whose own `affect.trial/step` say which),
//! - `kind = Abstain` if it returned `None` (a noisy tutor's miss, a live source with no
//!   new frame).
//!
//! The agent waits for that answer, so the in-process `Some`/`None` of `observe()`
//! becomes `Expressed`/`NotJudged` over IPC, number for number.
//!
//! # Sources
//! `oracle`, `noisy-oracle` and `replay:FILE` get one instance per (agent, run), created
//! when the first view of a run arrives, as in-process: the tutor is seeded per run, a
//! replay serves only the samples recorded for its run (the file is read once, when the
//! process starts, and shared by all replays). The live sources have one instance for
//! all agents.
//!
//! # Recording
//! With `record`, every published judgement is written with the run of its view
//! (`ViewMsg::run`), so a recording of a multi-run session replays run by run.
//!
//! # Swapping
//! A new affect process of a running session connects its ports, then publishes
//! `Control::RetireAffect` with its start time: every affect process of the session
//! started before it ends. One started later that connected earlier (a race of two
//! replacements) ignores it and answers with its own `RetireAffect`, so the newest
//! always wins. During an overlap both may answer a view; the agent takes the first
//! answer and drops the second.
//! `Control::Stop` (the launcher, at the end) ends every affect process.
//!
//! Every received view and control message is validated (poses, action, flags, the
//! agent index of the service it came on, strictly increasing `seq` per agent): a bad one
//! is counted, logged (rate-limited) and not shown to the source.

use crate::live::{LiveError, LiveOptions, LiveSource};
use crate::record::{RecordError, RecordWriter, ViewKey};
use crate::source::AffectSource;
use crate::source_opener::{OpenError, SourceOpener};
use affectrl_ipc::{
    self as ipc, IpcError, Listener, Notifier, PubSub, Publisher, Rejections, Session, Subscriber,
    Waiter,
};
use affectrl_shared::config::Config;
use affectrl_shared::messages::{
    Affect, AffectKind, AffectMsg, Control, ControlKind, ViewMsg, LINEAGE_SHARED, LINEAGE_WHOLE,
};
use affectrl_shared::source_spec::SourceSpec;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Why the affect process stopped serving: the transport, or the source.
#[derive(Debug, Error)]
pub enum PublishError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Open(#[from] OpenError),
    #[error(transparent)]
    Live(#[from] LiveError),
    #[error(transparent)]
    Record(#[from] RecordError),
}

/// Set (to anything) in an affect process's environment: it continues its record file
/// ([`PublishOptions::continue_record`]); `affectrl study` sets it for its sessions.
pub const RECORD_CONTINUE_ENV: &str = "AFFECTRL_AFFECT_RECORD_CONTINUE";

/// Options of the affect process.
#[derive(Debug, Clone)]
pub struct PublishOptions {
    /// The source (`oracle`, `noisy-oracle`, `replay:FILE`, `camera`, …).
    pub source: SourceSpec,
    /// Agents of the session (0..agents).
    pub agents: u32,
    /// Record every published sample to this file (JSONL, replayable).
    pub record: Option<PathBuf>,
    /// Retire the other affect processes of the session once connected (a swap).
    pub retire_others: bool,
    /// End when the session's launcher is gone (checked every second).
    pub follow_launcher: bool,
    /// Keep the session's affect journal (a deterministic source): note every view
    /// before the source sees it, and, if the journal holds views (this process
    /// restarts a dead one), show them to fresh sources first and answer the view the
    /// dead one left unanswered (see [`affectrl_ipc::Journal`]).
    pub journal: bool,
    /// Continue `record` if it exists ([`RecordWriter::continue_or_create`]: a restarted
    /// affect process, a study's resumed run) instead of refusing it.
    pub continue_record: bool,
    pub live: LiveOptions,
}

/// How the affect process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublishEnd {
    /// `Control::Stop`, or a stop signal.
    Stopped,
    /// Another affect process took over (`Control::RetireAffect`).
    Retired,
    /// The session's launcher is gone.
    SessionGone,
}

/// What the affect process did.
#[derive(Debug, Clone, Default)]
pub struct PublishSummary {
    pub views: u64,
    pub judgements: u64,
    pub abstentions: u64,
    pub rejections: String,
    pub rejected: u64,
    /// What the wait for views did.
    pub waits: ipc::WaitStats,
}

enum Sources {
    /// One source per agent, rebuilt when its run or lineage changes (oracle, noisy
    /// tutor, replay, faces), and the shared sources of runs whose first trials several
    /// settings share.
    PerRun(RunSources),
    /// A live source (camera, video, images, python) for all agents: every view is
    /// answered with its newest sample (docs/model.md §10 "Live sources"), see [`live_answer`].
    Live(Box<LiveSource>),
}

/// The deterministic sources of a session: per agent the source of the run (and
/// lineage) it plays; per run whose first trials settings share, the source that
/// judges those trials once ([`LINEAGE_SHARED`]); the rest of such a run in a setting
/// (`Setting::rest_lineage`) is judged by a copy of that source as
/// it was after the shared trials, as in-process sweeps do.
///
/// Every stream of views — a run's ([`LINEAGE_WHOLE`], begun with the session's affect
/// prelude: what the sources of runs that go on from a checkpoint saw before it), a
/// run's shared trials, the rest of a run in a setting (begun with the shared trials'
/// views before its first trial) — is kept in order. A stream that comes back to an
/// earlier trial (its pair restarted from a checkpoint, maybe on another agent), or
/// whose source is not the one that saw its last view, gets a fresh source shown the
/// stream's views before that trial, so it answers as the source of an uninterrupted
/// run.
struct RunSources {
    /// Per agent: the stream of its source, the source, and the (trial, step) of the
    /// last view it was shown.
    per_agent: Vec<Option<AgentSource>>,
    /// Per run: the source of its shared trials and the (trial, step) of its last view.
    shared: BTreeMap<u32, SharedSource>,
    /// Per (run, lineage): the stream's views in order, and a count of its changes (a
    /// source is in step with the stream while it made the last change).
    history: BTreeMap<(u32, u8), Stream>,
}

/// The source of a run's shared trials and the (trial, step) of its last view.
type SharedSource = (Box<dyn AffectSource + Send>, (u32, u32));

#[derive(Default)]
struct Stream {
    views: Vec<ViewMsg>,
    changes: u64,
}

/// An agent's source: its stream's run and lineage, the source, the (trial, step) of
/// its last view, and the stream's change count after it.
type AgentSource = (u32, u8, Box<dyn AffectSource + Send>, (u32, u32), u64);

impl RunSources {
    fn new(agents: usize, prelude: &[ViewMsg]) -> RunSources {
        let mut history: BTreeMap<(u32, u8), Stream> = BTreeMap::new();
        for m in prelude {
            history
                .entry((m.run, LINEAGE_WHOLE))
                .or_default()
                .views
                .push(*m);
        }
        RunSources {
            per_agent: (0..agents).map(|_| None).collect(),
            shared: BTreeMap::new(),
            history,
        }
    }

    /// The source that judges view `m` of agent `k`, opened (or forked) when needed.
    fn source_for(
        &mut self,
        k: usize,
        m: &ViewMsg,
        mut open_run: impl FnMut(u32) -> Result<Box<dyn AffectSource + Send>, PublishError>,
    ) -> Result<&mut (dyn AffectSource + Send), PublishError> {
        let at = (m.view.trial, m.view.step);
        let key = (m.run, m.lineage);
        if m.lineage == LINEAGE_SHARED {
            let stream = self.history.entry(key).or_default();
            let fresh = self.shared.get(&m.run).is_none_or(|(_, last)| at <= *last);
            if fresh {
                // The shared trials played again (a restarted pair): their past again.
                stream.views.retain(|v| v.view.trial < m.view.trial);
                let mut source = open_run(m.run)?;
                for v in &stream.views {
                    let _ = source.observe(&v.view);
                }
                self.shared.insert(m.run, (source, at));
            }
            stream.views.push(*m);
            let (source, last) = self.shared.get_mut(&m.run).expect("just set");
            *last = at;
            return Ok(source.as_mut());
        }
        if m.lineage != LINEAGE_WHOLE && !self.history.contains_key(&key) {
            // The rest of a shared run begins: the shared trials before it are its past.
            let past: Vec<ViewMsg> = self
                .history
                .get(&(m.run, LINEAGE_SHARED))
                .map(|s| {
                    s.views
                        .iter()
                        .filter(|v| v.view.trial < m.view.trial)
                        .copied()
                        .collect()
                })
                .unwrap_or_default();
            self.history.insert(
                key,
                Stream {
                    views: past,
                    changes: 0,
                },
            );
        }
        let stream = self.history.entry(key).or_default();
        let slot = &mut self.per_agent[k];
        let in_step = slot
            .as_ref()
            .is_some_and(|(run, lineage, _, last, changes)| {
                (*run, *lineage) == key && at > *last && *changes == stream.changes
            });
        if !in_step {
            // A copy of the shared source when it is where the stream's past leaves it
            // (the rest of a shared run begins after its shared trials), else a fresh
            // source shown the stream's past before this trial.
            stream.views.retain(|v| v.view.trial < m.view.trial);
            let shared_fits = m.lineage != LINEAGE_WHOLE
                && self.shared.get(&m.run).is_some_and(|(_, last)| {
                    last.0 < m.view.trial
                        && stream.views.last().map(|v| (v.view.trial, v.view.step)) == Some(*last)
                });
            let fork = if shared_fits {
                self.shared.get(&m.run).and_then(|(s, _)| s.fork())
            } else {
                None
            };
            let source = match fork {
                Some(f) => f,
                None => {
                    let mut source = open_run(m.run)?;
                    for v in &stream.views {
                        let _ = source.observe(&v.view);
                    }
                    source
                }
            };
            stream.changes += 1;
            *slot = Some((m.run, m.lineage, source, at, stream.changes));
        }
        stream.views.push(*m);
        stream.changes += 1;
        let (_, _, source, last, changes) = slot.as_mut().expect("just set");
        *last = at;
        *changes = stream.changes;
        Ok(source.as_mut())
    }
}

/// The answer of a live source to a view: the newest sample that arrived before the
/// step ended. During a critical period (`social_on`) the step of a live session lasts
/// `social_step` (the agent paces it), so the answer waits that long after the view
/// arrived and then takes the newest sample; outside it the newest sample at once.
/// `None` only before the first frame was classified.
fn live_answer(
    source: &LiveSource,
    view: &ViewMsg,
    received: Instant,
    social_step: Duration,
) -> Option<Affect> {
    if view.view.social_on == 1 {
        let until = received + social_step;
        loop {
            let now = Instant::now();
            if now >= until || ipc::stop_requested() {
                break;
            }
            std::thread::sleep((until - now).min(Duration::from_millis(50)));
        }
    }
    source.latest().map(|s| s.affect)
}

/// Wait (up to `limit`) until a live source has classified its first frame, so the
/// first judged step has a sample. A source that ends or fails before that is served
/// anyway (its views are answered `Abstain`).
fn wait_first_sample(source: &LiveSource, limit: Duration) -> Option<Duration> {
    let started = Instant::now();
    while source.latest().is_none() {
        if started.elapsed() >= limit || ipc::stop_requested() {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Some(started.elapsed())
}

struct AgentPorts {
    views: Subscriber<ViewMsg>,
    affect: Publisher<AffectMsg>,
    notify: Notifier,
    /// Last accepted `View::seq`.
    last_seq: u64,
    /// A view read from the world's latest views at a restart (it may also arrive).
    recovered_seq: u64,
}

/// What a restarted affect process rebuilt from the journal: per agent the last view
/// the dead process was shown and its answer.
type Restored = Vec<Option<(ViewMsg, Option<Affect>)>>;

/// Show the journal's views to the (fresh) sources in their order, so each source is
/// in the state the dead process left it in.
fn replay_journal(
    past: &[ViewMsg],
    n: u32,
    sources: &mut RunSources,
    mut open_run: impl FnMut(u32) -> Result<Box<dyn AffectSource + Send>, PublishError>,
) -> Result<Restored, PublishError> {
    let mut last: Restored = (0..n).map(|_| None).collect();
    for m in past {
        let k = m.view.agent;
        if k >= n {
            return Err(IpcError::Invalid(format!(
                "the affect journal holds a view of agent {k}; the session has {n} agents"
            ))
            .into());
        }
        let answer = sources
            .source_for(k as usize, m, &mut open_run)?
            .observe(&m.view);
        last[k as usize] = Some((*m, answer));
    }
    Ok(last)
}

/// Open the source for `agent`'s `run`.
fn open(
    opener: &mut SourceOpener,
    config: &Config,
    run: u32,
    live: &LiveOptions,
) -> Result<Box<dyn AffectSource + Send>, PublishError> {
    opener.open(config, run, live).map_err(PublishError::from)
}

/// Serve the affect of `session` until stopped, retired, or the session ends.
pub fn publish(
    session: &Session,
    config: &Config,
    options: &PublishOptions,
) -> Result<(PublishEnd, PublishSummary), PublishError> {
    let spec = &options.source;
    let n = options.agents;
    if n == 0 || n > ipc::MAX_AGENTS {
        return Err(
            IpcError::Invalid(format!("--agents {n} must be in 1..={}", ipc::MAX_AGENTS)).into(),
        );
    }
    let mut opener = SourceOpener::new(spec.clone());
    // A study's live preview (its own thread and node), kept to the end.
    let mut _preview: Option<crate::preview::PreviewPublisher> = None;
    let mut journal = None;
    let mut restored: Restored = (0..n).map(|_| None).collect();
    let mut sources = if !spec.is_live() {
        // Check the spec opens before connecting (a bad config or recording fails here,
        // not later; a replay's file is read here, once).
        open(&mut opener, config, 0, &options.live)?;
        let prelude = ipc::read_views(&session.affect_prelude_file())?;
        let mut runs = RunSources::new(n as usize, &prelude);
        if options.journal {
            let (j, past) = ipc::Journal::open(&session.affect_journal_file())?;
            if !past.is_empty() {
                restored = replay_journal(&past, n, &mut runs, |run| {
                    open(&mut opener, config, run, &options.live)
                })?;
                affectrl_ipc::say!(
                    "affect-proc: restarted: showed the {} views of the affect journal to fresh sources",
                    past.len()
                );
            }
            journal = Some(j);
        }
        Sources::PerRun(runs)
    } else {
        let mut live_options = options.live.clone();
        if let Some((sink, publisher)) = crate::preview::PreviewPublisher::start_if_asked(session)?
        {
            live_options.preview = Some(sink);
            _preview = Some(publisher);
        }
        let live = LiveSource::start(spec, &live_options)?;
        match wait_first_sample(&live, Duration::from_secs(20)) {
            Some(took) => affectrl_ipc::say!(
                "affect-proc: {}: first frame classified after {:.0} ms",
                options.source,
                took.as_secs_f64() * 1e3
            ),
            None => affectrl_ipc::say!(
                "affect-proc: {}: no frame classified within 20 s; judged steps are answered as not judged until one is",
                options.source
            ),
        }
        Sources::Live(Box::new(live))
    };
    let social_step = Duration::from_secs_f64(config.affect.social_step_s);
    // The header names the source and the experiment: a continued recording made with
    // another is refused.
    let made_in = crate::record::config_fingerprint(config);
    let mut recorder = match &options.record {
        Some(path) if options.continue_record => Some(RecordWriter::continue_or_create(
            path,
            &spec.to_string(),
            Some(&made_in),
            &format!("session {}", session.id()),
        )?),
        Some(path) => Some(RecordWriter::create_in(
            path,
            &spec.to_string(),
            Some(&made_in),
            &format!("session {}", session.id()),
        )?),
        None => None,
    };

    let me = std::process::id();
    let generation = ipc::monotonic_ns();
    let node = session.node("affect")?;
    let wake = ipc::wake_event(&node, session)?;
    let wake_listener: Listener = wake
        .listener_builder()
        .create()
        .map_err(ipc::err("creating the wake listener"))?;
    let wake_notifier = wake
        .notifier_builder()
        .create()
        .map_err(ipc::err("creating the wake notifier"))?;
    let control: PubSub<Control> = ipc::control_service(&node, session)?;
    let control_sub = control
        .subscriber_builder()
        .create()
        .map_err(ipc::err("creating the control subscriber"))?;
    let mut ports = Vec::with_capacity(n as usize);
    for k in 0..n {
        let views = ipc::view_service(&node, session, k)?
            .subscriber_builder()
            .buffer_size(64)
            .create()
            .map_err(ipc::err(format!("subscribing to the views of agent {k}")))?;
        let affect = ipc::affect_service(&node, session, k)?
            .publisher_builder()
            .create()
            .map_err(ipc::err(format!(
                "creating the affect publisher of agent {k}"
            )))?;
        let notify = ipc::affect_event(&node, session, k)?
            .notifier_builder()
            .create()
            .map_err(ipc::err(format!(
                "creating the affect notifier of agent {k}"
            )))?;
        let last_seq = restored
            .get(k as usize)
            .and_then(|r| r.as_ref())
            .map_or(0, |(m, _)| m.view.seq);
        ports.push(AgentPorts {
            views,
            affect,
            notify,
            last_seq,
            recovered_seq: 0,
        });
    }
    // Kept to the end: a message stays readable while its publisher lives.
    let control_pub = control
        .publisher_builder()
        .create()
        .map_err(ipc::err("creating the control publisher"))?;
    let mut control_seq = 0u64;
    let retire_others = |control_seq: &mut u64| -> Result<(), IpcError> {
        *control_seq += 1;
        control_pub
            .send_copy(Control {
                seq: *control_seq,
                generation,
                sender_pid: me,
                kind: ControlKind::RetireAffect as u8,
                _pad: [0; 3],
            })
            .map_err(ipc::err("publishing the retire message"))?;
        ipc::notify(&wake_notifier)
    };
    if options.retire_others {
        retire_others(&mut control_seq)?;
    }
    affectrl_ipc::say!(
        "affect-proc {me}: serving session {} ({}, {n} agents)",
        session.id(),
        options.source
    );

    let mut rejections = Rejections::new("affect-proc");
    let mut summary = PublishSummary::default();
    if let (Some(journal), Sources::PerRun(runs)) = (journal.as_mut(), &mut sources) {
        {
            // Read after the subscribers exist: a view published before they did is in
            // the world's latest views; one published after reaches them (and is
            // recognised by its sequence number).
            let latest = ipc::read_latest_views(session, n)?;
            for (k, port) in ports.iter_mut().enumerate() {
                let Some(v) = latest[k] else { continue };
                if v.view.seq > port.last_seq {
                    // Published, never shown to the source: the dead process's queue.
                    journal.append(&v)?;
                    port.last_seq = v.view.seq;
                    port.recovered_seq = v.view.seq;
                    summary.views += 1;
                    let answer = runs
                        .source_for(k, &v, |run| open(&mut opener, config, run, &options.live))?
                        .observe(&v.view);
                    answer_view(port, k as u32, &v, answer, &mut recorder, &mut summary)?;
                } else if let Some((m, answer)) =
                    restored[k].filter(|(m, _)| m.view.seq == v.view.seq)
                {
                    // Shown to the dead process, perhaps never answered: answer again
                    // (an agent that had the answer drops this one as late). A
                    // continued recording holds its answer once (the dead one may
                    // have died before or after recording it).
                    port.recovered_seq = m.view.seq;
                    let recorder = if options.continue_record {
                        &mut recorder
                    } else {
                        &mut None
                    };
                    answer_view(port, k as u32, &m, answer, recorder, &mut summary)?;
                }
            }
        }
    }
    let mut last_check = Instant::now();
    let mut waiter = Waiter::new(config.ipc.wait);
    let end = 'serve: loop {
        if ipc::stop_requested() {
            break PublishEnd::Stopped;
        }
        while let Some(sample) = control_sub
            .receive()
            .map_err(ipc::err("receiving control"))?
        {
            let c: Control = *sample;
            match ControlKind::from_u8(c.kind) {
                Some(ControlKind::Stop) => break 'serve PublishEnd::Stopped,
                Some(ControlKind::RetireAffect) if c.sender_pid == me => {}
                Some(ControlKind::RetireAffect)
                    if (c.generation, c.sender_pid) > (generation, me) =>
                {
                    break 'serve PublishEnd::Retired
                }
                // An older process connected after us and asked us to retire: it is the
                // one to go; tell it again now that it listens.
                Some(ControlKind::RetireAffect) => retire_others(&mut control_seq)?,
                None => {
                    let kind = c.kind;
                    rejections.reject("control", || format!("unknown kind {kind}"));
                }
            }
        }
        for (k, port) in ports.iter_mut().enumerate() {
            let k = k as u32;
            while let Some(sample) = port.views.receive().map_err(ipc::err("receiving a view"))? {
                let m: ViewMsg = *sample;
                drop(sample);
                if let Err(why) = m.validate() {
                    let seq = m.view.seq;
                    rejections.reject("view", || format!("agent {k} view seq {seq}: {why}"));
                    continue;
                }
                if m.view.agent != k {
                    let a = m.view.agent;
                    rejections.reject("view", || {
                        format!("view for agent {a} on the service of agent {k}")
                    });
                    continue;
                }
                if m.view.seq == port.recovered_seq {
                    // Read from the world's latest views at the restart already.
                    continue;
                }
                if m.view.seq <= port.last_seq {
                    let (seq, last) = (m.view.seq, port.last_seq);
                    rejections.reject("view", || {
                        format!("agent {k}: view seq {seq} after {last} (sequence numbers must increase)")
                    });
                    continue;
                }
                let received = Instant::now();
                port.last_seq = m.view.seq;
                summary.views += 1;
                if let Sources::Live(live) = &sources {
                    let answer = live_answer(live, &m, received, social_step);
                    answer_view(port, k, &m, answer, &mut recorder, &mut summary)?;
                    continue;
                }
                let source: &mut (dyn AffectSource + Send) = match &mut sources {
                    Sources::Live(_) => unreachable!("answered above"),
                    Sources::PerRun(runs) => runs.source_for(k as usize, &m, |run| {
                        open(&mut opener, config, run, &options.live)
                    })?,
                };
                if let Some(j) = journal.as_mut() {
                    j.append(&m)?;
                }
                let answer = source.observe(&m.view);
                answer_view(port, k, &m, answer, &mut recorder, &mut summary)?;
            }
        }
        if options.follow_launcher && last_check.elapsed() >= Duration::from_secs(1) {
            last_check = Instant::now();
            if !ipc::node_alive(session.iox_config(), "launcher") {
                break PublishEnd::SessionGone;
            }
        }
        // Whatever ends the wait (a view, a control message, the slice, a signal), the
        // loop looks again from the top.
        let _ = ipc::wait_for(
            &mut waiter,
            &wake_listener,
            Duration::from_millis(250),
            || {
                let mut pending = control_sub
                    .has_samples()
                    .map_err(ipc::err("looking for control messages"))?;
                for port in &ports {
                    pending = pending
                        || port
                            .views
                            .has_samples()
                            .map_err(ipc::err("looking for views"))?;
                }
                Ok(pending.then_some(()))
            },
        )?;
    };
    summary.rejected = rejections.total();
    summary.rejections = rejections.summary();
    summary.waits = waiter.stats();
    Ok((end, summary))
}

/// Publish the answer to view `m` of agent `k` (and record it).
fn answer_view(
    port: &mut AgentPorts,
    k: u32,
    m: &ViewMsg,
    answer: Option<Affect>,
    recorder: &mut Option<RecordWriter>,
    summary: &mut PublishSummary,
) -> Result<(), PublishError> {
    let answer = answer.map(|mut a| {
        a.agent = k;
        a
    });
    let (kind, affect) = match answer {
        Some(a) => {
            summary.judgements += 1;
            (AffectKind::Judgement, a)
        }
        None => {
            summary.abstentions += 1;
            (AffectKind::Abstain, Affect::default())
        }
    };
    if let Some(w) = recorder.as_mut() {
        // The recording cuts its run back if the view is not after its last (a pair
        // restarted from a checkpoint, a restarted affect process answering again).
        w.view(ViewKey::from(m))?;
        if let Some(a) = answer.as_ref() {
            w.write(a, Some(ViewKey::from(m)))?;
        }
    }
    port.affect
        .send_copy(AffectMsg {
            affect,
            view_seq: m.view.seq,
            t_publish_ns: ipc::monotonic_ns(),
            agent: k,
            run: m.run,
            trial: m.view.trial,
            step: m.view.step,
            kind: kind as u8,
            _pad: [0; 7],
        })
        .map_err(ipc::err("publishing affect"))?;
    Ok(ipc::notify(&port.notify)?)
}
