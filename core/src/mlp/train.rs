//! Training: the parameters in one flat vector, their seeded initialisation, Adam(W), the forward
//! and backward passes of the tanh MLP with the losses' gradients written out, from-scratch fits and
//! warm refits, and the snapshot that `act` runs on, taken after each of them.
//!
//! Written directly rather than through a tensor library: for these networks (a few thousand
//! parameters, minibatches of 64 to 100) a tensor library's per-operation cost (allocating every
//! intermediate, building the autodiff graph, dispatching each op) was most of a step (a step took
//! 0.4 ms with candle for 1.7 MFLOP of arithmetic). The three products of a step (forward, weight
//! gradient, input gradient) go through the inference network's register-tiled kernel, which
//! picks AVX-512 or AVX2 at run time. The gradients are tested against candle's
//! automatic differentiation, and a few hundred steps against candle's AdamW (`tests.rs`).
//!
//! Weights are `[out, in]`, the layout of the inference network, so a snapshot copies them as they
//! are.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::config::MlpConfig;
use super::encoding::{Encoding, data_norm};
use super::head::{HALF_LN_2PI, Head};
use super::kernel::{Blocked, Isa};
use super::model::{MlpModel, Snapshot};
use super::network::{Dense, Network};
use crate::dataset::Dataset;
use crate::policy::{FitError, FitReport, LossKind};
use crate::seed::{model_batch_seed, model_init_seed};

/// Where one layer's parameters sit in the flat vector.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LayerAt {
    weight: usize,
    bias: usize,
    input: usize,
    output: usize,
}

/// The trainable parameters, one flat vector: each layer's `[out, in]` weights and its biases, then
/// the Gaussian head's state-independent log-std.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Params {
    pub(super) values: Vec<f32>,
    layers: Vec<LayerAt>,
    /// Offset and length of the log-std.
    log_std: Option<(usize, usize)>,
}

impl Params {
    /// Glorot-uniform weights and zero biases from a generator seeded with `seed`, drawn input-major
    /// (the order of an earlier `[in, out]` layout, so that a seed keeps its initial network).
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
        let mut values = Vec::new();
        let mut layers = Vec::new();
        for pair in sizes.windows(2) {
            let (fan_in, fan_out) = (pair[0], pair[1]);
            let bound = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
            let mut w = vec![0f32; fan_in * fan_out];
            for i in 0..fan_in {
                for o in 0..fan_out {
                    w[o * fan_in + i] = rng.random_range(-bound..bound);
                }
            }
            let weight = values.len();
            values.extend(w);
            let bias = values.len();
            values.extend(std::iter::repeat_n(0.0, fan_out));
            layers.push(LayerAt {
                weight,
                bias,
                input: fan_in,
                output: fan_out,
            });
        }
        let log_std = match head {
            Head::Gaussian { low, .. } => {
                let at = values.len();
                values.extend(std::iter::repeat_n(config.init_log_std, low.len()));
                Some((at, low.len()))
            }
            Head::Categorical(_) => None,
        };
        Ok(Self {
            values,
            layers,
            log_std,
        })
    }

    /// Layer `l`'s weights, `[out, in]`.
    pub(super) fn weight(&self, l: usize) -> &[f32] {
        let at = self.layers[l];
        &self.values[at.weight..at.weight + at.input * at.output]
    }

    /// Layer `l`'s biases.
    pub(super) fn bias(&self, l: usize) -> &[f32] {
        let at = self.layers[l];
        &self.values[at.bias..at.bias + at.output]
    }

    /// Number of layers.
    pub(super) fn depth(&self) -> usize {
        self.layers.len()
    }

    /// The log-std (empty for a categorical head).
    pub(super) fn log_std(&self) -> &[f32] {
        match self.log_std {
            Some((at, n)) => &self.values[at..at + n],
            None => &[],
        }
    }

    /// The plain-Rust copy of the current values that `act` runs on.
    pub(super) fn snapshot(&self) -> Snapshot {
        let layers = (0..self.depth())
            .map(|l| {
                Dense::new(
                    self.weight(l).to_vec(),
                    self.bias(l).to_vec(),
                    self.layers[l].input,
                )
            })
            .collect();
        // Inputs are standardised by the model's encoding before they reach the network.
        Snapshot {
            net: Network::new(layers, None),
            log_std: self.log_std().to_vec(),
        }
    }

    /// The activations of a minibatch: `acts[0]` the inputs, `acts[l + 1]` layer `l`'s outputs
    /// (after tanh for the hidden layers; the last is the network's output), each `[batch, width]`.
    pub(super) fn forward(&self, x: Vec<f32>, batch: usize) -> Vec<Vec<f32>> {
        let mut acts = vec![x];
        let last = self.depth() - 1;
        for l in 0..self.depth() {
            let LayerAt { input, output, .. } = self.layers[l];
            let w = self.weight(l);
            let mut out = vec![0.0f32; batch * output];
            let shape = Shape {
                rows: batch,
                inner: input,
                outer: output,
            };
            matmul(
                &acts[l],
                shape,
                |o, i| w[o * input + i],
                Some(self.bias(l)),
                l < last,
                &mut out,
            );
            acts.push(out);
        }
        acts
    }

    /// The gradient of the loss with respect to every parameter, given the activations of
    /// [`Params::forward`] and the loss's gradient with respect to the output (`d_out`); the
    /// log-std's gradient (`d_log_std`) is added where it belongs.
    pub(super) fn backward(
        &self,
        acts: &[Vec<f32>],
        batch: usize,
        d_out: Vec<f32>,
        d_log_std: &[f32],
    ) -> Vec<f32> {
        let mut grad = vec![0.0f32; self.values.len()];
        let mut dz = d_out;
        for l in (0..self.depth()).rev() {
            let LayerAt {
                weight,
                bias,
                input,
                output,
            } = self.layers[l];
            {
                let (gw, gb) = grad[weight..bias + output].split_at_mut(input * output);
                // gW = dZ^T X: the rows are the outputs, summed over the batch.
                let mut dzt = vec![0.0f32; output * batch];
                for (b, row) in dz.chunks_exact(output).enumerate() {
                    for (o, d) in row.iter().enumerate() {
                        dzt[o * batch + b] = *d;
                        gb[o] += d;
                    }
                }
                let x = &acts[l];
                matmul(
                    &dzt,
                    Shape {
                        rows: output,
                        inner: batch,
                        outer: input,
                    },
                    |j, b| x[b * input + j],
                    None,
                    false,
                    gw,
                );
            }
            if l == 0 {
                break;
            }
            // dA = dZ W, then through the tanh of the layer below: (1 - h^2).
            let mut da = vec![0.0f32; batch * input];
            let w = self.weight(l);
            matmul(
                &dz,
                Shape {
                    rows: batch,
                    inner: output,
                    outer: input,
                },
                |i, o| w[o * input + i],
                None,
                false,
                &mut da,
            );
            for (a, h) in da.iter_mut().zip(&acts[l]) {
                *a *= 1.0 - h * h;
            }
            dz = da;
        }
        if let Some((at, n)) = self.log_std {
            for (g, d) in grad[at..at + n].iter_mut().zip(d_log_std) {
                *g += d;
            }
        }
        grad
    }
}

/// The sizes of a product: `rows x inner` times `inner x outer`.
#[derive(Debug, Clone, Copy)]
struct Shape {
    rows: usize,
    inner: usize,
    outer: usize,
}

/// `out = x W^T` for `x` of `rows` rows of `inner` values and `W` of `outer` rows of `inner`
/// values given by `w(o, k)`, through the inference kernel (register-tiled fused multiply-adds; it
/// picks AVX-512 or AVX2 at run time): the three products of a training step.
fn matmul(
    x: &[f32],
    Shape { rows, inner, outer }: Shape,
    w: impl Fn(usize, usize) -> f32,
    bias: Option<&[f32]>,
    tanh: bool,
    out: &mut [f32],
) {
    Blocked::new(outer, inner, w, bias).apply(Isa::best(), x, rows, out, tanh);
}

/// Adam with decoupled weight decay (AdamW), as candle's `AdamW`: betas 0.9 and 0.999, epsilon 1e-8.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
    lr: f64,
    weight_decay: f64,
}

impl Adam {
    /// Fresh moments for `n` parameters.
    pub(super) fn new(n: usize, config: &MlpConfig) -> Self {
        Self {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
            lr: config.lr,
            weight_decay: config.weight_decay,
        }
    }

    /// One update of the first `len` parameters (the rest have no gradient in this loss and are left
    /// as they are, moments included).
    pub(super) fn step(&mut self, values: &mut [f32], grad: &[f32], len: usize) {
        const B1: f64 = 0.9;
        const B2: f64 = 0.999;
        const EPS: f32 = 1e-8;
        self.t += 1;
        let scale_m = (1.0 / (1.0 - B1.powi(self.t))) as f32;
        let scale_v = (1.0 / (1.0 - B2.powi(self.t))) as f32;
        let decay = (1.0 - self.lr * self.weight_decay) as f32;
        let (b1, b2, lr) = (B1 as f32, B2 as f32, self.lr as f32);
        let (c1, c2) = ((1.0 - B1) as f32, (1.0 - B2) as f32);
        let params = values[..len].iter_mut().zip(&grad[..len]);
        for ((p, g), (m, v)) in params.zip(self.m.iter_mut().zip(self.v.iter_mut())) {
            *m = *m * b1 + g * c1;
            *v = *v * b2 + g * g * c2;
            let m_hat = *m * scale_m;
            let v_hat = *v * scale_v;
            *p = *p * decay - m_hat / (v_hat.sqrt() + EPS) * lr;
        }
    }
}

/// The minibatch loss (mean over the batch) and its gradients with respect to the network's output
/// and the log-std.
pub(super) fn loss_and_gradient(
    head: &Head,
    kind: LossKind,
    out: &[f32],
    log_std: &[f32],
    labels: &[&crate::space::Action],
) -> (f64, Vec<f32>, Vec<f32>) {
    let b = labels.len();
    let width = head.width();
    let inv = 1.0 / b as f32;
    let mut d_out = vec![0.0f32; out.len()];
    let mut d_ls = vec![0.0f32; log_std.len()];
    let mut total = 0.0f64;
    for ((z, d), label) in out
        .chunks_exact(width)
        .zip(d_out.chunks_exact_mut(width))
        .zip(labels)
    {
        match head {
            Head::Categorical(_) => {
                let a = label.index();
                let max = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let exps: Vec<f32> = z.iter().map(|v| (v - max).exp()).collect();
                let sum: f32 = exps.iter().sum();
                let p: Vec<f32> = exps.iter().map(|e| e / sum).collect();
                match kind {
                    LossKind::Log => {
                        total += (sum.ln() + max - z[a]) as f64;
                        for (j, (dj, pj)) in d.iter_mut().zip(&p).enumerate() {
                            *dj = (pj - if j == a { 1.0 } else { 0.0 }) * inv;
                        }
                    }
                    LossKind::Squared => {
                        let g: Vec<f32> = p
                            .iter()
                            .enumerate()
                            .map(|(j, pj)| 2.0 * (pj - if j == a { 1.0 } else { 0.0 }))
                            .collect();
                        total += g.iter().map(|gj| (gj * gj / 4.0) as f64).sum::<f64>();
                        let dot: f32 = p.iter().zip(&g).map(|(pj, gj)| pj * gj).sum();
                        for ((dj, pj), gj) in d.iter_mut().zip(&p).zip(&g) {
                            *dj = pj * (gj - dot) * inv;
                        }
                    }
                }
            }
            Head::Gaussian { .. } => {
                let y = label.values();
                match kind {
                    LossKind::Log => {
                        for ((((dj, m), yj), ls), dls) in
                            d.iter_mut().zip(z).zip(y).zip(log_std).zip(d_ls.iter_mut())
                        {
                            let sigma = ls.exp();
                            let r = (yj - m) / sigma;
                            total += (0.5 * r * r + ls) as f64 + HALF_LN_2PI;
                            *dj = -(r / sigma) * inv;
                            *dls += (1.0 - r * r) * inv;
                        }
                    }
                    LossKind::Squared => {
                        for ((dj, m), yj) in d.iter_mut().zip(z).zip(y) {
                            let e = yj - m;
                            total += (e * e) as f64;
                            *dj = -2.0 * e * inv;
                        }
                    }
                }
            }
        }
    }
    (total / b as f64, d_out, d_ls)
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
        self.opt = Adam::new(params.values.len(), &self.config);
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
        self.snapshot = self.params.snapshot();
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
        self.snapshot = self.params.snapshot();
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
    pub(super) fn step(&mut self, data: &Dataset, indices: &[usize]) -> Result<f64, FitError> {
        let b = indices.len();
        let width = self.encoding.width();
        let mut x = Vec::with_capacity(b * width);
        let mut labels = Vec::with_capacity(b);
        for &i in indices {
            // Checking the sampled items costs O(batch), and keeps a mismatched aggregate handed to
            // a warm refit an error rather than a panic in the loss.
            self.check_item(i, &data.items[i])?;
            x.extend(self.encode(&data.items[i].state));
            labels.push(&data.items[i].action);
        }
        let acts = self.params.forward(x, b);
        let out = acts.last().expect("an output layer");
        let kind = self.config.loss;
        let (loss, d_out, d_ls) =
            loss_and_gradient(&self.head, kind, out, self.params.log_std(), &labels);
        let grad = self.params.backward(&acts, b, d_out, &d_ls);
        // The squared loss does not involve the log-std: it keeps its value (and moments).
        let len = match (self.params.log_std, kind) {
            (Some((at, _)), LossKind::Squared) => at,
            _ => self.params.values.len(),
        };
        self.opt.step(&mut self.params.values, &grad, len);
        Ok(loss)
    }
}
