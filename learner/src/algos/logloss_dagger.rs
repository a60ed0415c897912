//! LogLossDAgger: DAgger (every visited state of each rollout labelled, seed 003's Algorithm 1)
//! whose updates minimise the log loss (cross-entropy, or Gaussian negative log-likelihood). The data
//! is bought exactly as for [`dagger`](super::dagger); the run's setup builds the model with the log
//! loss whatever `--loss` says.

use crate::config::DaggerConfig;
use crate::error::LearnerError;
use crate::run_loop::Session;

/// Runs DAgger on a model that the caller built with the log loss.
pub fn run(s: &mut Session<'_>, cfg: &DaggerConfig) -> Result<(), LearnerError> {
    super::dagger::run(s, cfg)
}
