//! The plain-Rust forward pass of a tanh MLP in the experts' `sb2-mlp-actor/v1` layout, shared by
//! the trained policy's snapshot ([`super::MlpModel`]) and the loaded experts
//! ([`crate::sb2::MlpExpert`]), so that a learned policy and its exported file act alike.
//!
//! Every weight matrix is row-major `[out, in]` in `f32`, as stored in the files, so one layer over a
//! batch is a sequence of contiguous dot products; scratch buffers are thread-local so that
//! labelling does not allocate once warmed up. A state's output does not depend on the batch it is
//! computed in nor on its position there: expert labels must be reproducible however they are
//! batched.

use std::cell::RefCell;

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
}

impl Dense {
    /// A layer of `bias.len()` outputs over `input` inputs; `weight` holds `[out, in]` row-major.
    ///
    /// Panics if the lengths do not match (callers check shapes when loading).
    pub(crate) fn new(weight: Vec<f32>, bias: Vec<f32>, input: usize) -> Self {
        assert_eq!(weight.len(), input * bias.len(), "weight shape");
        Self {
            weight,
            bias,
            input,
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

    /// `out[b, o] = act(W[o, :] . x[b, :] + bias[o])` for every row `b` of the batch.
    fn apply(&self, x: &[f32], batch: usize, out: &mut [f32], tanh: bool) {
        let (n_in, n_out) = (self.input, self.output());
        let mut bi = 0;
        // Four batch rows at a time: each weight row is loaded once for four dot products.
        while bi + 4 <= batch {
            let rows: [&[f32]; 4] = std::array::from_fn(|k| &x[(bi + k) * n_in..][..n_in]);
            for (o, (wr, bias)) in self.weight.chunks_exact(n_in).zip(&self.bias).enumerate() {
                let d = dot4(wr, rows);
                for (k, v) in d.iter().enumerate() {
                    out[(bi + k) * n_out + o] = v + bias;
                }
            }
            bi += 4;
        }
        for bi in bi..batch {
            let xr = &x[bi * n_in..(bi + 1) * n_in];
            let orow = &mut out[bi * n_out..(bi + 1) * n_out];
            for (o, (wr, bias)) in self.weight.chunks_exact(n_in).zip(&self.bias).enumerate() {
                orow[o] = dot(wr, xr) + bias;
            }
        }
        if tanh {
            // A separate pass over the whole batch so that the rational tanh vectorises.
            for v in out[..batch * n_out].iter_mut() {
                *v = fast_tanh(*v);
            }
        }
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

/// Four dot products of `w` with four rows, with the same summation order as [`dot`] so that a
/// state's label does not depend on its position in a batch.
#[inline]
fn dot4(w: &[f32], rows: [&[f32]; 4]) -> [f32; 4] {
    let mut acc = [[0.0f32; 8]; 4];
    let [r0, r1, r2, r3] = rows;
    let chunks = w
        .chunks_exact(8)
        .zip(r0.chunks_exact(8))
        .zip(r1.chunks_exact(8))
        .zip(r2.chunks_exact(8))
        .zip(r3.chunks_exact(8));
    for ((((wc, c0), c1), c2), c3) in chunks {
        for k in 0..8 {
            acc[0][k] += wc[k] * c0[k];
            acc[1][k] += wc[k] * c1[k];
            acc[2][k] += wc[k] * c2[k];
            acc[3][k] += wc[k] * c3[k];
        }
    }
    let n = w.len() / 8 * 8;
    std::array::from_fn(|j| {
        let a = &acc[j];
        let mut s = ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7]));
        for (x, y) in w[n..].iter().zip(&rows[j][n..]) {
            s += x * y;
        }
        s
    })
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

/// Dot product with eight independent accumulators so that the compiler can vectorise it.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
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

    #[test]
    fn dot4_sums_like_dot() {
        let w: Vec<f32> = (0..70).map(|i| (i as f32 * 0.37).cos()).collect();
        let rows: Vec<Vec<f32>> = (0..4)
            .map(|r| {
                (0..70)
                    .map(|i| ((i * (r + 2)) as f32 * 0.11).sin())
                    .collect()
            })
            .collect();
        let d = dot4(&w, std::array::from_fn(|k| rows[k].as_slice()));
        for k in 0..4 {
            assert_eq!(d[k].to_bits(), dot(&w, &rows[k]).to_bits());
        }
    }

    #[test]
    fn dot_matches_naive_sum() {
        let a: Vec<f32> = (0..19).map(|i| i as f32 * 0.5 - 3.0).collect();
        let b: Vec<f32> = (0..19).map(|i| (i as f32).sin()).collect();
        let naive: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - naive).abs() < 1e-4);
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
        let batch = 7;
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
