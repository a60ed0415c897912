//! LogLossBC (Foster, Block, Misra 2024): behaviour cloning with the log loss on a stochastic policy
//! class. The data is bought exactly as for [`bc`](super::bc); what differs is the model, which the
//! run's setup builds with the log loss (cross-entropy, or Gaussian negative log-likelihood).

use crate::error::LearnerError;
use crate::run_loop::Session;

/// Runs behaviour cloning on a model that the caller built with the log loss.
pub fn run(
    s: &mut Session<'_>,
    episodes_per_request: u32,
    label_every: Option<u32>,
) -> Result<(), LearnerError> {
    super::bc::run(s, episodes_per_request, label_every)
}
