//! The studies' figures that are not return-against-cost curves: lines on linear or log-log axes
//! (excess loss against the horizon, coverage against cost) and a scatter of 2-D points by group
//! (the embedding). PNG or SVG by the file's extension, drawn with the report's font.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use stagger_learner::error::LearnerError;

use crate::report::{FAMILY, ensure_font};

use super::output_err;

/// One named line or group of points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend name.
    pub name: String,
    /// Its points.
    pub points: Vec<(f64, f64)>,
}

/// Axes of a figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Axes<'a> {
    /// Title.
    pub title: &'a str,
    /// x label.
    pub x: &'a str,
    /// y label.
    pub y: &'a str,
    /// Both axes logarithmic (every coordinate must then be positive).
    pub log_log: bool,
}

/// Lines through each series' points (sorted by x), with markers.
pub fn lines(path: &Path, axes: &Axes<'_>, series: &[Series]) -> Result<(), LearnerError> {
    draw_to(path, &|root| draw(root, axes, series, true))
}

/// Each series as a cloud of small dots.
pub fn scatter(path: &Path, axes: &Axes<'_>, series: &[Series]) -> Result<(), LearnerError> {
    draw_to(path, &|root| draw(root, axes, series, false))
}

type DrawFn<'a> = dyn Fn(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String> + 'a;

fn draw_to(path: &Path, f: &DrawFn<'_>) -> Result<(), LearnerError> {
    ensure_font().map_err(|e| output_err(path, e))?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if !ext.eq_ignore_ascii_case("png") {
        return Err(output_err(path, "figures are written as .png"));
    }
    let root = BitMapBackend::new(path, (960, 600)).into_drawing_area();
    f(&root).map_err(|e| output_err(path, e))?;
    root.present().map_err(|e| output_err(path, e))
}

/// A tick label without trailing zeros (`100`, `0.05`, `2.5e-4`).
fn short(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e6) {
        return format!("{v:.1e}");
    }
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn range(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return if log { (0.1, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        (lo / 1.3, hi * 1.3)
    } else {
        let pad = if hi > lo { (hi - lo) * 0.05 } else { 1.0 };
        (lo - pad, hi + pad)
    }
}

fn draw(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    axes: &Axes<'_>,
    series: &[Series],
    joined: bool,
) -> Result<(), String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let all = || series.iter().flat_map(|s| s.points.iter());
    let (x0, x1) = range(all().map(|p| p.0), axes.log_log);
    let (y0, y1) = range(all().map(|p| p.1), axes.log_log);
    let mut builder = ChartBuilder::on(root);
    builder
        .caption(axes.title, (FAMILY, 22))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(70);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(axes.x)
                .y_desc(axes.y)
                .x_labels(8)
                .x_label_formatter(&|x| short(*x))
                .y_label_formatter(&|y| short(*y))
                .label_style((FAMILY, 14))
                .axis_desc_style((FAMILY, 16))
                .draw()
                .map_err(|x| e(&x))?;
            for (i, s) in series.iter().enumerate() {
                let color = Palette99::pick(i).to_rgba();
                let mut pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .copied()
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .filter(|(x, y)| !axes.log_log || (*x > 0.0 && *y > 0.0))
                    .collect();
                if joined {
                    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                    chart
                        .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                        .map_err(|x| e(&x))?
                        .label(s.name.clone())
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                        });
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))
                        .map_err(|x| e(&x))?;
                } else {
                    chart
                        .draw_series(
                            pts.iter()
                                .map(|&p| Circle::new(p, 2, color.mix(0.6).filled())),
                        )
                        .map_err(|x| e(&x))?
                        .label(s.name.clone())
                        .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font((FAMILY, 14))
                .position(SeriesLabelPosition::UpperLeft)
                .draw()
                .map_err(|x| e(&x))?;
        }};
    }
    if axes.log_log {
        body!(
            builder
                .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
                .map_err(|x| e(&x))?
        );
    } else {
        body!(
            builder
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|x| e(&x))?
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_png_figures_and_refuses_other_types() {
        let dir = tempfile::tempdir().unwrap();
        let s = vec![
            Series {
                name: "bc".into(),
                points: vec![(5.0, 0.1), (10.0, 0.4), (20.0, 1.6)],
            },
            Series {
                name: "dagger".into(),
                points: vec![(5.0, 0.05), (10.0, 0.1), (20.0, 0.2)],
            },
        ];
        let axes = Axes {
            title: "excess loss",
            x: "T",
            y: "loss",
            log_log: true,
        };
        let p = dir.path().join("a.png");
        lines(&p, &axes, &s).unwrap();
        scatter(
            &dir.path().join("b.png"),
            &Axes {
                log_log: false,
                ..axes.clone()
            },
            &s,
        )
        .unwrap();
        assert!(std::fs::metadata(&p).unwrap().len() > 1000);
        assert!(lines(&dir.path().join("c.txt"), &axes, &s).is_err());
    }
}
