//! Evaluation of a policy on fixed seeded episodes, with the environment's reward only (core's
//! `evaluate`), summarised as mean, spread and the 80% bootstrap interval the papers report.

use serde::{Deserialize, Serialize};
use stagger_core::{Env, EvalError, Policy, evaluate_parallel};

use crate::error::LearnerError;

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

/// Return of `policy` over `episodes` seeded episodes (a pure function of its inputs), spread over
/// the environments given (one thread each; the result does not depend on how many).
pub fn evaluate_policy(
    envs: &mut [Box<dyn Env>],
    policy: &dyn Policy,
    episodes: usize,
    seed: u64,
) -> Result<EvalSummary, LearnerError> {
    let stats = evaluate_parallel(envs, policy, episodes, seed).map_err(|e| match e {
        EvalError::Env(fault) => LearnerError::Environment(fault),
        e => LearnerError::Setup(format!("evaluation failed: {e}")),
    })?;
    Ok(EvalSummary {
        mean: stats.mean,
        std: stats.std,
        lo: stats.ci80.0,
        hi: stats.ci80.1,
        episodes: stats.returns.len(),
    })
}

/// Mean, standard deviation and seeded 80% bootstrap interval (2000 resamples) of `values`
/// (for example the final returns of several seeds).
pub fn summarise(values: &[f64], seed: u64) -> EvalSummary {
    let (mean, std) = stagger_core::evaluate::mean_std(values);
    let (lo, hi) =
        stagger_core::bootstrap_interval(values, 0.8, 2000, seed).unwrap_or((mean, mean));
    EvalSummary {
        mean,
        std,
        lo,
        hi,
        episodes: values.len(),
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
