//! Policies the algorithms compose from models of one class: ensembles (Bootstrap-DAgger,
//! MFTPL-P), mixtures (SMILe's output, the uniform mixture of Stagger's iterates) and Forward
//! Training's one-policy-per-step. Each is a [`Model`](stagger_core::Model), so the run loop, the
//! evaluation and the run directory treat them like any other policy.
//!
//! - `ensemble`: [`Ensemble`], K members fitted in parallel on their own resamples.
//! - `mixture`: [`Mixture`], a weighted mixture drawn per step or per episode.
//! - `per_step`: [`PerStep`], one policy per time step.
//! - `bundle`: several models' safetensors files as one, each under its own prefix.
//! - `erring`: [`Erring`], a policy that errs with a set probability (the lecture's learner).
//! - `sampling`: [`Sampling`], a policy acting by draws from its distribution.

mod bundle;
mod ensemble;
pub(crate) mod erring;
mod mixture;
mod per_step;
mod sampling;

pub use bundle::{bundle_models, bundle_safetensors};
pub use ensemble::{Combine, Ensemble, Resample};
pub use erring::{Erring, err};
pub use mixture::{Draw, Mixture};
pub use per_step::PerStep;
pub use sampling::Sampling;
