//! What a `faces:DIR` source showed and the classifier read: `faces.csv` (the
//! confusion matrix of intended vs read expression per setting, over all judged steps
//! and over those of the critical period) and `faces.md` (the same as tables, the
//! accuracy and the effective social reward), written by `reproduce`; and the figure
//! of the critical-period benefit (social − none during the period, with its 95 %
//! interval) against the classifier's accuracy over several face sets
//! (`affectrl faces-benefit`).

use crate::analysis::plot::{draw_legend, styled, write_figure, Drawing, FONT};
use crate::analysis::stats::{analyse, BlockKind};
use crate::results::disk::write_atomic;
use crate::results::{read_trials_checked, CONFIG_FILE, TRIALS_FILE};
use affect_proc::faces::{Confusion, FaceSet, FacesTally, CLASSES, NO_FACE, READ_COLUMNS};
use affectrl_shared::config::{AffectConfig, Config, FaceDetector, Setting};
use affectrl_shared::messages::Expression;
use affectrl_shared::source_spec::SourceSpec;
use anyhow::{anyhow, bail, Context};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub const FACES_CSV: &str = "faces.csv";
pub const FACES_MD: &str = "faces.md";
pub const BENEFIT_STEM: &str = "faces-benefit";

/// The name of a read column.
fn read_name(col: usize) -> &'static str {
    if col == NO_FACE {
        "no face"
    } else {
        Expression::ALL[col].name()
    }
}

/// One row of `faces.csv`: how often an intended expression was read as `read`.
#[derive(Debug, Serialize, Deserialize)]
struct FacesRow<S> {
    setting: Setting,
    /// `all` or `critical`.
    scope: S,
    intended: S,
    read: S,
    count: u64,
}

/// `rows` as CSV text under `header` (the header also when there is no row).
fn csv_text<R: Serialize>(header: &str, rows: impl IntoIterator<Item = R>) -> String {
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(format!("{header}\n").into_bytes());
    for row in rows {
        // Serialising plain fields into memory cannot fail.
        let _ = w.serialize(row);
    }
    String::from_utf8(w.into_inner().unwrap_or_default()).unwrap_or_default()
}

/// `faces.csv`: `setting,scope,intended,read,count`, scope `all` or `critical`.
pub fn faces_csv(tallies: &BTreeMap<Setting, FacesTally>) -> String {
    let rows = tallies.iter().flat_map(|(&setting, t)| {
        [("all", &t.all), ("critical", &t.critical)]
            .into_iter()
            .flat_map(move |(scope, c)| {
                c.counts.iter().zip(CLASSES).flat_map(move |(row, e)| {
                    row.iter().enumerate().map(move |(col, &count)| FacesRow {
                        setting,
                        scope,
                        intended: e.name(),
                        read: read_name(col),
                        count,
                    })
                })
            })
    });
    csv_text("setting,scope,intended,read,count", rows)
}

/// Read `faces.csv` back: (setting, scope) → confusion.
pub fn read_faces_csv(path: &Path) -> anyhow::Result<BTreeMap<(Setting, String), Confusion>> {
    let mut reader = csv::ReaderBuilder::new()
        .from_path(path)
        .with_context(|| format!("reading {}", path.display()))?;
    let mut out: BTreeMap<(Setting, String), Confusion> = BTreeMap::new();
    for (i, row) in reader.deserialize::<FacesRow<String>>().enumerate() {
        let line = i + 2;
        let row = row.map_err(|e| {
            anyhow!(
                "{}, line {line}: not setting,scope,intended,read,count ({e})",
                path.display()
            )
        })?;
        let bad = |what: &str, value: &str| {
            anyhow!("{}, line {line}: unknown {what} {value:?}", path.display())
        };
        let r = CLASSES
            .iter()
            .position(|e| e.name() == row.intended)
            .ok_or_else(|| bad("intended expression", &row.intended))?;
        let col = (0..READ_COLUMNS)
            .find(|&c| read_name(c) == row.read)
            .ok_or_else(|| bad("read expression", &row.read))?;
        out.entry((row.setting, row.scope)).or_default().counts[r][col] += row.count;
    }
    Ok(out)
}

/// A number with `digits` decimals (and a sign if `signed`), or "—" when undefined.
fn num(x: f64, digits: usize, signed: bool) -> String {
    match (x.is_finite(), signed) {
        (false, _) => "—".into(),
        (true, true) => format!("{x:+.digits$}"),
        (true, false) => format!("{x:.digits$}"),
    }
}

fn matrix_markdown(s: &mut String, c: &Confusion, unit: &str) {
    let _ = write!(s, "| intended \\ read |");
    for col in 0..READ_COLUMNS {
        let _ = write!(s, " {} |", read_name(col));
    }
    let _ = writeln!(s, " {unit} |");
    let _ = writeln!(s, "|---|{}---|", "---:|".repeat(READ_COLUMNS));
    for (row, e) in c.counts.iter().zip(CLASSES) {
        let _ = write!(s, "| {} |", e.name());
        for n in row {
            let _ = write!(s, " {n} |");
        }
        let _ = writeln!(s, " {} |", row.iter().sum::<u64>());
    }
}

/// How fast the sweep went, for `faces.md`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Speed {
    pub steps: u64,
    pub wall_s: f64,
}

/// `faces.md`: per scope, the confusion matrix pooled over the settings, then per
/// setting the accuracy and the effective social reward; the set itself (each image
/// once) and the speeds when given.
pub fn faces_markdown(
    source: &SourceSpec,
    detector: FaceDetector,
    tallies: &BTreeMap<Setting, FacesTally>,
    runs_counted: usize,
    resumed: usize,
    set: Option<&FaceSet>,
    speed: Option<Speed>,
) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# What the classifier read: `{source}` (face detector `{detector}`)\n"
    );
    let _ = writeln!(
        s,
        "Counted over the {runs_counted} runs this `reproduce` ran{}. Intended: the oracle's \
         expression on a judged step; read: the dominant expression the classifier gave \
         the face image drawn for it (no face is neutral to the agent, and a neutral face \
         read as no face counts as right).\n",
        if resumed > 0 {
            format!(" ({resumed} runs resumed from disk are not counted)")
        } else {
            String::new()
        }
    );
    for (scope, title, pick) in [
        (
            "all",
            "Every judged step",
            (|t: &FacesTally| t.all) as fn(&FacesTally) -> Confusion,
        ),
        (
            "critical",
            "Judged steps of the critical period (these give social reward)",
            |t: &FacesTally| t.critical,
        ),
    ] {
        let mut pooled = Confusion::default();
        for t in tallies.values() {
            pooled.add(&pick(t));
        }
        let _ = writeln!(s, "## {title} (scope `{scope}`), all settings\n");
        matrix_markdown(&mut s, &pooled, "judged steps");
        let _ = writeln!(
            s,
            "\naccuracy {:.3} ({} of {})\n",
            pooled.accuracy(),
            pooled.correct(),
            pooled.total()
        );
    }
    let _ = writeln!(s, "## Per setting\n");
    let _ = writeln!(
        s,
        "Effective social reward: the mean r_human the readings gave per judged step of the \
         critical period, in units of the magnitude (a perfect reader: happy +1, fear −1, \
         neutral 0); signal kept: Σ given·intended / Σ intended² (1 perfect, 0 none).\n"
    );
    let _ = writeln!(s, "| setting | accuracy (all) | accuracy (critical) | judged in period | happy → | fear → | neutral → | signal kept |");
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|");
    // Setting none judges no step (nothing to count).
    for (setting, t) in tallies.iter().filter(|(_, t)| t.all.total() > 0) {
        let r = t.critical.reward_by_intent();
        let _ = writeln!(
            s,
            "| {setting} | {} | {} | {} | {} | {} | {} | {} |",
            num(t.all.accuracy(), 3, false),
            num(t.critical.accuracy(), 3, false),
            t.critical.total(),
            num(r[0].0, 3, true),
            num(r[1].0, 3, true),
            num(r[2].0, 3, true),
            num(t.critical.signal_fraction(), 3, false)
        );
    }
    let _ = writeln!(
        s,
        "\n(— : no judged step of that kind; under the `potential` oracle rule, the \
         calibrated default, the oracle never intends neutral.)"
    );
    if let Some(set) = set {
        let c = set.confusion();
        let _ = writeln!(s, "\n## The face set, each image once\n");
        matrix_markdown(&mut s, &c, "images");
        let _ = writeln!(
            s,
            "\naccuracy {:.3} ({} of {} images); classified once when the set was opened: \
             {:.2} s, {:.1} images/s (one call into Python for the whole set)",
            c.accuracy(),
            c.correct(),
            c.total(),
            set.classify_s,
            c.total() as f64 / set.classify_s.max(1e-9)
        );
    }
    if let Some(sp) = speed {
        let judged: u64 = tallies.values().map(|t| t.all.total()).sum();
        let _ = writeln!(
            s,
            "\n## Speed\n\n{} steps, {judged} of them judged (shown a face), in {:.1} s of wall \
             time: {:.0} steps/s, {:.0} judged steps/s",
            sp.steps,
            sp.wall_s,
            sp.steps as f64 / sp.wall_s.max(1e-9),
            judged as f64 / sp.wall_s.max(1e-9)
        );
    }
    s
}

/// Write `faces.csv` and `faces.md` into a results folder.
pub fn write_faces_report(
    dir: &Path,
    affect: &AffectConfig,
    tallies: &BTreeMap<Setting, FacesTally>,
    runs_counted: usize,
    resumed: usize,
    set: Option<&FaceSet>,
    speed: Option<Speed>,
) -> anyhow::Result<Vec<PathBuf>> {
    let csv = dir.join(FACES_CSV);
    write_atomic(&csv, &faces_csv(tallies))?;
    let md = dir.join(FACES_MD);
    write_atomic(
        &md,
        &faces_markdown(
            &affect.source,
            affect.detector,
            tallies,
            runs_counted,
            resumed,
            set,
            speed,
        ),
    )?;
    Ok(vec![csv, md])
}

/// One point of the benefit figure: a results folder's classifier accuracy and, per
/// social setting, the during-period difference social − none (mean, 95 % interval).
#[derive(Debug, Clone, PartialEq)]
pub struct BenefitPoint {
    pub dir: PathBuf,
    pub source: SourceSpec,
    /// Over every judged step of every setting; 1 for the scripted oracle.
    pub accuracy: f64,
    pub benefit: BTreeMap<Setting, (f64, f64, f64)>,
}

/// Read one results folder (a `reproduce` with `faces:DIR`, or with the oracle as the
/// perfect reader).
pub fn benefit_point(dir: &Path) -> anyhow::Result<BenefitPoint> {
    let config = Config::from_file(&dir.join(CONFIG_FILE))?;
    let records = read_trials_checked(&dir.join(TRIALS_FILE), &config, false)?;
    let source = config.affect.source.clone();
    let accuracy = match &source {
        SourceSpec::Oracle => 1.0,
        SourceSpec::Faces(_) => {
            let faces = read_faces_csv(&dir.join(FACES_CSV))?;
            let mut all = Confusion::default();
            for ((_, scope), c) in &faces {
                if scope == "all" {
                    all.add(c);
                }
            }
            if all.total() == 0 {
                bail!("{}: {FACES_CSV} counts no judged step", dir.display());
            }
            all.accuracy()
        }
        other => bail!(
            "{}: affect source {other} is neither the oracle nor faces:DIR",
            dir.display()
        ),
    };
    let analysis = analyse(&config, &records);
    let mut benefit = BTreeMap::new();
    for c in &analysis.comparisons {
        if let Some(d) = c.block(BlockKind::During).and_then(|b| b.diff.as_ref()) {
            benefit.insert(c.setting, (d.mean, d.low, d.high));
        }
    }
    Ok(BenefitPoint {
        dir: dir.to_path_buf(),
        source,
        accuracy,
        benefit,
    })
}

fn colour(setting: Setting) -> RGBColor {
    match setting {
        Setting::None => RGBColor(40, 40, 40),
        Setting::A => RGBColor(31, 119, 180),
        Setting::B => RGBColor(214, 39, 40),
        Setting::C => RGBColor(44, 160, 44),
    }
}

/// One row of `faces-benefit.csv`: a folder's accuracy and one setting's benefit.
#[derive(Debug, Serialize)]
struct BenefitRow {
    dir: String,
    source: String,
    accuracy: f64,
    setting: Setting,
    during_diff: f64,
    low: f64,
    high: f64,
}

/// `x` to `digits` decimals, so the CSV does not print float noise.
fn rounded(x: f64, digits: i32) -> f64 {
    let scale = 10f64.powi(digits);
    (x * scale).round() / scale
}

/// `faces-benefit.csv`: `dir,source,accuracy,setting,during_diff,low,high`, quoted
/// where a path needs it.
fn benefit_csv(points: &[BenefitPoint]) -> String {
    let rows = points.iter().flat_map(|p| {
        p.benefit
            .iter()
            .map(move |(&setting, &(m, lo, hi))| BenefitRow {
                dir: p.dir.to_string_lossy().into_owned(),
                source: p.source.to_string(),
                accuracy: rounded(p.accuracy, 4),
                setting,
                during_diff: rounded(m, 2),
                low: rounded(lo, 2),
                high: rounded(hi, 2),
            })
    });
    csv_text("dir,source,accuracy,setting,during_diff,low,high", rows)
}

/// `faces-benefit.csv` and the figure (PNG, SVG) into `out`, from several results
/// folders; returns the points (sorted by accuracy) and the files written.
pub fn write_benefit(
    out: &Path,
    dirs: &[PathBuf],
) -> anyhow::Result<(Vec<BenefitPoint>, Vec<PathBuf>)> {
    let mut points = dirs
        .iter()
        .map(|d| benefit_point(d))
        .collect::<anyhow::Result<Vec<_>>>()?;
    points.sort_by(|a, b| a.accuracy.total_cmp(&b.accuracy));
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let csv_path = out.join(format!("{BENEFIT_STEM}.csv"));
    write_atomic(&csv_path, &benefit_csv(&points))?;
    let [png, svg] = write_figure(out, BENEFIT_STEM, &Benefit(&points))?;
    Ok((points, vec![csv_path, png, svg]))
}

/// The benefit figure of the points, by accuracy.
struct Benefit<'a>(&'a [BenefitPoint]);

impl Drawing for Benefit<'_> {
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, plotters::coord::Shift>,
    ) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw_benefit(root, self.0)
    }
}

fn draw_benefit<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    points: &[BenefitPoint],
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    root.fill(&WHITE).map_err(e)?;
    let ys = points
        .iter()
        .flat_map(|p| p.benefit.values().flat_map(|&(m, lo, hi)| [m, lo, hi]))
        .filter(|y| y.is_finite());
    let (lo, hi) = ys.fold((0.0f64, 0.0f64), |(a, b), y| (a.min(y), b.max(y)));
    let pad = (hi - lo).max(1.0) * 0.08;
    let mut chart = ChartBuilder::on(root)
        .caption(
            "Critical-period benefit against classifier accuracy",
            (FONT, 22),
        )
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..1.05, (lo - pad)..(hi + pad))
        .map_err(e)?;
    styled(
        chart
            .configure_mesh()
            .x_desc("classifier accuracy on the judged steps (oracle = 1)")
            .y_desc("steps social − none during the period (95 % CI)")
            .x_label_formatter(&|x| format!("{x:.1}"))
            .y_label_formatter(&|y| format!("{y:.0}")),
    )
    .draw()
    .map_err(e)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (1.05, 0.0)],
            BLACK.stroke_width(1),
        )))
        .map_err(e)?;
    for (k, setting) in [Setting::A, Setting::B, Setting::C].into_iter().enumerate() {
        let c = colour(setting);
        // A small horizontal offset per setting keeps the intervals apart.
        let dx = (k as f64 - 1.0) * 0.008;
        let pts: Vec<(f64, (f64, f64, f64))> = points
            .iter()
            .filter_map(|p| p.benefit.get(&setting).map(|&b| (p.accuracy + dx, b)))
            .collect();
        if pts.is_empty() {
            continue;
        }
        chart
            .draw_series(pts.iter().map(|&(x, (_, lo, hi))| {
                PathElement::new(vec![(x, lo), (x, hi)], c.stroke_width(2))
            }))
            .map_err(e)?;
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|&(x, (m, _, _))| (x, m)),
                c.stroke_width(2),
            ))
            .map_err(e)?
            .label(format!("setting {setting}"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart
            .draw_series(
                pts.iter()
                    .map(|&(x, (m, _, _))| Circle::new((x, m), 4, c.filled())),
            )
            .map_err(e)?;
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerLeft).map_err(e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_csv_round_trips() {
        let mut t = FacesTally::default();
        t.all.counts[0][Expression::Happy as usize] = 7;
        t.all.counts[1][NO_FACE] = 3;
        t.critical.counts[2][Expression::Sad as usize] = 2;
        let mut m = BTreeMap::new();
        m.insert(Setting::B, t);
        let dir = std::env::temp_dir().join(format!("affectrl-faces-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(FACES_CSV);
        std::fs::write(&path, faces_csv(&m)).unwrap();
        let back = read_faces_csv(&path).unwrap();
        assert_eq!(back[&(Setting::B, "all".to_string())], t.all);
        assert_eq!(back[&(Setting::B, "critical".to_string())], t.critical);
        std::fs::write(&path, "h\nb,all,happy,grumpy,1\n").unwrap();
        let e = read_faces_csv(&path).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        let md = faces_markdown(
            &"faces:x".parse().unwrap(),
            FaceDetector::Haar,
            &m,
            1,
            0,
            None,
            None,
        );
        assert!(md.contains("| happy | 0 | 0 | 0 | 7 |"), "{md}");
        assert!(
            md.starts_with("# What the classifier read: `faces:x` (face detector `haar`)"),
            "{md}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_benefit_row_whose_folder_has_a_comma_stays_seven_fields() {
        let point = BenefitPoint {
            dir: PathBuf::from("results/faces, second try/d0.4"),
            source: "faces:sets/d0.4".parse().unwrap(),
            accuracy: 0.845_04,
            benefit: BTreeMap::from([(Setting::B, (-12.345, -40.0, 15.5))]),
        };
        let text = benefit_csv(&[point]);
        let mut r = csv::Reader::from_reader(text.as_bytes());
        assert_eq!(
            r.headers().unwrap(),
            vec![
                "dir",
                "source",
                "accuracy",
                "setting",
                "during_diff",
                "low",
                "high"
            ]
        );
        let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 1, "{text}");
        assert_eq!(
            rows[0],
            vec![
                "results/faces, second try/d0.4",
                "faces:sets/d0.4",
                "0.845",
                "b",
                "-12.35",
                "-40.0",
                "15.5"
            ],
            "{text}"
        );
        assert_eq!(
            benefit_csv(&[]),
            "dir,source,accuracy,setting,during_diff,low,high\n"
        );
    }
}
