//! The MLP class's hyper-parameters and input standardisation mode, as read from run configurations.

use serde::{Deserialize, Serialize};

use crate::policy::{FitError, LossKind};

/// How box observations are standardised before the first layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalization {
    /// Mean and variance of the data at the first (from-scratch) fit (the default).
    #[default]
    Data,
    /// Centre and half-width of the space's bounds where they are finite, the data elsewhere.
    Bounds,
    /// Raw observations.
    Off,
}

/// Hyper-parameters of the MLP class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MlpConfig {
    /// Hidden layer widths (default `[64, 64]`); empty gives the linear class.
    pub hidden: Vec<usize>,
    /// Adam learning rate (default 1e-3; the papers use 2.5e-4 with batch 100).
    pub lr: f64,
    /// Minibatch size (default 64).
    pub batch_size: usize,
    /// Passes over the data in a from-scratch fit (default 50).
    pub fit_epochs: usize,
    /// Lower bound on the gradient steps of a from-scratch fit, for small datasets (default 500).
    pub min_fit_steps: usize,
    /// Gradient steps of a warm refit, independent of the dataset size (default 20).
    pub refit_steps: usize,
    /// Training loss (default log loss).
    pub loss: LossKind,
    /// Initial state-independent log-std of the Gaussian head (default -1).
    pub init_log_std: f32,
    /// Input standardisation (default: from the data).
    pub normalization: Normalization,
    /// Decoupled weight decay of AdamW (default 0: plain Adam).
    pub weight_decay: f64,
}

impl Default for MlpConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            lr: 1e-3,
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

impl MlpConfig {
    /// The papers' realizable learner: 2x64 tanh, Adam lr 2.5e-4, batch 100 (other values default).
    pub fn papers() -> Self {
        Self {
            hidden: vec![64, 64],
            lr: 2.5e-4,
            batch_size: 100,
            ..Self::default()
        }
    }

    /// The papers' non-realizable learner: one tanh hidden layer of `width` units (4 for Hopper, 8 Ant,
    /// 12 HalfCheetah, 24 Walker), otherwise as [`MlpConfig::papers`].
    pub fn papers_narrow(width: usize) -> Self {
        Self {
            hidden: vec![width],
            ..Self::papers()
        }
    }

    /// Checks the values a fit relies on.
    pub fn validate(&self) -> Result<(), FitError> {
        let bad = |m: &str| Err(FitError::Config(m.to_string()));
        if self.hidden.contains(&0) {
            return bad("hidden layer widths must be positive");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("the learning rate must be a positive number");
        }
        if self.batch_size == 0 {
            return bad("the batch size must be positive");
        }
        if !self.init_log_std.is_finite() {
            return bad("the initial log-std must be finite");
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("the weight decay must be a non-negative number");
        }
        Ok(())
    }
}
