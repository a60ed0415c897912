//! Pendulum-v1: swing a pendulum up and keep it upright. The state is f64; the float32 terms of
//! Gymnasium's step (the clipped action `u`, `3.0 * u` and `0.001 * u * u`) are computed in f32.

use std::f64::consts::PI;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{EnvError, PhysicalState, check_state, pow2, pow2_f32, uniform};
use crate::env::{Env, EnvFault, Step};
use crate::space::{Action, Space};

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f32 = 2.0;
const DT: f64 = 0.05;
const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;
/// Registered episode limit.
pub const MAX_EPISODE_STEPS: usize = 200;

/// `((x + pi) mod 2 pi) - pi` with floor-mod, as numpy's `%` computes it.
pub fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

/// Pendulum-v1. State `[theta, thetadot]` (theta is never wrapped); observation
/// `[cos theta, sin theta, thetadot]`; reward `-(angle^2 + 0.1 thetadot^2 + 0.001 u^2)` on the state
/// before the step; never terminates (the time limit truncates at 200 steps).
#[derive(Debug, Clone)]
pub struct Pendulum {
    state: [f64; 2],
    rng: ChaCha8Rng,
    observation_space: Space,
    action_space: Space,
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new()
    }
}

impl Pendulum {
    /// A new environment (call `reset` before stepping).
    pub fn new() -> Self {
        Self {
            state: [0.0; 2],
            rng: ChaCha8Rng::seed_from_u64(0),
            observation_space: Space::Box {
                low: vec![-1.0, -1.0, -MAX_SPEED as f32],
                high: vec![1.0, 1.0, MAX_SPEED as f32],
            },
            action_space: Space::uniform_box(1, -MAX_TORQUE, MAX_TORQUE),
        }
    }

    fn obs(&self) -> Vec<f32> {
        let [th, thdot] = self.state;
        vec![th.cos() as f32, th.sin() as f32, thdot as f32]
    }
}

impl PhysicalState for Pendulum {
    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 2)?;
        self.state.copy_from_slice(state);
        Ok(())
    }
}

impl Env for Pendulum {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.state = [
            uniform(&mut self.rng, -PI, PI),
            uniform(&mut self.rng, -1.0, 1.0),
        ];
        Ok(self.obs())
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let [th, thdot] = self.state;
        let u: f32 = action.values()[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        // `u ** 2` and `0.001 * u**2` are float32 operations in numpy 2; the squares are `pow` calls.
        let costs = pow2(angle_normalize(th)) + 0.1 * pow2(thdot) + (0.001f32 * pow2_f32(u)) as f64;
        // `3.0 / (m l^2) * u` multiplies a float32 by a Python float: a float32 product.
        let torque_term = ((3.0 / (M * L * L)) as f32 * u) as f64;
        let newthdot = thdot + (3.0 * G / (2.0 * L) * th.sin() + torque_term) * DT;
        let newthdot = newthdot.clamp(-MAX_SPEED, MAX_SPEED);
        let newth = th + newthdot * DT;
        self.state = [newth, newthdot];
        Ok(Step {
            obs: self.obs(),
            reward: -costs,
            terminated: false,
            truncated: false,
        })
    }
}
