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
    /// The x axis's label (default [`X_LABEL`]; a plot whose points carry annotation counts in
    /// their `cost` field says so here).
    pub x_label: String,
    /// The y axis's label (default [`Y_LABEL`]).
    pub y_label: String,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions {
            width: 960,
            height: 600,
            band: BandOptions::default(),
            x_label: X_LABEL.into(),
            y_label: Y_LABEL.into(),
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
            draw(&root, title, &curves, expert_return, options)?;
            root.present().map_err(plot_err)
        }
        Some("svg") => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw(&root, title, &curves, expert_return, options)?;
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

/// The axis ranges: x from 0 to the largest cost; y fits every line, band and the expert's line, with a margin.
fn ranges(curves: &[AlgoCurve], expert: Option<f64>) -> ((f64, f64), (f64, f64)) {
    let points = || curves.iter().flat_map(|c| c.points.iter());
    // Cumulative cost starts at nothing spent, as in the papers' figures.
    let x0 = 0.0;
    let x1 = (points().map(|p| p.cost).max().unwrap_or(0) as f64).max(1.0);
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
    options: &PlotOptions,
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
        .x_desc(options.x_label.as_str())
        .y_desc(options.y_label.as_str())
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::test_dir::{TestDir, point};

    fn two_algorithms() -> Vec<CurvePoint> {
        let mut points = Vec::new();
        for seed in 0..3u64 {
            for k in 0..=10u64 {
                let x = k as f64 / 10.0;
                points.push(point(
                    "stagger",
                    seed,
                    k * 20,
                    500.0 * x.sqrt() + seed as f64 * 40.0 * (1.0 - x),
                ));
                points.push(point(
                    "behaviour-cloning",
                    seed,
                    k * 20,
                    300.0 * x - seed as f64 * 25.0,
                ));
            }
        }
        points
    }

    /// CRC-32 (ISO-HDLC), as PNG chunks use it.
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }

    /// Walks a PNG's chunks, checking each CRC; returns (width, height, chunk types).
    fn png_chunks(png: &[u8]) -> (u32, u32, Vec<String>) {
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        let (mut at, mut types, mut size) = (8, Vec::new(), (0, 0));
        while at < png.len() {
            let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
            let body = &png[at + 4..at + 8 + len];
            let crc = u32::from_be_bytes(png[at + 8 + len..at + 12 + len].try_into().unwrap());
            assert_eq!(crc32(body), crc, "chunk CRC");
            let kind = String::from_utf8(body[..4].to_vec()).unwrap();
            if kind == "IHDR" {
                let be = |i: usize| u32::from_be_bytes(body[i..i + 4].try_into().unwrap());
                size = (be(4), be(8));
            }
            types.push(kind);
            at += 12 + len;
        }
        (size.0, size.1, types)
    }

    #[test]
    fn png_is_written_with_the_requested_size() {
        let dir = TestDir::new("plot-png");
        let path = dir.path("curve.png");
        let options = PlotOptions {
            width: 640,
            height: 400,
            ..PlotOptions::default()
        };
        plot_curves_with(&path, "cartpole", &two_algorithms(), Some(500.0), &options).unwrap();
        // `STAGGER_KEEP_PLOT=/tmp/curve.png cargo test ...` keeps the figure for a look.
        if let Ok(keep) = std::env::var("STAGGER_KEEP_PLOT") {
            std::fs::copy(&path, keep).unwrap();
        }
        let (w, h, chunks) = png_chunks(&std::fs::read(&path).unwrap());
        assert_eq!((w, h), (640, 400));
        assert_eq!(chunks.first().map(String::as_str), Some("IHDR"));
        assert!(chunks.iter().any(|c| c == "IDAT"));
        assert_eq!(chunks.last().map(String::as_str), Some("IEND"));
    }

    #[test]
    fn svg_holds_the_names_and_labels() {
        let dir = TestDir::new("plot-svg");
        let path = dir.path("curve.SVG");
        plot_curves(&path, "Stagger on cartpole", &two_algorithms(), Some(487.5)).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..80.min(svg.len())]);
        for text in [
            "Stagger on cartpole",
            "stagger (3 seeds)",
            "behaviour-cloning (3 seeds)",
            "expert (487.5)",
            X_LABEL,
            Y_LABEL,
        ] {
            assert!(svg.contains(text), "missing {text:?}");
        }
        // One shaded band per algorithm.
        assert_eq!(svg.matches("<polygon").count(), 2);
    }

    #[test]
    fn lines_bands_and_text_are_drawn() {
        let curves = aggregate_curves(&two_algorithms(), &BandOptions::default()).unwrap();
        let (w, h) = (480u32, 320u32);
        let mut pixels = vec![0u8; (w * h * 3) as usize];
        ensure_font().unwrap();
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
            draw(
                &root,
                "a title",
                &curves,
                Some(500.0),
                &PlotOptions::default(),
            )
            .unwrap();
            root.present().unwrap();
        }
        let rgb = |x: u32, y: u32| {
            let i = ((y * w + x) * 3) as usize;
            (pixels[i], pixels[i + 1], pixels[i + 2])
        };
        let count = |f: &dyn Fn((u8, u8, u8)) -> bool, rows: std::ops::Range<u32>| {
            rows.flat_map(|y| (0..w).map(move |x| (x, y)))
                .filter(|&(x, y)| f(rgb(x, y)))
                .count()
        };
        for i in 0..2 {
            let c = Palette99::pick(i).to_rgba();
            assert!(
                count(&|p| p == (c.0, c.1, c.2), 0..h) > 50,
                "line of algorithm {i}"
            );
        }
        // The caption is glyphs, not nothing: dark pixels in the top margin.
        assert!(count(&|(r, g, b)| r < 100 && g < 100 && b < 100, 0..30) > 20);
    }

    #[test]
    fn bad_requests_are_refused() {
        let dir = TestDir::new("plot-bad");
        let points = two_algorithms();
        let err = plot_curves(&dir.path("curve.pdf"), "t", &points, None).unwrap_err();
        assert!(
            matches!(err, ReportError::Plot(ref m) if m.contains(".png or .svg")),
            "{err}"
        );
        assert!(matches!(
            plot_curves(&dir.path("c.png"), "t", &[], None),
            Err(ReportError::Invalid(_))
        ));
        assert!(matches!(
            plot_curves(&dir.path("c.png"), "t", &points, Some(f64::NAN)),
            Err(ReportError::Invalid(_))
        ));
        let missing_dir = dir.path("no/such/dir/c.svg");
        assert!(plot_curves(&missing_dir, "t", &points, None).is_err());
    }

    #[test]
    fn a_single_point_and_a_flat_curve_still_plot() {
        let dir = TestDir::new("plot-degenerate");
        let path = dir.path("one.svg");
        plot_curves(&path, "one", &[point("bc", 1, 0, 3.0)], None).unwrap();
        assert!(
            std::fs::read_to_string(&path)
                .unwrap()
                .contains("bc (seed 1)")
        );
        let flat = [point("bc", 1, 0, 3.0), point("bc", 1, 10, 3.0)];
        plot_curves(&dir.path("flat.png"), "flat", &flat, Some(3.0)).unwrap();
    }
}
