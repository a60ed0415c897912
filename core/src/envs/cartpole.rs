//! CartPole-v1: a pole on a cart, pushed left or right; explicit Euler, all in f64 as in Gymnasium.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{EnvError, PhysicalState, check_state, pow2, uniform};
use crate::env::{Env, EnvFault, Step};
use crate::space::{Action, Space};

const GRAVITY: f64 = 9.8;
const MASSCART: f64 = 1.0;
const MASSPOLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASSPOLE + MASSCART;
/// Half the pole's length.
const LENGTH: f64 = 0.5;
const POLEMASS_LENGTH: f64 = MASSPOLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
const TAU: f64 = 0.02;
/// Angle at which the episode fails: 12 degrees.
pub const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
/// Cart position at which the episode fails.
pub const X_THRESHOLD: f64 = 2.4;
/// Registered episode limit.
pub const MAX_EPISODE_STEPS: usize = 500;

/// CartPole-v1. State `[x, x_dot, theta, theta_dot]`; actions 0 (push left) and 1 (push right);
/// reward 1 on every step, the terminating one included.
#[derive(Debug, Clone)]
pub struct CartPole {
    state: [f64; 4],
    steps_beyond_terminated: Option<usize>,
    rng: ChaCha8Rng,
    observation_space: Space,
    action_space: Space,
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl CartPole {
    /// A new environment (call `reset` before stepping).
    pub fn new() -> Self {
        let high = [
            (X_THRESHOLD * 2.0) as f32,
            f32::MAX,
            (THETA_THRESHOLD_RADIANS * 2.0) as f32,
            f32::MAX,
        ];
        Self {
            state: [0.0; 4],
            steps_beyond_terminated: None,
            rng: ChaCha8Rng::seed_from_u64(0),
            observation_space: Space::Box {
                low: high.iter().map(|h| -h).collect(),
                high: high.to_vec(),
            },
            action_space: Space::Discrete { n: 2 },
        }
    }

    fn obs(&self) -> Vec<f32> {
        self.state.iter().map(|v| *v as f32).collect()
    }
}

impl PhysicalState for CartPole {
    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 4)?;
        self.state.copy_from_slice(state);
        self.steps_beyond_terminated = None;
        Ok(())
    }
}

impl Env for CartPole {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        for v in &mut self.state {
            *v = uniform(&mut self.rng, -0.05, 0.05);
        }
        self.steps_beyond_terminated = None;
        Ok(self.obs())
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let [x, x_dot, theta, theta_dot] = self.state;
        let force = if action.index() == 1 {
            FORCE_MAG
        } else {
            -FORCE_MAG
        };
        let costheta = theta.cos();
        let sintheta = theta.sin();
        // Same operation order as Gymnasium, so that results agree to the last bit.
        let temp = (force + POLEMASS_LENGTH * pow2(theta_dot) * sintheta) / TOTAL_MASS;
        let thetaacc = (GRAVITY * sintheta - costheta * temp)
            / (LENGTH * (4.0 / 3.0 - MASSPOLE * pow2(costheta) / TOTAL_MASS));
        let xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS;
        let x = x + TAU * x_dot;
        let x_dot = x_dot + TAU * xacc;
        let theta = theta + TAU * theta_dot;
        let theta_dot = theta_dot + TAU * thetaacc;
        self.state = [x, x_dot, theta, theta_dot];

        // Written as Gymnasium writes it (a NaN state does not terminate there either).
        #[allow(clippy::manual_range_contains)]
        let terminated = x < -X_THRESHOLD
            || x > X_THRESHOLD
            || theta < -THETA_THRESHOLD_RADIANS
            || theta > THETA_THRESHOLD_RADIANS;
        let reward = if !terminated {
            1.0
        } else if let Some(n) = self.steps_beyond_terminated.as_mut() {
            // Stepping after the end is undefined in Gymnasium; it pays nothing.
            *n += 1;
            0.0
        } else {
            self.steps_beyond_terminated = Some(0);
            1.0
        };
        Ok(Step {
            obs: self.obs(),
            reward,
            terminated,
            truncated: false,
        })
    }
}
