//! The plain-Rust forward pass of a tanh MLP in the experts' `sb2-mlp-actor/v1` layout, shared by
//! the trained policy's snapshot ([`super::MlpModel`]) and the loaded experts
//! ([`crate::sb2::MlpExpert`]), so that a learned policy and its exported file act alike.
//!
//! Weight matrices are stored as in the files, row-major `[out, in]`, and kept a second time
//! in blocks of 16 outputs, `[block][in][lane]`: a layer then computes 16 outputs of
//! several states at once, `acc[o] = bias[o]`, then `acc[o] = fma(x[i], w[o][i], acc[o])` for `i = 0,
//! 1, ...`, in vector registers across the outputs. Each output is summed sequentially over its
//! inputs with fused multiply-adds, each correctly rounded, so a state's output is the same bits
//! whatever the batch it is computed in, its position there, and the instruction set the kernel runs
//! with (see [`super::kernel`]). Scratch buffers are thread-local, so labelling does not allocate
//! once warmed up.

use std::cell::RefCell;

use super::kernel::{Blocked, Isa};

/// Observation normalisation of VecNormalize: `clamp((o - mean) / sqrt(var + eps), -clip, clip)`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ObsNorm {
    mean: Vec<f32>,
    var: Vec<f32>,
    /// `sqrt(var + eps)`: dividing by it (rather than multiplying by an inverse) keeps numpy's rounding.
    std: Vec<f32>,
    clip: f32,
}

impl ObsNorm {
    /// Normalisation with these statistics; `eps` goes inside the square root (some experts'
    /// variances are ~5e-11).
    pub(crate) fn new(mean: Vec<f32>, var: Vec<f32>, eps: f32, clip: f32) -> Self {
        let std = var.iter().map(|v| (v + eps).sqrt()).collect();
        Self {
            mean,
            var,
            std,
            clip,
        }
    }

    /// The per-dimension means.
    pub(crate) fn mean(&self) -> &[f32] {
        &self.mean
    }

    /// The per-dimension variances (without epsilon).
    pub(crate) fn var(&self) -> &[f32] {
        &self.var
    }

    /// Normalises one input row in place.
    pub(crate) fn apply(&self, row: &mut [f32]) {
        for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
            *x = ((*x - m) / s).clamp(-self.clip, self.clip);
        }
    }
}

/// One dense layer, weights row-major `[out, in]`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Dense {
    weight: Vec<f32>,
    bias: Vec<f32>,
    input: usize,
    /// The same weights and biases in the kernel's layout.
    blocked: Blocked,
}

impl Dense {
    /// A layer of `bias.len()` outputs over `input` inputs; `weight` holds `[out, in]` row-major.
    ///
    /// Panics if the lengths do not match (callers check shapes when loading).
    pub(crate) fn new(weight: Vec<f32>, bias: Vec<f32>, input: usize) -> Self {
        assert_eq!(weight.len(), input * bias.len(), "weight shape");
        let blocked = Blocked::new(bias.len(), input, |o, i| weight[o * input + i], Some(&bias));
        Self {
            weight,
            bias,
            input,
            blocked,
        }
    }

    /// The weights, `[out, in]` row-major.
    pub(crate) fn weight(&self) -> &[f32] {
        &self.weight
    }

    /// The biases.
    pub(crate) fn bias(&self) -> &[f32] {
        &self.bias
    }

    /// Number of inputs.
    pub(crate) fn input(&self) -> usize {
        self.input
    }

    /// Number of outputs.
    pub(crate) fn output(&self) -> usize {
        self.bias.len()
    }

    /// `out[b, o] = act(bias[o] + sum_i x[b, i] * W[o, i])` for every row `b` of the batch, with
    /// the best kernel this CPU runs.
    fn apply(&self, x: &[f32], batch: usize, out: &mut [f32], tanh: bool) {
        self.apply_with(Isa::best(), x, batch, out, tanh);
    }

    /// [`Dense::apply`] with a given kernel.
    fn apply_with(&self, isa: Isa, x: &[f32], batch: usize, out: &mut [f32], tanh: bool) {
        self.blocked.apply(isa, x, batch, out, tanh);
    }
}

/// An MLP: optional input normalisation, dense layers with tanh between them, identity output.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Network {
    layers: Vec<Dense>,
    norm: Option<ObsNorm>,
}

thread_local! {
    /// Two ping-pong activation buffers reused across calls on this thread.
    static SCRATCH: RefCell<(Vec<f32>, Vec<f32>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

impl Network {
    /// A network of these layers, normalising its inputs with `norm` first.
    ///
    /// Panics if there is no layer or consecutive layers do not fit (callers check shapes).
    pub(crate) fn new(layers: Vec<Dense>, norm: Option<ObsNorm>) -> Self {
        assert!(!layers.is_empty(), "a network needs a layer");
        for pair in layers.windows(2) {
            assert_eq!(pair[0].output(), pair[1].input(), "layer sizes");
        }
        Self { layers, norm }
    }

    /// The layers, first to last.
    pub(crate) fn layers(&self) -> &[Dense] {
        &self.layers
    }

    /// Input size.
    pub(crate) fn input(&self) -> usize {
        self.layers[0].input()
    }

    /// Output size.
    pub(crate) fn output(&self) -> usize {
        self.layers[self.layers.len() - 1].output()
    }

    /// Output on one input.
    pub(crate) fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; self.output()];
        self.forward_batch_into(x, 1, &mut out);
        out
    }

    /// Outputs on a batch of `batch` inputs stored row-major in `inputs` (`batch * input` values);
    /// writes `batch * output` values into `out`.
    ///
    /// Panics if the slice lengths do not match (a programming error: states are checked first).
    pub(crate) fn forward_batch_into(&self, inputs: &[f32], batch: usize, out: &mut [f32]) {
        let input = self.input();
        assert_eq!(inputs.len(), batch * input, "input length");
        assert_eq!(out.len(), batch * self.output(), "output length");
        SCRATCH.with(|cell| {
            let mut guard = cell.borrow_mut();
            let (a, b) = &mut *guard;
            a.clear();
            a.extend_from_slice(inputs);
            if let Some(norm) = &self.norm {
                a.chunks_exact_mut(input).for_each(|row| norm.apply(row));
            }
            let last = self.layers.len() - 1;
            for (i, layer) in self.layers.iter().enumerate() {
                if i == last {
                    layer.apply(a, batch, out, false);
                } else {
                    b.clear();
                    b.resize(batch * layer.output(), 0.0);
                    layer.apply(a, batch, b, true);
                    std::mem::swap(a, b);
                }
            }
        });
    }
}

/// `tanh` for f32 as a clamped rational function (the minimax approximation Eigen uses for
/// `tanh` on floats): a few ulp from the exact value, branch-free, so a loop over it vectorises.
/// libm's `tanhf` was most of the cost of a label.
#[inline]
pub fn fast_tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    let tiny = x.abs() < 4e-4;
    let c = x.clamp(-CLAMP, CLAMP);
    let x2 = c * c;
    let mut p = A13;
    p = p * x2 + A11;
    p = p * x2 + A9;
    p = p * x2 + A7;
    p = p * x2 + A5;
    p = p * x2 + A3;
    p = p * x2 + A1;
    p *= c;
    let mut q = B6;
    q = q * x2 + B4;
    q = q * x2 + B2;
    q = q * x2 + B0;
    if tiny { x } else { p / q }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_is_close_to_libm() {
        let mut worst = 0.0f64;
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4;
            let err = (fast_tanh(x) as f64 - (x as f64).tanh()).abs();
            worst = worst.max(err);
        }
        for x in [-1e30f32, -30.0, 30.0, 1e30, 0.0, -0.0, 1e-7] {
            let err = (fast_tanh(x) as f64 - (x as f64).tanh()).abs();
            worst = worst.max(err);
        }
        assert!(worst < 1e-6, "max error {worst}");
    }

    /// The reference: each output summed in input order with fused multiply-adds, as the kernel
    /// does, one scalar at a time.
    fn naive(layer: &Dense, x: &[f32]) -> Vec<f32> {
        (0..layer.output())
            .map(|o| {
                let row = &layer.weight()[o * layer.input()..][..layer.input()];
                row.iter()
                    .zip(x)
                    .fold(layer.bias()[o], |acc, (w, xi)| xi.mul_add(*w, acc))
            })
            .collect()
    }

    #[test]
    fn the_kernel_computes_the_sequential_sums_bit_for_bit() {
        let values = |n: usize, k: f32| (0..n).map(|i| (i as f32 * k).sin()).collect::<Vec<_>>();
        for (n_in, n_out) in [(4, 64), (28, 64), (64, 2), (3, 17), (1, 1), (64, 33)] {
            let layer = Dense::new(values(n_in * n_out, 0.37), values(n_out, 0.71), n_in);
            for batch in [1, 3, 8, 9, 17] {
                let x = values(batch * n_in, 1.9);
                for isa in Isa::available() {
                    let mut out = vec![0.0; batch * n_out];
                    layer.apply_with(isa, &x, batch, &mut out, false);
                    for (row, got) in x.chunks_exact(n_in).zip(out.chunks_exact(n_out)) {
                        let want = naive(&layer, row);
                        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                        assert_eq!(
                            bits(got),
                            bits(&want),
                            "{isa:?} {n_in}x{n_out} batch {batch}"
                        );
                    }
                    let mut tanh = vec![0.0; batch * n_out];
                    layer.apply_with(isa, &x, batch, &mut tanh, true);
                    let want: Vec<u32> = out.iter().map(|v| fast_tanh(*v).to_bits()).collect();
                    let got: Vec<u32> = tanh.iter().map(|v| v.to_bits()).collect();
                    assert_eq!(got, want, "{isa:?} tanh");
                }
            }
        }
    }

    #[test]
    fn outputs_do_not_depend_on_the_batch() {
        let (n_in, hidden) = (11, 9);
        let values = |n: usize, k: f32| (0..n).map(|i| (i as f32 * k).sin()).collect::<Vec<_>>();
        let net = Network::new(
            vec![
                Dense::new(values(n_in * hidden, 0.3), values(hidden, 0.7), n_in),
                Dense::new(values(hidden * 2, 0.9), values(2, 1.1), hidden),
            ],
            Some(ObsNorm::new(values(n_in, 0.2), vec![0.5; n_in], 1e-8, 5.0)),
        );
        let batch = 19;
        let inputs: Vec<f32> = values(batch * n_in, 1.3).iter().map(|v| v * 4.0).collect();
        let mut out = vec![0.0; batch * 2];
        net.forward_batch_into(&inputs, batch, &mut out);
        for (row, want) in inputs.chunks_exact(n_in).zip(out.chunks_exact(2)) {
            let one = net.forward(row);
            assert_eq!(one[0].to_bits(), want[0].to_bits());
            assert_eq!(one[1].to_bits(), want[1].to_bits());
        }
    }
}
