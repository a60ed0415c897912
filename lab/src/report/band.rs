//! Curves over seeds: step-wise alignment onto a common cost grid and a seeded bootstrap band of the mean.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{CurvePoint, ReportError};

/// How the band over seeds is computed.
#[derive(Debug, Clone, PartialEq)]
pub struct BandOptions {
    /// Central coverage of the band (default 0.8: the 10th to the 90th percentile).
    pub level: f64,
    /// Bootstrap resamples per cost point (default 1000).
    pub resamples: usize,
    /// Seed of the bootstrap (default 0); same seed, same band.
    pub seed: u64,
}

impl Default for BandOptions {
    fn default() -> Self {
        BandOptions {
            level: 0.8,
            resamples: 1000,
            seed: 0,
        }
    }
}

impl BandOptions {
    /// Refuses a level outside (0, 1) or zero resamples.
    pub fn validate(&self) -> Result<(), ReportError> {
        if !(self.level > 0.0 && self.level < 1.0) {
            return Err(ReportError::Invalid(format!(
                "band level must be in (0, 1), got {}",
                self.level
            )));
        }
        if self.resamples == 0 {
            return Err(ReportError::Invalid(
                "band resamples must be at least 1".into(),
            ));
        }
        Ok(())
    }
}

/// One point of an aggregated curve.
#[derive(Debug, Clone, PartialEq)]
pub struct BandPoint {
    /// Cumulative cost in credits.
    pub cost: u64,
    /// Mean over seeds of the evaluation return at this cost.
    pub mean: f64,
    /// Lower end of the band.
    pub lo: f64,
    /// Upper end of the band.
    pub hi: f64,
}

/// The curve of one algorithm aggregated over its seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct AlgoCurve {
    /// Algorithm name.
    pub algo: String,
    /// The seeds that were aggregated, ascending.
    pub seeds: Vec<u64>,
    /// The aggregated points, by ascending cost.
    pub points: Vec<BandPoint>,
}

/// Groups points by algorithm (in order of first appearance) and seed, and aggregates each algorithm.
///
/// Each seed's curve is read step-wise: at cost `c` a run stands at its latest evaluation with cost `<= c`
/// (a run that stopped early keeps its last policy). The common grid is the union of the seeds' costs from
/// the latest first evaluation on, so every grid point has a value for every seed; when the seeds share
/// their evaluation costs this is exactly those costs. With several seeds the band is a percentile
/// bootstrap of the mean over seeds; with one seed it is that run's own `eval_lo`/`eval_hi`.
pub fn aggregate_curves(
    points: &[CurvePoint],
    options: &BandOptions,
) -> Result<Vec<AlgoCurve>, ReportError> {
    options.validate()?;
    super::curve::validate_all(points)?;
    group_runs(points)
        .into_iter()
        .map(|AlgoRuns { algo, runs }| {
            let mut rng = algo_rng(options, algo);
            let start = runs.iter().map(|r| r.points[0].cost).max().unwrap_or(0);
            let mut grid: Vec<u64> = runs
                .iter()
                .flat_map(|r| r.points.iter().map(|p| p.cost))
                .filter(|&c| c >= start)
                .collect();
            grid.sort_unstable();
            grid.dedup();
            let points = grid
                .into_iter()
                .map(|cost| {
                    let at: Vec<&CurvePoint> = runs
                        .iter()
                        .map(|r| r.points[r.points.partition_point(|p| p.cost <= cost) - 1])
                        .collect();
                    let values: Vec<f64> = at.iter().map(|p| p.eval_mean).collect();
                    let mean = mean(&values);
                    let (lo, hi) = if let [only] = at.as_slice() {
                        (only.eval_lo.min(mean), only.eval_hi.max(mean))
                    } else {
                        bootstrap_mean_band(&values, options, &mut rng)
                    };
                    BandPoint { cost, mean, lo, hi }
                })
                .collect();
            Ok(AlgoCurve {
                algo: algo.to_string(),
                seeds: runs.iter().map(|r| r.seed).collect(),
                points,
            })
        })
        .collect()
}

/// One run: a seed's points by ascending cost, one per cost.
pub(crate) struct Run<'a> {
    /// The run's seed.
    pub(crate) seed: u64,
    /// Its points; never empty.
    pub(crate) points: Vec<&'a CurvePoint>,
}

/// The runs of one algorithm, by ascending seed.
pub(crate) struct AlgoRuns<'a> {
    /// Algorithm name.
    pub(crate) algo: &'a str,
    /// Its runs.
    pub(crate) runs: Vec<Run<'a>>,
}

/// Groups points by algorithm (in order of first appearance) and seed (ascending); within a run points
/// are sorted by cost and of several points at one cost the last given is kept (the latest evaluation).
pub(crate) fn group_runs(points: &[CurvePoint]) -> Vec<AlgoRuns<'_>> {
    let mut algos: Vec<AlgoRuns<'_>> = Vec::new();
    for p in points {
        let runs = match algos.iter_mut().position(|a| a.algo == p.algo) {
            Some(i) => &mut algos[i].runs,
            None => {
                algos.push(AlgoRuns {
                    algo: &p.algo,
                    runs: Vec::new(),
                });
                &mut algos.last_mut().expect("just pushed").runs
            }
        };
        match runs.iter_mut().find(|r| r.seed == p.seed) {
            Some(run) => run.points.push(p),
            None => runs.push(Run {
                seed: p.seed,
                points: vec![p],
            }),
        }
    }
    for algo in &mut algos {
        algo.runs.sort_by_key(|r| r.seed);
        for run in &mut algo.runs {
            // Stable sort, then keep the last point at each cost.
            run.points.sort_by_key(|p| p.cost);
            let mut deduped: Vec<&CurvePoint> = Vec::with_capacity(run.points.len());
            for p in run.points.drain(..) {
                match deduped.last_mut() {
                    Some(last) if last.cost == p.cost => *last = p,
                    _ => deduped.push(p),
                }
            }
            run.points = deduped;
        }
    }
    algos
}

/// Percentile bootstrap of the mean of `values`: the central `options.level` range of resampled means.
pub fn bootstrap_mean_band(
    values: &[f64],
    options: &BandOptions,
    rng: &mut impl Rng,
) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len();
    let mut means: Vec<f64> = (0..options.resamples.max(1))
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let tail = (1.0 - options.level) / 2.0;
    (quantile(&means, tail), quantile(&means, 1.0 - tail))
}

/// Arithmetic mean (NaN for an empty slice).
pub(crate) fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// Linearly interpolated quantile of sorted values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (below, above) = (pos.floor() as usize, pos.ceil() as usize);
    let frac = pos - below as f64;
    sorted[below] + (sorted[above] - sorted[below]) * frac
}

/// The bootstrap stream of one algorithm: its own, so adding another algorithm never changes its band.
pub(crate) fn algo_rng(options: &BandOptions, algo: &str) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(options.seed ^ fnv1a(algo.as_bytes()))
}

/// FNV-1a, a hash that is stable across Rust versions, so each algorithm gets its own bootstrap stream.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::test_dir::point;

    fn at(curve: &AlgoCurve, cost: u64) -> &BandPoint {
        curve
            .points
            .iter()
            .find(|p| p.cost == cost)
            .expect("grid point")
    }

    #[test]
    fn two_seeds_with_different_values_give_a_band_around_the_mean() {
        let points = [
            point("stagger", 1, 0, 10.0),
            point("stagger", 2, 0, 30.0),
            point("stagger", 1, 50, 100.0),
            point("stagger", 2, 50, 60.0),
        ];
        let curves = aggregate_curves(&points, &BandOptions::default()).unwrap();
        assert_eq!(curves.len(), 1);
        assert_eq!(curves[0].seeds, vec![1, 2]);
        for (cost, mean, lo, hi) in [(0, 20.0, 10.0, 30.0), (50, 80.0, 60.0, 100.0)] {
            let p = at(&curves[0], cost);
            assert_eq!(p.mean, mean);
            assert!(p.lo < p.mean && p.mean < p.hi, "{p:?}");
            // Resampling two seeds gives each value alone with probability 1/4 > 10%, so the 80% band
            // reaches exactly from one seed's value to the other's.
            assert_eq!((p.lo, p.hi), (lo, hi), "{p:?}");
        }
    }

    #[test]
    fn one_seed_uses_its_own_interval() {
        let points = [point("bc", 4, 0, 10.0), point("bc", 4, 9, 20.0)];
        let curves = aggregate_curves(&points, &BandOptions::default()).unwrap();
        let p = at(&curves[0], 9);
        assert_eq!((p.lo, p.mean, p.hi), (15.0, 20.0, 25.0));
    }

    #[test]
    fn seeds_with_different_costs_are_aligned_step_wise() {
        // Seed 2 starts later (offline demonstrations of another length) and is evaluated at other costs.
        let points = [
            point("wsd", 1, 0, 0.0),
            point("wsd", 1, 10, 10.0),
            point("wsd", 1, 20, 20.0),
            point("wsd", 2, 5, 100.0),
            point("wsd", 2, 15, 200.0),
        ];
        let curves = aggregate_curves(&points, &BandOptions::default()).unwrap();
        let grid: Vec<u64> = curves[0].points.iter().map(|p| p.cost).collect();
        assert_eq!(grid, vec![5, 10, 15, 20]);
        let means: Vec<f64> = curves[0].points.iter().map(|p| p.mean).collect();
        // cost 5: seed 1 at its cost-0 point; cost 20: seed 2 keeps its last evaluation.
        assert_eq!(means, vec![50.0, 55.0, 105.0, 110.0]);
    }

    #[test]
    fn algorithms_keep_their_order_and_input_order_does_not_matter() {
        let mut points = vec![
            point("stagger", 2, 10, 3.0),
            point("bc", 1, 10, 1.0),
            point("stagger", 1, 10, 5.0),
            point("stagger", 1, 0, 0.0),
            point("stagger", 2, 0, 1.0),
            point("bc", 1, 0, 0.0),
        ];
        let options = BandOptions::default();
        let first = aggregate_curves(&points, &options).unwrap();
        assert_eq!(
            first.iter().map(|c| c.algo.as_str()).collect::<Vec<_>>(),
            ["stagger", "bc"]
        );
        points.swap(0, 2);
        points.swap(3, 4);
        assert_eq!(aggregate_curves(&points, &options).unwrap(), first);
    }

    #[test]
    fn the_band_depends_on_the_seed_only() {
        let points: Vec<CurvePoint> = (0..8)
            .map(|s| point("stagger", s, 100, (s * s) as f64 * 3.7))
            .collect();
        let options = BandOptions {
            seed: 11,
            ..BandOptions::default()
        };
        let a = aggregate_curves(&points, &options).unwrap();
        assert_eq!(a, aggregate_curves(&points, &options).unwrap());
        let other = BandOptions {
            seed: 12,
            ..options.clone()
        };
        assert_ne!(a, aggregate_curves(&points, &other).unwrap());
        // A wider level gives a wider band.
        let wide = BandOptions {
            level: 0.95,
            ..options
        };
        let (p, q) = (
            &a[0].points[0],
            &aggregate_curves(&points, &wide).unwrap()[0].points[0],
        );
        assert!(q.lo < p.lo && q.hi > p.hi, "{p:?} {q:?}");
    }

    #[test]
    fn bootstrap_matches_the_standard_error_roughly() {
        // 40 values 0..40: mean 19.5, sd of the mean about 1.82, so the 80% band is about +-2.33.
        let values: Vec<f64> = (0..40).map(f64::from).collect();
        let options = BandOptions {
            resamples: 4000,
            ..BandOptions::default()
        };
        let (lo, hi) = bootstrap_mean_band(&values, &options, &mut ChaCha8Rng::seed_from_u64(5));
        assert!(
            (lo - (19.5 - 2.33)).abs() < 0.4 && (hi - (19.5 + 2.33)).abs() < 0.4,
            "{lo} {hi}"
        );
    }

    #[test]
    fn bad_options_and_points_are_refused() {
        let points = [point("bc", 1, 0, 1.0)];
        for options in [
            BandOptions {
                level: 1.0,
                ..BandOptions::default()
            },
            BandOptions {
                level: f64::NAN,
                ..BandOptions::default()
            },
            BandOptions {
                resamples: 0,
                ..BandOptions::default()
            },
        ] {
            assert!(matches!(
                aggregate_curves(&points, &options),
                Err(ReportError::Invalid(_))
            ));
        }
        let mut bad = point("", 1, 0, 1.0);
        assert!(aggregate_curves(&[bad.clone()], &BandOptions::default()).is_err());
        bad.algo = "bc".into();
        bad.eval_hi = f64::NAN;
        assert!(aggregate_curves(&[bad], &BandOptions::default()).is_err());
    }
}
