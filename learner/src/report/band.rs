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
    let mut algos: Vec<(&str, Vec<(u64, Vec<&CurvePoint>)>)> = Vec::new();
    for p in points {
        let runs = match algos.iter_mut().find(|(a, _)| *a == p.algo) {
            Some((_, runs)) => runs,
            None => {
                algos.push((&p.algo, Vec::new()));
                &mut algos.last_mut().expect("just pushed").1
            }
        };
        match runs.iter_mut().find(|(s, _)| *s == p.seed) {
            Some((_, run)) => run.push(p),
            None => runs.push((p.seed, vec![p])),
        }
    }
    algos
        .into_iter()
        .map(|(algo, mut runs)| {
            runs.sort_by_key(|(seed, _)| *seed);
            for (_, run) in &mut runs {
                // Stable sort, then keep the last point at each cost: the latest evaluation wins.
                run.sort_by_key(|p| p.cost);
                let mut deduped: Vec<&CurvePoint> = Vec::with_capacity(run.len());
                for p in run.drain(..) {
                    match deduped.last_mut() {
                        Some(last) if last.cost == p.cost => *last = p,
                        _ => deduped.push(p),
                    }
                }
                *run = deduped;
            }
            let mut rng = algo_rng(options, algo);
            let start = runs.iter().map(|(_, r)| r[0].cost).max().unwrap_or(0);
            let mut grid: Vec<u64> = runs
                .iter()
                .flat_map(|(_, r)| r.iter().map(|p| p.cost))
                .filter(|&c| c >= start)
                .collect();
            grid.sort_unstable();
            grid.dedup();
            let points = grid
                .into_iter()
                .map(|cost| {
                    let at: Vec<&CurvePoint> = runs
                        .iter()
                        .map(|(_, r)| r[r.partition_point(|p| p.cost <= cost) - 1])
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
                seeds: runs.iter().map(|(s, _)| *s).collect(),
                points,
            })
        })
        .collect()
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
