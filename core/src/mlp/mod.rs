//! The MLP policy class (tanh hidden layers, Adam), trained on the CPU by hand-written passes.
//!
//! The linear class is this model without hidden layers (see [`crate::linear`]). Discrete actions use a
//! categorical head; continuous actions a Gaussian head with a state-independent log-std, trained by
//! Gaussian negative log-likelihood (log loss) or the squared error on the mean. Discrete observations
//! are one-hot encoded; box observations are standardised with statistics taken at the first
//! (from-scratch) fit and kept through warm refits, so a warm refit never moves the input scale.
//!
//! Training runs its own forward and backward passes over a flat parameter vector (see `train`);
//! `act` runs the inference network built from a copy of the parameters taken after every fit. That
//! copy is the same network type, in the same layout, as the loaded experts ([`crate::sb2`]), so a policy saved with
//! `to_safetensors` and loaded as an expert gives the same outputs bit for bit.
//!
//! - `config`: [`MlpConfig`] and [`Normalization`].
//! - `encoding`: states to network inputs (one-hot, standardisation statistics).
//! - `head`: network outputs to actions and per-item losses.
//! - `network`: the plain-Rust inference network shared with the experts.
//! - `kernel`: its dense-layer kernel (AVX-512, AVX2 or portable, chosen at run time).
//! - `train`: parameters, initialisation, forward and backward passes, AdamW, fits and refits.
//! - `model`: [`MlpModel`] and its `Policy` and `Model` implementations.
//! - `export`: saving in the experts' safetensors format.

mod config;
mod encoding;
mod export;
mod head;
mod kernel;
mod model;
pub(crate) mod network;
mod train;

#[cfg(test)]
mod tests;

pub use config::{MlpConfig, Normalization};
pub(crate) use export::safetensors_bytes;
pub(crate) use head::sample_output;
pub use model::MlpModel;
