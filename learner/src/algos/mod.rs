//! One module per algorithm, each a function over the shared [`Session`](crate::run_loop::Session).
//!
//! - `labelled_rollout`: the expert-or-learner rollout the DAgger family shares.
//! - `bc`, `bc_sampled`, `logloss_bc`: behaviour cloning.
//! - `dagger`, `logloss_dagger`: DAgger (seed 003, Algorithm 1, optional mixing schedules).
//! - `stagger`, `warm_stagger`: Stagger and Warm-Stagger.
//! - `ensemble_dagger`: Bootstrap-DAgger and MFTPL-P.
//! - `forward`, `smile`: Forward Training and SMILe.

pub mod bc;
pub mod bc_sampled;
pub mod dagger;
pub mod ensemble_dagger;
pub mod forward;
pub mod labelled_rollout;
pub mod logloss_bc;
pub mod logloss_dagger;
pub mod smile;
pub mod stagger;
pub mod warm_stagger;

#[cfg(test)]
mod testkit;
