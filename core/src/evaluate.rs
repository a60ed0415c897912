//! Evaluation: returns over seeded episodes with mean, standard deviation and a bootstrap interval,
//! and the plain losses of a policy on a labelled dataset.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::env::Env;
use crate::expert::Expert;
use crate::policy::Policy;
use crate::rollout::{ExpertPolicy, rollout};
use crate::seed::{eval_episode_seed, eval_policy_seed};
use crate::space::Action;

/// Bootstrap resamples used by [`evaluate`].
pub const EVAL_RESAMPLES: usize = 2000;
/// Confidence level of [`EvalStats::ci80`].
pub const EVAL_LEVEL: f64 = 0.8;

/// Why an evaluation or a statistic could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// No value (or no episode) to summarise.
    #[error("nothing to summarise: {0}")]
    Empty(&'static str),
    /// A confidence level outside (0, 1) or zero resamples.
    #[error("invalid bootstrap parameters: {0}")]
    Invalid(String),
    /// A value is NaN or infinite.
    #[error("value {index} is not finite ({value})")]
    NotFinite {
        /// Position of the value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The environment failed during an episode.
    #[error(transparent)]
    Env(#[from] crate::env::EnvFault),
    /// The loss does not apply to the dataset's actions.
    #[error("{0}")]
    Mismatch(String),
}

/// Summary of the returns of a policy over seeded episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalStats {
    /// Mean return.
    pub mean: f64,
    /// Population standard deviation of the returns (ddof = 0, as the experts README reports).
    pub std: f64,
    /// 80% percentile-bootstrap interval of the mean.
    pub ci80: (f64, f64),
    /// Return of each episode, in order.
    pub returns: Vec<f64>,
    /// Length of each episode, in order.
    pub lengths: Vec<usize>,
}

impl EvalStats {
    /// The summary of these episodes (what a learning curve and a run's results record).
    pub fn summary(&self) -> EvalSummary {
        EvalSummary {
            mean: self.mean,
            std: self.std,
            lo: self.ci80.0,
            hi: self.ci80.1,
            episodes: self.returns.len(),
        }
    }
}

/// Mean, spread and 80% bootstrap interval of the returns of some episodes: [`EvalStats`] without
/// the episodes themselves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Mean return.
    pub mean: f64,
    /// Standard deviation of the returns (population).
    pub std: f64,
    /// Lower end of the 80% bootstrap interval of the mean.
    pub lo: f64,
    /// Upper end of the 80% bootstrap interval of the mean.
    pub hi: f64,
    /// Episodes evaluated.
    pub episodes: usize,
}

impl EvalSummary {
    /// The summary of no evaluation at all (a run whose environment failed before its first one).
    pub fn none() -> Self {
        Self {
            mean: f64::NAN,
            std: f64::NAN,
            lo: f64::NAN,
            hi: f64::NAN,
            episodes: 0,
        }
    }
}

/// Episodes of [`expert_reference`].
pub const REFERENCE_EPISODES: usize = 20;
/// Seed of [`expert_reference`].
pub const REFERENCE_SEED: u64 = 0;

/// The expert's reference return in `env`: [`evaluate`] of the expert over
/// [`REFERENCE_EPISODES`] episodes seeded with [`REFERENCE_SEED`]. The annotation server
/// publishes its mean with each expert, so that a learner that bought no demonstrations still
/// knows what the expert achieves.
pub fn expert_reference(env: &mut dyn Env, expert: &dyn Expert) -> Result<EvalStats, EvalError> {
    evaluate(
        env,
        &ExpertPolicy(expert),
        REFERENCE_EPISODES,
        REFERENCE_SEED,
    )
}

/// Returns of `policy` over `episodes` episodes: episode `i` resets with
/// [`eval_episode_seed`]`(seed, i)` and the policy randomises with a generator derived from the same
/// seed, so one seed gives one result.
pub fn evaluate(
    env: &mut dyn Env,
    policy: &dyn Policy,
    episodes: usize,
    seed: u64,
) -> Result<EvalStats, EvalError> {
    if episodes == 0 {
        return Err(EvalError::Empty("zero evaluation episodes"));
    }
    let episodes = (0..episodes)
        .map(|i| eval_episode(env, policy, seed, i))
        .collect::<Result<Vec<_>, _>>()?;
    summarise_episodes(&episodes, seed)
}

/// [`evaluate`] with the episodes spread over several environments of one kind, one thread each
/// (environments that run in their own processes then step in parallel). Every episode is seeded on
/// its own, so the result is the same as [`evaluate`]'s whatever the number of environments and the
/// order in which the threads take the episodes.
pub fn evaluate_parallel(
    envs: &mut [Box<dyn Env>],
    policy: &dyn Policy,
    episodes: usize,
    seed: u64,
) -> Result<EvalStats, EvalError> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    if episodes == 0 {
        return Err(EvalError::Empty("zero evaluation episodes"));
    }
    match envs {
        [] => return Err(EvalError::Empty("no environment to evaluate in")),
        [env] => return evaluate(env.as_mut(), policy, episodes, seed),
        _ => {}
    }
    type Episode = Result<(f64, usize), EvalError>;
    let next = AtomicUsize::new(0);
    let mut results: Vec<Option<Episode>> = vec![None; episodes];
    let per_thread: Vec<Vec<(usize, Episode)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = envs
            .iter_mut()
            .take(episodes)
            .map(|env| {
                let next = &next;
                scope.spawn(move || {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= episodes {
                            break done;
                        }
                        let r = eval_episode(env.as_mut(), policy, seed, i);
                        let failed = r.is_err();
                        done.push((i, r));
                        if failed {
                            // Stop handing out episodes: the evaluation has failed anyway.
                            next.store(episodes, Ordering::Relaxed);
                            break done;
                        }
                    }
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("an evaluation thread panicked"))
            .collect()
    });
    for (i, r) in per_thread.into_iter().flatten() {
        results[i] = Some(r);
    }
    // The first failure in episode order is the one reported.
    let mut episodes_out = Vec::with_capacity(episodes);
    for r in results {
        match r {
            Some(r) => episodes_out.push(r?),
            None => break,
        }
    }
    summarise_episodes(&episodes_out, seed)
}

/// Episode `i` of an evaluation with `seed`: its return and length.
fn eval_episode(
    env: &mut dyn Env,
    policy: &dyn Policy,
    seed: u64,
    i: usize,
) -> Result<(f64, usize), EvalError> {
    let s = eval_episode_seed(seed, i as u64);
    let mut rng = ChaCha8Rng::seed_from_u64(eval_policy_seed(s));
    let t = rollout(env, policy, s, &mut rng)?;
    Ok((t.total_return(), t.len()))
}

fn summarise_episodes(episodes: &[(f64, usize)], seed: u64) -> Result<EvalStats, EvalError> {
    let returns: Vec<f64> = episodes.iter().map(|e| e.0).collect();
    let lengths = episodes.iter().map(|e| e.1).collect();
    let (mean, std) = mean_std(&returns);
    let ci80 = bootstrap_interval(&returns, EVAL_LEVEL, EVAL_RESAMPLES, seed)?;
    Ok(EvalStats {
        mean,
        std,
        ci80,
        returns,
        lengths,
    })
}

/// Mean and population standard deviation (0, 0 for no values).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Percentile-bootstrap interval of the mean at confidence `level` (0.8 for the papers' 80% bands):
/// `resamples` resamples with replacement, drawn from a generator seeded with `seed`; the bounds are
/// the `(1 - level) / 2` and `(1 + level) / 2` quantiles of the resampled means (linear interpolation).
pub fn bootstrap_interval(
    values: &[f64],
    level: f64,
    resamples: usize,
    seed: u64,
) -> Result<(f64, f64), EvalError> {
    if values.is_empty() {
        return Err(EvalError::Empty("no values to bootstrap"));
    }
    if !(level > 0.0 && level < 1.0) {
        return Err(EvalError::Invalid(format!(
            "level {level} is not in (0, 1)"
        )));
    }
    if resamples == 0 {
        return Err(EvalError::Invalid("zero resamples".into()));
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(EvalError::NotFinite { index, value });
    }
    let n = values.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    Ok((
        quantile(&means, (1.0 - level) / 2.0),
        quantile(&means, (1.0 + level) / 2.0),
    ))
}

/// The quantile `q` of `sorted` (ascending, not empty), interpolated linearly between the two
/// nearest values.
pub(crate) fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Fraction of the labelled states on which the policy's action differs from the label (the plain
/// 0-1 loss used for evaluation). Policies that randomise use a fixed-seed generator. 0 for no data.
pub fn zero_one_loss(policy: &dyn Policy, data: &Dataset) -> f64 {
    if data.is_empty() {
        return 0.0;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let wrong = data
        .items
        .iter()
        .filter(|it| policy.act(&it.state, &mut rng) != it.action)
        .count();
    wrong as f64 / data.len() as f64
}

/// Mean over the labelled states of the squared distance between the policy's (deterministic)
/// action and the label, for continuous actions.
pub fn squared_error(policy: &dyn Policy, data: &Dataset) -> Result<f64, EvalError> {
    if data.is_empty() {
        return Err(EvalError::Empty("no labelled states"));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut total = 0.0;
    for (i, it) in data.items.iter().enumerate() {
        match (policy.act(&it.state, &mut rng), &it.action) {
            (Action::Continuous(a), Action::Continuous(y)) if a.len() == y.len() => {
                total += a
                    .iter()
                    .zip(y)
                    .map(|(a, y)| (*a as f64 - *y as f64).powi(2))
                    .sum::<f64>();
            }
            (a, y) => {
                return Err(EvalError::Mismatch(format!(
                    "item {i}: squared error needs continuous actions of one length, got {a:?} for label {y:?}"
                )));
            }
        }
    }
    Ok(total / data.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bootstrap_contains_the_mean_and_narrows() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let draw = |rng: &mut ChaCha8Rng, n: usize| -> Vec<f64> {
            (0..n).map(|_| rng.random_range(0.0..10.0)).collect()
        };
        let small = draw(&mut rng, 10);
        let large = draw(&mut rng, 1000);
        let (ms, _) = mean_std(&small);
        let (ml, _) = mean_std(&large);
        let (a, b) = bootstrap_interval(&small, 0.8, 2000, 3).unwrap();
        let (c, d) = bootstrap_interval(&large, 0.8, 2000, 3).unwrap();
        assert!(a < ms && ms < b, "{a} {ms} {b}");
        assert!(c < ml && ml < d, "{c} {ml} {d}");
        assert!(d - c < (b - a) / 3.0, "{} vs {}", d - c, b - a);
        // A wider level gives a wider interval; the same seed gives the same interval.
        let (e, f) = bootstrap_interval(&small, 0.95, 2000, 3).unwrap();
        assert!(e <= a && f >= b);
        assert_eq!(bootstrap_interval(&small, 0.8, 2000, 3).unwrap(), (a, b));
        assert_eq!(bootstrap_interval(&[4.0], 0.8, 10, 0).unwrap(), (4.0, 4.0));
    }

    #[test]
    fn bootstrap_rejects_bad_input() {
        assert!(matches!(
            bootstrap_interval(&[], 0.8, 10, 0),
            Err(EvalError::Empty(_))
        ));
        assert!(bootstrap_interval(&[1.0], 1.0, 10, 0).is_err());
        assert!(bootstrap_interval(&[1.0], 0.8, 0, 0).is_err());
        assert!(matches!(
            bootstrap_interval(&[1.0, f64::NAN], 0.8, 10, 0),
            Err(EvalError::NotFinite { index: 1, .. })
        ));
    }

    #[test]
    fn mean_std_is_the_population_one() {
        assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 1.0));
    }
}
