//! One module per algorithm, each a function over the shared [`Session`](crate::run_loop::Session).

pub mod bc;
pub mod bc_sampled;
pub mod dagger;
pub mod logloss_bc;
pub mod stagger;
pub mod warm_stagger;

#[cfg(test)]
mod testkit;
