//! Policies and the fitting oracle's trait.

use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::space::Action;

/// A learner policy: maps a state to an action. `rng` is for classes that must randomise (a tabular
/// policy on an unseen state, a stochastic policy when sampling); deterministic classes ignore it.
pub trait Policy: Send + Sync {
    /// The policy's action on one state.
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action;
    /// A sample from the policy's action distribution (stochastic classes override it; the default is
    /// the deterministic [`Policy::act`]).
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.act(obs, rng)
    }
    /// The action at time step `t` (0-based) of an episode. Stationary policies (the default) ignore
    /// `t`; a non-stationary one (Forward Training's `pi_1..pi_H`) acts with its policy of step `t`.
    fn act_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        let _ = t;
        self.act(obs, rng)
    }
    /// A draw at time step `t` of an episode: stationary policies (the default) draw
    /// [`Policy::sample`]; a non-stationary one draws from its policy of step `t`.
    fn sample_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        let _ = t;
        self.sample(obs, rng)
    }
    /// The policy that acts for a whole episode, drawn when the episode starts. A mixture over
    /// episodes (the uniform mixture of Stagger's iterates) draws its component here; every other
    /// policy acts itself (`None`, the default, draws nothing from `rng`).
    fn episode_policy(&self, rng: &mut dyn RngCore) -> Option<&dyn Policy> {
        let _ = rng;
        None
    }
}

impl<P: Policy + ?Sized> Policy for Box<P> {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).act(obs, rng)
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).sample(obs, rng)
    }
    fn act_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).act_at(t, obs, rng)
    }
    fn sample_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).sample_at(t, obs, rng)
    }
    fn episode_policy(&self, rng: &mut dyn RngCore) -> Option<&dyn Policy> {
        (**self).episode_policy(rng)
    }
}

impl<P: Policy + ?Sized> Policy for &P {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).act(obs, rng)
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).sample(obs, rng)
    }
    fn act_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).act_at(t, obs, rng)
    }
    fn sample_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).sample_at(t, obs, rng)
    }
    fn episode_policy(&self, rng: &mut dyn RngCore) -> Option<&dyn Policy> {
        (**self).episode_policy(rng)
    }
}

impl<P: Policy + ?Sized> Policy for std::sync::Arc<P> {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).act(obs, rng)
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).sample(obs, rng)
    }
    fn act_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).act_at(t, obs, rng)
    }
    fn sample_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        (**self).sample_at(t, obs, rng)
    }
    fn episode_policy(&self, rng: &mut dyn RngCore) -> Option<&dyn Policy> {
        (**self).episode_policy(rng)
    }
}

/// The training loss a model minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Log loss: cross-entropy for discrete actions, Gaussian negative log-likelihood (with a
    /// state-independent log-std) for continuous ones.
    #[default]
    Log,
    /// The plain loss: squared error on the mean for continuous actions, squared error between the
    /// softmax probabilities and the one-hot label (Brier score) for discrete ones.
    Squared,
}

impl LossKind {
    /// The valid names, as [`LossKind::parse`] accepts them.
    pub const NAMES: [&'static str; 2] = ["log", "squared"];

    /// Parses `log` or `squared` (an unknown name lists the valid ones).
    pub fn parse(name: &str) -> Result<Self, FitError> {
        match name {
            "log" => Ok(LossKind::Log),
            "squared" => Ok(LossKind::Squared),
            other => Err(FitError::Config(format!(
                "unknown loss {other:?}; valid losses: {}",
                Self::NAMES.join(", ")
            ))),
        }
    }

    /// The name [`LossKind::parse`] accepts.
    pub fn as_str(self) -> &'static str {
        match self {
            LossKind::Log => "log",
            LossKind::Squared => "squared",
        }
    }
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
    /// The policy class or its hyper-parameters cannot be used (unknown name, wrong space, bad value).
    #[error("invalid policy configuration: {0}")]
    Config(String),
}
