//! The end-of-run table: one row per algorithm with its final return, band and spending.

use serde::{Deserialize, Serialize};

use super::band::{AlgoRuns, BandOptions, algo_rng, bootstrap_mean_band, group_runs, mean};
use super::{CurvePoint, ReportError};

/// One algorithm's result over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryRow {
    /// Algorithm name.
    pub algo: String,
    /// Number of seeds (runs) summarised.
    pub seeds: usize,
    /// Mean over seeds of the final evaluation return.
    pub final_mean: f64,
    /// Lower end of the band of the final return.
    pub final_lo: f64,
    /// Upper end of the band of the final return.
    pub final_hi: f64,
    /// Credits spent per run (mean over seeds, rounded).
    pub cost: u64,
    /// Offline states annotated per run (mean over seeds, rounded).
    pub offline: u64,
    /// Interactive states annotated per run (mean over seeds, rounded).
    pub interactive: u64,
    /// Final return per 1000 credits spent (NaN when nothing was spent).
    pub return_per_kcredit: f64,
}

/// Summarises curves: each seed's final point (its highest cost) is its result, aggregated per algorithm
/// (in order of first appearance); the band is the bootstrap of [`BandOptions`], or the run's own
/// `eval_lo`/`eval_hi` with one seed.
pub fn summarize_curves(
    points: &[CurvePoint],
    options: &BandOptions,
) -> Result<Vec<SummaryRow>, ReportError> {
    options.validate()?;
    super::curve::validate_all(points)?;
    Ok(group_runs(points)
        .into_iter()
        .map(|AlgoRuns { algo, runs }| {
            let runs: Vec<&CurvePoint> = runs
                .iter()
                .map(|r| *r.points.last().expect("a run has points"))
                .collect();
            let values: Vec<f64> = runs.iter().map(|p| p.eval_mean).collect();
            let final_mean = mean(&values);
            let (final_lo, final_hi) = match runs.as_slice() {
                [only] => (only.eval_lo.min(final_mean), only.eval_hi.max(final_mean)),
                _ => bootstrap_mean_band(&values, options, &mut algo_rng(options, algo)),
            };
            let avg = |f: fn(&CurvePoint) -> u64| {
                runs.iter().map(|p| f(p) as f64).sum::<f64>() / runs.len() as f64
            };
            let cost = avg(|p| p.cost);
            SummaryRow {
                algo: algo.to_string(),
                seeds: runs.len(),
                final_mean,
                final_lo,
                final_hi,
                cost: cost.round() as u64,
                offline: avg(|p| p.offline).round() as u64,
                interactive: avg(|p| p.interactive).round() as u64,
                return_per_kcredit: if cost > 0.0 {
                    final_mean * 1000.0 / cost
                } else {
                    f64::NAN
                },
            }
        })
        .collect())
}

/// Formats rows as an aligned text table for the terminal: a header, a rule, one line per row.
///
/// Names are left-aligned and numbers right-aligned, columns two spaces apart; non-finite numbers show as `n/a`.
pub fn summary_table(rows: &[SummaryRow]) -> String {
    const HEADER: [&str; 8] = [
        "algo",
        "seeds",
        "final return",
        "final band",
        "cost",
        "offline",
        "interactive",
        "return/kcredit",
    ];
    let num = |x: f64| {
        if x.is_finite() {
            format!("{x:.2}")
        } else {
            "n/a".to_string()
        }
    };
    let cells: Vec<[String; 8]> = rows
        .iter()
        .map(|r| {
            [
                r.algo.clone(),
                r.seeds.to_string(),
                num(r.final_mean),
                format!("[{}, {}]", num(r.final_lo), num(r.final_hi)),
                r.cost.to_string(),
                r.offline.to_string(),
                r.interactive.to_string(),
                num(r.return_per_kcredit),
            ]
        })
        .collect();
    let mut widths = HEADER.map(|h| h.chars().count());
    for row in &cells {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let line = |row: [&str; 8]| {
        let mut out = String::new();
        for (k, (cell, w)) in row.iter().zip(widths).enumerate() {
            if k > 0 {
                out.push_str("  ");
            }
            let pad = " ".repeat(w - cell.chars().count());
            // Text columns (name, band) read left to right; numbers line up on their last digit.
            if k == 0 || k == 3 {
                out.push_str(cell);
                out.push_str(&pad);
            } else {
                out.push_str(&pad);
                out.push_str(cell);
            }
        }
        out.push('\n');
        out
    };
    let mut table = line(HEADER);
    let total = widths.iter().sum::<usize>() + 2 * (widths.len() - 1);
    table.push_str(&"-".repeat(total));
    table.push('\n');
    for row in &cells {
        table.push_str(&line(row.each_ref().map(String::as_str)));
    }
    table
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::test_dir::point;

    fn row(algo: &str, seeds: usize, final_mean: f64, cost: u64) -> SummaryRow {
        SummaryRow {
            algo: algo.to_string(),
            seeds,
            final_mean,
            final_lo: final_mean - 1.5,
            final_hi: final_mean + 12.25,
            cost,
            offline: cost / 2,
            interactive: cost - cost / 2,
            return_per_kcredit: final_mean * 1000.0 / cost as f64,
        }
    }

    #[test]
    fn the_table_aligns_columns_and_holds_every_row() {
        let rows = [
            row("bc", 1, 9.0, 100),
            row("warm-stagger", 10, 500.0, 123_456),
            row("stagger", 3, -7.125, 7),
        ];
        let table = summary_table(&rows);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), rows.len() + 2);
        assert!(lines[1].chars().all(|c| c == '-'));
        let width = lines[0].chars().count();
        assert!(lines.iter().all(|l| l.chars().count() == width), "{table}");
        for (line, r) in lines[2..].iter().zip(&rows) {
            assert!(line.starts_with(&r.algo), "{line}");
            assert!(line.contains(&format!("{:.2}", r.final_mean)), "{line}");
            assert!(line.contains(&r.cost.to_string()), "{line}");
        }
        // Right-aligned numeric columns end where their header ends.
        for header in ["seeds", "cost", "interactive", "return/kcredit"] {
            let end = lines[0].find(header).unwrap() + header.len();
            for line in &lines[2..] {
                let bytes = line.as_bytes();
                assert!(bytes[end - 1].is_ascii_digit(), "{header} in {line:?}");
                assert!(
                    end == bytes.len() || bytes[end] == b' ',
                    "{header} in {line:?}"
                );
            }
        }
        // The band column starts where its header starts.
        let band = lines[0].find("final band").unwrap();
        assert!(
            lines[2..].iter().all(|l| l.as_bytes()[band] == b'['),
            "{table}"
        );
    }

    #[test]
    fn non_finite_numbers_show_as_na() {
        let mut r = row("bc", 1, 0.0, 0);
        r.return_per_kcredit = f64::NAN;
        assert!(summary_table(&[r]).lines().nth(2).unwrap().ends_with("n/a"));
    }

    #[test]
    fn summaries_use_each_seeds_final_point() {
        let points = [
            point("stagger", 1, 0, 0.0),
            point("stagger", 1, 300, 400.0),
            point("stagger", 2, 0, 0.0),
            point("stagger", 2, 300, 500.0),
            point("stagger", 2, 100, 50.0),
            point("bc", 9, 200, 80.0),
        ];
        let rows = summarize_curves(&points, &BandOptions::default()).unwrap();
        assert_eq!(rows.len(), 2);
        let s = &rows[0];
        assert_eq!(
            (s.algo.as_str(), s.seeds, s.final_mean, s.cost),
            ("stagger", 2, 450.0, 300)
        );
        assert_eq!((s.offline, s.interactive), (100, 200));
        assert!(
            s.final_lo < s.final_mean && s.final_mean < s.final_hi,
            "{s:?}"
        );
        assert_eq!(s.return_per_kcredit, 1500.0);
        let b = &rows[1];
        assert_eq!((b.seeds, b.final_lo, b.final_hi), (1, 75.0, 85.0));
        assert_eq!(b.return_per_kcredit, 400.0);
    }
}
