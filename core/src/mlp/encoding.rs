//! How a state becomes the network input: one-hot for discrete spaces, standardised for boxes, with
//! statistics taken at the first (from-scratch) fit.

use super::config::Normalization;
use super::network::ObsNorm;
use crate::dataset::LabeledState;
use crate::space::Space;

/// How a state becomes the network input.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Encoding {
    /// A discrete state index, one-hot over `n`.
    OneHot(usize),
    /// A box state of this dimension.
    Dense(usize),
}

/// Epsilon inside the square root of the standardisation (the experts' default).
pub(super) const NORM_EPS: f32 = 1e-8;
/// Standardised inputs are clipped to `[-NORM_CLIP, NORM_CLIP]` (the experts' default).
pub(super) const NORM_CLIP: f32 = 10.0;
/// Variance floor: a dimension that barely moved in the first data would otherwise blow up later inputs.
const VAR_FLOOR: f32 = 1e-4;

impl Encoding {
    /// Width of the network input.
    pub(super) fn width(&self) -> usize {
        match self {
            Encoding::OneHot(n) | Encoding::Dense(n) => *n,
        }
    }

    /// Network input of one state (one-hot or standardised with `norm`); tolerant of malformed
    /// states since `act` cannot fail: missing values read as the mean, out-of-range indices as all
    /// zeros.
    pub(super) fn encode(&self, norm: &ObsNorm, obs: &[f32]) -> Vec<f32> {
        match *self {
            Encoding::OneHot(n) => {
                let mut x = vec![0.0; n];
                if let Some(&v) = obs.first().filter(|&&v| v >= 0.0 && (v as usize) < n) {
                    x[v as usize] = 1.0;
                }
                x
            }
            Encoding::Dense(d) => {
                let mut x: Vec<f32> = (0..d)
                    .map(|j| obs.get(j).copied().unwrap_or(norm.mean()[j]))
                    .collect();
                norm.apply(&mut x);
                x
            }
        }
    }
}

/// The standardisation that leaves `dim` inputs unchanged (before the first fit, or when off).
pub(super) fn identity_norm(dim: usize) -> ObsNorm {
    // `1 - eps` so that `var + eps` is 1.
    ObsNorm::new(
        vec![0.0; dim],
        vec![1.0 - NORM_EPS; dim],
        NORM_EPS,
        NORM_CLIP,
    )
}

/// The standardisation of `dim` box inputs for `mode`, from the states of `items` in `space`.
pub(super) fn data_norm(
    dim: usize,
    items: &[LabeledState],
    space: &Space,
    mode: Normalization,
) -> ObsNorm {
    if mode == Normalization::Off {
        return identity_norm(dim);
    }
    let mut mean = vec![0.0; dim];
    let mut var = vec![1.0 - NORM_EPS; dim];
    let count = items.len() as f64;
    for j in 0..dim {
        let bounds = match space {
            Space::Box { low, high } if mode == Normalization::Bounds => Some((low[j], high[j])),
            _ => None,
        };
        if let Some((lo, hi)) = bounds.filter(|(l, h)| l.is_finite() && h.is_finite() && h > l) {
            mean[j] = (lo + hi) / 2.0;
            let half = (hi - lo) / 2.0;
            var[j] = half * half;
            continue;
        }
        if items.is_empty() {
            continue;
        }
        let m = items.iter().map(|it| it.state[j] as f64).sum::<f64>() / count;
        let v = items
            .iter()
            .map(|it| (it.state[j] as f64 - m).powi(2))
            .sum::<f64>()
            / count;
        mean[j] = m as f32;
        // A constant dimension passes through unscaled (centred) rather than being divided by ~0.
        var[j] = if v == 0.0 {
            1.0
        } else {
            (v as f32).max(VAR_FLOOR)
        };
    }
    ObsNorm::new(mean, var, NORM_EPS, NORM_CLIP)
}
