//! The MLP policy class (tanh hidden layers, Adam), trained with candle on the CPU.
//!
//! The linear class is this model without hidden layers (see [`crate::linear`]). Discrete actions use a
//! categorical head; continuous actions a Gaussian head with a state-independent log-std, trained by
//! Gaussian negative log-likelihood (log loss) or the squared error on the mean. Discrete observations
//! are one-hot encoded; box observations are standardised with statistics taken at the first
//! (from-scratch) fit and kept through warm refits, so a warm refit never moves the input scale.
//!
//! Training runs in candle; `act` runs a plain-Rust copy of the parameters taken after every fit, since
//! a single state through candle costs several tensor allocations per layer.

use std::collections::HashMap;

use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::seq::SliceRandom;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, LabeledState};
use crate::policy::{FitError, FitReport, LossKind, Model, Policy};
use crate::space::{Action, Space};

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

/// How a state becomes the network input.
#[derive(Debug, Clone, PartialEq)]
enum Encoding {
    /// A discrete state index, one-hot over `n`.
    OneHot(usize),
    /// A box state of this dimension.
    Dense(usize),
}

impl Encoding {
    fn width(&self) -> usize {
        match self {
            Encoding::OneHot(n) | Encoding::Dense(n) => *n,
        }
    }
}

/// The output interpretation.
#[derive(Debug, Clone, PartialEq)]
enum Head {
    Categorical(usize),
    Gaussian { low: Vec<f32>, high: Vec<f32> },
}

impl Head {
    fn width(&self) -> usize {
        match self {
            Head::Categorical(n) => *n,
            Head::Gaussian { low, .. } => low.len(),
        }
    }
}

/// Observation standardisation in the experts' layout: `clamp((o - mean) / sqrt(var + eps), -clip, clip)`.
#[derive(Debug, Clone, PartialEq)]
struct Normalizer {
    mean: Vec<f32>,
    var: Vec<f32>,
}

const NORM_EPS: f32 = 1e-8;
const NORM_CLIP: f32 = 10.0;
/// Variance floor: a dimension that barely moved in the first data would otherwise blow up later inputs.
const VAR_FLOOR: f32 = 1e-4;

impl Normalizer {
    fn identity(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0 - NORM_EPS; dim],
        }
    }

    fn from_data(dim: usize, items: &[LabeledState], space: &Space, mode: Normalization) -> Self {
        let mut n = Self::identity(dim);
        if mode == Normalization::Off {
            return n;
        }
        let count = items.len() as f64;
        for j in 0..dim {
            let bounds = match space {
                Space::Box { low, high } if mode == Normalization::Bounds => {
                    Some((low[j], high[j]))
                }
                _ => None,
            };
            if let Some((lo, hi)) = bounds.filter(|(l, h)| l.is_finite() && h.is_finite() && h > l)
            {
                n.mean[j] = (lo + hi) / 2.0;
                let half = (hi - lo) / 2.0;
                n.var[j] = half * half;
                continue;
            }
            if items.is_empty() {
                continue;
            }
            let mean = items.iter().map(|it| it.state[j] as f64).sum::<f64>() / count;
            let var = items
                .iter()
                .map(|it| (it.state[j] as f64 - mean).powi(2))
                .sum::<f64>()
                / count;
            n.mean[j] = mean as f32;
            // A constant dimension passes through unscaled (centred) rather than being divided by ~0.
            n.var[j] = if var == 0.0 {
                1.0
            } else {
                (var as f32).max(VAR_FLOOR)
            };
        }
        n
    }
}

/// The plain-Rust copy of the parameters that `act` uses.
#[derive(Debug, Clone, PartialEq)]
struct Snapshot {
    /// Per layer: weights `[in, out]` row-major, bias `[out]`.
    layers: Vec<(Vec<f32>, Vec<f32>)>,
    log_std: Vec<f32>,
}

/// An MLP policy and its fitting oracle.
#[derive(Debug)]
pub struct MlpModel {
    config: MlpConfig,
    obs_space: Space,
    encoding: Encoding,
    head: Head,
    seed: u64,
    norm: Normalizer,
    /// Per layer `[in, out]` weights and `[out]` biases.
    weights: Vec<Var>,
    biases: Vec<Var>,
    log_std: Option<Var>,
    opt: AdamW,
    /// Minibatch sampler; reseeded by `fit`, continued by `refit`.
    rng: ChaCha8Rng,
    snapshot: Snapshot,
    /// Items of the aggregate already validated (and, after a fit, trained on).
    seen: usize,
    fitted: bool,
}

/// Stream separation for the seeded generators: one for the initial weights, one for the minibatches.
const INIT_STREAM: u64 = 0x1f2e_3d4c_5b6a_7988;
const BATCH_STREAM: u64 = 0x9e37_79b9_7f4a_7c15;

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
        let head = match action_space {
            Space::Discrete { n } if *n > 0 => Head::Categorical(*n),
            Space::Discrete { .. } => {
                return Err(FitError::Config("the action space is empty".into()));
            }
            Space::Box { low, high } if !low.is_empty() => Head::Gaussian {
                low: low.clone(),
                high: high.clone(),
            },
            Space::Box { .. } => {
                return Err(FitError::Config("the action space has no dimension".into()));
            }
        };
        let norm = Normalizer::identity(encoding.width());
        let (weights, biases, log_std) = init_params(&config, &encoding, &head, seed)?;
        let opt = new_optimizer(&config, &weights, &biases, &log_std)?;
        let mut model = Self {
            config,
            obs_space: obs_space.clone(),
            encoding,
            head,
            seed,
            norm,
            weights,
            biases,
            log_std,
            opt,
            rng: ChaCha8Rng::seed_from_u64(seed ^ BATCH_STREAM),
            snapshot: Snapshot {
                layers: Vec::new(),
                log_std: Vec::new(),
            },
            seen: 0,
            fitted: false,
        };
        model.take_snapshot()?;
        Ok(model)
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
            .layers
            .iter()
            .map(|(w, b)| w.len() + b.len())
            .sum();
        layers + self.snapshot.log_std.len()
    }

    /// Raw network output on one state: logits (categorical) or the mean (Gaussian).
    pub fn output(&self, obs: &[f32]) -> Vec<f32> {
        let mut x = self.encode(obs);
        let last = self.snapshot.layers.len() - 1;
        for (i, (w, b)) in self.snapshot.layers.iter().enumerate() {
            let out = b.len();
            let mut y = b.clone();
            for (xi, row) in x.iter().zip(w.chunks_exact(out)) {
                if *xi != 0.0 {
                    for (yo, wio) in y.iter_mut().zip(row) {
                        *yo += xi * wio;
                    }
                }
            }
            if i < last {
                y.iter_mut().for_each(|v| *v = v.tanh());
            }
            x = y;
        }
        x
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

    /// Network input of one state (one-hot or standardised); tolerant of malformed states since
    /// `act` cannot fail: missing values read as the mean, out-of-range indices as all zeros.
    fn encode(&self, obs: &[f32]) -> Vec<f32> {
        match self.encoding {
            Encoding::OneHot(n) => {
                let mut x = vec![0.0; n];
                if let Some(&v) = obs.first().filter(|&&v| v >= 0.0 && (v as usize) < n) {
                    x[v as usize] = 1.0;
                }
                x
            }
            Encoding::Dense(d) => (0..d)
                .map(|j| {
                    let o = obs.get(j).copied().unwrap_or(self.norm.mean[j]);
                    ((o - self.norm.mean[j]) / (self.norm.var[j] + NORM_EPS).sqrt())
                        .clamp(-NORM_CLIP, NORM_CLIP)
                })
                .collect(),
        }
    }

    /// Checks that an item fits the model's spaces.
    fn check_item(&self, index: usize, item: &LabeledState) -> Result<(), FitError> {
        self.obs_space.check(&item.state).map_err(|e| {
            FitError::Mismatch(format!("item {index}: state {:?}: {e}", item.state))
        })?;
        match (&self.head, &item.action) {
            (Head::Categorical(n), Action::Discrete(a)) if a < n => Ok(()),
            (Head::Gaussian { low, .. }, Action::Continuous(v))
                if v.len() == low.len() && v.iter().all(|x| x.is_finite()) =>
            {
                Ok(())
            }
            (head, action) => Err(FitError::Mismatch(format!(
                "item {index}: action {action:?} does not fit a {} head of width {}",
                match head {
                    Head::Categorical(_) => "categorical",
                    Head::Gaussian { .. } => "Gaussian",
                },
                head.width()
            ))),
        }
    }

    fn check_items(&self, data: &Dataset, from: usize) -> Result<(), FitError> {
        for (i, item) in data.items.iter().enumerate().skip(from) {
            self.check_item(i, item)?;
        }
        Ok(())
    }

    /// One Adam step on the items at `indices`; returns the minibatch loss before the step.
    fn step(&mut self, data: &Dataset, indices: &[usize]) -> Result<f64, FitError> {
        let b = indices.len();
        let width = self.encoding.width();
        let mut x = Vec::with_capacity(b * width);
        for &i in indices {
            // Checking the sampled items costs O(batch), and keeps a mismatched aggregate handed to
            // a warm refit an error rather than a panic in the loss.
            self.check_item(i, &data.items[i])?;
            x.extend(self.encode(&data.items[i].state));
        }
        let x = Tensor::from_vec(x, (b, width), &Device::Cpu)?;
        let out = self.forward(&x)?;
        let loss = self.loss_tensor(&out, data, indices)?;
        let value = loss.to_scalar::<f32>()? as f64;
        self.opt.backward_step(&loss)?;
        Ok(value)
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        let last = self.weights.len() - 1;
        for (i, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            h = h.matmul(w.as_tensor())?.broadcast_add(b.as_tensor())?;
            if i < last {
                h = h.tanh()?;
            }
        }
        Ok(h)
    }

    fn loss_tensor(
        &self,
        out: &Tensor,
        data: &Dataset,
        indices: &[usize],
    ) -> candle_core::Result<Tensor> {
        let b = indices.len();
        match (&self.head, self.config.loss) {
            (Head::Categorical(_), LossKind::Log) => {
                let t: Vec<u32> = indices
                    .iter()
                    .map(|&i| data.items[i].action.index() as u32)
                    .collect();
                let t = Tensor::from_vec(t, b, &Device::Cpu)?;
                candle_nn::loss::cross_entropy(out, &t)
            }
            (Head::Categorical(n), LossKind::Squared) => {
                let mut onehot = vec![0f32; b * n];
                for (r, &i) in indices.iter().enumerate() {
                    onehot[r * n + data.items[i].action.index()] = 1.0;
                }
                let onehot = Tensor::from_vec(onehot, (b, *n), &Device::Cpu)?;
                let p = candle_nn::ops::softmax(out, D::Minus1)?;
                (p - onehot)?.sqr()?.sum(1)?.mean_all()
            }
            (Head::Gaussian { low, .. }, kind) => {
                let d = low.len();
                let mut y = Vec::with_capacity(b * d);
                for &i in indices {
                    y.extend_from_slice(data.items[i].action.values());
                }
                let y = Tensor::from_vec(y, (b, d), &Device::Cpu)?;
                let diff = (y - out)?;
                match (kind, &self.log_std) {
                    (LossKind::Log, Some(ls)) => {
                        let ls = ls.as_tensor();
                        let z = diff.broadcast_div(&ls.exp()?)?;
                        let nll = ((z.sqr()? * 0.5)?.broadcast_add(ls)? + HALF_LN_2PI)?;
                        nll.sum(1)?.mean_all()
                    }
                    _ => diff.sqr()?.sum(1)?.mean_all(),
                }
            }
        }
    }

    /// The loss of one item under the current snapshot, in f64 (the same formulas as training).
    fn item_loss(&self, item: &LabeledState) -> f64 {
        let out = self.output(&item.state);
        match (&self.head, self.config.loss) {
            (Head::Categorical(_), kind) => {
                let p = softmax(&out);
                let a = item.action.index();
                match kind {
                    LossKind::Log => -log_softmax(&out)[a],
                    LossKind::Squared => p
                        .iter()
                        .enumerate()
                        .map(|(j, &pj)| (pj as f64 - if j == a { 1.0 } else { 0.0 }).powi(2))
                        .sum(),
                }
            }
            (Head::Gaussian { .. }, kind) => {
                let y = item.action.values();
                match kind {
                    LossKind::Log => out
                        .iter()
                        .zip(y)
                        .zip(&self.snapshot.log_std)
                        .map(|((&m, &y), &ls)| {
                            let z = (y as f64 - m as f64) / (ls as f64).exp();
                            0.5 * z * z + ls as f64 + HALF_LN_2PI
                        })
                        .sum(),
                    LossKind::Squared => out
                        .iter()
                        .zip(y)
                        .map(|(&m, &y)| (y as f64 - m as f64).powi(2))
                        .sum(),
                }
            }
        }
    }

    /// Mean training loss over the whole dataset under the current parameters.
    pub fn dataset_loss(&self, data: &Dataset) -> f64 {
        if data.is_empty() {
            return 0.0;
        }
        data.items.iter().map(|it| self.item_loss(it)).sum::<f64>() / data.len() as f64
    }

    fn take_snapshot(&mut self) -> Result<(), FitError> {
        let mut layers = Vec::with_capacity(self.weights.len());
        for (w, b) in self.weights.iter().zip(&self.biases) {
            let w = w.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            let b = b.as_tensor().to_vec1::<f32>()?;
            layers.push((w, b));
        }
        let log_std = match &self.log_std {
            Some(ls) => ls.as_tensor().to_vec1::<f32>()?,
            None => Vec::new(),
        };
        self.snapshot = Snapshot { layers, log_std };
        Ok(())
    }

    /// The deterministic action for a network output.
    fn action_of(&self, out: &[f32]) -> Action {
        match &self.head {
            Head::Categorical(_) => Action::Discrete(argmax(out)),
            Head::Gaussian { low, high } => Action::Continuous(
                out.iter()
                    .zip(low.iter().zip(high))
                    .map(|(&m, (&l, &h))| clip(m, l, h))
                    .collect(),
            ),
        }
    }
}

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

fn clip(v: f32, lo: f32, hi: f32) -> f32 {
    // NaN bounds never occur for a checked space; max/min ignore an infinite bound.
    v.max(lo).min(hi)
}

fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

fn log_softmax(v: &[f32]) -> Vec<f64> {
    let m = v.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)) as f64;
    let lse = m + v.iter().map(|&x| (x as f64 - m).exp()).sum::<f64>().ln();
    v.iter().map(|&x| x as f64 - lse).collect()
}

fn softmax(v: &[f32]) -> Vec<f32> {
    log_softmax(v).into_iter().map(|l| l.exp() as f32).collect()
}

/// Weights, biases and the Gaussian head's log-std.
type Params = (Vec<Var>, Vec<Var>, Option<Var>);

/// Glorot-uniform weights and zero biases from a seeded generator (candle's own initialisers draw
/// from an unseeded thread RNG, which would break same-seed reproducibility).
fn init_params(
    config: &MlpConfig,
    encoding: &Encoding,
    head: &Head,
    seed: u64,
) -> Result<Params, FitError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ INIT_STREAM);
    let mut sizes = vec![encoding.width()];
    sizes.extend(&config.hidden);
    sizes.push(head.width());
    let mut weights = Vec::new();
    let mut biases = Vec::new();
    for pair in sizes.windows(2) {
        let (fan_in, fan_out) = (pair[0], pair[1]);
        let bound = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
        let w: Vec<f32> = (0..fan_in * fan_out)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        weights.push(Var::from_vec(w, (fan_in, fan_out), &Device::Cpu)?);
        biases.push(Var::zeros(fan_out, DType::F32, &Device::Cpu)?);
    }
    let log_std = match head {
        Head::Gaussian { low, .. } => Some(Var::from_vec(
            vec![config.init_log_std; low.len()],
            low.len(),
            &Device::Cpu,
        )?),
        Head::Categorical(_) => None,
    };
    Ok((weights, biases, log_std))
}

fn new_optimizer(
    config: &MlpConfig,
    weights: &[Var],
    biases: &[Var],
    log_std: &Option<Var>,
) -> Result<AdamW, FitError> {
    let mut vars: Vec<Var> = weights.iter().chain(biases).cloned().collect();
    vars.extend(log_std.iter().cloned());
    Ok(AdamW::new(
        vars,
        ParamsAdamW {
            lr: config.lr,
            weight_decay: config.weight_decay,
            ..ParamsAdamW::default()
        },
    )?)
}

/// A deep copy of a variable (cloning a `Var` shares its storage).
fn deep_copy(v: &Var) -> Result<Var, FitError> {
    Ok(Var::from_tensor(&v.as_tensor().copy()?)?)
}

impl Policy for MlpModel {
    fn act(&self, obs: &[f32], _rng: &mut dyn RngCore) -> Action {
        self.action_of(&self.output(obs))
    }

    /// A softmax sample (categorical) or `clip(mean + exp(log_std) * N(0, 1))` (Gaussian).
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        let out = self.output(obs);
        match &self.head {
            Head::Categorical(_) => {
                let p = softmax(&out);
                let u: f32 = rng.random();
                let mut acc = 0.0;
                for (i, pi) in p.iter().enumerate() {
                    acc += pi;
                    if u < acc {
                        return Action::Discrete(i);
                    }
                }
                Action::Discrete(argmax(&out))
            }
            Head::Gaussian { low, high } => Action::Continuous(
                out.iter()
                    .zip(&self.snapshot.log_std)
                    .zip(low.iter().zip(high))
                    .map(|((&m, &ls), (&l, &h))| {
                        let z: f32 = rng.sample(StandardNormal);
                        clip(m + ls.exp() * z, l, h)
                    })
                    .collect(),
            ),
        }
    }
}

impl Model for MlpModel {
    /// Re-initialises from the seed, takes the normaliser from `data`, and trains for
    /// `max(min_fit_steps, fit_epochs * ceil(n / batch))` steps over shuffled epochs. The reported loss
    /// is the mean training loss over the whole dataset after the fit.
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        if data.is_empty() {
            return Err(FitError::Mismatch("cannot fit on an empty dataset".into()));
        }
        self.check_items(data, 0)?;
        let (weights, biases, log_std) =
            init_params(&self.config, &self.encoding, &self.head, self.seed)?;
        self.opt = new_optimizer(&self.config, &weights, &biases, &log_std)?;
        self.weights = weights;
        self.biases = biases;
        self.log_std = log_std;
        self.rng = ChaCha8Rng::seed_from_u64(self.seed ^ BATCH_STREAM);
        if let Encoding::Dense(d) = self.encoding {
            self.norm =
                Normalizer::from_data(d, &data.items, &self.obs_space, self.config.normalization);
        }
        let n = data.len();
        let batch = self.config.batch_size.min(n);
        let steps = self
            .config
            .min_fit_steps
            .max(self.config.fit_epochs * n.div_ceil(batch))
            .max(1);
        let mut order: Vec<usize> = (0..n).collect();
        let mut done = 0;
        'epochs: loop {
            order.shuffle(&mut self.rng);
            for chunk in order.clone().chunks(batch) {
                self.step(data, chunk)?;
                done += 1;
                if done == steps {
                    break 'epochs;
                }
            }
        }
        self.take_snapshot()?;
        self.seen = n;
        self.fitted = true;
        Ok(FitReport {
            steps,
            loss: self.dataset_loss(data),
        })
    }

    /// `refit_steps` Adam steps on minibatches drawn uniformly (with replacement) from the whole
    /// aggregate, continuing from the current parameters, optimiser state and normaliser: the cost does
    /// not depend on the dataset size. Only the items added since the last fit are validated. A model
    /// that was never fitted is fitted from scratch instead. The reported loss is the mean minibatch loss
    /// over the refit's steps.
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        if !self.fitted {
            return self.fit(data);
        }
        if data.is_empty() {
            return Err(FitError::Mismatch("cannot fit on an empty dataset".into()));
        }
        self.check_items(data, self.seen.min(data.len()))?;
        let n = data.len();
        let batch = self.config.batch_size;
        let mut total = 0.0;
        let mut indices = vec![0; batch];
        for _ in 0..self.config.refit_steps {
            for i in indices.iter_mut() {
                *i = self.rng.random_range(0..n);
            }
            total += self.step(data, &indices)?;
        }
        self.take_snapshot()?;
        self.seen = n;
        let steps = self.config.refit_steps;
        Ok(FitReport {
            steps,
            loss: if steps == 0 {
                0.0
            } else {
                total / steps as f64
            },
        })
    }

    /// A deep copy of the parameters, normaliser and minibatch generator. The Adam moments start
    /// afresh in the copy (candle's optimiser does not expose them).
    fn boxed_clone(&self) -> Box<dyn Model> {
        let copy = || -> Result<MlpModel, FitError> {
            let weights = self
                .weights
                .iter()
                .map(deep_copy)
                .collect::<Result<Vec<_>, _>>()?;
            let biases = self
                .biases
                .iter()
                .map(deep_copy)
                .collect::<Result<Vec<_>, _>>()?;
            let log_std = self.log_std.as_ref().map(deep_copy).transpose()?;
            let opt = new_optimizer(&self.config, &weights, &biases, &log_std)?;
            Ok(MlpModel {
                config: self.config.clone(),
                obs_space: self.obs_space.clone(),
                encoding: self.encoding.clone(),
                head: self.head.clone(),
                seed: self.seed,
                norm: self.norm.clone(),
                weights,
                biases,
                log_std,
                opt,
                rng: self.rng.clone(),
                snapshot: self.snapshot.clone(),
                seen: self.seen,
                fitted: self.fitted,
            })
        };
        // Copying CPU tensors of a shape that already exists cannot fail.
        Box::new(copy().expect("copying CPU tensors"))
    }

    /// The parameters in the experts' `sb2-mlp-actor/v1` layout (`layers.{i}.weight` `[out, in]`,
    /// `layers.{i}.bias`, `logstd`, `obs_norm.mean`/`obs_norm.var`), so an expert loader can read a
    /// learned policy. One-hot inputs are marked with the extra metadata key `input_encoding`.
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
        for (i, (w, b)) in self.snapshot.layers.iter().enumerate() {
            let out = b.len();
            let inp = w.len() / out;
            let mut wt = vec![0f32; w.len()];
            for r in 0..inp {
                for c in 0..out {
                    wt[c * inp + r] = w[r * out + c];
                }
            }
            tensors.push((format!("layers.{i}.weight"), vec![out, inp], wt));
            tensors.push((format!("layers.{i}.bias"), vec![out], b.clone()));
        }
        let width = self.encoding.width();
        let obs_norm = matches!(self.encoding, Encoding::Dense(_));
        if !self.snapshot.log_std.is_empty() {
            tensors.push((
                "logstd".into(),
                vec![self.snapshot.log_std.len()],
                self.snapshot.log_std.clone(),
            ));
        }
        if obs_norm {
            tensors.push(("obs_norm.mean".into(), vec![width], self.norm.mean.clone()));
            tensors.push(("obs_norm.var".into(), vec![width], self.norm.var.clone()));
        }
        let json = |v: &[f32]| {
            serde_json::to_string(
                &v.iter()
                    .map(|x| if x.is_finite() { Some(*x) } else { None })
                    .collect::<Vec<_>>(),
            )
            .unwrap_or_default()
        };
        let mut meta = HashMap::new();
        let mut put = |k: &str, v: String| {
            meta.insert(k.to_string(), v);
        };
        put("format", "sb2-mlp-actor/v1".into());
        put("algo", "stagger-learner".into());
        put("policy", "MlpPolicy".into());
        put("num_layers", self.snapshot.layers.len().to_string());
        put(
            "hidden_sizes",
            serde_json::to_string(&self.config.hidden).unwrap_or_default(),
        );
        put("activation", "tanh".into());
        put("output_activation", "identity".into());
        put("obs_dim", width.to_string());
        put("act_dim", self.head.width().to_string());
        put("obs_norm", obs_norm.to_string());
        put("time_feature", "false".into());
        put(
            "input_encoding",
            if obs_norm { "raw" } else { "one_hot" }.into(),
        );
        put("loss", self.config.loss.as_str().into());
        put("seed", self.seed.to_string());
        if obs_norm {
            put("clip_obs", NORM_CLIP.to_string());
            put("obs_norm_epsilon", NORM_EPS.to_string());
        }
        if let Space::Box { low, high } = &self.obs_space {
            put("obs_low", json(low));
            put("obs_high", json(high));
        }
        match &self.head {
            Head::Categorical(n) => {
                put("head", "categorical".into());
                put("action_space", "discrete".into());
                put("num_actions", n.to_string());
                put("deterministic_action", "argmax(logits)".into());
            }
            Head::Gaussian { low, high } => {
                put("head", "gaussian".into());
                put("action_space", "box".into());
                put("action_low", json(low));
                put("action_high", json(high));
                put(
                    "deterministic_action",
                    "clip(mean, action_low, action_high)".into(),
                );
            }
        }
        let refs: Vec<(&str, Vec<usize>, &[f32])> = tensors
            .iter()
            .map(|(n, s, v)| (n.as_str(), s.clone(), v.as_slice()))
            .collect();
        safetensors_bytes(&refs, meta)
    }
}

/// Serialises F32 tensors (name, shape, values) and string metadata to safetensors bytes. Written
/// here rather than with `safetensors::serialize`, whose header follows a `HashMap`'s random order:
/// the same parameters must give the same bytes.
pub(crate) fn safetensors_bytes(
    tensors: &[(&str, Vec<usize>, &[f32])],
    meta: HashMap<String, String>,
) -> Result<Vec<u8>, FitError> {
    use serde_json::{Map, Value, json};
    let mut header = Map::new();
    header.insert(
        "__metadata__".into(),
        Value::Object(
            meta.into_iter()
                .collect::<std::collections::BTreeMap<_, _>>()
                .into_iter()
                .map(|(k, v)| (k, Value::String(v)))
                .collect(),
        ),
    );
    let mut offset = 0usize;
    for (name, shape, values) in tensors {
        if shape.iter().product::<usize>() != values.len() {
            return Err(FitError::Backend(format!(
                "tensor {name}: shape {shape:?} does not hold {} values",
                values.len()
            )));
        }
        let end = offset + 4 * values.len();
        header.insert(
            name.to_string(),
            json!({"dtype": "F32", "shape": shape, "data_offsets": [offset, end]}),
        );
        offset = end;
    }
    // Keys are inserted in a fixed order, so the header is canonical whether serde_json's map sorts
    // keys or (with its `preserve_order` feature) keeps insertion order.
    let mut head =
        serde_json::to_vec(&Value::Object(header)).map_err(|e| FitError::Backend(e.to_string()))?;
    while head.len() % 8 != 0 {
        head.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + head.len() + offset);
    out.extend_from_slice(&(head.len() as u64).to_le_bytes());
    out.extend_from_slice(&head);
    for (_, _, values) in tensors {
        out.extend(values.iter().flat_map(|x| x.to_le_bytes()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::AnnotationKind;

    fn item(state: Vec<f32>, action: Action) -> LabeledState {
        LabeledState {
            state,
            action,
            kind: AnnotationKind::Offline,
            t: 0,
            episode: 0,
        }
    }

    fn small() -> MlpConfig {
        MlpConfig {
            hidden: vec![16],
            min_fit_steps: 50,
            fit_epochs: 1,
            ..MlpConfig::default()
        }
    }

    #[test]
    fn snapshot_matches_the_candle_forward_pass() {
        let space = Space::uniform_box(3, -5.0, 5.0);
        let mut m = MlpModel::new(small(), &space, &Space::Discrete { n: 4 }, 7).unwrap();
        let data = Dataset {
            items: (0..40)
                .map(|i| {
                    let x = i as f32 / 10.0 - 2.0;
                    item(vec![x, -x, x * x / 4.0], Action::Discrete(i % 4))
                })
                .collect(),
        };
        m.fit(&data).unwrap();
        let states: Vec<f32> = data
            .items
            .iter()
            .flat_map(|it| m.encode(&it.state))
            .collect();
        let x = Tensor::from_vec(states, (40, 3), &Device::Cpu).unwrap();
        let y = m.forward(&x).unwrap().to_vec2::<f32>().unwrap();
        for (it, row) in data.items.iter().zip(y) {
            let plain = m.output(&it.state);
            for (a, b) in plain.iter().zip(&row) {
                assert!((a - b).abs() < 1e-4, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn bad_configs_and_items_are_refused() {
        let bad = MlpConfig {
            lr: -1.0,
            ..MlpConfig::default()
        };
        let space = Space::uniform_box(2, -1.0, 1.0);
        assert!(MlpModel::new(bad, &space, &Space::Discrete { n: 2 }, 0).is_err());
        let mut m = MlpModel::new(small(), &space, &Space::Discrete { n: 2 }, 0).unwrap();
        assert!(m.fit(&Dataset::new()).is_err());
        let data = Dataset {
            items: vec![
                item(vec![0.0, 0.0], Action::Discrete(1)),
                item(vec![0.0, f32::NAN], Action::Discrete(1)),
            ],
        };
        let err = m.fit(&data).unwrap_err().to_string();
        assert!(err.contains("item 1"), "{err}");
        let data = Dataset {
            items: vec![item(vec![0.0, 0.0], Action::Continuous(vec![0.1]))],
        };
        let err = m.fit(&data).unwrap_err().to_string();
        assert!(err.contains("categorical"), "{err}");
    }

    #[test]
    fn safetensors_follow_the_expert_layout() {
        let space = Space::Box {
            low: vec![-1.0, f32::NEG_INFINITY],
            high: vec![1.0, f32::INFINITY],
        };
        let act = Space::uniform_box(1, -2.0, 2.0);
        let m = MlpModel::new(small(), &space, &act, 3).unwrap();
        let bytes = m.to_safetensors().unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().clone().unwrap();
        assert_eq!(meta["format"], "sb2-mlp-actor/v1");
        assert_eq!(meta["num_layers"], "2");
        assert_eq!(meta["obs_high"], "[1.0,null]");
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(st.tensor("layers.0.weight").unwrap().shape(), &[16, 2]);
        assert_eq!(st.tensor("layers.1.weight").unwrap().shape(), &[1, 16]);
        assert_eq!(st.tensor("logstd").unwrap().shape(), &[1]);
        assert_eq!(m.log_std(), &[-1.0]);
    }
}
