//! How the network output is read: logits of a categorical head or the mean of a Gaussian head with a
//! state-independent log-std; the deterministic and sampled actions and the per-item losses.

use rand::{Rng, RngCore};
use rand_distr::StandardNormal;

use crate::policy::LossKind;
use crate::space::{Action, Space};

/// The output interpretation.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Head {
    /// Logits over this many discrete actions.
    Categorical(usize),
    /// The mean of a Gaussian over a box with these bounds.
    Gaussian {
        /// Lower action bounds.
        low: Vec<f32>,
        /// Upper action bounds.
        high: Vec<f32>,
    },
}

/// `ln(2 pi) / 2`, the constant term of the Gaussian negative log-likelihood.
pub(super) const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// A draw of the action distribution that a network output `out` and log-std `log_std` stand for
/// over `space` (as [`Head::sample`]): how a zoo model's head is sampled. `None` when the space has
/// no dimension.
pub(crate) fn sample_output(
    space: &Space,
    out: &[f32],
    log_std: &[f32],
    rng: &mut dyn RngCore,
) -> Option<Action> {
    Head::of_space(space).map(|h| h.sample(out, log_std, rng))
}

impl Head {
    /// The head for actions in `space` (`None` for an empty space).
    pub(super) fn of_space(space: &Space) -> Option<Head> {
        match space {
            Space::Discrete { n } if *n > 0 => Some(Head::Categorical(*n)),
            Space::Box { low, high } if !low.is_empty() => Some(Head::Gaussian {
                low: low.clone(),
                high: high.clone(),
            }),
            _ => None,
        }
    }

    /// Width of the network output.
    pub(super) fn width(&self) -> usize {
        match self {
            Head::Categorical(n) => *n,
            Head::Gaussian { low, .. } => low.len(),
        }
    }

    /// The head's kind, for messages.
    pub(super) fn name(&self) -> &'static str {
        match self {
            Head::Categorical(_) => "categorical",
            Head::Gaussian { .. } => "Gaussian",
        }
    }

    /// Whether `action` is a label this head can be trained on.
    pub(super) fn fits(&self, action: &Action) -> bool {
        match (self, action) {
            (Head::Categorical(n), Action::Discrete(a)) => a < n,
            (Head::Gaussian { low, .. }, Action::Continuous(v)) => {
                v.len() == low.len() && v.iter().all(|x| x.is_finite())
            }
            _ => false,
        }
    }

    /// The deterministic action for a network output.
    pub(super) fn action(&self, out: &[f32]) -> Action {
        match self {
            Head::Categorical(_) => Action::Discrete(argmax(out)),
            Head::Gaussian { low, high } => Action::Continuous(
                out.iter()
                    .zip(low.iter().zip(high))
                    .map(|(&m, (&l, &h))| clip(m, l, h))
                    .collect(),
            ),
        }
    }

    /// A softmax sample (categorical) or `clip(mean + exp(log_std) * N(0, 1))` (Gaussian).
    pub(super) fn sample(&self, out: &[f32], log_std: &[f32], rng: &mut dyn RngCore) -> Action {
        match self {
            Head::Categorical(_) => {
                let p = softmax(out);
                let u: f32 = rng.random();
                let mut acc = 0.0;
                for (i, pi) in p.iter().enumerate() {
                    acc += pi;
                    if u < acc {
                        return Action::Discrete(i);
                    }
                }
                Action::Discrete(argmax(out))
            }
            Head::Gaussian { low, high } => Action::Continuous(
                out.iter()
                    .zip(log_std)
                    .zip(low.iter().zip(high))
                    .map(|((&m, &ls), (&l, &h))| {
                        let z: f32 = rng.sample(StandardNormal);
                        clip(m + ls.exp() * z, l, h)
                    })
                    .collect(),
            ),
        }
    }

    /// The loss of one labelled output in f64 (the same formulas as training).
    pub(super) fn loss(&self, kind: LossKind, out: &[f32], log_std: &[f32], label: &Action) -> f64 {
        match self {
            Head::Categorical(_) => {
                let a = label.index();
                match kind {
                    LossKind::Log => -log_softmax(out)[a],
                    LossKind::Squared => softmax(out)
                        .iter()
                        .enumerate()
                        .map(|(j, &pj)| (pj as f64 - if j == a { 1.0 } else { 0.0 }).powi(2))
                        .sum(),
                }
            }
            Head::Gaussian { .. } => {
                let y = label.values();
                match kind {
                    LossKind::Log => out
                        .iter()
                        .zip(y)
                        .zip(log_std)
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
}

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

/// Softmax probabilities, computed through [`log_softmax`] in f64.
pub(super) fn softmax(v: &[f32]) -> Vec<f32> {
    log_softmax(v).into_iter().map(|l| l.exp() as f32).collect()
}
