//! The built-in environments: four Gymnasium classic-control ports and the two toy MDPs of the seeds.
//!
//! - [`cartpole`] — CartPole-v1.
//! - [`acrobot`] — Acrobot-v1 (book dynamics, one RK4 step of 0.2 s).
//! - [`mountain_car_continuous`] — MountainCarContinuous-v0, with numpy's float32 arithmetic emulated.
//! - [`pendulum`] — Pendulum-v1, with its float32 action terms.
//! - [`xor`] — the XOR buttons example (seed 003, Example 1) and its expert, and the same task
//!   with feedback (the learner sees whether its previous button was right; the expert recovers).
//! - [`hybrid_toy`] — the hybrid toy MDP of the Stagger paper and its tabular expert.
//!
//! Constructors return the bare environment; [`crate::registry`] wraps each in its [`crate::TimeLimit`].

pub mod acrobot;
pub mod cartpole;
pub mod hybrid_toy;
pub mod mountain_car_continuous;
pub mod pendulum;
pub mod xor;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use hybrid_toy::{HybridToy, HybridToyConfig, HybridToyExpert};
pub use mountain_car_continuous::MountainCarContinuous;
pub use pendulum::Pendulum;
pub use xor::{Xor, XorConfig, XorExpert, XorFeedback, XorFeedbackExpert};

use crate::time_limit::TimeLimit;

/// Why a state or a configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    /// The state vector has the wrong number of entries.
    #[error("wrong state length: expected {expected}, got {got}")]
    WrongStateLength {
        /// Length of the environment's internal state.
        expected: usize,
        /// Length received.
        got: usize,
    },
    /// A state entry is NaN or infinite.
    #[error("state entry {index} is not finite ({value})")]
    NotFinite {
        /// Position of the entry.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A configuration value is out of its range.
    #[error("invalid configuration: {0}")]
    Config(String),
}

/// Environments whose internal (simulator) state can be read and set, in the Gymnasium layout
/// (`env.unwrapped.state`).
pub trait PhysicalState {
    /// The internal state.
    fn state(&self) -> Vec<f64>;
    /// Replaces the internal state (the step counter of a wrapping time limit is not touched).
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError>;
}

impl<E: PhysicalState + crate::env::Env> PhysicalState for TimeLimit<E> {
    fn state(&self) -> Vec<f64> {
        self.inner().state()
    }
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.inner_mut().set_state(state)
    }
}

/// Checks a state vector's length and finiteness.
pub(crate) fn check_state(state: &[f64], expected: usize) -> Result<(), EnvError> {
    if state.len() != expected {
        return Err(EnvError::WrongStateLength {
            expected,
            got: state.len(),
        });
    }
    match state.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(EnvError::NotFinite {
            index,
            value: state[index],
        }),
        None => Ok(()),
    }
}

/// Python's and numpy's `x ** 2` on a float64: C `pow(x, 2.0)`, which is not always bit-identical
/// to `x * x`. `black_box` keeps the compiler from rewriting the call into a multiplication.
pub(crate) fn pow2(x: f64) -> f64 {
    x.powf(std::hint::black_box(2.0))
}

/// numpy's `u ** 2` on a float32 scalar: C `powf(u, 2.0f)`.
pub(crate) fn pow2_f32(x: f32) -> f32 {
    x.powf(std::hint::black_box(2.0))
}

/// numpy's `Generator.uniform(low, high)`: `low + (high - low) * U[0, 1)`.
pub(crate) fn uniform(rng: &mut impl rand::Rng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.random::<f64>()
}
