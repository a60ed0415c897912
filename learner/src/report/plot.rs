//! The papers' figure: return against cumulative cost, one line per algorithm with its band over seeds.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::band::{AlgoCurve, BandOptions, aggregate_curves};
use super::font::{FAMILY, ensure_font};
use super::{CurvePoint, ReportError};

/// The x-axis label of every curve plot.
pub const X_LABEL: &str = "cumulative cost (credits)";
/// The y-axis label of every curve plot.
pub const Y_LABEL: &str = "return";

/// Size and band settings of a plot.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotOptions {
    /// Width in pixels (default 960).
    pub width: u32,
    /// Height in pixels (default 600).
    pub height: u32,
    /// How the band over seeds is computed (default: 80%, 1000 resamples, seed 0).
    pub band: BandOptions,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions {
            width: 960,
            height: 600,
            band: BandOptions::default(),
        }
    }
}

/// Plots the curves to `path` (PNG or SVG, chosen by its extension) with the default [`PlotOptions`].
pub fn plot_curves(
    path: &Path,
    title: &str,
    points: &[CurvePoint],
    expert_return: Option<f64>,
) -> Result<(), ReportError> {
    plot_curves_with(path, title, points, expert_return, &PlotOptions::default())
}

/// Plots the curves to `path` (PNG or SVG, chosen by its extension) with the given options.
///
/// One line per algorithm: the mean over seeds at matching costs (see [`aggregate_curves`]) with its
/// band shaded; the expert's return, if given, as a dashed horizontal line; a legend and axis labels.
pub fn plot_curves_with(
    path: &Path,
    title: &str,
    points: &[CurvePoint],
    expert_return: Option<f64>,
    options: &PlotOptions,
) -> Result<(), ReportError> {
    if points.is_empty() {
        return Err(ReportError::Invalid("no curve points to plot".into()));
    }
    if let Some(e) = expert_return.filter(|e| !e.is_finite()) {
        return Err(ReportError::Invalid(format!(
            "expert return must be finite, got {e}"
        )));
    }
    if options.width < 200 || options.height < 150 {
        return Err(ReportError::Invalid(format!(
            "plot size {}x{} is too small (at least 200x150)",
            options.width, options.height
        )));
    }
    let extension = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let size = (options.width, options.height);
    let curves = aggregate_curves(points, &options.band)?;
    ensure_font()?;
    match extension.as_deref() {
        Some("png") => {
            let root = BitMapBackend::new(path, size).into_drawing_area();
            draw(&root, title, &curves, expert_return)?;
            root.present().map_err(plot_err)
        }
        Some("svg") => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw(&root, title, &curves, expert_return)?;
            root.present().map_err(plot_err)
        }
        _ => Err(ReportError::Plot(format!(
            "{}: unsupported plot file type, use .png or .svg",
            path.display()
        ))),
    }
}

/// Maps any plotters error to [`ReportError::Plot`].
fn plot_err(e: impl std::fmt::Display) -> ReportError {
    ReportError::Plot(e.to_string())
}

/// The axis ranges: every line, band and the expert's line fit, with a small margin on the y-axis.
fn ranges(curves: &[AlgoCurve], expert: Option<f64>) -> ((f64, f64), (f64, f64)) {
    let points = || curves.iter().flat_map(|c| c.points.iter());
    let x0 = points().map(|p| p.cost).min().unwrap_or(0) as f64;
    let mut x1 = points().map(|p| p.cost).max().unwrap_or(0) as f64;
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let ys = points().flat_map(|p| [p.lo, p.mean, p.hi]).chain(expert);
    let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
        (lo.min(y), hi.max(y))
    });
    let pad = if hi > lo {
        (hi - lo) * 0.05
    } else {
        lo.abs().max(1.0) * 0.05
    };
    ((x0, x1), (lo - pad, hi + pad))
}

/// Draws the whole figure on one drawing area (shared by the PNG and SVG backends).
fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    curves: &[AlgoCurve],
    expert: Option<f64>,
) -> Result<(), ReportError>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(plot_err)?;
    let ((x0, x1), (y0, y1)) = ranges(curves, expert);
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FAMILY, 24))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(X_LABEL)
        .y_desc(Y_LABEL)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .draw()
        .map_err(plot_err)?;

    for (i, curve) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let xy = |p: &super::band::BandPoint, y: f64| (p.cost as f64, y);
        let band: Vec<(f64, f64)> = curve
            .points
            .iter()
            .map(|p| xy(p, p.hi))
            .chain(curve.points.iter().rev().map(|p| xy(p, p.lo)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled())))
            .map_err(plot_err)?;
        let label = match curve.seeds.as_slice() {
            [seed] => format!("{} (seed {seed})", curve.algo),
            seeds => format!("{} ({} seeds)", curve.algo, seeds.len()),
        };
        chart
            .draw_series(LineSeries::new(
                curve.points.iter().map(|p| xy(p, p.mean)),
                color.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        if let [only] = curve.points.as_slice() {
            // A single evaluation draws no line; mark it so it is visible.
            chart
                .draw_series(std::iter::once(Circle::new(
                    xy(only, only.mean),
                    4,
                    color.filled(),
                )))
                .map_err(plot_err)?;
        }
    }

    if let Some(e) = expert {
        chart
            .draw_series(DashedLineSeries::new(
                vec![(x0, e), (x1, e)],
                10,
                6,
                BLACK.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label(format!("expert ({e:.1})"))
            .legend(|(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (8, 0)], BLACK.stroke_width(2))
                    + PathElement::new(vec![(12, 0), (20, 0)], BLACK.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 14))
        .draw()
        .map_err(plot_err)?;
    Ok(())
}
