//! The end-of-run table: one row per algorithm with its final return, band and spending.

use serde::{Deserialize, Serialize};

use super::band::{BandOptions, algo_rng, bootstrap_mean_band, mean};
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
    let mut finals: Vec<(&str, Vec<&CurvePoint>)> = Vec::new();
    for p in points {
        let algo = match finals.iter_mut().find(|(a, _)| *a == p.algo) {
            Some((_, runs)) => runs,
            None => {
                finals.push((&p.algo, Vec::new()));
                &mut finals.last_mut().expect("just pushed").1
            }
        };
        match algo.iter_mut().find(|q| q.seed == p.seed) {
            // Later points at the same cost are later evaluations, so `>=`.
            Some(q) if p.cost >= q.cost => *q = p,
            Some(_) => {}
            None => algo.push(p),
        }
    }
    Ok(finals
        .into_iter()
        .map(|(algo, runs)| {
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
