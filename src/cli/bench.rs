//! `affectrl bench latency|throughput|faces|numba|study|soak`: the measurements, each printed as a
//! table and written as JSON.

use super::ExitStatus;
use crate::bench::faces::{faces_bench, faces_table, FacesBenchOptions};
use crate::bench::numba::{numba_bench, numba_table, NumbaOptions};
use crate::bench::soak::{soak, soak_table, SoakOptions};
use crate::bench::study::{
    study_bench, study_table, study_windows_bench, windows_table, Compare, PageClient,
    StudyBenchOptions, WindowsOptions,
};
use crate::bench::throughput::{throughput, throughput_table, Layout, ThroughputOptions};
use crate::bench::{latency, table, LatencyOptions};
use affectrl_ipc::{self as ipc, WaitMode};
use affectrl_shared::config::{FaceDetector, Setting};
use affectrl_shared::source_spec::SourceSpec;
use anyhow::Context;
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// World↔agent step round trip over iceoryx2 for each wait strategy, the affect
    /// publish→receive latency, the same step in-process, and a Unix-domain-socket round
    /// trip of the same bytes; prints one table (µs) and writes it as JSON.
    Latency {
        /// Measured round trips per row.
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Round trips before measuring.
        #[arg(long, default_value_t = 2_000)]
        warmup: usize,
        /// Wait strategies of the step round trip (auto, block, spin:N, poll).
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "auto,block,spin:1000,poll"
        )]
        modes: Vec<WaitMode>,
        /// Wait strategies of the affect hops.
        #[arg(long, value_delimiter = ',', default_value = "auto,block")]
        affect_modes: Vec<WaitMode>,
        /// Affect samples measured.
        #[arg(long, default_value_t = 2_000)]
        affect_samples: usize,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-latency.json")]
        json: PathBuf,
    },
    /// The classifier path's speed per face detector: a face set classified (images/s),
    /// judged steps/s of in-process runs with `--affect faces:DIR`, and frames/s and
    /// per-stage latency of a video through the live path; prints two tables and writes
    /// them as JSON. Needs the venv build.
    Faces {
        /// The face set (make one with affect-proc/python/make_face_set.py).
        #[arg(long, value_name = "DIR")]
        set: PathBuf,
        /// Face detectors measured, in order.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "blazeface,blazeface-full,haar"
        )]
        detectors: Vec<FaceDetector>,
        /// The video of the live path (default: py-feat's WolfgangLanger_Pexels.mp4).
        #[arg(long, value_name = "FILE")]
        video: Option<PathBuf>,
        /// Frames read on the live path.
        #[arg(long, default_value_t = 200)]
        frames: u64,
        /// The setting of the judged-steps runs (none, a, b, c).
        #[arg(long, default_value = "c")]
        setting: Setting,
        /// Runs of the judged-steps sweep.
        #[arg(long, default_value_t = 4)]
        runs: u32,
        /// Trials per run.
        #[arg(long, default_value_t = 50)]
        trials: u32,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-faces.json")]
        json: PathBuf,
    },
    /// What the study's gateway and pages cost the session. `--compare rounds` (the
    /// default): pairs of rounds of one short run of setting a, the process trio alone
    /// (as `run`) and `affectrl study` with both pages open in headless Chromium
    /// (chromium and chromium-driver installed), the order alternating from pair to
    /// pair; the median over the pairs of the steps/s with pages over without in the
    /// trials before the social period (the same steps in every round), the steps/s of
    /// the trials outside the period and of all, and the pages' latencies. `--compare
    /// windows`: one long study whose pages are disconnected and connected again in
    /// alternating windows (ABBA pairs); the median over the pairs of the windows'
    /// steps/s with pages over without. Both print a confidence interval of the median.
    /// Needs the venv build (the face is a rehearsal video made from the test data).
    Study {
        /// Rounds apart (`rounds`) or windows of one session (`windows`).
        #[arg(long, value_enum, default_value_t = Compare::Rounds)]
        compare: Compare,
        /// Pairs of rounds (one without pages and one with each; `--compare rounds`).
        #[arg(long, default_value_t = 5)]
        rounds: u32,
        /// Pairs of windows (one without pages and one with each; `--compare windows`).
        #[arg(long, default_value_t = 16)]
        windows: u32,
        /// Measured seconds of a window (`--compare windows`).
        #[arg(long, default_value_t = 0.6)]
        window_s: f64,
        /// Seconds at the start of each window left unmeasured: a page's reload and first
        /// drawing, or its going (`--compare windows`).
        #[arg(long, default_value_t = 0.4)]
        settle_s: f64,
        /// Trials of the run (default: 130 for rounds, 6000 for windows).
        #[arg(long)]
        trials: Option<u32>,
        /// Step cap of a trial.
        #[arg(long, default_value_t = 5000)]
        max_steps: u32,
        /// First trial of setting a's social period (the trials before it, after the
        /// warm-up, are compared; default: the trials' count minus 9).
        #[arg(long)]
        period_first: Option<u32>,
        /// Last trial of setting a's social period (default: the trials' count minus 5).
        #[arg(long)]
        period_last: Option<u32>,
        /// The first trials, left out of the comparison in every round alike (the
        /// participant's page turns to the task and draws the maze first while they
        /// play) and reported on their own; with windows, the first window starts after
        /// them.
        #[arg(long, default_value_t = 10)]
        warmup_trials: u32,
        /// Seconds a paced social step lasts.
        #[arg(long, default_value_t = 0.02)]
        social_step_s: f64,
        /// Where the rounds' folders go (kept).
        #[arg(long, default_value = "bench-study")]
        dir: PathBuf,
        /// Open only the participant's page in the rounds with pages (what the
        /// experimenter's page costs is the difference to a run without this).
        #[arg(long)]
        participant_page_only: bool,
        /// What opens the pages: headless Chromium (the pages rendered), or a plain
        /// WebSocket client per page that acknowledges what it is sent and renders
        /// nothing (the gateway's own cost).
        #[arg(long, value_enum, default_value_t = PageClient::Chromium)]
        client: PageClient,
        /// How the session's processes wait (`ipc.wait`: auto, block, spin:N, poll);
        /// default the config's (auto).
        #[arg(long, value_name = "MODE")]
        wait: Option<WaitMode>,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-study.json")]
        json: PathBuf,
    },
    /// The in-process step on one thread against a numba copy of the same agent
    /// (benches/numba/agent_step.py, run by the venv's Python on the Rust run's
    /// config.toml) in one run: steps/s of each and the ratio, steps per trial of trials
    /// 1-10 and the last 20, the numba copy's work per step; prints one table and writes
    /// it as JSON. Needs the venv with numba (`bash scripts/setup-python.sh`).
    Numba {
        /// The setting run (none, a, b, c).
        #[arg(long, default_value = "b")]
        setting: Setting,
        /// Runs of each side.
        #[arg(long, default_value_t = 8)]
        runs: u32,
        /// Trials per run.
        #[arg(long, default_value_t = 200)]
        trials: u32,
        /// Base seed (each side draws its own random numbers from it).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The numba copy (default: benches/numba/agent_step.py of the repository).
        #[arg(long, value_name = "FILE")]
        script: Option<PathBuf>,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-numba.json")]
        json: PathBuf,
    },
    /// Steps/s of the same runs in-process (per thread count) and over the process trio
    /// (per number of agents, layout and wait strategy), in one run; prints one table
    /// and writes it as JSON.
    Throughput {
        /// The setting run (none, a, b, c).
        #[arg(long, default_value = "b")]
        setting: Setting,
        /// Runs per case (at least the largest --agents, so every agent plays).
        #[arg(long, default_value_t = 16)]
        runs: u32,
        /// Trials per run.
        #[arg(long, default_value_t = 5)]
        trials: u32,
        /// In-process thread counts.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Trio sizes (--agents N).
        #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
        agents: Vec<u32>,
        /// Trio wait strategies (auto, block, spin:N, poll).
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "auto,block,spin:1000,poll"
        )]
        modes: Vec<WaitMode>,
        /// Trio layouts: batched (one world and one agent process for all agents,
        /// `--pairs 1`, in two halves taking turns), serial (batched in one batch a step,
        /// `--overlap false`), threads (batched, the agent process learning on two
        /// threads, `--threads 2`) and pairs (one world/agent process pair per agent,
        /// `--pairs N`).
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "batched,serial,threads,pairs"
        )]
        layouts: Vec<Layout>,
        /// Times every case is played, the cases taking turns; each row is the
        /// case's median round.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=99))]
        rounds: u32,
        /// Where to write the JSON report.
        #[arg(long, default_value = "bench-throughput.json")]
        json: PathBuf,
    },
    /// A long session as a study runs it, watched for leaks: the trio with several
    /// agents and a live source (paced), a viewer and a results client attached, the
    /// affect source replaced every few seconds; samples each process's RSS and open
    /// descriptors and the session's /dev/shm files, prints the growth per hour after
    /// the warm-up. Needs the live sources (the `python` feature).
    Soak {
        /// Length of the session.
        #[arg(long, default_value_t = 30.0)]
        minutes: f64,
        /// Minutes at the start not counted in the growth.
        #[arg(long, default_value_t = 5.0)]
        warmup_minutes: f64,
        /// Agents of the session.
        #[arg(long, default_value_t = 4)]
        agents: u32,
        /// The live source (video:FILE, images:DIR, camera[:INDEX]); every replacement
        /// uses it too.
        #[arg(long = "affect", value_name = "SOURCE")]
        affect: SourceSpec,
        /// Seconds between replacements of the affect source.
        #[arg(long, default_value_t = 5.0)]
        swap_every_s: f64,
        /// Seconds between samples.
        #[arg(long, default_value_t = 10.0)]
        sample_every_s: f64,
        /// Seconds a paced judged step lasts (`affect.social_step_s`).
        #[arg(long, default_value_t = 0.05)]
        social_step_s: f64,
        /// Where to write the JSON report (every sample).
        #[arg(long, default_value = "bench-soak.json")]
        json: PathBuf,
    },
}

/// `affectrl bench latency`, `throughput`, `faces`, `numba`, `study` and `soak`.
pub fn bench(command: BenchCommand) -> anyhow::Result<ExitStatus> {
    ipc::init_iox_logging();
    let (text, json_text, json) = match command {
        BenchCommand::Latency {
            steps,
            warmup,
            modes,
            affect_modes,
            affect_samples,
            json,
        } => {
            let opts = LatencyOptions {
                steps,
                warmup,
                modes,
                affect_modes,
                affect_samples,
                bin_dir: None,
            };
            let report = latency(&opts, |r| {
                affectrl_ipc::say!("measured: {} (p50 {:.2} µs)", r.name, r.p50_us)
            })?;
            (table(&report), serde_json::to_string_pretty(&report)?, json)
        }
        BenchCommand::Throughput {
            setting,
            runs,
            trials,
            threads,
            agents,
            modes,
            layouts,
            rounds,
            json,
        } => {
            if let Some(&n) = agents.iter().max() {
                if n > runs {
                    anyhow::bail!("--agents {n} needs at least {n} runs (--runs {runs})");
                }
            }
            let opts = ThroughputOptions {
                setting,
                runs,
                trials,
                threads,
                agents,
                modes,
                layouts,
                rounds,
                bin_dir: None,
            };
            let report = throughput(&opts, |c| {
                affectrl_ipc::say!(
                    "measured: {} threads {} agents {} pairs {} wait {}: {:.0} steps/s",
                    c.kind,
                    c.threads,
                    c.agents,
                    c.pairs,
                    c.wait,
                    c.steps_per_s
                )
            })?;
            (
                throughput_table(&report),
                serde_json::to_string_pretty(&report)?,
                json,
            )
        }
        BenchCommand::Numba {
            setting,
            runs,
            trials,
            seed,
            script,
            json,
        } => {
            let opts = NumbaOptions {
                setting,
                runs,
                trials,
                seed,
                script,
            };
            let report = numba_bench(&opts, |line| affectrl_ipc::say!("{line}"))?;
            (
                numba_table(&report),
                serde_json::to_string_pretty(&report)?,
                json,
            )
        }
        BenchCommand::Study {
            compare,
            rounds,
            windows,
            window_s,
            settle_s,
            trials,
            max_steps,
            period_first,
            period_last,
            warmup_trials,
            social_step_s,
            dir,
            participant_page_only,
            client,
            wait,
            json,
        } => {
            let trials = trials.unwrap_or(match compare {
                Compare::Rounds => 130,
                Compare::Windows => 6000,
            });
            let first = period_first.unwrap_or(trials.saturating_sub(9));
            let opts = StudyBenchOptions {
                rounds,
                trials,
                max_steps,
                period: (first, period_last.unwrap_or(first + 4)),
                warmup_trials,
                social_step_s,
                dir,
                experimenter_page: !participant_page_only,
                client,
                wait,
            };
            match compare {
                Compare::Rounds => {
                    let report = study_bench(&opts, |r| {
                        affectrl_ipc::say!(
                            "measured: pair {}, {} pages: {:.0} steps/s in the warm-up, {:.0} after it before the social period, {:.0} outside it, {:.0} over all trials",
                            r.pair + 1,
                            if r.pages { "with" } else { "no" },
                            r.warmup_steps_per_s,
                            r.pre_steps_per_s,
                            r.unpaced_steps_per_s,
                            r.steps_per_s
                        )
                    })?;
                    (
                        study_table(&report),
                        serde_json::to_string_pretty(&report)?,
                        json,
                    )
                }
                Compare::Windows => {
                    let w = WindowsOptions {
                        pairs: windows,
                        window_s,
                        settle_s,
                    };
                    let report = study_windows_bench(&opts, &w, |x| {
                        affectrl_ipc::say!(
                            "measured: pair {}, pages {}: {:.0} steps/s over {} trials",
                            x.pair + 1,
                            if x.pages { "open" } else { "none" },
                            x.steps_per_s,
                            x.trials
                        )
                    })?;
                    (
                        windows_table(&report),
                        serde_json::to_string_pretty(&report)?,
                        json,
                    )
                }
            }
        }
        BenchCommand::Faces {
            set,
            detectors,
            video,
            frames,
            setting,
            runs,
            trials,
            json,
        } => {
            let opts = FacesBenchOptions {
                set,
                detectors,
                video,
                frames,
                setting,
                runs,
                trials,
            };
            let report = faces_bench(&opts, |c| {
                affectrl_ipc::say!(
                    "measured: {}: {:.1} images/s, {:.0} judged steps/s, {:.1} frames/s",
                    c.detector,
                    c.images_per_s,
                    c.judged_per_s,
                    c.frames_per_s
                )
            })?;
            (
                faces_table(&report),
                serde_json::to_string_pretty(&report)?,
                json,
            )
        }
        BenchCommand::Soak {
            minutes,
            warmup_minutes,
            agents,
            affect,
            swap_every_s,
            sample_every_s,
            social_step_s,
            json,
        } => {
            let opts = SoakOptions {
                minutes,
                warmup_minutes,
                agents,
                affect,
                swap_every_s,
                sample_every_s,
                social_step_s,
                exe: std::env::current_exe().context("finding the affectrl binary")?,
            };
            let report = soak(&opts, |line| ipc::say!("{line}"))?;
            (
                soak_table(&report),
                serde_json::to_string_pretty(&report)?,
                json,
            )
        }
    };
    print!("{text}");
    std::fs::write(&json, json_text + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    println!("→ {}", json.display());
    Ok(0)
}
