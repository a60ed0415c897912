//! Paired statistics of a comparison: every variant against the reference (the comparison's first
//! variant) over the seeds both ran. Seeds are paired because every method runs the same
//! environment and evaluation seeds; each quantity is a difference per seed (variant minus
//! reference), its mean and a seeded percentile-bootstrap 95 % interval over the pairs. A difference
//! "holds" only when its interval excludes zero.
//!
//! The quantities:
//! - the normalised area under the return-cost curve: the mean return over the costs both runs
//!   covered (the curve a step function of the latest evaluation at or before each cost, from the
//!   first evaluation on), divided by the magnitude of the expert's return when it is known;
//! - the annotations and the credits at which a run first reaches 90 % and 95 % of the expert's
//!   return (the fraction taken of its magnitude, so negative returns work), over the pairs in which
//!   both runs reached it; how many pairs did is reported beside it.

use serde::{Deserialize, Serialize};

use super::band::{Run, group_runs};
use super::{CurvePoint, ReportError};

/// The confidence level of every paired interval.
pub const PAIRED_LEVEL: f64 = 0.95;
/// Bootstrap resamples of every paired interval.
pub const PAIRED_RESAMPLES: usize = 2000;
/// The fractions of the expert's return whose first reach is compared.
pub const REACH_FRACTIONS: [f64; 2] = [0.9, 0.95];

/// The mean of the per-seed differences and its interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedDifference {
    /// Pairs the difference is taken over.
    pub pairs: usize,
    /// Mean difference (variant minus reference).
    pub mean: f64,
    /// Lower end of the 95 % interval (equal to the mean with one pair).
    pub lo: f64,
    /// Upper end of the 95 % interval.
    pub hi: f64,
}

impl PairedDifference {
    /// True when the interval excludes zero (and there are at least two pairs).
    pub fn holds(&self) -> bool {
        self.pairs >= 2 && (self.lo > 0.0 || self.hi < 0.0)
    }
}

/// What first reaching a fraction of the expert's return cost, variant minus reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedReach {
    /// The fraction of the expert's return.
    pub fraction: f64,
    /// The return a run had to reach.
    pub threshold: f64,
    /// Seeds whose variant run reached it, and whose reference run did.
    pub variant_reached: usize,
    /// Seeds whose reference run reached it.
    pub reference_reached: usize,
    /// Annotations (offline plus interactive) at the first reach, over the pairs in which both
    /// reached it (None without such a pair).
    pub annotations: Option<PairedDifference>,
    /// Credits at the first reach, over the same pairs.
    pub cost: Option<PairedDifference>,
}

/// One variant against the reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedRow {
    /// The variant.
    pub algo: String,
    /// The reference it is compared with.
    pub reference: String,
    /// Normalised area under the return-cost curve (divided by `|expert return|` when known).
    pub auc: PairedDifference,
    /// First reach of each of [`REACH_FRACTIONS`], when the expert's return is known.
    pub reach: Vec<PairedReach>,
}

/// The mean return of `run` over costs `0..=until`: the curve is the latest evaluation at or before
/// each cost (the first evaluation's return before it).
fn mean_return(run: &Run<'_>, until: u64) -> f64 {
    let points = &run.points;
    if until == 0 {
        return points[0].eval_mean;
    }
    let mut area = 0.0;
    let mut value = points[0].eval_mean;
    let mut at = 0u64;
    for p in points.iter().skip_while(|p| p.cost == 0) {
        if p.cost > until {
            break;
        }
        area += value * (p.cost - at) as f64;
        value = p.eval_mean;
        at = p.cost;
    }
    area += value * (until - at) as f64;
    area / until as f64
}

/// The first point of `run` whose return reaches `threshold`.
fn first_reach<'a>(run: &Run<'a>, threshold: f64) -> Option<&'a CurvePoint> {
    run.points
        .iter()
        .copied()
        .find(|p| p.eval_mean >= threshold)
}

fn difference(diffs: &[f64], seed: u64) -> Result<Option<PairedDifference>, ReportError> {
    if diffs.is_empty() {
        return Ok(None);
    }
    let mean = super::band::mean(diffs);
    let (lo, hi) = if diffs.len() == 1 {
        (mean, mean)
    } else {
        stagger_core::bootstrap_interval(diffs, PAIRED_LEVEL, PAIRED_RESAMPLES, seed)
            .map_err(|e| ReportError::Invalid(e.to_string()))?
    };
    Ok(Some(PairedDifference {
        pairs: diffs.len(),
        mean,
        lo,
        hi,
    }))
}

/// Every variant of `points` against the first (in order of first appearance), over the seeds both
/// ran; `seed` seeds the bootstraps. Empty when there is one variant or no seed is shared.
pub fn paired_rows(
    points: &[CurvePoint],
    expert_return: Option<f64>,
    seed: u64,
) -> Result<Vec<PairedRow>, ReportError> {
    super::curve::validate_all(points)?;
    let algos = group_runs(points);
    let Some((reference, variants)) = algos.split_first() else {
        return Ok(Vec::new());
    };
    let scale = expert_return
        .map_or(1.0, |e| e.abs())
        .max(f64::MIN_POSITIVE);
    let mut rows = Vec::new();
    for (k, variant) in variants.iter().enumerate() {
        let pairs: Vec<(&Run<'_>, &Run<'_>)> = variant
            .runs
            .iter()
            .filter_map(|v| {
                let r = reference.runs.iter().find(|r| r.seed == v.seed)?;
                Some((v, r))
            })
            .collect();
        if pairs.is_empty() {
            continue;
        }
        let stream = seed ^ (k as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let area = area_difference(scale);
        let auc: Vec<f64> = pairs.iter().filter_map(|(v, r)| area(v, r)).collect();
        let mut reach = Vec::new();
        if let Some(e) = expert_return {
            for (j, &fraction) in REACH_FRACTIONS.iter().enumerate() {
                let threshold = e - (1.0 - fraction) * e.abs();
                let hits: Vec<(Option<&CurvePoint>, Option<&CurvePoint>)> = pairs
                    .iter()
                    .map(|(v, r)| (first_reach(v, threshold), first_reach(r, threshold)))
                    .collect();
                let both: Vec<(&CurvePoint, &CurvePoint)> =
                    hits.iter().filter_map(|&(v, r)| Some((v?, r?))).collect();
                let annotations: Vec<f64> = both
                    .iter()
                    .map(|(v, r)| annotations(v) - annotations(r))
                    .collect();
                let cost: Vec<f64> = both
                    .iter()
                    .map(|(v, r)| v.cost as f64 - r.cost as f64)
                    .collect();
                let sub = stream.wrapping_add(2 * j as u64 + 1);
                reach.push(PairedReach {
                    fraction,
                    threshold,
                    variant_reached: hits.iter().filter(|h| h.0.is_some()).count(),
                    reference_reached: hits.iter().filter(|h| h.1.is_some()).count(),
                    annotations: difference(&annotations, sub)?,
                    cost: difference(&cost, sub.wrapping_add(1))?,
                });
            }
        }
        rows.push(PairedRow {
            algo: variant.algo.to_string(),
            reference: reference.algo.to_string(),
            auc: difference(&auc, stream)?.expect("at least one pair"),
            reach,
        });
    }
    Ok(rows)
}

/// A quantity of one seed's pair of runs (variant, reference); `None` leaves the pair out.
pub(crate) type PairQuantity<'q> = &'q dyn Fn(&Run<'_>, &Run<'_>) -> Option<f64>;

/// The normalised area difference of a pair (as in [`PairedRow::auc`]): the mean return over the
/// x range both runs covered, variant minus reference, divided by `scale`. Over the points' `cost`,
/// which is the credits or, for curves re-indexed by annotations, the annotations.
pub(crate) fn area_difference(scale: f64) -> impl Fn(&Run<'_>, &Run<'_>) -> Option<f64> {
    move |v, r| {
        let until = last_cost(v).min(last_cost(r));
        Some((mean_return(v, until) - mean_return(r, until)) / scale)
    }
}

/// The annotations at which a pair first reaches `threshold`, the variant's minus `weight` times
/// the reference's (weight 0.5: "with half the reference's annotations"); `None` unless both
/// reached it.
pub(crate) fn reach_difference(
    threshold: f64,
    weight: f64,
) -> impl Fn(&Run<'_>, &Run<'_>) -> Option<f64> {
    move |v, r| {
        let (v, r) = (first_reach(v, threshold)?, first_reach(r, threshold)?);
        Some(annotations(v) - weight * annotations(r))
    }
}

/// Seeds of `algo` in `points` whose run first reaches `threshold`, and its seeds.
pub(crate) fn reached(points: &[CurvePoint], algo: &str, threshold: f64) -> (usize, usize) {
    let groups = group_runs(points);
    groups.iter().find(|g| g.algo == algo).map_or((0, 0), |g| {
        (
            g.runs
                .iter()
                .filter(|r| first_reach(r, threshold).is_some())
                .count(),
            g.runs.len(),
        )
    })
}

/// The paired difference of `quantity` between `variant` and `reference` over the seeds both ran
/// (and for which the quantity is defined), with its 95 % interval; `None` without such a seed or
/// when either is missing.
pub(crate) fn paired_between(
    points: &[CurvePoint],
    variant: &str,
    reference: &str,
    seed: u64,
    quantity: PairQuantity<'_>,
) -> Result<Option<PairedDifference>, ReportError> {
    super::curve::validate_all(points)?;
    let groups = group_runs(points);
    let find = |name: &str| groups.iter().find(|g| g.algo == name);
    let (Some(v), Some(r)) = (find(variant), find(reference)) else {
        return Ok(None);
    };
    let diffs: Vec<f64> = v
        .runs
        .iter()
        .filter_map(|vr| {
            let rr = r.runs.iter().find(|rr| rr.seed == vr.seed)?;
            quantity(vr, rr)
        })
        .collect();
    difference(&diffs, seed)
}

fn last_cost(run: &Run<'_>) -> u64 {
    run.points.last().map_or(0, |p| p.cost)
}

fn annotations(p: &CurvePoint) -> f64 {
    (p.offline + p.interactive) as f64
}

/// The rows as text: one line per variant and quantity, `mean [lo, hi]`, and `excludes 0` where the
/// interval excludes zero.
pub fn paired_table(rows: &[PairedRow]) -> String {
    let mut out = String::new();
    let show = |d: &PairedDifference| {
        format!(
            "{:+.3} [{:+.3}, {:+.3}] over {} seed(s){}",
            d.mean,
            d.lo,
            d.hi,
            d.pairs,
            if d.holds() { ", excludes 0" } else { "" }
        )
    };
    for r in rows {
        out.push_str(&format!(
            "{} - {}: normalised area under the return-cost curve {}\n",
            r.algo,
            r.reference,
            show(&r.auc)
        ));
        for reach in &r.reach {
            let pct = (reach.fraction * 100.0).round();
            match (&reach.annotations, &reach.cost) {
                (Some(a), Some(c)) => out.push_str(&format!(
                    "  to {pct}% of the expert: annotations {}; credits {}\n",
                    show(a),
                    show(c)
                )),
                _ => out.push_str(&format!(
                    "  to {pct}% of the expert: no seed where both reached it ({} of {} reached, {} of {})\n",
                    reach.variant_reached, r.algo, reach.reference_reached, r.reference
                )),
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(algo: &str, seed: u64, interactive: u64, cost: u64, ret: f64) -> CurvePoint {
        CurvePoint {
            algo: algo.into(),
            seed,
            offline: 0,
            interactive,
            cost,
            eval_mean: ret,
            eval_std: 0.0,
            eval_lo: ret,
            eval_hi: ret,
        }
    }

    /// A run that climbs from 0 to `top` at cost `at` (one evaluation at 0, one at `at`, one at
    /// 100).
    fn run(algo: &str, seed: u64, at: u64, top: f64) -> Vec<CurvePoint> {
        vec![
            point(algo, seed, 0, 0, 0.0),
            point(algo, seed, at / 2, at, top),
            point(algo, seed, 50, 100, top),
        ]
    }

    #[test]
    fn paired_between_pairs_runs_by_seed_as_computed_by_hand() {
        // Seeds 1..=3 of both; seed 9 of the reference only (left out). Reach at 10 with
        // annotations 10, 20, 30 (variant) against 40, 40, 80 (reference): the differences with
        // weight 0.5 are 10 - 20, 20 - 20, 30 - 40 = -10, 0, -10, mean -20/3, whatever the order
        // in which the runs are listed.
        let step = |algo: &str, seed, at: u64| {
            vec![
                point(algo, seed, 0, 0, 0.0),
                point(algo, seed, at, 2 * at, 10.0),
                point(algo, seed, 100, 200, 10.0),
            ]
        };
        let mut points = Vec::new();
        points.extend(step("ref", 9, 5));
        for (seed, v, r) in [(3, 30, 80), (1, 10, 40), (2, 20, 40)] {
            points.extend(step("ref", seed, r));
            points.extend(step("var", seed, v));
        }
        let half = reach_difference(9.0, 0.5);
        let d = paired_between(&points, "var", "ref", 1, &half)
            .unwrap()
            .unwrap();
        assert_eq!(d.pairs, 3);
        assert!((d.mean + 20.0 / 3.0).abs() < 1e-12, "{d:?}");
        // A bootstrap of {-10, 0, -10}: every resample's mean lies in [-10, 0].
        assert!(
            d.lo >= -10.0 && d.hi <= 0.0 && d.lo <= d.mean && d.mean <= d.hi,
            "{d:?}"
        );
        assert_eq!(reached(&points, "ref", 9.0), (4, 4));
        // Areas over costs 0..=200: the variant is at 10 from 2v, the reference from 2r, so the
        // difference per seed is 10 (2r - 2v) / 200, normalised by 10: 0.3, 0.2, 0.5.
        let area = area_difference(10.0);
        let a = paired_between(&points, "var", "ref", 1, &area)
            .unwrap()
            .unwrap();
        assert!((a.mean - 1.0 / 3.0).abs() < 1e-12, "{a:?}");
        assert!(a.holds());
        // Missing variants give nothing.
        assert!(
            paired_between(&points, "none", "ref", 1, &area)
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn a_variant_that_reaches_sooner_on_every_seed_holds() {
        let mut points = Vec::new();
        for seed in 0..6 {
            points.extend(run("bc", seed, 80 + seed, 10.0));
            points.extend(run("stagger", seed, 20 + seed, 10.0));
        }
        let rows = paired_rows(&points, Some(10.0), 7).unwrap();
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!((r.algo.as_str(), r.reference.as_str()), ("stagger", "bc"));
        // Area: bc is 0 until 80+s then 1 (normalised), stagger until 20+s: 0.6 more of 100.
        assert!((r.auc.mean - 0.6).abs() < 1e-9, "{:?}", r.auc);
        assert!(r.auc.holds());
        let reach90 = &r.reach[0];
        assert_eq!((reach90.variant_reached, reach90.reference_reached), (6, 6));
        let cost = reach90.cost.as_ref().unwrap();
        assert_eq!((cost.pairs, cost.mean), (6, -60.0));
        assert_eq!((cost.lo, cost.hi), (-60.0, -60.0));
        assert!(cost.holds());
        assert_eq!(reach90.annotations.as_ref().unwrap().mean, -30.0);
        // The same inputs and seed give the same intervals.
        assert_eq!(rows, paired_rows(&points, Some(10.0), 7).unwrap());
        assert!(paired_table(&rows).contains("excludes 0"));
    }

    #[test]
    fn noise_around_zero_does_not_hold_and_unmatched_seeds_are_left_out() {
        let mut points = Vec::new();
        for (seed, shift) in [(0u64, 10u64), (1, 0), (2, 20), (3, 5)] {
            points.extend(run("a", seed, 50, 1.0));
            // Alternately sooner and later than the reference.
            let at = if seed % 2 == 0 {
                50 - shift
            } else {
                50 + shift
            };
            points.extend(run("b", seed, at, 1.0));
        }
        // A seed only the variant ran is not paired.
        points.extend(run("b", 9, 1, 1.0));
        let rows = paired_rows(&points, None, 1).unwrap();
        let r = &rows[0];
        assert_eq!(r.auc.pairs, 4);
        assert!(r.auc.lo < 0.0 && r.auc.hi > 0.0, "{:?}", r.auc);
        assert!(!r.auc.holds());
        assert!(r.reach.is_empty(), "no expert return, no reach");
    }

    #[test]
    fn a_reference_that_never_reaches_leaves_no_pair() {
        let mut points = Vec::new();
        points.extend(run("bc", 0, 50, 2.0));
        points.extend(run("stagger", 0, 50, 10.0));
        let rows = paired_rows(&points, Some(10.0), 1).unwrap();
        let reach = &rows[0].reach[1];
        assert_eq!((reach.variant_reached, reach.reference_reached), (1, 0));
        assert!(reach.cost.is_none() && reach.annotations.is_none());
        assert!(paired_table(&rows).contains("no seed where both reached it"));
        // One variant alone has nothing to be compared with.
        assert!(
            paired_rows(&run("bc", 0, 50, 2.0), Some(10.0), 1)
                .unwrap()
                .is_empty()
        );
    }
}
