//! A session's lifecycle: create it, start the children, wait until every port is
//! connected, collect the trial records until the end, stop everything and remove the
//! session.

use super::children::{check_children, spawn, stop_children, Proc, Role};
use super::pairs::{split_pairs, Pair};
use super::records::{accept, session_settings, Accepted, AgentTrack, RunBook};
use super::supervise::{Supervisor, Supervisors};
use super::{Ending, LaunchOptions, LaunchSummary};
use crate::results::ResultsDir;
use crate::runs::sweep::Progress;
use affectrl_ipc::{
    self as ipc, IoxNode, Listener, Notifier, PubSub, Publisher, Session, SessionInfo, Subscriber,
};
use affectrl_shared::messages::{Control, ControlKind, TrialRecordMsg, ViewMsg, LINEAGE_WHOLE};
use agent_proc::checkpoint::CheckpointFiles;
use anyhow::{bail, Context};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::PortFactory;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// How long clients (viewers, notebooks, tools) get after the end of a session to drop
/// their nodes before the session is removed anyway. A client that reads `control` sees
/// `Stop` at once; one that watches the launcher sees it gone within its poll period
/// (the viewer: 0.5 s; `affectrl_ipc`: 0.2 s).
const CLIENT_GRACE: Duration = Duration::from_secs(3);

/// One session over IPC playing `todo` (runs of `options.config`'s setting) into
/// `results`, which the caller opened and finishes; each trial also goes to
/// `progress`. Returns how the session ended once it is over and its shared memory
/// removed (`Interrupted` after SIGINT/SIGTERM/SIGHUP: the stop flag of
/// `ipc::stop_requested` stays set).
pub fn launch_into(
    options: &LaunchOptions,
    results: &mut ResultsDir,
    todo: &[u32],
    progress: &mut dyn Progress,
) -> anyhow::Result<(Ending, LaunchSummary)> {
    let config = &options.config;
    config.validate()?;
    let live = config.affect.source.is_live();
    let affect_timeout = Duration::from_millis(config.ipc.affect_timeout_ms);
    if live && Duration::from_secs_f64(config.affect.social_step_s) >= affect_timeout {
        bail!(
            "affect.social_step_s = {} s is not below the affect timeout ({} ms): every live \
             judgement in a critical period would time out; raise --affect-timeout-ms (ipc.affect_timeout_ms) \
             or lower affect.social_step_s",
            config.affect.social_step_s,
            affect_timeout.as_millis()
        );
    }
    let bins = super::bin_dir(options.bin_dir.as_deref())?;
    ipc::install_stop_handler()?;
    for (id, removed) in ipc::sweep_stale_sessions() {
        affectrl_ipc::say!(
            "affectrl: removed stale session {id} ({} dead nodes, {} shared-memory files)",
            removed.dead_nodes,
            removed.shm_files
        );
    }
    let id = options.session.clone().unwrap_or_else(ipc::new_session_id);
    let session = Session::new(&id)?;
    if options.agents == 0 || options.agents > ipc::MAX_AGENTS {
        bail!(
            "--agents {} must be in 1..={}",
            options.agents,
            ipc::MAX_AGENTS
        );
    }
    let n = options.agents.min(todo.len() as u32);
    if options.pairs == 0 || options.pairs > options.agents {
        bail!(
            "--pairs {} must be in 1..={} (--agents)",
            options.pairs,
            options.agents
        );
    }
    if options.threads == 0 || options.threads > agent_proc::drive::MAX_LEARNER_THREADS {
        bail!(
            "--threads {} must be in 1..={} (learner threads of each agent process)",
            options.threads,
            agent_proc::drive::MAX_LEARNER_THREADS
        );
    }
    let pairs = split_pairs(n, options.pairs.min(n), todo);

    if session.dir().exists() {
        ipc::remove_session(&session).with_context(|| format!("session {id} exists"))?;
    }
    session.create_dir()?;
    let lock = ipc::lock_session(&session)?;
    // For upstream tools and clients: `cd BASE/ID && iox2 service list`.
    session.write_iox_config()?;
    std::fs::write(session.config_file(), config.to_toml())
        .with_context(|| format!("writing {}", session.config_file().display()))?;
    std::fs::write(
        session.info_file(),
        SessionInfo {
            agents: n,
            launcher_pid: std::process::id(),
        }
        .to_json(),
    )
    .with_context(|| format!("writing {}", session.info_file().display()))?;

    // Checkpoints within the runs: the agent processes write them, the launcher takes
    // each once its trial's row is on disk.
    let checkpoints = results
        .checkpointing
        .then(|| crate::results::checkpoints::files(results.path(), config));
    if let Some(c) = &checkpoints {
        std::fs::create_dir_all(&c.dir)
            .map_err(|e| anyhow::anyhow!(crate::results::disk::describe("creating", &c.dir, &e)))?;
        if !live {
            let settings = session_settings(options);
            let resumed: Vec<&agent_proc::RunCheckpoint> = results
                .resume
                .iter()
                .filter(|((s, r), _)| settings.contains(s) && todo.contains(r))
                .map(|(_, c)| c)
                .collect();
            write_affect_prelude(&session, &resumed)?;
        }
    }

    let started = Instant::now();
    let mut procs: Vec<Proc> = Vec::new();
    let outcome = run_session(
        options,
        &session,
        &bins,
        &pairs,
        &mut procs,
        results,
        checkpoints.as_ref(),
        progress,
    );
    // Whatever happened: every child ends, then the session is removed.
    stop_children(&mut procs, Duration::from_secs(3));
    let waits = ipc::read_wait_reports(&session).unwrap_or_else(|e| {
        affectrl_ipc::say!("affectrl: {e}");
        Vec::new()
    });
    // Clients (viewers, recorders, notebooks, tools: every node that is not the
    // launcher's) saw `Control::Stop` or see the launcher leave; they get
    // CLIENT_GRACE to drop their nodes. One that stays does not keep the session.
    let deadline = Instant::now() + CLIENT_GRACE;
    while Instant::now() < deadline
        && ipc::list_nodes(session.iox_config())
            .is_ok_and(|nodes| nodes.iter().any(|n| n.alive && n.name != "launcher"))
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    // Removed while the lock is held, so no other launcher's sweep races with it.
    match ipc::remove_ended_session(&session) {
        Ok((_, stayed)) => {
            for n in stayed {
                affectrl_ipc::say!(
                    "affectrl: client {} (pid {}) was still attached to session {id} {:.0} s after its end; removed the session anyway (that client's ports no longer reach anything)",
                    n.name,
                    n.pid,
                    CLIENT_GRACE.as_secs_f64()
                );
            }
        }
        Err(e) => affectrl_ipc::say!("affectrl: could not remove session {id}: {e}"),
    }
    drop(lock);
    let (ending, mut summary) = outcome?;
    summary.startup_s = summary.startup_s.min(started.elapsed().as_secs_f64());
    summary.waits = waits;
    Ok((ending, summary))
}

/// What the affect sources of the session's runs that go on from a checkpoint were
/// shown before it, for the session's affect process (`affect-prelude`): a
/// deterministic source of such a run is shown them first, as in-process, and so
/// answers as it would have. (A session plays one setting's runs with checkpoints:
/// the runs of settings that share trials start afresh.)
fn write_affect_prelude(
    session: &Session,
    resume: &[&agent_proc::RunCheckpoint],
) -> anyhow::Result<()> {
    let views: Vec<ViewMsg> = resume
        .iter()
        .flat_map(|c| {
            c.judged.iter().map(|v| ViewMsg {
                view: *v,
                run: c.run,
                crossing: 1,
                lineage: LINEAGE_WHOLE,
                _pad: [0; 2],
            })
        })
        .collect();
    if views.is_empty() {
        return Ok(());
    }
    ipc::write_views(&session.affect_prelude_file(), &views)?;
    Ok(())
}

/// The launcher's own ports of a session.
struct Ports {
    node: IoxNode,
    results_service: PubSub<TrialRecordMsg>,
    records: Subscriber<TrialRecordMsg>,
    records_listener: Listener,
    control: Publisher<Control>,
    wake: Notifier,
}

impl Ports {
    fn open(session: &Session) -> anyhow::Result<Ports> {
        let node: IoxNode = session.node("launcher")?;
        let results_service = ipc::results_service(&node, session)?;
        let results_event = ipc::results_event(&node, session)?;
        let records = results_service
            .subscriber_builder()
            .buffer_size(ipc::RESULTS_BUFFER)
            .create()
            .map_err(ipc::err("subscribing to the results"))?;
        let records_listener = results_event
            .listener_builder()
            .create()
            .map_err(ipc::err("creating the results listener"))?;
        let control = ipc::control_service(&node, session)?
            .publisher_builder()
            .create()
            .map_err(ipc::err("creating the control publisher"))?;
        let wake = ipc::wake_event(&node, session)?
            .notifier_builder()
            .create()
            .map_err(ipc::err("creating the wake notifier"))?;
        Ok(Ports {
            node,
            results_service,
            records,
            records_listener,
            control,
            wake,
        })
    }
}

/// Starts the children of a session from the directory of the binaries.
struct Spawner<'a> {
    options: &'a LaunchOptions,
    bins: &'a Path,
    id: String,
    /// Agents of the session.
    agents: u32,
    /// Where the agent processes keep their runs' checkpoints.
    checkpoints: Option<&'a CheckpointFiles>,
}

impl Spawner<'_> {
    fn start(
        &self,
        procs: &mut Vec<Proc>,
        role: Role,
        first: u32,
        bin: &str,
        args: Vec<String>,
    ) -> anyhow::Result<()> {
        let child =
            spawn(&self.bins.join(bin), &args).with_context(|| format!("starting {bin}"))?;
        procs.push(Proc {
            role,
            first,
            child,
            status: None,
            exited_at: None,
            settled: false,
        });
        Ok(())
    }

    /// The affect process; a `restarted` one goes on with the dead one's recording (if
    /// the session records its affect: `AFFECTRL_AFFECT_RECORD`).
    fn affect(&self, procs: &mut Vec<Proc>, restarted: bool) -> anyhow::Result<()> {
        let mut args = vec![
            "--session".into(),
            self.id.clone(),
            "--agents".into(),
            self.agents.to_string(),
        ];
        if self.options.config.supervise.max_restarts > 0 {
            args.push("--journal".into());
        }
        if restarted {
            args.push("--continue-record".into());
        }
        self.start(procs, Role::Affect, 0, "affect-proc", args)
    }

    fn common(&self, pair: &Pair) -> Vec<String> {
        vec![
            "--session".to_string(),
            self.id.clone(),
            "--agent".to_string(),
            pair.first.to_string(),
            "--agents".to_string(),
            pair.count.to_string(),
        ]
    }

    /// The world process and the agent process of pair `g`.
    fn pair(&self, procs: &mut Vec<Proc>, g: usize, pair: &Pair) -> anyhow::Result<()> {
        self.pair_from(procs, g, pair, 0, &[])
    }

    /// [`Spawner::pair`], the world numbering its views from `view_seq_base + 1`; a
    /// restarted pair of settings that share trials plays each setting's runs in
    /// `alone` whole (`agent-proc --alone`).
    fn pair_from(
        &self,
        procs: &mut Vec<Proc>,
        g: usize,
        pair: &Pair,
        view_seq_base: u64,
        alone: &[(affectrl_shared::config::Setting, Vec<u32>)],
    ) -> anyhow::Result<()> {
        let options = self.options;
        let mut w = self.common(pair);
        if view_seq_base > 0 {
            w.extend(["--view-seq-base".to_string(), view_seq_base.to_string()]);
        }
        self.start(procs, Role::World(g), pair.first, "world-proc", w)?;
        let mut a = self.common(pair);
        // Ranges, not every run: a sweep's share is one short argument at any size.
        let runs = affectrl_shared::run_list::format_run_list(&pair.runs);
        a.extend(["--runs".to_string(), runs]);
        if options.threads > 1 {
            a.extend(["--threads".to_string(), options.threads.to_string()]);
        }
        if options.share.len() > 1 {
            let names: Vec<&str> = options.share.iter().map(|s| s.name()).collect();
            a.extend([
                "--share".to_string(),
                names.join(","),
                "--shared-trials".to_string(),
                options.shared_trials.to_string(),
            ]);
            for (setting, runs) in alone {
                a.extend([
                    "--alone".to_string(),
                    format!(
                        "{}:{}",
                        setting.name(),
                        affectrl_shared::run_list::format_run_list(runs)
                    ),
                ]);
            }
        }
        if options.hold_for_clients > 0 {
            a.extend([
                "--hold-for-clients".to_string(),
                options.hold_for_clients.to_string(),
            ]);
        }
        if let Some(c) = self.checkpoints {
            a.extend([
                "--checkpoints".to_string(),
                c.dir.display().to_string(),
                "--checkpoint-every".to_string(),
                c.every.to_string(),
                "--checkpoint-config".to_string(),
                format!("{:016x}", c.config),
                "--checkpoint-version".to_string(),
                c.version.clone(),
            ]);
        }
        self.start(procs, Role::Agent(g), pair.first, "agent-proc", a)
    }
}

#[allow(clippy::too_many_arguments)]
fn run_session(
    options: &LaunchOptions,
    session: &Session,
    bins: &Path,
    pairs: &[Pair],
    procs: &mut Vec<Proc>,
    results: &mut ResultsDir,
    checkpoints: Option<&CheckpointFiles>,
    progress: &mut dyn Progress,
) -> anyhow::Result<(Ending, LaunchSummary)> {
    let n: u32 = pairs.iter().map(|p| p.count).sum();
    let id = session.id().to_string();
    let ports = Ports::open(session)?;
    let spawner = Spawner {
        options,
        bins,
        id: id.clone(),
        agents: n,
        checkpoints,
    };
    let spawned = Instant::now();
    // A dead pair restarts.
    let mut supervisor = Supervisors::new(&options.config.supervise, pairs.len(), true);
    spawner.affect(procs, false)?;
    for (g, pair) in pairs.iter().enumerate() {
        spawner.pair(procs, g, pair)?;
    }

    let mut summary = LaunchSummary::empty(id.clone(), n, pairs.len() as u32);
    if let Some(end) = wait_connected(
        options,
        session,
        pairs,
        procs,
        &ports,
        (&spawner, &mut supervisor),
        spawned,
    )? {
        return Ok((end, summary));
    }
    summary.startup_s = spawned.elapsed().as_secs_f64();
    // Clients (viewers, notebooks, an external affect source) join from now on.
    std::fs::write(session.ready_file(), format!("{}\n", std::process::id()))
        .with_context(|| format!("writing {}", session.ready_file().display()))?;
    affectrl_ipc::say!(
        "affectrl: session {id}: {n} agents in {} world/agent process pair{} and one affect process connected in {:.0} ms",
        pairs.len(),
        if pairs.len() == 1 { "" } else { "s" },
        summary.startup_s * 1e3
    );

    let running = Instant::now();
    let ending = collect_records(
        options,
        session,
        pairs,
        procs,
        &ports,
        (&spawner, &mut supervisor),
        results,
        progress,
        &mut summary,
    )?;
    summary.affect_restarts = supervisor.affect.restarts;
    summary.pair_restarts = supervisor.pair_restarts();
    if summary.pair_restarts > 0 {
        affectrl_ipc::say!(
            "affectrl: world/agent process pairs were restarted {} time{}; {} trials were played again from their runs' last checkpoints (their rows were there already)",
            summary.pair_restarts,
            if summary.pair_restarts == 1 { "" } else { "s" },
            summary.replayed
        );
    }
    let supervisor = &supervisor.affect;
    if supervisor.restarts > 0 {
        let live = options.config.affect.source.is_live();
        affectrl_ipc::say!(
            "affectrl: the affect process was restarted {} time{}; {}",
            supervisor.restarts,
            if supervisor.restarts == 1 { "" } else { "s" },
            if live {
                format!(
                    "the agents learned on through the gaps: {} judged steps of this session's trials had no affect (missing_affect in trials.csv)",
                    summary.missing_affect
                )
            } else {
                "each restart rebuilt the source from the affect journal and answered the view its predecessor left, so the numbers are those of an uninterrupted run".to_string()
            }
        );
    }
    summary.wall_s = running.elapsed().as_secs_f64();
    stop_affect(ending == Ending::Finished, session, procs, &ports);
    drop(ports);
    Ok((ending, summary))
}

/// Wait until every port of the session is connected: `None`, or how the session ended
/// meanwhile (a signal, a child that died, or one that did not connect in time).
fn wait_connected(
    options: &LaunchOptions,
    session: &Session,
    pairs: &[Pair],
    procs: &mut Vec<Proc>,
    ports: &Ports,
    (spawner, supervisor): (&Spawner, &mut Supervisors),
    spawned: Instant,
) -> anyhow::Result<Option<Ending>> {
    let connect_timeout = Duration::from_millis(options.config.ipc.connect_timeout_ms);
    let node = &ports.node;
    let mut steps = Vec::new();
    let mut services = Vec::new();
    for pair in pairs {
        steps.push((pair.first, ipc::step_service(node, session, pair.first)?));
        for k in pair.agents() {
            services.push((
                pair.first,
                ipc::view_service(node, session, k)?,
                ipc::affect_service(node, session, k)?,
            ));
        }
    }
    let missing = || -> Option<String> {
        for (first, step) in &steps {
            let s = step.dynamic_config();
            if s.number_of_servers() == 0 {
                return Some(format!("world-proc {first}"));
            }
            if s.number_of_clients() == 0 {
                return Some(format!("agent-proc {first}"));
            }
        }
        for (first, view, affect) in &services {
            if view.dynamic_config().number_of_subscribers() == 0
                || affect.dynamic_config().number_of_publishers() == 0
            {
                return Some("affect-proc".to_string());
            }
            if affect.dynamic_config().number_of_subscribers() == 0 {
                return Some(format!("agent-proc {first}"));
            }
        }
        (ports
            .results_service
            .dynamic_config()
            .number_of_publishers()
            < pairs.len())
        .then(|| "an agent-proc's results port".to_string())
    };
    loop {
        if ipc::stop_requested() {
            return Ok(Some(Ending::Interrupted(ipc::stop_signal())));
        }
        // A pair that dies before the session is connected restarts as it was (no
        // trial was played: the agents start once the launcher is connected).
        let end = check_children(procs, &[], pairs, options, node, session, Some(supervisor));
        if let Some(end) = end {
            return Ok(Some(end));
        }
        restart_if_due(spawner, &mut supervisor.affect, procs, node)?;
        for (g, pair) in pairs.iter().enumerate() {
            let s = &mut supervisor.pairs[g];
            if s.scheduled() && pair_ended(procs, g) && s.take_due() {
                node.try_cleanup_dead_nodes();
                spawner.pair_from(procs, g, pair, u64::from(s.restarts) << 40, &[])?;
                s.started();
            }
        }
        match missing() {
            None => {
                // The agents start once the launcher is connected to their records.
                RecordsAck::now(ports, session)?;
                return Ok(None);
            }
            Some(who) if spawned.elapsed() >= connect_timeout => {
                return Ok(Some(Ending::Failed(format!(
                    "{who} did not connect within {connect_timeout:?}"
                ))));
            }
            Some(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// When the launcher last told the agent processes that its results subscriber is
/// connected to their record publishers (`ipc::acknowledge_records`).
struct RecordsAck {
    publishers: usize,
    at: Instant,
}

impl RecordsAck {
    /// How often the acknowledgement is renewed while the number of publishers stays
    /// the same (one that left and one that came between two looks).
    const RENEW: Duration = Duration::from_millis(200);

    fn now(ports: &Ports, session: &Session) -> anyhow::Result<RecordsAck> {
        let publishers = ports
            .results_service
            .dynamic_config()
            .number_of_publishers();
        ipc::acknowledge_records(session, || ports.records.update_connections())?;
        Ok(RecordsAck {
            publishers,
            at: Instant::now(),
        })
    }

    /// Renew it if a publisher came or went, or it is older than [`Self::RENEW`].
    fn renew(&mut self, ports: &Ports, session: &Session) -> anyhow::Result<()> {
        let publishers = ports
            .results_service
            .dynamic_config()
            .number_of_publishers();
        if publishers != self.publishers || self.at.elapsed() >= Self::RENEW {
            *self = RecordsAck::now(ports, session)?;
        }
        Ok(())
    }
}

/// Start the successor of a dead affect process once its restart is due.
fn restart_if_due(
    spawner: &Spawner,
    supervisor: &mut Supervisor,
    procs: &mut Vec<Proc>,
    node: &IoxNode,
) -> anyhow::Result<()> {
    if supervisor.take_due() {
        // The dead one's ports removed, the agents count publishers that live.
        node.try_cleanup_dead_nodes();
        spawner.affect(procs, true)?;
        supervisor.started();
    }
    Ok(())
}

/// Checkpoints that agent processes may have written and the launcher has not taken:
/// (setting, run, trial).
type PendingCheckpoints = Vec<(affectrl_shared::config::Setting, u32, u32)>;

/// Per (setting, run) of the session, the trial of its last checkpoint (the one a
/// restarted pair goes on from).
type LastCheckpoints = BTreeMap<(affectrl_shared::config::Setting, u32), u32>;

/// Have both processes of pair `g` ended (reaped)?
fn pair_ended(procs: &mut [Proc], g: usize) -> bool {
    let mine = |p: &Proc| matches!(p.role, Role::World(h) | Role::Agent(h) if h == g);
    let mut alive = false;
    for p in procs.iter_mut().filter(|p| mine(p) && p.status.is_none()) {
        match p.child.try_wait() {
            Ok(Some(s)) => p.status = Some(s),
            _ => alive = true,
        }
    }
    !alive
}

/// Restart pair `g` once its restart is due and both its processes ended: the runs it
/// had not finished go on from their last checkpoints (or their first trials) in a new
/// world process and a new agent process; the trials they play again are taken as
/// replayed (with a live source, whose frames are new, their rows are dropped and
/// written again from the second play, which the learner goes on from), and the new
/// world numbers its views after the old one's. Returns the rows dropped.
/// (They are taken out of `summary`'s counts: their trials come again.)
fn restart_pair_if_due(
    g: usize,
    (spawner, supervisor): (&Spawner, &mut Supervisor),
    procs: &mut Vec<Proc>,
    node: &IoxNode,
    (pairs, settings): (&[Pair], &[affectrl_shared::config::Setting]),
    (tracks, book): (&mut [AgentTrack], &mut RunBook),
    (pending, results, last, summary): (
        &mut PendingCheckpoints,
        &mut ResultsDir,
        &mut LastCheckpoints,
        &mut LaunchSummary,
    ),
) -> anyhow::Result<()> {
    if !supervisor.scheduled() || !pair_ended(procs, g) || !supervisor.take_due() {
        return Ok(());
    }
    // The dead nodes' ports removed: the new processes count only live peers.
    node.try_cleanup_dead_nodes();
    let pair = &pairs[g];
    // Its pending checkpoints: taken if their rows are in, else dropped.
    let mut kept = Vec::with_capacity(pending.len());
    for (s, r, t) in pending.drain(..) {
        if pair.runs.contains(&r) {
            if book
                .next_trial
                .get(&(s, r))
                .is_some_and(|(_, next)| *next > t)
                && results.take_pending_checkpoint(s, r, t)?
            {
                last.insert((s, r), t);
            }
        } else {
            kept.push((s, r, t));
        }
    }
    *pending = kept;
    // A live source's frames of the trials played again are new: the rows after each
    // run's checkpoint are dropped and come again from the second play.
    if spawner.options.config.affect.source.is_live() {
        let begun: Vec<((affectrl_shared::config::Setting, u32), u32)> = book
            .next_trial
            .iter()
            .filter(|(_, (h, _))| *h == g)
            .map(|(k, (_, next))| (*k, *next))
            .collect();
        for ((s, r), next) in begun {
            let from = last.get(&(s, r)).copied().unwrap_or(0);
            if next > from + 1 {
                let rows = results.drop_rows_after(s, r, from)?;
                affectrl_ipc::say!(
                    "affectrl: setting {s} run {r}: {} rows after trial {from} (its last checkpoint) dropped; the restarted pair plays them again with new frames of the live source",
                    rows.len()
                );
                summary.replayed += rows.len() as u64;
                for row in &rows {
                    summary.trials = summary.trials.saturating_sub(1);
                    summary.steps = summary.steps.saturating_sub(u64::from(row.steps));
                    summary.missing_affect = summary
                        .missing_affect
                        .saturating_sub(u64::from(row.missing_affect));
                }
                book.next_trial.insert((s, r), (g, from + 1));
            }
        }
    }
    // Per setting, the runs not finished.
    let alone: Vec<(affectrl_shared::config::Setting, Vec<u32>)> = settings
        .iter()
        .map(|&s| {
            let runs = pair
                .runs
                .iter()
                .copied()
                .filter(|&r| {
                    book.unstarted[g].contains(&(s, r))
                        || book.next_trial.get(&(s, r)).is_some_and(|(h, _)| *h == g)
                })
                .collect::<Vec<u32>>();
            (s, runs)
        })
        .filter(|(_, runs)| !runs.is_empty())
        .collect();
    let mut runs: Vec<u32> = alone.iter().flat_map(|(_, r)| r.iter().copied()).collect();
    runs.sort_unstable();
    runs.dedup();
    let runs: Vec<u32> = pair
        .runs
        .iter()
        .copied()
        .filter(|r| runs.contains(r))
        .collect();
    for k in pair.agents() {
        let t = &mut tracks[k as usize];
        t.next_seq = 1;
        t.done = runs.is_empty();
    }
    book.replaying[g] = true;
    if runs.is_empty() {
        return Ok(());
    }
    let restarted = Pair {
        first: pair.first,
        count: pair.count,
        runs,
    };
    let base = u64::from(supervisor.restarts) << 40;
    // Settings that shared trials: each plays its runs whole from their checkpoints
    // (the shared trials of a run are not played once again for all of them).
    let alone = if settings.len() > 1 {
        alone
    } else {
        Vec::new()
    };
    spawner.pair_from(procs, g, &restarted, base, &alone)?;
    supervisor.started();
    Ok(())
}

/// Receive the trial records, check each and append it to the results, until every
/// agent is done, a signal, or a child's end stops the session.
#[allow(clippy::too_many_arguments)]
fn collect_records(
    options: &LaunchOptions,
    session: &Session,
    pairs: &[Pair],
    procs: &mut Vec<Proc>,
    ports: &Ports,
    (spawner, supervisor): (&Spawner, &mut Supervisors),
    results: &mut ResultsDir,
    progress: &mut dyn Progress,
    summary: &mut LaunchSummary,
) -> anyhow::Result<Ending> {
    let config = &options.config;
    let checkpoints = spawner.checkpoints;
    let n: u32 = pairs.iter().map(|p| p.count).sum();
    let settings = session_settings(options);
    let runs_total: usize = pairs.iter().map(|p| p.runs.len()).sum::<usize>() * settings.len();
    let trials = config.experiment.trials;
    let max_steps = config.world.max_steps;
    let mut tracks: Vec<AgentTrack> = pairs
        .iter()
        .enumerate()
        .flat_map(|(g, pair)| {
            pair.agents().map(move |_| AgentTrack {
                pair: g,
                next_seq: 1,
                done: false,
            })
        })
        .collect();
    // Runs that go on from a checkpoint continue after its trial; the others start.
    let mut book = RunBook {
        next_trial: BTreeMap::new(),
        unstarted: pairs
            .iter()
            .map(|p| {
                settings
                    .iter()
                    .flat_map(|&s| p.runs.iter().map(move |&r| (s, r)))
                    .collect()
            })
            .collect(),
        replaying: vec![false; pairs.len()],
    };
    if checkpoints.is_some() {
        for (g, unstarted) in book.unstarted.iter_mut().enumerate() {
            for (key, c) in &results.resume {
                if unstarted.remove(key) {
                    book.next_trial.insert(*key, (g, c.trials_done + 1));
                }
            }
        }
    }
    // Trials after which an agent process writes a pending checkpoint, taken once the
    // trial's row is on disk.
    let every = checkpoints.map_or(0, |c| c.every);
    let mut pending: Vec<(affectrl_shared::config::Setting, u32, u32)> = Vec::new();
    let mut last: LastCheckpoints = results
        .resume
        .iter()
        .map(|(k, c)| (*k, c.trials_done))
        .collect();
    let mut rejections = ipc::Rejections::new("affectrl");
    let mut ack = RecordsAck::now(ports, session)?;
    let ending = loop {
        ack.renew(ports, session)?;
        // Records first: a child that ended may have left its last ones.
        while let Some(sample) = ports
            .records
            .receive()
            .map_err(ipc::err("receiving a record"))?
        {
            let m: TrialRecordMsg = *sample;
            drop(sample);
            match accept(&m, &mut tracks, &mut book, trials, max_steps, &settings) {
                Err(why) => rejections.reject("record", || why),
                Ok(Accepted::Done) => summary.played_steps += m.total_steps,
                Ok(Accepted::Replayed) => summary.replayed += 1,
                Ok(Accepted::Trial(record)) => {
                    results.append(&record)?;
                    progress.trial_done(&record);
                    summary.trials += 1;
                    summary.steps += u64::from(record.steps);
                    summary.missing_affect += u64::from(record.missing_affect);
                    let (s, r, t) = (record.setting, record.run, record.trial);
                    if t == trials {
                        if checkpoints.is_some() {
                            pending.retain(|p| (p.0, p.1) != (s, r));
                            results.run_done(s, r)?;
                        } else {
                            results.sync()?;
                        }
                        summary.runs += 1;
                        progress.run_done(summary.runs, runs_total, summary.steps);
                    } else if every > 0 && t % every == 0 {
                        pending.push((s, r, t));
                    }
                }
            }
        }
        // A pending checkpoint is written after its trial's record was sent: it may
        // come a moment after the row.
        if !pending.is_empty() {
            let mut kept = Vec::with_capacity(pending.len());
            for (s, r, t) in pending.drain(..) {
                if results.take_pending_checkpoint(s, r, t)? {
                    last.insert((s, r), t);
                } else {
                    kept.push((s, r, t));
                }
            }
            pending = kept;
        }
        if ipc::stop_requested() {
            break Ending::Interrupted(ipc::stop_signal());
        }
        // After the drain: the dead pair's records are all in.
        for g in 0..pairs.len() {
            restart_pair_if_due(
                g,
                (spawner, &mut supervisor.pairs[g]),
                procs,
                &ports.node,
                (pairs, &settings),
                (&mut tracks, &mut book),
                (&mut pending, &mut *results, &mut last, &mut *summary),
            )?;
        }
        let done: Vec<u32> = (0..n).filter(|k| tracks[*k as usize].done).collect();
        if let Some(end) = check_children(
            procs,
            &done,
            pairs,
            options,
            &ports.node,
            session,
            Some(supervisor),
        ) {
            break end;
        }
        restart_if_due(spawner, &mut supervisor.affect, procs, &ports.node)?;
        if done.len() == n as usize {
            let pairs_ended = procs
                .iter()
                .filter(|p| p.role != Role::Affect)
                .all(|p| p.status.is_some());
            if pairs_ended {
                break Ending::Finished;
            }
        }
        match ports
            .records_listener
            .timed_wait(|_| {}, Duration::from_millis(50))
        {
            Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
            Err(e) => bail!("waiting for records: {e:?}"),
        }
    };
    summary.rejected = rejections.total();
    if rejections.total() > 0 {
        affectrl_ipc::say!("affectrl: {}", rejections.summary());
    }
    Ok(ending)
}

/// Tell every affect process (also a replacement that is not our child) to end; after a
/// finished session give ours a moment to end on `Stop`, else SIGTERM what still runs.
/// Then wait for replacement affect processes to leave the session.
fn stop_affect(finished: bool, session: &Session, procs: &mut [Proc], ports: &Ports) {
    let _ = ports.control.send_copy(Control {
        seq: 1,
        generation: ipc::monotonic_ns(),
        sender_pid: std::process::id(),
        kind: ControlKind::Stop as u8,
        _pad: [0; 3],
    });
    let _ = ipc::notify(&ports.wake);
    if finished {
        // The affect process ends on Stop; give it a moment before SIGTERM.
        let deadline = Instant::now() + Duration::from_secs(2);
        loop {
            for p in procs.iter_mut().filter(|p| p.status.is_none()) {
                if let Ok(Some(s)) = p.child.try_wait() {
                    p.status = Some(s);
                }
            }
            if procs.iter().all(|p| p.status.is_some()) || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    } else {
        for p in procs.iter_mut().filter(|p| p.status.is_none()) {
            super::children::signal(&p.child, libc::SIGTERM);
        }
    }
    // Wait for replacement affect processes (not our children) to leave the session.
    let _ = ipc::wait_until(
        Duration::from_secs(2),
        "the affect processes to end",
        || {
            ipc::list_nodes(session.iox_config())
                .map(|v| !v.iter().any(|x| x.alive && x.name == "affect"))
                .unwrap_or(true)
        },
    );
}
