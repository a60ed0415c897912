//! The table every study ends with: for each algorithm, the annotations and the cost at which its
//! mean curve over seeds first reaches 95 % of the expert's return ([`expert_threshold`]), or "not
//! within budget".

use crate::report::{AlgoCurve, BandOptions, CurvePoint, aggregate_curves, expert_threshold};

use super::md_table;

/// Where one algorithm first reached the expert.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Reach {
    /// Algorithm (variant) name.
    pub algo: String,
    /// Seeds pooled.
    pub seeds: usize,
    /// Annotations at which the mean curve over seeds first reached the threshold.
    pub annotations: Option<u64>,
    /// Credits at which it did.
    pub cost: Option<u64>,
    /// The mean return at the end of the budget.
    pub final_mean: f64,
}

/// The same points with the annotation count where the cost was, so that the curve machinery
/// aggregates and plots them against annotations.
pub fn by_annotations(points: &[CurvePoint]) -> Vec<CurvePoint> {
    points
        .iter()
        .map(|p| CurvePoint {
            cost: p.offline + p.interactive,
            ..p.clone()
        })
        .collect()
}

/// The first-reach row of every algorithm of `points` against `expert_return`.
pub fn first_reach(points: &[CurvePoint], expert_return: f64) -> Vec<Reach> {
    let options = BandOptions::default();
    let by_cost = aggregate_curves(points, &options).unwrap_or_default();
    let by_count = aggregate_curves(&by_annotations(points), &options).unwrap_or_default();
    from_curves(&by_cost, &by_count, expert_return)
}

/// [`first_reach`] from the mean curves already aggregated against cost and against annotations.
pub fn from_curves(
    by_cost: &[AlgoCurve],
    by_count: &[AlgoCurve],
    expert_return: f64,
) -> Vec<Reach> {
    let threshold = expert_threshold(expert_return);
    by_cost
        .iter()
        .map(|c| {
            let first = |curve: &AlgoCurve| {
                curve
                    .points
                    .iter()
                    .find(|p| p.mean >= threshold)
                    .map(|p| p.cost)
            };
            let count = by_count.iter().find(|k| k.algo == c.algo);
            Reach {
                algo: c.algo.clone(),
                seeds: c.seeds.len(),
                annotations: count.and_then(first),
                cost: first(c),
                final_mean: c.points.last().map_or(f64::NAN, |p| p.mean),
            }
        })
        .collect()
}

/// The rows as a Markdown table.
pub fn table(rows: &[Reach], expert_return: f64) -> String {
    let cell = |v: Option<u64>| v.map_or("not within budget".to_string(), |v| v.to_string());
    md_table(
        &[
            "algorithm",
            "seeds",
            &format!(
                "annotations to 95 % ({:.1})",
                expert_threshold(expert_return)
            ),
            "cost to 95 %",
            "final mean return",
        ],
        &rows
            .iter()
            .map(|r| {
                vec![
                    r.algo.clone(),
                    r.seeds.to_string(),
                    cell(r.annotations),
                    cell(r.cost),
                    format!("{:.1}", r.final_mean),
                ]
            })
            .collect::<Vec<_>>(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(
        algo: &str,
        seed: u64,
        offline: u64,
        interactive: u64,
        cost: u64,
        mean: f64,
    ) -> CurvePoint {
        CurvePoint {
            algo: algo.into(),
            seed,
            offline,
            interactive,
            cost,
            eval_mean: mean,
            eval_std: 0.0,
            eval_lo: mean,
            eval_hi: mean,
        }
    }

    #[test]
    fn the_mean_curve_first_reaching_the_threshold_is_reported_in_annotations_and_cost() {
        let points = [
            point("stagger", 0, 0, 10, 20, 50.0),
            point("stagger", 1, 0, 10, 20, 100.0),
            point("stagger", 0, 0, 20, 40, 96.0),
            point("stagger", 1, 0, 20, 40, 100.0),
            point("bc", 0, 10, 0, 10, 10.0),
            point("bc", 0, 40, 0, 40, 20.0),
        ];
        let rows = first_reach(&points, 100.0);
        assert_eq!(rows[0].algo, "stagger");
        // Mean 75 at 10 annotations (below 95), 98 at 20.
        assert_eq!((rows[0].annotations, rows[0].cost), (Some(20), Some(40)));
        assert_eq!(rows[1].annotations, None);
        let t = table(&rows, 100.0);
        assert!(
            t.contains("not within budget") && t.contains("| stagger | 2 | 20 | 40 |"),
            "{t}"
        );
    }
}
