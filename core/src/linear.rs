//! The linear policy class: softmax regression for discrete actions, linear (Gaussian) regression for
//! continuous ones. It is an [`MlpModel`] without hidden layers, so both share one training path.

use serde::{Deserialize, Serialize};

use crate::mlp::{MlpConfig, MlpModel, Normalization};
use crate::policy::{FitError, LossKind};
use crate::space::Space;

/// Hyper-parameters of the linear class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LinearConfig {
    /// Adam learning rate (default 1e-2: a convex problem tolerates a larger step than an MLP).
    pub lr: f64,
    /// Minibatch size (default 64).
    pub batch_size: usize,
    /// Passes over the data in a from-scratch fit (default 50).
    pub fit_epochs: usize,
    /// Lower bound on the gradient steps of a from-scratch fit (default 500).
    pub min_fit_steps: usize,
    /// Gradient steps of a warm refit (default 20).
    pub refit_steps: usize,
    /// Training loss (default log loss: cross-entropy, or Gaussian NLL with a state-independent log-std).
    pub loss: LossKind,
    /// Initial log-std of the Gaussian head (default -1).
    pub init_log_std: f32,
    /// Input standardisation (default: from the data).
    pub normalization: Normalization,
    /// Decoupled weight decay (default 0).
    pub weight_decay: f64,
}

impl Default for LinearConfig {
    fn default() -> Self {
        Self {
            lr: 1e-2,
            batch_size: 64,
            fit_epochs: 50,
            min_fit_steps: 500,
            refit_steps: 20,
            loss: LossKind::Log,
            init_log_std: -1.0,
            normalization: Normalization::Data,
            weight_decay: 0.0,
        }
    }
}

impl LinearConfig {
    /// The equivalent MLP configuration (no hidden layers).
    pub fn to_mlp(&self) -> MlpConfig {
        MlpConfig {
            hidden: Vec::new(),
            lr: self.lr,
            batch_size: self.batch_size,
            fit_epochs: self.fit_epochs,
            min_fit_steps: self.min_fit_steps,
            refit_steps: self.refit_steps,
            loss: self.loss,
            init_log_std: self.init_log_std,
            normalization: self.normalization,
            weight_decay: self.weight_decay,
        }
    }
}

/// A linear model for these spaces (an [`MlpModel`] without hidden layers).
pub fn linear_model(
    config: &LinearConfig,
    obs_space: &Space,
    action_space: &Space,
    seed: u64,
) -> Result<MlpModel, FitError> {
    MlpModel::new(config.to_mlp(), obs_space, action_space, seed)
}
