//! The MLP model: its spaces, parameters and snapshot, and the [`Policy`] and [`Model`] interfaces.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::config::MlpConfig;
use super::encoding::{Encoding, identity_norm};
use super::head::{Head, softmax};
use super::network::{Network, ObsNorm};
use super::train::{Adam, Params};
use crate::dataset::{Dataset, LabeledState};
use crate::policy::{FitError, FitReport, Model, Policy};
use crate::seed::model_batch_seed;
use crate::space::{Action, Space};

/// The plain-Rust copy of the parameters that `act` uses, taken after every fit.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Snapshot {
    /// The layers, without input normalisation (the encoding does it).
    pub(super) net: Network,
    /// The Gaussian head's log-std (empty for a categorical head).
    pub(super) log_std: Vec<f32>,
}

/// An MLP policy and its fitting oracle.
#[derive(Debug)]
pub struct MlpModel {
    pub(super) config: MlpConfig,
    pub(super) obs_space: Space,
    pub(super) encoding: Encoding,
    pub(super) head: Head,
    pub(super) seed: u64,
    /// Box input standardisation, set by a from-scratch fit and kept by warm refits.
    pub(super) norm: ObsNorm,
    pub(super) params: Params,
    pub(super) opt: Adam,
    /// Minibatch sampler; reseeded by `fit`, continued by `refit`.
    pub(super) rng: ChaCha8Rng,
    pub(super) snapshot: Snapshot,
    /// Items of the aggregate already validated (and, after a fit, trained on).
    pub(super) seen: usize,
    pub(super) fitted: bool,
}

impl MlpModel {
    /// A freshly initialised model for these spaces; `seed` fixes the initial weights and minibatches.
    pub fn new(
        config: MlpConfig,
        obs_space: &Space,
        action_space: &Space,
        seed: u64,
    ) -> Result<Self, FitError> {
        config.validate()?;
        let encoding = match obs_space {
            Space::Discrete { n } if *n > 0 => Encoding::OneHot(*n),
            Space::Discrete { .. } => {
                return Err(FitError::Config("the observation space is empty".into()));
            }
            Space::Box { low, .. } if !low.is_empty() => Encoding::Dense(low.len()),
            Space::Box { .. } => {
                return Err(FitError::Config(
                    "the observation space has no dimension".into(),
                ));
            }
        };
        let head = Head::of_space(action_space).ok_or_else(|| {
            FitError::Config(match action_space {
                Space::Discrete { .. } => "the action space is empty".into(),
                Space::Box { .. } => "the action space has no dimension".into(),
            })
        })?;
        let norm = identity_norm(encoding.width());
        let params = Params::init(&config, &encoding, &head, seed)?;
        let opt = Adam::new(params.values.len(), &config);
        let snapshot = params.snapshot();
        Ok(Self {
            config,
            obs_space: obs_space.clone(),
            encoding,
            head,
            seed,
            norm,
            params,
            opt,
            rng: ChaCha8Rng::seed_from_u64(model_batch_seed(seed)),
            snapshot,
            seen: 0,
            fitted: false,
        })
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &MlpConfig {
        &self.config
    }

    /// Changes the number of gradient steps of later warm refits (for schedules in learners).
    pub fn set_refit_steps(&mut self, steps: usize) {
        self.config.refit_steps = steps;
    }

    /// Number of trainable scalars.
    pub fn num_parameters(&self) -> usize {
        let layers: usize = self
            .snapshot
            .net
            .layers()
            .iter()
            .map(|l| l.weight().len() + l.bias().len())
            .sum();
        layers + self.snapshot.log_std.len()
    }

    /// Raw network output on one state: logits (categorical) or the mean (Gaussian).
    pub fn output(&self, obs: &[f32]) -> Vec<f32> {
        self.snapshot.net.forward(&self.encode(obs))
    }

    /// Action probabilities on one state (categorical head only; `None` for a Gaussian head).
    pub fn probabilities(&self, obs: &[f32]) -> Option<Vec<f32>> {
        match self.head {
            Head::Categorical(_) => Some(softmax(&self.output(obs))),
            Head::Gaussian { .. } => None,
        }
    }

    /// The state-independent log-std of a Gaussian head (empty for a categorical head).
    pub fn log_std(&self) -> &[f32] {
        &self.snapshot.log_std
    }

    /// Mean training loss over the whole dataset under the current parameters.
    pub fn dataset_loss(&self, data: &Dataset) -> f64 {
        if data.is_empty() {
            return 0.0;
        }
        let loss = |it: &LabeledState| {
            let out = self.output(&it.state);
            let kind = self.config.loss;
            self.head
                .loss(kind, &out, &self.snapshot.log_std, &it.action)
        };
        data.items.iter().map(loss).sum::<f64>() / data.len() as f64
    }

    /// Network input of one state.
    pub(super) fn encode(&self, obs: &[f32]) -> Vec<f32> {
        self.encoding.encode(&self.norm, obs)
    }

    /// Checks that an item fits the model's spaces.
    pub(super) fn check_item(&self, index: usize, item: &LabeledState) -> Result<(), FitError> {
        self.obs_space.check(&item.state).map_err(|e| {
            FitError::Mismatch(format!("item {index}: state {:?}: {e}", item.state))
        })?;
        if self.head.fits(&item.action) {
            return Ok(());
        }
        Err(FitError::Mismatch(format!(
            "item {index}: action {:?} does not fit a {} head of width {}",
            item.action,
            self.head.name(),
            self.head.width()
        )))
    }

    /// Checks the items of `data` from index `from` on.
    pub(super) fn check_items(&self, data: &Dataset, from: usize) -> Result<(), FitError> {
        for (i, item) in data.items.iter().enumerate().skip(from) {
            self.check_item(i, item)?;
        }
        Ok(())
    }

    /// A deep copy, Adam moments included.
    fn deep_clone(&self) -> Result<Self, FitError> {
        let params = self.params.clone();
        let opt = self.opt.clone();
        Ok(Self {
            config: self.config.clone(),
            obs_space: self.obs_space.clone(),
            encoding: self.encoding.clone(),
            head: self.head.clone(),
            seed: self.seed,
            norm: self.norm.clone(),
            params,
            opt,
            rng: self.rng.clone(),
            snapshot: self.snapshot.clone(),
            seen: self.seen,
            fitted: self.fitted,
        })
    }
}

impl Policy for MlpModel {
    fn act(&self, obs: &[f32], _rng: &mut dyn RngCore) -> Action {
        self.head.action(&self.output(obs))
    }

    /// A softmax sample (categorical) or `clip(mean + exp(log_std) * N(0, 1))` (Gaussian).
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.head
            .sample(&self.output(obs), &self.snapshot.log_std, rng)
    }
}

impl Model for MlpModel {
    /// Re-initialises from the seed, takes the normaliser from `data`, and trains for
    /// `max(min_fit_steps, fit_epochs * ceil(n / batch))` steps over shuffled epochs. The reported loss
    /// is the mean training loss over the whole dataset after the fit.
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.train_from_scratch(data)
    }

    /// `refit_steps` Adam steps on minibatches drawn uniformly (with replacement) from the whole
    /// aggregate, continuing from the current parameters, optimiser state and normaliser: the cost does
    /// not depend on the dataset size. Only the items added since the last fit are validated. A model
    /// that was never fitted is fitted from scratch instead. The reported loss is the mean minibatch loss
    /// over the refit's steps.
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.train_warm(data)
    }

    /// A deep copy of the parameters, Adam moments, normaliser and minibatch generator.
    fn boxed_clone(&self) -> Box<dyn Model> {
        Box::new(self.deep_clone().expect("copying vectors"))
    }

    /// The parameters in the experts' `sb2-mlp-actor/v1` layout (`layers.{i}.weight` `[out, in]`,
    /// `layers.{i}.bias`, `logstd`, `obs_norm.mean`/`obs_norm.var`), so an expert loader can read a
    /// learned policy. One-hot inputs are marked with the extra metadata key `input_encoding`.
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        self.export()
    }
}
