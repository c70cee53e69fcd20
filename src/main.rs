//! `affectrl`: the one command users type. A thin shell: parse arguments, call the
//! library, print one clear line on error.

use affectrl::experiment::TrialRecord;
use affectrl::results::ResultsDir;
use affectrl::sweep::{all_jobs, run_sweep, Progress};
use affectrl_shared::config::{Config, Preset, Setting};
use affectrl_shared::{Heading, Map, Pose};
use anyhow::{bail, Context};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "affectrl",
    version,
    about = "Social reward from facial expressions for a learning robot (reproduction and beyond)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run an experiment: runs of one social setting, written to a results folder.
    Run(RunArgs),
    /// Print a config (the default, a preset, or a file merged onto its preset) as TOML.
    Config(ConfigArgs),
    /// Look at the world: percepts and the map.
    World {
        #[command(subcommand)]
        command: WorldCommand,
    },
    /// Reproduce the chapter's Figure 6.2: settings none, a, b, c on all cores, then
    /// figures and summary (resumable; Ctrl-C keeps finished runs).
    Reproduce(ReproduceArgs),
    /// Redraw the figures and summary of a results folder (reads config.toml, trials.csv).
    Plot(PlotArgs),
    /// Join the results folders of the shards of one sweep into OUT.
    Merge(MergeArgs),
}

#[derive(Args)]
struct ReproduceArgs {
    #[command(flatten)]
    source: ConfigSource,
    /// Runs per setting (experiment.runs is ignored here).
    #[arg(long, default_value_t = affectrl::reproduce::DEFAULT_RUNS)]
    runs: u32,
    /// Trials per run (overrides experiment.trials).
    #[arg(long)]
    trials: Option<u32>,
    /// Base seed (overrides experiment.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Results folder (resumed if it holds results of the same config).
    #[arg(long, default_value = affectrl::reproduce::DEFAULT_OUT)]
    out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Run only the I-th of N disjoint slices of the runs (run k goes to shard k mod N).
    #[arg(long, value_parser = affectrl::shard::Shard::parse)]
    shard: Option<affectrl::shard::Shard>,
}

#[derive(Args)]
struct PlotArgs {
    /// A results folder.
    dir: PathBuf,
    /// Write figures and summaries here instead of into DIR.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct MergeArgs {
    /// The new merged results folder.
    out: PathBuf,
    /// The shard folders.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
}

#[derive(Args, Clone)]
struct ConfigSource {
    /// A TOML config file; keys it leaves out come from its `preset` (default: calibrated).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Start from a named preset: calibrated (default) or chapter-literal.
    #[arg(long)]
    preset: Option<String>,
}

impl ConfigSource {
    fn load(&self) -> anyhow::Result<Config> {
        match (&self.config, &self.preset) {
            (Some(_), Some(_)) => bail!("--config and --preset cannot be combined: set `preset = \"…\"` inside the config file"),
            (Some(path), None) => Ok(Config::from_file(path)?),
            (None, Some(name)) => Ok(Preset::parse(name)?.config()),
            (None, None) => Ok(Config::default()),
        }
    }
}

#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    source: ConfigSource,
    /// Run world, agent and oracle in this process (fast; identical numbers).
    #[arg(long)]
    in_process: bool,
    /// Social setting: none, a, b or c.
    #[arg(long, value_parser = parse_setting)]
    setting: Option<Setting>,
    /// Number of runs (overrides experiment.runs).
    #[arg(long)]
    runs: Option<u32>,
    /// Trials per run (overrides experiment.trials).
    #[arg(long)]
    trials: Option<u32>,
    /// Base seed (overrides experiment.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// A map file in the text format (overrides world.map).
    #[arg(long)]
    map: Option<PathBuf>,
    /// Results folder (resumed if it holds results of the same config).
    #[arg(long)]
    out: PathBuf,
    /// Worker threads for in-process runs (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
struct ConfigArgs {
    #[command(flatten)]
    source: ConfigSource,
}

#[derive(Subcommand)]
enum WorldCommand {
    /// Print the 24 percept values at a pose as JSON (path, wall, food × 8 points).
    Percept {
        #[arg(long, allow_negative_numbers = true)]
        x: f32,
        #[arg(long, allow_negative_numbers = true)]
        y: f32,
        /// 0 east, 4 north, 8 west, 12 south.
        #[arg(long)]
        heading: u8,
        #[arg(long)]
        map: Option<PathBuf>,
    },
    /// Draw the map, and the agent if a pose is given.
    Show {
        #[arg(long)]
        map: Option<PathBuf>,
        #[arg(long, requires = "y", allow_negative_numbers = true)]
        x: Option<f32>,
        #[arg(long, requires = "x", allow_negative_numbers = true)]
        y: Option<f32>,
        #[arg(long, default_value_t = 8)]
        heading: u8,
    },
}

fn parse_setting(s: &str) -> Result<Setting, String> {
    Setting::parse(s).ok_or_else(|| format!("unknown setting {s:?} (none, a, b or c)"))
}

fn read_map(path: &PathBuf) -> anyhow::Result<String> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading map {}", path.display()))?;
    Map::parse(&text).with_context(|| format!("map {}", path.display()))?;
    Ok(text)
}

fn world_config(map: &Option<PathBuf>) -> anyhow::Result<Config> {
    let mut c = Config::default();
    if let Some(path) = map {
        c.world.map = read_map(path)?;
    }
    Ok(c)
}

fn heading(h: u8) -> anyhow::Result<Heading> {
    Heading::new(h).with_context(|| format!("--heading {h} is not in 0..=15"))
}

struct Bar(indicatif::ProgressBar);
impl Progress for Bar {
    fn run_done(&mut self, done: usize, total: usize, _steps: u64) {
        self.0.set_length(total as u64);
        self.0.set_position(done as u64);
    }
}

fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            // A second Ctrl-C: leave now.
            std::process::exit(130);
        }
        eprintln!("affectrl: stopping; finished runs are kept, rerun the same command to resume");
    })
    .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let mut config = args.source.load()?;
    if let Some(s) = args.setting {
        config.experiment.setting = s;
    }
    if let Some(n) = args.runs {
        config.experiment.runs = n;
    }
    if let Some(n) = args.trials {
        config.experiment.trials = n;
    }
    if let Some(s) = args.seed {
        config.experiment.seed = s;
    }
    if let Some(path) = &args.map {
        config.world.map = read_map(path)?;
    }
    config.validate()?;
    if !args.in_process {
        bail!("only --in-process runs are available in this build");
    }
    let setting = config.experiment.setting;
    let mut results = ResultsDir::open(&args.out, &config, &[setting])?;
    let jobs = all_jobs(&[setting], config.experiment.runs);
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let stop = stop_flag()?;
    let bar = indicatif::ProgressBar::new(jobs.len() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} runs  {elapsed} elapsed, ~{eta} left",
        )
        .expect("valid template"),
    );
    let mut progress = Bar(bar);
    let summary = run_sweep(&config, &jobs, threads, &mut results, &mut progress, &stop)?;
    progress.0.finish_and_clear();
    if stop.load(Ordering::SeqCst) {
        bail!(
            "interrupted after {} runs; rerun the same command to resume {}",
            summary.runs,
            args.out.display()
        );
    }
    let dir = results.path().to_path_buf();
    results.finish(summary.steps, summary.wall_s)?;
    let records = affectrl::results::read_trials(&dir.join(affectrl::results::TRIALS_FILE))?;
    print_summary(&records, config.experiment.trials);
    println!(
        "{} runs, {} steps in {:.2} s: {:.0} steps/s ({} threads) → {}",
        summary.runs,
        summary.steps,
        summary.wall_s,
        summary.steps_per_s(),
        threads,
        dir.display()
    );
    Ok(())
}

/// Mean and median steps of the first 10 and last 20 trials, with censored counts.
fn print_summary(records: &[TrialRecord], trials: u32) {
    let block = |lo: u32, hi: u32| {
        let mut v: Vec<u32> = records
            .iter()
            .filter(|r| (lo..=hi).contains(&r.trial))
            .map(|r| r.steps)
            .collect();
        let censored = records
            .iter()
            .filter(|r| (lo..=hi).contains(&r.trial) && r.censored)
            .count();
        v.sort_unstable();
        let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len().max(1) as f64;
        let median = v.get(v.len() / 2).copied().unwrap_or(0);
        (mean, median, censored)
    };
    let first = block(1, 10.min(trials));
    let last = block(trials.saturating_sub(19).max(1), trials);
    println!(
        "trials 1-10: mean {:.0} median {} censored {}; last 20: mean {:.0} median {} censored {}; ratio {:.2}",
        first.0,
        first.1,
        first.2,
        last.0,
        last.1,
        last.2,
        last.0 / first.0.max(1e-9)
    );
}

fn reproduce(args: ReproduceArgs) -> anyhow::Result<()> {
    let mut config = args.source.load()?;
    config.experiment.runs = args.runs;
    if let Some(n) = args.trials {
        config.experiment.trials = n;
    }
    if let Some(s) = args.seed {
        config.experiment.seed = s;
    }
    let opts = affectrl::reproduce::Options {
        config,
        out: args.out,
        threads: args
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
        shard: args.shard,
        progress: true,
    };
    let stop = stop_flag()?;
    let outcome = affectrl::reproduce::reproduce(&opts, &stop)?;
    print!("{}", affectrl::reproduce::outcome_text(&opts, &outcome));
    if let affectrl::reproduce::Outcome::Interrupted { .. } = outcome {
        std::process::exit(130);
    }
    Ok(())
}

fn plot(args: PlotArgs) -> anyhow::Result<()> {
    let out = args.out.unwrap_or_else(|| args.dir.clone());
    let report = affectrl::report::write_report(&args.dir, &out)?;
    for f in &report.files {
        println!("{}", f.display());
    }
    Ok(())
}

fn merge(args: MergeArgs) -> anyhow::Result<()> {
    let m = affectrl::merge::merge(&args.out, &args.dirs)?;
    for (dir, setting, run) in &m.dropped_partial {
        eprintln!(
            "affectrl: left out partial run {run} of setting {setting} in {}",
            dir.display()
        );
    }
    let runs: Vec<String> = m.runs.iter().map(|(s, n)| format!("{s} {n}")).collect();
    println!("merged runs: {} → {}", runs.join(", "), args.out.display());
    if !m.missing.is_empty() {
        eprintln!(
            "affectrl: {} runs of the sweep are in no folder (e.g. run {} of setting {}); merge the missing shards too, or run `affectrl reproduce --out {}` with the same config to complete them",
            m.missing.len(),
            m.missing[0].1,
            m.missing[0].0,
            args.out.display()
        );
    }
    let report = affectrl::report::write_report(&args.out, &args.out)?;
    println!(
        "report: {} files in {}",
        report.files.len(),
        args.out.display()
    );
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run(args),
        Command::Config(args) => args.source.load().map(|c| print!("{}", c.to_toml())),
        Command::Reproduce(args) => reproduce(args),
        Command::Plot(args) => plot(args),
        Command::Merge(args) => merge(args),
        Command::World { command } => match command {
            WorldCommand::Percept {
                x,
                y,
                heading: h,
                map,
            } => (|| {
                let c = world_config(&map)?;
                let world = world_proc::World::new(&c.world)?;
                let v = world.percept_at(Pose {
                    x,
                    y,
                    heading: heading(h)?,
                });
                println!("{}", serde_json::to_string(&v.to_vec())?);
                Ok(())
            })(),
            WorldCommand::Show {
                map,
                x,
                y,
                heading: h,
            } => (|| {
                let c = world_config(&map)?;
                let m = c.map()?;
                let pose = match (x, y) {
                    (Some(x), Some(y)) => Some(Pose {
                        x,
                        y,
                        heading: heading(h)?,
                    }),
                    _ => {
                        let (x, y) = m.start().centre(c.world.cell_size);
                        Some(Pose {
                            x,
                            y,
                            heading: heading(c.world.start_heading)?,
                        })
                    }
                };
                print!("{}", affectrl::show::draw(&m, pose, c.world.cell_size));
                Ok(())
            })(),
        },
    };
    if let Err(e) = result {
        eprintln!("affectrl: {e:#}");
        std::process::exit(2);
    }
}
