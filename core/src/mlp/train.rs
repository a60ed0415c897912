//! Training in candle: the parameters as variables, their seeded initialisation, the optimiser,
//! the losses as tensors, from-scratch fits and warm refits, and the plain-Rust snapshot taken after
//! each of them.
//!
//! Weights are `[out, in]`, the layout of candle's own `Linear` and of the inference network, so a
//! snapshot copies them as they are.

use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::config::MlpConfig;
use super::encoding::{Encoding, data_norm};
use super::head::{HALF_LN_2PI, Head};
use super::model::{MlpModel, Snapshot};
use super::network::{Dense, Network};
use crate::dataset::Dataset;
use crate::policy::{FitError, FitReport, LossKind};
use crate::seed::{model_batch_seed, model_init_seed};

/// The trainable variables.
#[derive(Debug)]
pub(super) struct Params {
    /// Per layer, `[out, in]`.
    weights: Vec<Var>,
    /// Per layer, `[out]`.
    biases: Vec<Var>,
    /// The Gaussian head's state-independent log-std.
    log_std: Option<Var>,
}

impl Params {
    /// Glorot-uniform weights and zero biases from a generator seeded with `seed` (candle's own
    /// initialisers draw from an unseeded thread RNG, which would break same-seed reproducibility).
    pub(super) fn init(
        config: &MlpConfig,
        encoding: &Encoding,
        head: &Head,
        seed: u64,
    ) -> Result<Self, FitError> {
        let mut rng = ChaCha8Rng::seed_from_u64(model_init_seed(seed));
        let mut sizes = vec![encoding.width()];
        sizes.extend(&config.hidden);
        sizes.push(head.width());
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for pair in sizes.windows(2) {
            let (fan_in, fan_out) = (pair[0], pair[1]);
            let bound = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
            // Drawn input-major, the order of the former `[in, out]` layout, so that a seed keeps
            // its initial network.
            let mut w = vec![0f32; fan_in * fan_out];
            for i in 0..fan_in {
                for o in 0..fan_out {
                    w[o * fan_in + i] = rng.random_range(-bound..bound);
                }
            }
            weights.push(Var::from_vec(w, (fan_out, fan_in), &Device::Cpu)?);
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
        Ok(Self {
            weights,
            biases,
            log_std,
        })
    }

    /// A deep copy (cloning a `Var` shares its storage).
    pub(super) fn deep_copy(&self) -> Result<Self, FitError> {
        let copy =
            |v: &Var| -> Result<Var, FitError> { Ok(Var::from_tensor(&v.as_tensor().copy()?)?) };
        Ok(Self {
            weights: self.weights.iter().map(copy).collect::<Result<_, _>>()?,
            biases: self.biases.iter().map(copy).collect::<Result<_, _>>()?,
            log_std: self.log_std.as_ref().map(copy).transpose()?,
        })
    }

    /// A fresh Adam(W) optimiser over these variables.
    pub(super) fn optimizer(&self, config: &MlpConfig) -> Result<AdamW, FitError> {
        let mut vars: Vec<Var> = self.weights.iter().chain(&self.biases).cloned().collect();
        vars.extend(self.log_std.iter().cloned());
        Ok(AdamW::new(
            vars,
            ParamsAdamW {
                lr: config.lr,
                weight_decay: config.weight_decay,
                ..ParamsAdamW::default()
            },
        )?)
    }

    /// The plain-Rust copy of the current values that `act` runs on.
    pub(super) fn snapshot(&self) -> Result<Snapshot, FitError> {
        let mut layers = Vec::with_capacity(self.weights.len());
        for (w, b) in self.weights.iter().zip(&self.biases) {
            let input = w.as_tensor().dim(1)?;
            let w = w.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            let b = b.as_tensor().to_vec1::<f32>()?;
            layers.push(Dense::new(w, b, input));
        }
        let log_std = match &self.log_std {
            Some(ls) => ls.as_tensor().to_vec1::<f32>()?,
            None => Vec::new(),
        };
        // Inputs are standardised by the model's encoding before they reach the network.
        Ok(Snapshot {
            net: Network::new(layers, None),
            log_std,
        })
    }

    /// The network output on a batch of encoded inputs `x` (`[batch, in]`).
    pub(super) fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        let last = self.weights.len() - 1;
        for (i, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            h = h
                .matmul(&w.as_tensor().t()?)?
                .broadcast_add(b.as_tensor())?;
            if i < last {
                h = h.tanh()?;
            }
        }
        Ok(h)
    }
}

impl MlpModel {
    /// Re-initialises from the seed, takes the normaliser from `data`, and trains for
    /// `max(min_fit_steps, fit_epochs * ceil(n / batch))` steps over shuffled epochs.
    pub(super) fn train_from_scratch(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        if data.is_empty() {
            return Err(FitError::Mismatch("cannot fit on an empty dataset".into()));
        }
        self.check_items(data, 0)?;
        let params = Params::init(&self.config, &self.encoding, &self.head, self.seed)?;
        self.opt = params.optimizer(&self.config)?;
        self.params = params;
        self.rng = ChaCha8Rng::seed_from_u64(model_batch_seed(self.seed));
        if let Encoding::Dense(d) = self.encoding {
            self.norm = data_norm(d, &data.items, &self.obs_space, self.config.normalization);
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
        self.snapshot = self.params.snapshot()?;
        self.seen = n;
        self.fitted = true;
        Ok(FitReport {
            steps,
            loss: self.dataset_loss(data),
        })
    }

    /// `refit_steps` steps on minibatches drawn with replacement from the whole aggregate,
    /// continuing from the current state; validates only the items added since the last fit.
    pub(super) fn train_warm(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        if !self.fitted {
            return self.train_from_scratch(data);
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
        self.snapshot = self.params.snapshot()?;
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
        let out = self.params.forward(&x)?;
        let loss = self.loss_tensor(&out, data, indices)?;
        let value = loss.to_scalar::<f32>()? as f64;
        self.opt.backward_step(&loss)?;
        Ok(value)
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
                match (kind, &self.params.log_std) {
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
}
