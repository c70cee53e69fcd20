//! The command line of `affectrl`: the argument structs (clap) and one function per
//! command. `main.rs` parses [`Cli`] and hands it to [`execute`].
//!
//! - [`overrides`]: the one struct of config overrides that `run`, `reproduce` and
//!   `config` flatten (`--config`, `--preset`, `--setting`, `--runs`, ...).
//! - [`experiments`]: `run` (in-process or over the process trio) and `reproduce`.
//! - [`results_folders`]: `plot`, `merge` and `faces-benefit` of results folders.
//! - [`power`]: `power` (each claim's power against runs a setting) and `plan`.
//! - [`study`]: `study` (a participant's session with its web gateway).
//! - [`affect`]: `affect` (swap the affect source of a session) and `affect check`.
//! - [`view`]: `view` (watch a session in the terminal).
//! - [`bench`]: `bench latency`, `bench throughput`, `bench faces`, `bench numba`.
//! - [`session_info`]: `session list`, `session config ID`, `session layouts` (for
//!   clients).
//! - [`world`]: `world percept` and `world show`.
//!
//! The IPC options (`--wait`, the timeouts, `--session`, `--agents`) are
//! [`affectrl_ipc::cli::IpcArgs`], shared with the three process binaries.

pub mod affect;
pub mod bench;
pub mod experiments;
pub mod overrides;
pub mod power;
pub mod results_folders;
pub mod session_info;
pub mod study;
pub mod view;
pub mod world;

use clap::{Parser, Subcommand};

/// What a command ends with when it does not fail: the process exit status.
pub type ExitStatus = i32;

#[derive(Parser)]
#[command(
    name = "affectrl",
    version,
    about = "Social reward from facial expressions for a learning robot (reproduction and beyond)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run an experiment: runs of one social setting, written to a results folder. By
    /// default world, agent and affect run as separate processes over iceoryx2 (see
    /// docs/ipc.md); `--in-process` runs them in this process (same numbers).
    Run(experiments::RunArgs),
    /// Run a participant's study: the process trio per run, held until the participant
    /// is ready, and a web gateway serving the participant's and the experimenter's
    /// pages (see docs/study.md).
    Study(study::StudyArgs),
    /// Print a config (the default, a preset, or a file merged onto its preset, with the
    /// overrides given) as TOML.
    Config(overrides::ConfigArgs),
    /// Look at the world: percepts and the map.
    World {
        #[command(subcommand)]
        command: world::WorldCommand,
    },
    /// Reproduce the chapter's Figure 6.2: settings none, a, b, c on all cores, then
    /// figures and summary (resumable; Ctrl-C keeps finished runs).
    Reproduce(experiments::ReproduceArgs),
    /// Redraw the figures and summary of a results folder (reads config.toml, trials.csv).
    Plot(results_folders::PlotArgs),
    /// Join the results folders of the shards of one sweep into OUT.
    Merge(results_folders::MergeArgs),
    /// The critical-period benefit (social − none during the period, 95 % interval)
    /// against classifier accuracy, from `reproduce --affect faces:DIR` folders (and an
    /// oracle one as the perfect reader): faces-benefit.{csv,png,svg} in --out.
    FacesBenefit(results_folders::FacesBenefitArgs),
    /// The power of each of the chapter's claims against the runs a setting, resampled
    /// (paired by run) from `reproduce` folders: power.{csv,md} and
    /// power-FOLDER.{png,svg} in --out.
    Power(power::PowerArgs),
    /// Plan a study: the participant's expected time (paced social steps) and the
    /// power of each claim at its runs a setting, for a classifier accuracy, from
    /// `reproduce` folders (the oracle's, face sets').
    Plan(power::PlanArgs),
    /// Start a replacement affect process for a running session (IPC runs): it connects,
    /// then the session's current affect process ends; the agents keep learning through
    /// the gap (missing affect counts as neutral and is counted in trials.csv).
    /// `affectrl affect check --affect S`: check a camera, video or image folder and the
    /// classifier before a session (no session needed).
    Affect(affect::AffectArgs),
    /// Measure: `bench latency` (step round trips over iceoryx2 per wait strategy, the
    /// affect latency, the same step in-process, and a Unix-socket baseline), `bench
    /// throughput` (steps/s in-process and over the process trio), `bench faces` (the
    /// classifier path per face detector) and `bench numba` (against a numba copy of the
    /// agent).
    Bench {
        #[command(subcommand)]
        command: bench::BenchCommand,
    },
    /// Watch a running session in the terminal (IPC runs): the maze and the agent, the
    /// trial and step, the social period, the newest expression and its intensities.
    /// Read-only; q or Ctrl-C quits.
    View(view::ViewArgs),
    /// Find and describe sessions for clients and upstream tools (docs/clients.md):
    /// `session list`, `session config ID` (its iceoryx2 config), `session layouts`
    /// (every message's memory layout as JSON).
    Session {
        #[command(subcommand)]
        command: session_info::SessionCommand,
    },
}

/// Run one parsed command line.
pub fn execute(cli: Cli) -> anyhow::Result<ExitStatus> {
    match cli.command {
        Command::Run(args) => experiments::run(args),
        Command::Study(args) => study::study(args),
        Command::Config(args) => {
            print!(
                "{}",
                affectrl_shared::config_docs::commented(&args.load()?.to_toml())
            );
            Ok(0)
        }
        Command::Reproduce(args) => experiments::reproduce(args),
        Command::Plot(args) => results_folders::plot(args),
        Command::Merge(args) => results_folders::merge(args),
        Command::FacesBenefit(args) => results_folders::faces_benefit(args),
        Command::Power(args) => power::power(args),
        Command::Plan(args) => power::plan_study(args),
        Command::Affect(args) => affect::affect(args),
        Command::Bench { command } => bench::bench(command),
        Command::View(args) => view::view(args),
        Command::Session { command } => session_info::session(command),
        Command::World { command } => world::world(command),
    }
}
