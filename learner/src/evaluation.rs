//! Evaluation of a policy on fixed seeded episodes, with the environment's reward only.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use stagger_core::{Env, Policy};

use crate::seeds::derive_seed;

/// Mean, spread and 80% bootstrap interval of the returns of some episodes.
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

/// Return of `policy` over `episodes` episodes; episode `i` uses the environment seed derived from
/// `(seed, i)`, and the policy's own randomness is seeded from `seed` too, so the result is a pure
/// function of its inputs.
pub fn evaluate_policy(
    env: &mut dyn Env,
    policy: &dyn Policy,
    episodes: usize,
    seed: u64,
) -> EvalSummary {
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 0xE7A1, 0));
    let returns: Vec<f64> = (0..episodes)
        .map(|i| {
            let mut obs = env.reset(derive_seed(seed, 0xE7A1, 1 + i as u64));
            let mut ret = 0.0;
            loop {
                let a = policy.act(&obs, &mut rng);
                let step = env.step(&a);
                ret += step.reward;
                if step.done() {
                    break ret;
                }
                obs = step.obs;
            }
        })
        .collect();
    summarise(&returns, seed)
}

/// Mean, standard deviation and seeded 80% bootstrap interval (2000 resamples) of `values`.
pub fn summarise(values: &[f64], seed: u64) -> EvalSummary {
    let n = values.len();
    if n == 0 {
        return EvalSummary {
            mean: f64::NAN,
            std: f64::NAN,
            lo: f64::NAN,
            hi: f64::NAN,
            episodes: 0,
        };
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 0xB007, n as u64));
    let mut means: Vec<f64> = (0..2000)
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    EvalSummary {
        mean,
        std,
        lo: means[200],
        hi: means[1799],
        episodes: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bootstrap_interval_brackets_the_mean() {
        let v = [1.0, 2.0, 3.0, 10.0, 4.0];
        let s = summarise(&v, 3);
        assert!((s.mean - 4.0).abs() < 1e-12);
        assert!(s.lo < s.mean && s.mean < s.hi, "{s:?}");
        assert_eq!(s, summarise(&v, 3));
        let c = summarise(&[5.0; 4], 3);
        assert_eq!((c.lo, c.hi, c.std), (5.0, 5.0, 0.0));
    }
}
