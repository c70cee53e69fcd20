//! Figures like the chapter's 6.2a, b, c: each social setting's learning curve against
//! the non-social one (x: trial, y: mean steps to food smoothed over 6 trials), each
//! with its 95 % band, and the critical period shaded; as PNG and SVG.
//!
//! Text is laid out and drawn with a font compiled into the binary (DejaVu Sans, from
//! the `dejavu` crate), so PNGs render the same on a machine without system fonts; SVGs
//! name the same family first, so a viewer's text fits the layout.

use crate::analysis::stats::{Analysis, Curve, SMOOTHING_WINDOW};
use affectrl_shared::config::{Config, Setting};
use anyhow::{anyhow, Context};
use plotters::chart::MeshStyle;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

/// Size of every figure, pixels.
pub const SIZE: (u32, u32) = (960, 600);

/// `figure-6.2a` for setting a (the chapter's numbering).
pub fn figure_stem(setting: Setting) -> String {
    format!("figure-6.2{}", setting.name())
}

/// The font family of every text: the bundled font's name, then the generic family
/// (written as is into the SVGs' `font-family`).
pub(crate) const FONT: &str = "DejaVu Sans, sans-serif";

pub(crate) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to parse; a failure would show as a drawing
        // error naming the missing font.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

/// A figure that draws itself on any plotters backend (the PNG's and the SVG's alike).
pub(crate) trait Drawing {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static;
}

/// Write `figure` as `dir/{stem}.png` and `dir/{stem}.svg` ([`SIZE`], the bundled
/// font), each drawn under a temporary name and renamed into place, so an interrupted
/// command leaves no half-drawn figure. Returns the two paths.
pub(crate) fn write_figure(
    dir: &Path,
    stem: &str,
    figure: &impl Drawing,
) -> anyhow::Result<[PathBuf; 2]> {
    register_font();
    let png = dir.join(format!("{stem}.png"));
    let tmp = dir.join(format!("{stem}.tmp.png"));
    {
        let root = BitMapBackend::new(&tmp, SIZE).into_drawing_area();
        figure
            .draw(&root)
            .with_context(|| format!("drawing {}", png.display()))?;
        root.present()
            .map_err(|e| anyhow!("writing {}: {e}", tmp.display()))?;
    }
    std::fs::rename(&tmp, &png).with_context(|| format!("writing {}", png.display()))?;
    let svg = dir.join(format!("{stem}.svg"));
    let tmp = dir.join(format!("{stem}.tmp.svg"));
    {
        let root = SVGBackend::new(&tmp, SIZE).into_drawing_area();
        figure
            .draw(&root)
            .with_context(|| format!("drawing {}", svg.display()))?;
        root.present()
            .map_err(|e| anyhow!("writing {}: {e}", tmp.display()))?;
    }
    std::fs::rename(&tmp, &svg).with_context(|| format!("writing {}", svg.display()))?;
    Ok([png, svg])
}

/// The axes' look every figure shares (text sizes, grid colours), over what `mesh`
/// was told (descriptions, label formats).
pub(crate) fn styled<'m, 'a, 'b, X: Ranged, Y: Ranged, DB: DrawingBackend>(
    mesh: &'m mut MeshStyle<'a, 'b, X, Y, DB>,
) -> &'m mut MeshStyle<'a, 'b, X, Y, DB> {
    mesh.axis_desc_style((FONT, 17))
        .label_style((FONT, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
}

/// Draw the series' legend at `position`, as every figure does.
pub(crate) fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(180, 180, 180))
        .label_font((FONT, 15))
        .draw()
}

fn colour(setting: Setting) -> RGBColor {
    match setting {
        Setting::None => RGBColor(40, 40, 40),
        Setting::A => RGBColor(31, 119, 180),
        Setting::B => RGBColor(214, 39, 40),
        Setting::C => RGBColor(44, 160, 44),
    }
}

/// What one figure shows.
struct Figure<'a> {
    title: String,
    trials: u32,
    /// The critical period, shaded.
    period: (u32, u32),
    /// (curve, legend label), the non-social one first.
    curves: Vec<(&'a Curve, String)>,
}

/// The legend label of a setting's curve.
pub fn curve_label(config: &Config, setting: Setting, runs: usize) -> String {
    match config.period(setting) {
        None => format!("non-social ({runs} runs)"),
        Some(p) => format!(
            "social {setting}: r_human ±{}{} ({runs} runs)",
            p.magnitude,
            if p.learned {
                ", learned R(s) after"
            } else {
                ""
            }
        ),
    }
}

/// Draw the figures of every social setting present into `dir` (PNG and SVG each);
/// returns the files written.
pub fn draw_figures(
    config: &Config,
    analysis: &Analysis,
    dir: &Path,
) -> anyhow::Result<Vec<PathBuf>> {
    register_font();
    let mut written = Vec::new();
    for setting in [Setting::A, Setting::B, Setting::C] {
        let (Some(curve), Some(period)) = (analysis.curves.get(&setting), config.period(setting))
        else {
            continue;
        };
        let mut curves = Vec::new();
        if let Some(none) = analysis.curves.get(&Setting::None) {
            curves.push((none, curve_label(config, Setting::None, none.runs)));
        }
        curves.push((curve, curve_label(config, setting, curve.runs)));
        let figure = Figure {
            title: format!(
                "Figure 6.2{setting}: social setting {setting} against the non-social setting"
            ),
            trials: analysis.trials,
            period: (period.first, period.last),
            curves,
        };
        written.extend(write_figure(dir, &figure_stem(setting), &figure)?);
    }
    Ok(written)
}

impl Drawing for Figure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> anyhow::Result<()>
    where
        DB::ErrorType: 'static,
    {
        draw(root, self)
    }
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, figure: &Figure) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    root.fill(&WHITE).map_err(e)?;
    let trials = f64::from(figure.trials.max(1));
    let y_max = figure
        .curves
        .iter()
        .flat_map(|(c, _)| c.high.iter().chain(&c.smoothed))
        .copied()
        .filter(|y| y.is_finite())
        .fold(1.0_f64, f64::max)
        * 1.08;
    let mut chart = ChartBuilder::on(root)
        .caption(&figure.title, (FONT, 22))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(70)
        .build_cartesian_2d(0.5..trials + 0.5, 0.0..y_max)
        .map_err(e)?;
    styled(
        chart
            .configure_mesh()
            .x_desc("trial")
            .y_desc(format!(
                "mean steps to food (trailing mean of {SMOOTHING_WINDOW} trials)"
            ))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0}")),
    )
    .draw()
    .map_err(e)?;

    let (first, last) = figure.period;
    let shade = RGBColor(255, 200, 90).mix(0.3);
    // A period beyond the last trial is named in the legend but not drawn.
    let shaded = (f64::from(first) <= trials).then(|| {
        Rectangle::new(
            [
                (f64::from(first) - 0.5, 0.0),
                ((f64::from(last) + 0.5).min(trials + 0.5), y_max),
            ],
            shade.filled(),
        )
    });
    chart
        .draw_series(shaded)
        .map_err(e)?
        .label(format!("critical period (trials {first}-{last})"))
        .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], shade.filled()));

    for (i, (curve, _)) in figure.curves.iter().enumerate() {
        let c = colour(curve.setting);
        let band: Vec<(f64, f64)> = (0..curve.high.len())
            .map(|t| ((t + 1) as f64, curve.high[t]))
            .chain(
                (0..curve.low.len())
                    .rev()
                    .map(|t| ((t + 1) as f64, curve.low[t])),
            )
            .filter(|(_, y)| y.is_finite())
            .collect();
        let series = chart
            .draw_series(std::iter::once(Polygon::new(band, c.mix(0.18).filled())))
            .map_err(e)?;
        if i + 1 == figure.curves.len() {
            series.label("95 % confidence bands").legend(|(x, y)| {
                Rectangle::new(
                    [(x, y - 6), (x + 20, y + 6)],
                    RGBColor(120, 120, 120).mix(0.3).filled(),
                )
            });
        }
    }
    for (curve, label) in &figure.curves {
        let c = colour(curve.setting);
        chart
            .draw_series(LineSeries::new(
                curve
                    .smoothed
                    .iter()
                    .enumerate()
                    .filter(|(_, y)| y.is_finite())
                    .map(|(t, &y)| ((t + 1) as f64, y)),
                c.stroke_width(2),
            ))
            .map_err(e)?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight).map_err(e)?;
    Ok(())
}
