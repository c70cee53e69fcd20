//! `affectrl power`'s output: the power of each claim of several results folders (the
//! oracle's and each face set's `reproduce`) as `power.csv`, `power.md` (a table per
//! folder: probability that the claim holds and the mean width of its interval at each
//! n, beside the folder's own verdict on all its runs; and the folders side by side at
//! one n) and one figure per folder, `power-LABEL.{png,svg}` (probability against n,
//! one line per claim). The resampling itself is `power`.

use crate::analysis::faces::benefit_point;
use crate::analysis::plot::{draw_legend, styled, write_figure, Drawing, FONT};
use crate::analysis::power::{power, ClaimId, ClaimKind, ClaimOutcome, PairedRuns, PowerRow};
use crate::analysis::stats::Verdict;
use crate::results::disk::write_atomic;
use crate::results::{read_trials_checked, TrialRecord, CONFIG_FILE, TRIALS_FILE};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::source_spec::SourceSpec;
use anyhow::{anyhow, bail, Context};
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub const POWER_CSV: &str = "power.csv";
pub const POWER_MD: &str = "power.md";
pub const POWER_STEM: &str = "power";

/// A results folder read for resampling.
pub struct Folder {
    pub dir: PathBuf,
    pub config: Config,
    pub records: Vec<TrialRecord>,
    pub paired: PairedRuns,
    /// The classifier's accuracy over every judged step: 1 for the oracle, read from
    /// `faces.csv` for a face set, None for another source (a camera, a video).
    pub accuracy: Option<f64>,
}

/// Read a results folder (config.toml, trials.csv; faces.csv for a face set).
pub fn read_folder(dir: &Path) -> anyhow::Result<Folder> {
    let config_path = dir.join(CONFIG_FILE);
    if !config_path.exists() {
        bail!(
            "{} is not a results folder: it has no {CONFIG_FILE}",
            dir.display()
        );
    }
    let config = Config::from_file(&config_path)?;
    let records = read_trials_checked(&dir.join(TRIALS_FILE), &config, false)?;
    let paired =
        PairedRuns::new(&config, &records).map_err(|e| anyhow!("{}: {e}", dir.display()))?;
    let accuracy = match &config.affect.source {
        SourceSpec::Oracle => Some(1.0),
        SourceSpec::Faces(_) => Some(benefit_point(dir)?.accuracy),
        _ => None,
    };
    Ok(Folder {
        dir: dir.to_path_buf(),
        config,
        records,
        paired,
        accuracy,
    })
}

/// One folder's power table.
pub struct PowerSource {
    pub dir: PathBuf,
    /// The folder's name (its path when two folders share a name).
    pub label: String,
    pub source: SourceSpec,
    pub accuracy: Option<f64>,
    /// Paired runs in the folder.
    pub runs: usize,
    /// The verdicts on all the runs.
    pub observed: Vec<ClaimOutcome>,
    pub rows: Vec<PowerRow>,
}

impl PowerSource {
    pub fn row(&self, claim: ClaimId, n: usize) -> Option<&PowerRow> {
        self.rows.iter().find(|r| r.claim == claim && r.n == n)
    }

    pub fn claims(&self) -> Vec<ClaimId> {
        self.observed.iter().map(|o| o.claim).collect()
    }
}

/// Resample one folder.
pub fn power_of(
    folder: &Folder,
    label: String,
    ns: &[usize],
    resamples: usize,
    seed: u64,
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<PowerSource> {
    let rows = power(&folder.paired, ns, resamples, seed, progress)
        .map_err(|e| anyhow!("{}: {e}", folder.dir.display()))?;
    Ok(PowerSource {
        dir: folder.dir.clone(),
        label,
        source: folder.config.affect.source.clone(),
        accuracy: folder.accuracy,
        runs: folder.paired.len(),
        observed: folder.paired.observed(),
        rows,
    })
}

/// Labels for folders: their names, or their paths where names repeat.
pub fn labels(dirs: &[PathBuf]) -> Vec<String> {
    let name = |d: &PathBuf| {
        d.file_name().map_or_else(
            || d.display().to_string(),
            |f| f.to_string_lossy().into_owned(),
        )
    };
    dirs.iter()
        .map(|d| {
            if dirs.iter().filter(|e| name(e) == name(d)).count() > 1 {
                d.display().to_string()
            } else {
                name(d)
            }
        })
        .collect()
}

fn csv_num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.4}")
    } else {
        String::new()
    }
}

/// `power.csv`: one row per folder, claim and n.
pub fn power_csv(sources: &[PowerSource]) -> String {
    let mut s = String::from(
        "label,dir,source,accuracy,paired_runs,setting,claim,n,resamples,holds,significant,ci_width,diff\n",
    );
    for src in sources {
        for r in &src.rows {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{},{},{}",
                src.label,
                src.dir.display(),
                src.source,
                src.accuracy.map_or(String::new(), csv_num),
                src.runs,
                r.claim.setting,
                r.claim.kind.name(),
                r.n,
                r.resamples,
                csv_num(r.holds),
                csv_num(r.significant),
                csv_num(r.width),
                csv_num(r.diff)
            );
        }
    }
    s
}

fn accuracy_text(a: Option<f64>) -> String {
    a.map_or("unknown".into(), |a| format!("{a:.3}"))
}

fn verdict_short(v: Verdict) -> &'static str {
    match v {
        Verdict::Holds => "holds",
        Verdict::Inconclusive => "inconcl.",
        Verdict::DoesNotHold => "fails",
        Verdict::NotTestable => "n/a",
    }
}

/// One folder's table: a row per claim, the folder's own verdict, then per n the
/// probability that the claim holds and (in parentheses) the mean interval width.
pub fn source_markdown(src: &PowerSource) -> String {
    let mut s = String::new();
    let ns: Vec<usize> = {
        let mut v: Vec<usize> = src.rows.iter().map(|r| r.n).collect();
        v.dedup();
        v
    };
    let resamples = src.rows.first().map_or(0, |r| r.resamples);
    let _ = writeln!(
        s,
        "### {} (`{}`, accuracy {}, {} paired runs)\n",
        src.label,
        src.source,
        accuracy_text(src.accuracy),
        src.runs
    );
    let _ = writeln!(
        s,
        "P(claim holds) over {resamples} resamples of n runs a setting (mean width of the 95 % interval of the block the verdict reads, steps); the verdict on all {} runs first.\n",
        src.runs
    );
    let _ = write!(s, "| claim | all {} |", src.runs);
    for n in &ns {
        let _ = write!(s, " n = {n} |");
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "|---|---|{}", "---:|".repeat(ns.len()));
    for o in &src.observed {
        let width = o
            .test
            .map_or("—".to_string(), |t| format!("{:.0}", t.high - t.low));
        let _ = write!(
            s,
            "| {} {} | {} ({width}) |",
            o.claim.setting,
            o.claim.kind.describe(),
            verdict_short(o.verdict)
        );
        for &n in &ns {
            match src.row(o.claim, n) {
                Some(r) => {
                    let _ = write!(s, " {:.2} ({:.0}) |", r.holds, r.width);
                }
                None => s.push_str(" — |"),
            }
        }
        let _ = writeln!(s);
    }
    s
}

/// The folders side by side at one n: a row per folder, a column per claim.
pub fn compare_markdown(sources: &[PowerSource], n: usize) -> Option<String> {
    let claims = sources.first()?.claims();
    if !sources.iter().any(|s| s.rows.iter().any(|r| r.n == n)) {
        return None;
    }
    let mut s = String::new();
    let _ = writeln!(
        s,
        "P(claim holds) at n = {n} runs a setting (mean width of the 95 % interval, steps):\n"
    );
    let _ = write!(s, "| source | accuracy |");
    for c in &claims {
        let _ = write!(s, " {} {} |", c.setting, c.kind.describe());
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "|---|---:|{}", "---:|".repeat(claims.len()));
    for src in sources {
        let _ = write!(s, "| {} | {} |", src.label, accuracy_text(src.accuracy));
        for &c in &claims {
            match src.row(c, n) {
                Some(r) => {
                    let _ = write!(s, " {:.2} ({:.0}) |", r.holds, r.width);
                }
                None => s.push_str(" — |"),
            }
        }
        let _ = writeln!(s);
    }
    Some(s)
}

/// `power.md`: the comparison at `compare_n`, then each folder's table.
pub fn power_markdown(sources: &[PowerSource], compare_n: usize, command: &str) -> String {
    let mut s = String::from("# Power of the chapter's claims against runs a setting\n\n");
    let _ = writeln!(s, "Made by `{command}`.\n");
    if let Some(c) = compare_markdown(sources, compare_n) {
        s.push_str(&c);
        s.push('\n');
    }
    for src in sources {
        s.push_str(&source_markdown(src));
        let _ = writeln!(
            s,
            "\n![power {0}]({POWER_STEM}-{0}.png)\n",
            file_label(&src.label)
        );
    }
    s
}

/// A label as a file name part.
fn file_label(label: &str) -> String {
    label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Write power.csv, power.md and the figures into `out`; returns the files.
pub fn write_power(
    out: &Path,
    sources: &[PowerSource],
    compare_n: usize,
    command: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut files = Vec::new();
    let csv = out.join(POWER_CSV);
    write_atomic(&csv, &power_csv(sources))?;
    files.push(csv);
    let md = out.join(POWER_MD);
    write_atomic(&md, &power_markdown(sources, compare_n, command))?;
    files.push(md);
    for src in sources {
        let stem = format!("{POWER_STEM}-{}", file_label(&src.label));
        files.extend(write_figure(out, &stem, src)?);
    }
    Ok(files)
}

impl Drawing for PowerSource {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, plotters::coord::Shift>,
    ) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw_power(root, self)
    }
}

fn colour(claim: ClaimId) -> RGBColor {
    let base = match claim.setting {
        Setting::None => RGBColor(40, 40, 40),
        Setting::A => RGBColor(31, 119, 180),
        Setting::B => RGBColor(214, 39, 40),
        Setting::C => RGBColor(44, 160, 44),
    };
    match claim.kind {
        ClaimKind::During => base,
        // The second claim of a setting: the same hue, lighter.
        _ => RGBColor(
            ((u16::from(base.0) + 2 * 200) / 3) as u8,
            ((u16::from(base.1) + 2 * 200) / 3) as u8,
            ((u16::from(base.2) + 2 * 200) / 3) as u8,
        ),
    }
}

fn draw_power<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    src: &PowerSource,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    root.fill(&WHITE).map_err(e)?;
    let max_n = src.rows.iter().map(|r| r.n).max().unwrap_or(2) as f64;
    let x_hi = max_n * 1.04;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "Power of the claims: {} (accuracy {})",
                src.label,
                accuracy_text(src.accuracy)
            ),
            (FONT, 22),
        )
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_hi, 0.0..1.02)
        .map_err(e)?;
    styled(
        chart
            .configure_mesh()
            .x_desc("runs a setting (n)")
            .y_desc("P(claim holds)")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.1}")),
    )
    .draw()
    .map_err(e)?;
    let grey = RGBColor(150, 150, 150);
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.8), (x_hi, 0.8)],
            grey.stroke_width(1),
        )))
        .map_err(e)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(15.0, 0.0), (15.0, 1.02)],
            grey.stroke_width(1),
        )))
        .map_err(e)?;
    chart
        .draw_series(std::iter::once(Text::new(
            "15 runs (the chapter)",
            (16.0, 0.03),
            (FONT, 13).into_font().color(&grey),
        )))
        .map_err(e)?;
    for claim in src.claims() {
        let c = colour(claim);
        let pts: Vec<(f64, f64)> = src
            .rows
            .iter()
            .filter(|r| r.claim == claim)
            .map(|r| (r.n as f64, r.holds))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(e)?
            .label(format!("{} {}", claim.setting, claim.kind.describe()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        match claim.kind {
            ClaimKind::During => chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(e)?,
            _ => chart
                .draw_series(pts.iter().map(|&p| TriangleMarker::new(p, 5, c.filled())))
                .map_err(e)?,
        };
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerRight).map_err(e)?;
    Ok(())
}
