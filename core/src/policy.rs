//! Policies and the fitting oracle's trait.

use rand::RngCore;

use crate::dataset::Dataset;
use crate::space::Action;

/// A learner policy: maps a state to an action. `rng` is for classes that must randomise (a tabular
/// policy on an unseen state, a stochastic policy when sampling); deterministic classes ignore it.
pub trait Policy: Send + Sync {
    /// The policy's action on one state.
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action;
}

/// A trainable policy: the fitting oracle of one policy class and the policy it currently holds.
pub trait Model: Policy {
    /// Fits from scratch on `data` (re-initialised from the model's seed), minimising the class's loss.
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError>;
    /// Warm-started update that continues from the current parameters with a bounded amount of work,
    /// so that refitting after each new annotation does not cost O(dataset) from scratch.
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError>;
    /// A copy of the model (for ensembles and checkpoints).
    fn boxed_clone(&self) -> Box<dyn Model>;
    /// The model's parameters as a `safetensors` file (bytes; the caller writes them).
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError>;
}

/// What a fit did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FitReport {
    /// Gradient steps (or table updates) performed.
    pub steps: usize,
    /// Training loss after the fit.
    pub loss: f64,
}

/// Why a fit failed.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// The dataset's states or actions do not match the model's spaces.
    #[error("dataset does not match the model: {0}")]
    Mismatch(String),
    /// The training library failed.
    #[error("training failed: {0}")]
    Backend(String),
}
