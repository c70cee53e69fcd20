//! `affectrl plot`, `affectrl merge` and `affectrl faces-benefit`: work on results
//! folders.

use super::ExitStatus;
use crate::analysis::report::write_report;
use crate::results::merge::merge as merge_folders;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct PlotArgs {
    /// A results folder.
    pub dir: PathBuf,
    /// Write figures and summaries here instead of into DIR.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Args)]
pub struct MergeArgs {
    /// The new merged results folder.
    pub out: PathBuf,
    /// The shard folders.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
}

#[derive(Args)]
pub struct FacesBenefitArgs {
    /// Where faces-benefit.{csv,png,svg} go.
    #[arg(long)]
    pub out: PathBuf,
    /// Results folders of `reproduce --affect faces:DIR` (one per face set) and
    /// optionally of `reproduce` with the oracle.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
}

/// The benefit-against-accuracy figure of several results folders.
pub fn faces_benefit(args: FacesBenefitArgs) -> anyhow::Result<ExitStatus> {
    let (points, files) = crate::analysis::faces::write_benefit(&args.out, &args.dirs)?;
    for p in &points {
        let b: Vec<String> = p
            .benefit
            .iter()
            .map(|(s, (m, lo, hi))| format!("{s} {m:+.1} [{lo:+.1}, {hi:+.1}]"))
            .collect();
        println!(
            "{}: accuracy {:.3}; during-period steps social − none: {}",
            p.dir.display(),
            p.accuracy,
            b.join(", ")
        );
    }
    for f in &files {
        println!("{}", f.display());
    }
    Ok(0)
}

/// Redraw the figures and summaries of a results folder.
pub fn plot(args: PlotArgs) -> anyhow::Result<ExitStatus> {
    let out = args.out.unwrap_or_else(|| args.dir.clone());
    let report = write_report(&args.dir, &out)?;
    for f in &report.files {
        println!("{}", f.display());
    }
    Ok(0)
}

/// Join the shards of one sweep, then write its report.
pub fn merge(args: MergeArgs) -> anyhow::Result<ExitStatus> {
    let m = merge_folders(&args.out, &args.dirs)?;
    for (dir, setting, run) in &m.dropped_partial {
        affectrl_ipc::say!(
            "affectrl: left out partial run {run} of setting {setting} in {}",
            dir.display()
        );
    }
    let runs: Vec<String> = m.runs.iter().map(|(s, n)| format!("{s} {n}")).collect();
    println!("merged runs: {} → {}", runs.join(", "), args.out.display());
    if let Some((setting, run)) = m.missing.first() {
        affectrl_ipc::say!(
            "affectrl: {} runs of the sweep are in no folder (e.g. run {run} of setting {setting}); merge the missing shards too, or run `affectrl reproduce --out {}` with the same config to complete them",
            m.missing.len(),
            args.out.display()
        );
    }
    let report = write_report(&args.out, &args.out)?;
    println!(
        "report: {} files in {}",
        report.files.len(),
        args.out.display()
    );
    Ok(0)
}
