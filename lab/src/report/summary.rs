//! The end-of-run table: one row per algorithm with its final return, band and spending, and, when
//! the expert's return is known, how many credits its seeds spent to come within 5 % of it.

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
    /// How the seeds did against the expert's return, when it is known.
    pub to_expert: Option<ToExpert>,
}

/// How soon an algorithm's seeds came close to the expert: the credits spent at the first
/// evaluation whose mean return reached [`expert_threshold`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ToExpert {
    /// The return a seed had to reach.
    pub threshold: f64,
    /// Seeds that reached it.
    pub reached: usize,
    /// Mean over those seeds of the credits spent when they first reached it (None if none did).
    pub mean_cost: Option<f64>,
}

/// How close to the expert's return a run must come to count as reaching it, as a fraction of
/// the return's magnitude (so that negative returns work too).
pub const EXPERT_TOLERANCE: f64 = 0.05;

/// The return a run must reach to count as reaching an expert whose return is `expert_return`.
pub fn expert_threshold(expert_return: f64) -> f64 {
    expert_return - EXPERT_TOLERANCE * expert_return.abs()
}

/// Summarises curves: each seed's final point (its highest cost) is its result, aggregated per algorithm
/// (in order of first appearance); the band is the bootstrap of [`BandOptions`], or the run's own
/// `eval_lo`/`eval_hi` with one seed. With the expert's return, each row also says how many
/// credits its seeds spent to reach [`expert_threshold`].
pub fn summarize_curves(
    points: &[CurvePoint],
    options: &BandOptions,
    expert_return: Option<f64>,
) -> Result<Vec<SummaryRow>, ReportError> {
    options.validate()?;
    super::curve::validate_all(points)?;
    if let Some(e) = expert_return.filter(|e| !e.is_finite()) {
        return Err(ReportError::Invalid(format!(
            "the expert's return must be finite, got {e}"
        )));
    }
    Ok(group_runs(points)
        .into_iter()
        .map(|AlgoRuns { algo, runs: all }| {
            let to_expert = expert_return.map(|e| {
                let threshold = expert_threshold(e);
                let costs: Vec<f64> = all
                    .iter()
                    .filter_map(|r| r.points.iter().find(|p| p.eval_mean >= threshold))
                    .map(|p| p.cost as f64)
                    .collect();
                ToExpert {
                    threshold,
                    reached: costs.len(),
                    mean_cost: (!costs.is_empty()).then(|| mean(&costs)),
                }
            });
            let runs: Vec<&CurvePoint> = all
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
                to_expert,
            }
        })
        .collect())
}

/// Formats rows as an aligned text table for the terminal: a header, a rule, one line per row.
///
/// Names are left-aligned and numbers right-aligned, columns two spaces apart; non-finite numbers show as `n/a`.
/// The last column, `to expert`, is the mean credits to reach the expert with the seeds that did
/// (`1234 (3/5)`), `never (0/5)`, or `n/a` without an expert return. A row of one seed has no band
/// over seeds: its band is the bootstrap over that run's evaluation episodes, marked
/// [`ONE_SEED_MARK`] and explained under the table, so it is not read as an across-seed band.
pub fn summary_table(rows: &[SummaryRow]) -> String {
    const HEADER: [&str; 9] = [
        "algo",
        "seeds",
        "final return",
        "final band",
        "cost",
        "offline",
        "interactive",
        "return/kcredit",
        "to expert",
    ];
    let num = |x: f64| {
        if x.is_finite() {
            format!("{x:.2}")
        } else {
            "n/a".to_string()
        }
    };
    let to_expert = |r: &SummaryRow| match &r.to_expert {
        None => "n/a".to_string(),
        Some(ToExpert {
            mean_cost: Some(c),
            reached,
            ..
        }) => format!("{c:.0} ({reached}/{})", r.seeds),
        Some(ToExpert { reached, .. }) => format!("never ({reached}/{})", r.seeds),
    };
    let cells: Vec<[String; 9]> = rows
        .iter()
        .map(|r| {
            [
                r.algo.clone(),
                r.seeds.to_string(),
                num(r.final_mean),
                format!(
                    "[{}, {}]{}",
                    num(r.final_lo),
                    num(r.final_hi),
                    if r.seeds == 1 { ONE_SEED_MARK } else { "" }
                ),
                r.cost.to_string(),
                r.offline.to_string(),
                r.interactive.to_string(),
                num(r.return_per_kcredit),
                to_expert(r),
            ]
        })
        .collect();
    let mut widths = HEADER.map(|h| h.chars().count());
    for row in &cells {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let line = |row: [&str; 9]| {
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
    if rows.iter().any(|r| r.seeds == 1) {
        table.push_str(ONE_SEED_NOTE);
        table.push('\n');
    }
    table
}

/// The mark of a one-seed row's band in [`summary_table`].
pub const ONE_SEED_MARK: &str = " *";

/// The line under a [`summary_table`] with a one-seed row.
pub const ONE_SEED_NOTE: &str =
    "* one seed: the band is over that run's evaluation episodes, not over seeds";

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
            to_expert: None,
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
        let all: Vec<&str> = table.lines().collect();
        // The one-seed row's band is marked and explained under the table.
        assert_eq!(all.len(), rows.len() + 3);
        assert_eq!(*all.last().unwrap(), ONE_SEED_NOTE);
        assert!(all[2].contains("] *") && !all[3].contains('*') && !all[4].contains('*'));
        let lines = &all[..all.len() - 1];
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
        let table = summary_table(&[r]);
        let cells: Vec<&str> = table.lines().nth(2).unwrap().split_whitespace().collect();
        // return/kcredit is NaN; without an expert return, "to expert" is n/a too.
        assert_eq!(cells[cells.len() - 2..], ["n/a", "n/a"], "{table}");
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
        let rows = summarize_curves(&points, &BandOptions::default(), None).unwrap();
        assert_eq!(rows.len(), 2);
        assert!(rows.iter().all(|r| r.to_expert.is_none()));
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

    #[test]
    fn credits_to_the_expert_count_each_seeds_first_point_near_it() {
        // Expert return 500: a seed reaches it at 475 or more.
        let points = [
            point("stagger", 1, 0, 0.0),
            point("stagger", 1, 100, 480.0),
            point("stagger", 1, 200, 400.0),
            point("stagger", 1, 300, 500.0),
            point("stagger", 2, 0, 0.0),
            point("stagger", 2, 300, 475.0),
            point("bc", 1, 500, 474.9),
            point("bc", 2, 500, 100.0),
        ];
        let rows = summarize_curves(&points, &BandOptions::default(), Some(500.0)).unwrap();
        let s = rows[0].to_expert.as_ref().unwrap();
        // Seed 1 first reached it at 100 credits (dipping later does not matter), seed 2 at 300.
        assert_eq!(
            (s.threshold, s.reached, s.mean_cost),
            (475.0, 2, Some(200.0))
        );
        let b = rows[1].to_expert.as_ref().unwrap();
        assert_eq!((b.reached, b.mean_cost), (0, None));
        let table = summary_table(&rows);
        assert!(
            table.lines().next().unwrap().ends_with("to expert"),
            "{table}"
        );
        assert!(
            table.lines().nth(2).unwrap().ends_with("200 (2/2)"),
            "{table}"
        );
        assert!(
            table.lines().nth(3).unwrap().ends_with("never (0/2)"),
            "{table}"
        );
        // Negative returns: within 5 % of the magnitude, so -84 reaches an expert at -80.
        assert_eq!(expert_threshold(-80.0), -84.0);
        let neg = [point("dagger", 1, 10, -90.0), point("dagger", 1, 20, -84.0)];
        let r = summarize_curves(&neg, &BandOptions::default(), Some(-80.0)).unwrap();
        assert_eq!(r[0].to_expert.as_ref().unwrap().mean_cost, Some(20.0));
        assert!(summarize_curves(&neg, &BandOptions::default(), Some(f64::NAN)).is_err());
    }
}
