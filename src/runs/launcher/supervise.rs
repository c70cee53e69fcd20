//! Supervision of the affect process and of each world/agent process pair: a dead one is
//! restarted after a delay that backs off, up to `supervise.max_restarts` times a
//! session (each pair and the affect process counting their own); one that dies again
//! within `supervise.min_uptime_ms` of its restart is a fault loop and ends the session.
//! The restarted affect process rebuilds a deterministic source from the session's
//! affect journal and answers the view its predecessor left unanswered
//! (`affect_proc::publish`); a restarted pair goes on from its runs' last checkpoints.

use super::children::describe_status;
use affectrl_shared::config::SuperviseConfig;
use std::process::ExitStatus;
use std::time::{Duration, Instant};

/// What becomes of a dead affect process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Verdict {
    /// Supervision is off (`--no-restart`): the session decides as without it.
    Unsupervised,
    /// A restart is scheduled.
    Restart,
    /// The session ends with this line.
    Stop(String),
}

pub(super) struct Supervisor {
    config: SuperviseConfig,
    /// Restarts done (or scheduled) in this session.
    pub(super) restarts: u32,
    /// The delay before the next restart.
    delay: Duration,
    /// When the scheduled restart is due.
    due: Option<Instant>,
    /// When the current affect process started, and whether it is a restarted one.
    started: Instant,
    restarted: bool,
    /// What a restart does ("restarting it", "restarting its pair …").
    restart: &'static str,
}

impl Supervisor {
    pub(super) fn new(config: &SuperviseConfig) -> Supervisor {
        Supervisor {
            config: config.clone(),
            restarts: 0,
            delay: Duration::from_millis(config.restart_delay_ms),
            due: None,
            started: Instant::now(),
            restarted: false,
            restart: "restarting it",
        }
    }

    /// A supervisor whose restart line says `restart` ("restarting its pair").
    pub(super) fn saying(mut self, restart: &'static str) -> Supervisor {
        self.restart = restart;
        self
    }

    pub(super) fn enabled(&self) -> bool {
        self.config.max_restarts > 0
    }

    /// An affect process was started now.
    pub(super) fn started(&mut self) {
        self.started = Instant::now();
    }

    /// Our process `who` ("affect-proc", "agent-proc 2") `pid` ended with `status` while
    /// the agents still need it.
    pub(super) fn died(&mut self, who: &str, pid: u32, status: ExitStatus) -> Verdict {
        if !self.enabled() {
            return Verdict::Unsupervised;
        }
        let c = &self.config;
        let lived = self.started.elapsed();
        let how = describe_status(status);
        if self.restarted && lived < Duration::from_millis(c.min_uptime_ms) {
            return Verdict::Stop(format!(
                "{who} (pid {pid}) {how} {:.0} ms after its restart (a fault loop: within supervise.min_uptime_ms = {}); stopping the session",
                lived.as_secs_f64() * 1e3,
                c.min_uptime_ms
            ));
        }
        if self.restarts >= c.max_restarts {
            return Verdict::Stop(format!(
                "{who} (pid {pid}) {how} after {} restarts (supervise.max_restarts = {}); stopping the session",
                self.restarts, c.max_restarts
            ));
        }
        if lived >= Duration::from_secs(c.healthy_s) {
            self.delay = Duration::from_millis(c.restart_delay_ms);
        }
        self.restarts += 1;
        self.due = Some(Instant::now() + self.delay);
        affectrl_ipc::say!(
            "affectrl: {who} (pid {pid}) {how}; {} in {} ms (restart {} of at most {})",
            self.restart,
            self.delay.as_millis(),
            self.restarts,
            c.max_restarts
        );
        self.delay = (self.delay * 2).min(Duration::from_millis(c.max_restart_delay_ms));
        Verdict::Restart
    }

    /// Is a restart scheduled (due or not)?
    pub(super) fn scheduled(&self) -> bool {
        self.due.is_some()
    }

    /// Is a scheduled restart due now? (Then it is no longer scheduled.)
    pub(super) fn take_due(&mut self) -> bool {
        match self.due {
            Some(at) if Instant::now() >= at => {
                self.due = None;
                self.restarted = true;
                true
            }
            _ => false,
        }
    }
}

/// The supervisors of a session: the affect process's, and one per world/agent pair.
pub(super) struct Supervisors {
    pub(super) affect: Supervisor,
    pub(super) pairs: Vec<Supervisor>,
    /// A dead pair is restarted (else its death ends the session).
    pub(super) restart_pairs: bool,
}

impl Supervisors {
    pub(super) fn new(config: &SuperviseConfig, pairs: usize, restart_pairs: bool) -> Supervisors {
        Supervisors {
            affect: Supervisor::new(config),
            pairs: (0..pairs)
                .map(|_| {
                    Supervisor::new(config)
                        .saying("restarting its pair from its runs' last checkpoints")
                })
                .collect(),
            restart_pairs,
        }
    }

    /// Restarts of the pairs, over all of them.
    pub(super) fn pair_restarts(&self) -> u32 {
        self.pairs.iter().map(|s| s.restarts).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    fn killed() -> ExitStatus {
        ExitStatus::from_raw(libc::SIGKILL)
    }

    fn config(max_restarts: u32, min_uptime_ms: u64) -> SuperviseConfig {
        SuperviseConfig {
            max_restarts,
            restart_delay_ms: 10,
            max_restart_delay_ms: 40,
            min_uptime_ms,
            healthy_s: 3600,
        }
    }

    #[test]
    fn restarts_back_off_and_stop_at_the_limit() {
        let mut s = Supervisor::new(&config(3, 0));
        for delay in [10, 20, 40] {
            assert_eq!(s.delay, Duration::from_millis(delay));
            assert_eq!(s.died("affect-proc", 7, killed()), Verdict::Restart);
            std::thread::sleep(Duration::from_millis(delay + 5));
            assert!(s.take_due());
            assert!(!s.take_due());
            s.started();
        }
        assert_eq!(s.delay, Duration::from_millis(40));
        let Verdict::Stop(line) = s.died("affect-proc", 7, killed()) else {
            panic!("a fourth death must stop the session")
        };
        assert!(line.contains("after 3 restarts"), "{line}");
        assert_eq!(s.restarts, 3);
    }

    #[test]
    fn a_restarted_process_that_dies_at_once_is_a_fault_loop() {
        let mut s = Supervisor::new(&config(5, 60_000));
        // The first process may die at any time: it is restarted.
        assert_eq!(s.died("affect-proc", 7, killed()), Verdict::Restart);
        std::thread::sleep(Duration::from_millis(15));
        assert!(s.take_due());
        s.started();
        let Verdict::Stop(line) = s.died("affect-proc", 8, killed()) else {
            panic!("a restarted process dying at once is a fault loop")
        };
        assert!(
            line.contains("affect-proc (pid 8)") && line.contains("fault loop"),
            "{line}"
        );
    }

    #[test]
    fn without_restarts_the_session_decides_as_before() {
        let mut s = Supervisor::new(&config(0, 0));
        assert_eq!(s.died("affect-proc", 7, killed()), Verdict::Unsupervised);
    }
}
