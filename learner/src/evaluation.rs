//! Evaluation of a policy on fixed seeded episodes, with the environment's reward only (core's
//! `evaluate`), summarised as mean, spread and the 80% bootstrap interval the papers report
//! (core's [`EvalSummary`]).

use stagger_core::{Env, EvalError, EvalSummary, Policy, evaluate_parallel};

use crate::error::LearnerError;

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
    Ok(stats.summary())
}
