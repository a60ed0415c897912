//! One evaluation point of a learning curve, as the learner records it.

use serde::{Deserialize, Serialize};

/// One evaluation of one run: where it stood (annotations and credits spent) and how well its policy did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Algorithm name as given on the command line (`stagger`, `bc`, ...).
    pub algo: String,
    /// The run's seed.
    pub seed: u64,
    /// Offline (demonstration) states annotated so far.
    pub offline: u64,
    /// Interactive states annotated so far.
    pub interactive: u64,
    /// Cumulative cost in credits, as charged by the server.
    pub cost: u64,
    /// Mean evaluation return over the fixed evaluation episodes.
    pub eval_mean: f64,
    /// Standard deviation of the evaluation returns.
    pub eval_std: f64,
    /// Lower end of the evaluation's interval (used as the band when there is a single seed).
    pub eval_lo: f64,
    /// Upper end of the evaluation's interval (used as the band when there is a single seed).
    pub eval_hi: f64,
}

impl CurvePoint {
    /// The four evaluation numbers with their names.
    pub fn evals(&self) -> [(&'static str, f64); 4] {
        [
            ("eval_mean", self.eval_mean),
            ("eval_std", self.eval_std),
            ("eval_lo", self.eval_lo),
            ("eval_hi", self.eval_hi),
        ]
    }
}
