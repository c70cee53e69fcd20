//! Progress of a sweep as its runs and trials finish: an indicatif bar when stderr is a
//! terminal; otherwise (output sent to a file, a Slurm job's log) one plain line every
//! 30 s, so a log shows how far a long command got and how long it still needs:
//!
//! ```text
//! progress: 12/32 runs, 240/640 trials, 351k steps/s, 1m05s elapsed, ~1m48s left
//! ```
//!
//! The interval is `AFFECTRL_PROGRESS_INTERVAL_S` seconds when set (tests use a short
//! one). Not here: what the sweep runs or writes (`sweep`, `results`).

use crate::results::TrialRecord;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Progress callbacks (a progress bar, or nothing).
pub trait Progress {
    fn run_done(&mut self, _runs_done: usize, _runs_total: usize, _steps: u64) {}
    /// A trial was written (for trial-level rates and time left).
    fn trial_done(&mut self, _record: &TrialRecord) {}
}

pub struct NoProgress;
impl Progress for NoProgress {}

/// Seconds between plain progress lines unless the environment says otherwise.
pub const DEFAULT_INTERVAL_S: f64 = 30.0;
/// The environment variable that sets the interval of the plain lines (seconds, > 0).
pub const INTERVAL_ENV: &str = "AFFECTRL_PROGRESS_INTERVAL_S";

/// Time since the reporter started (injected in tests).
type Clock = Box<dyn Fn() -> Duration + Send>;

enum Output {
    Hidden,
    Bar(ProgressBar),
    Lines {
        every: Duration,
        /// When the next line is due (time since the start).
        next: Duration,
        sink: Box<dyn Write + Send>,
    },
}

/// Counts finished runs, trials and steps and shows them (see the module doc).
pub struct Reporter {
    out: Output,
    clock: Clock,
    runs_total: usize,
    runs_done: usize,
    trials_per_run: u64,
    trials: u64,
    steps: u64,
}

/// The plain-line interval from `AFFECTRL_PROGRESS_INTERVAL_S` (default 30 s).
pub fn interval_from_env() -> Duration {
    let default = Duration::from_secs_f64(DEFAULT_INTERVAL_S);
    match std::env::var(INTERVAL_ENV) {
        Err(_) => default,
        Ok(v) => match v.trim().parse::<f64>() {
            Ok(s) if s > 0.0 && s.is_finite() => Duration::from_secs_f64(s),
            _ => {
                affectrl_ipc::say!(
                    "affectrl: ignoring {INTERVAL_ENV}={v:?} (not a number of seconds > 0); progress every {DEFAULT_INTERVAL_S} s"
                );
                default
            }
        },
    }
}

/// `1h02m`, `3m05s` or `42s`.
pub fn format_duration(d: Duration) -> String {
    let s = d.as_secs();
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, min, sec) => format!("{min}m{sec:02}s"),
        (h, min, _) => format!("{h}h{min:02}m"),
    }
}

impl Reporter {
    /// For `runs` runs still to do of `trials_per_run` trials each, with `resumed` runs
    /// already on disk (said once at the start). Nothing is shown unless `show`.
    pub fn new(show: bool, runs: usize, trials_per_run: u32, resumed: usize) -> Reporter {
        let out = if !show {
            Output::Hidden
        } else if std::io::stderr().is_terminal() {
            let bar = ProgressBar::with_draw_target(
                Some(runs as u64 * u64::from(trials_per_run)),
                ProgressDrawTarget::stderr(),
            )
            .with_style(
                ProgressStyle::with_template("{elapsed} [{wide_bar}] {msg}, ~{eta} left")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            Output::Bar(bar)
        } else {
            let every = interval_from_env();
            Output::Lines {
                every,
                next: every,
                sink: Box::new(std::io::stderr()),
            }
        };
        let started = Instant::now();
        let mut r = Reporter::with_output(out, Box::new(move || started.elapsed()), runs);
        r.trials_per_run = u64::from(trials_per_run);
        if resumed > 0 {
            r.println(&format!("resuming: {resumed} runs already on disk"));
        }
        r.update_bar();
        r
    }

    /// Plain lines every `every` into `sink`, timed by `clock` (for tests).
    pub fn lines(
        every: Duration,
        sink: Box<dyn Write + Send>,
        clock: Box<dyn Fn() -> Duration + Send>,
        runs: usize,
        trials_per_run: u32,
    ) -> Reporter {
        let out = Output::Lines {
            every,
            next: every,
            sink,
        };
        let mut r = Reporter::with_output(out, clock, runs);
        r.trials_per_run = u64::from(trials_per_run);
        r
    }

    fn with_output(out: Output, clock: Clock, runs: usize) -> Reporter {
        Reporter {
            out,
            clock,
            runs_total: runs,
            runs_done: 0,
            trials_per_run: 0,
            trials: 0,
            steps: 0,
        }
    }

    /// A message above the bar, or a line of its own.
    pub fn println(&mut self, msg: &str) {
        match &mut self.out {
            Output::Hidden => {}
            Output::Bar(bar) => bar.println(msg),
            Output::Lines { sink, .. } => {
                let _ = writeln!(sink, "{msg}");
                let _ = sink.flush();
            }
        }
    }

    /// The progress line as it stands (without the `progress: ` prefix).
    pub fn status(&self) -> String {
        let elapsed = (self.clock)();
        let s = elapsed.as_secs_f64().max(1e-9);
        let trials_total = self.runs_total as u64 * self.trials_per_run;
        let left = if self.trials == 0 || trials_total == 0 {
            "?".to_string()
        } else {
            let rest = trials_total.saturating_sub(self.trials) as f64;
            format_duration(Duration::from_secs_f64(s * rest / self.trials as f64))
        };
        format!(
            "{}/{} runs, {}/{} trials, {:.0}k steps/s, {} elapsed, ~{} left",
            self.runs_done,
            self.runs_total,
            self.trials,
            trials_total,
            self.steps as f64 / s / 1000.0,
            format_duration(elapsed),
            left
        )
    }

    fn update_bar(&self) {
        if let Output::Bar(bar) = &self.out {
            let s = (self.clock)().as_secs_f64().max(1e-9);
            bar.set_message(format!(
                "{}/{} runs, {:.0} trials/s, {:.0}k steps/s",
                self.runs_done,
                self.runs_total,
                self.trials as f64 / s,
                self.steps as f64 / s / 1000.0
            ));
        }
    }

    /// Write a plain line if one is due; the next is due one interval later (lines
    /// skipped while nothing finished are not made up for).
    fn line_if_due(&mut self) {
        let now = (self.clock)();
        let due = match &self.out {
            Output::Lines { next, .. } => now >= *next,
            _ => false,
        };
        if !due {
            return;
        }
        let line = format!("progress: {}", self.status());
        if let Output::Lines { every, next, sink } = &mut self.out {
            while *next <= now {
                *next += *every;
            }
            let _ = writeln!(sink, "{line}");
            let _ = sink.flush();
        }
    }

    /// The end: the bar is cleared; plain output gets a last line (`done`, or
    /// `stopped` when runs are left) unless there was nothing to run.
    pub fn finish(&mut self) {
        match &mut self.out {
            Output::Hidden => {}
            Output::Bar(bar) => bar.finish_and_clear(),
            Output::Lines { .. } if self.runs_total == 0 => {}
            Output::Lines { .. } => {
                let how = if self.runs_done < self.runs_total {
                    "stopped"
                } else {
                    "done"
                };
                let line = format!("progress: {how}, {}", self.status());
                self.println(&line);
            }
        }
    }
}

impl Progress for Reporter {
    fn trial_done(&mut self, record: &TrialRecord) {
        self.trials += 1;
        self.steps += u64::from(record.steps);
        if let Output::Bar(bar) = &self.out {
            bar.inc(1);
            if self.trials.is_multiple_of(16) {
                self.update_bar();
            }
        }
        self.line_if_due();
    }

    fn run_done(&mut self, done: usize, total: usize, _steps: u64) {
        self.runs_done = done;
        self.runs_total = total;
        self.update_bar();
        self.line_if_due();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::config::Setting;
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::{Arc, Mutex};

    /// A sink the test can read, and a clock it sets by hand (milliseconds).
    #[derive(Clone, Default)]
    struct CapturedOutput(Arc<Mutex<Vec<u8>>>);
    impl Write for CapturedOutput {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    impl CapturedOutput {
        fn lines(&self) -> Vec<String> {
            String::from_utf8(self.0.lock().unwrap().clone())
                .unwrap()
                .lines()
                .map(str::to_string)
                .collect()
        }
    }

    fn record(steps: u32) -> TrialRecord {
        TrialRecord {
            setting: Setting::None,
            run: 0,
            trial: 1,
            steps,
            censored: false,
            social_steps: 0,
            missing_affect: 0,
            wall_s: 0.0,
        }
    }

    fn reporter(
        every_s: u64,
        runs: usize,
        trials: u32,
    ) -> (Reporter, CapturedOutput, Arc<AtomicU64>) {
        let sink = CapturedOutput::default();
        let ms = Arc::new(AtomicU64::new(0));
        let clock = ms.clone();
        let r = Reporter::lines(
            Duration::from_secs(every_s),
            Box::new(sink.clone()),
            Box::new(move || Duration::from_millis(clock.load(Ordering::SeqCst))),
            runs,
            trials,
        );
        (r, sink, ms)
    }

    #[test]
    fn plain_lines_come_once_per_interval_not_per_trial() {
        let (mut r, sink, ms) = reporter(30, 2, 10);
        // 10 trials in the first 29 s: nothing yet.
        for t in 0..10 {
            ms.store(t * 2900, Ordering::SeqCst);
            r.trial_done(&record(1000));
        }
        r.run_done(1, 2, 10_000);
        assert!(sink.lines().is_empty(), "{:?}", sink.lines());
        // At 30 s the first line; more trials before 60 s add none.
        ms.store(30_000, Ordering::SeqCst);
        r.trial_done(&record(1000));
        ms.store(59_999, Ordering::SeqCst);
        r.trial_done(&record(1000));
        // 11 of 20 trials in 30 s: 9 more take 30 × 9/11 = 24.5 s.
        assert_eq!(
            sink.lines(),
            ["progress: 1/2 runs, 11/20 trials, 0k steps/s, 30s elapsed, ~24s left"]
        );
        ms.store(60_000, Ordering::SeqCst);
        r.trial_done(&record(1000));
        assert_eq!(sink.lines().len(), 2);
    }

    #[test]
    fn a_long_silence_gives_one_line_not_a_burst() {
        let (mut r, sink, ms) = reporter(30, 4, 10);
        ms.store(125_000, Ordering::SeqCst);
        r.trial_done(&record(5));
        assert_eq!(sink.lines().len(), 1);
        // The next is due at 150 s, not at 60, 90 or 120.
        ms.store(149_000, Ordering::SeqCst);
        r.trial_done(&record(5));
        assert_eq!(sink.lines().len(), 1);
        ms.store(150_000, Ordering::SeqCst);
        r.run_done(1, 4, 10);
        assert_eq!(sink.lines().len(), 2);
        assert!(sink.lines()[1].starts_with("progress: 1/4 runs, 2/40 trials"));
    }

    #[test]
    fn the_line_gives_rate_and_time_left_from_trials_done() {
        let (mut r, _sink, ms) = reporter(30, 4, 50);
        assert!(r.status().ends_with("~? left"), "{}", r.status());
        for _ in 0..50 {
            r.trial_done(&record(2000));
        }
        r.run_done(1, 4, 100_000);
        ms.store(100_000, Ordering::SeqCst);
        // 50 of 200 trials in 100 s: 300 s left; 100 000 steps in 100 s.
        assert_eq!(
            r.status(),
            "1/4 runs, 50/200 trials, 1k steps/s, 1m40s elapsed, ~5m00s left"
        );
    }

    #[test]
    fn finish_writes_a_last_line() {
        let (mut r, sink, ms) = reporter(30, 1, 1);
        r.trial_done(&record(10));
        r.run_done(1, 1, 10);
        ms.store(3_000, Ordering::SeqCst);
        r.finish();
        assert_eq!(
            sink.lines(),
            ["progress: done, 1/1 runs, 1/1 trials, 0k steps/s, 3s elapsed, ~0s left"]
        );
    }

    #[test]
    fn finish_before_the_last_run_says_stopped() {
        let (mut r, sink, _ms) = reporter(30, 2, 1);
        r.trial_done(&record(10));
        r.run_done(1, 2, 10);
        r.finish();
        assert!(
            sink.lines()[0].starts_with("progress: stopped, 1/2 runs"),
            "{:?}",
            sink.lines()
        );
    }

    #[test]
    fn nothing_to_run_gives_no_line() {
        let (mut r, sink, _ms) = reporter(30, 0, 20);
        r.finish();
        assert!(sink.lines().is_empty(), "{:?}", sink.lines());
    }

    #[test]
    fn durations_read_as_hours_minutes_seconds() {
        assert_eq!(format_duration(Duration::from_secs(42)), "42s");
        assert_eq!(format_duration(Duration::from_secs(185)), "3m05s");
        assert_eq!(format_duration(Duration::from_secs(3720)), "1h02m");
    }
}
