//! MountainCarContinuous-v0: drive an under-powered car up a hill with a continuous force.
//!
//! Gymnasium stores the state as float32 after every step, and numpy 2 keeps float32 scalars
//! float32 when combined with Python floats. This port reproduces that arithmetic: the first step
//! after a reset works on the f64 reset state, later steps in f32, so that trajectories match
//! Gymnasium's bit for bit.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{EnvError, PhysicalState, check_state, pow2, uniform};
use crate::env::{Env, EnvFault, Step};
use crate::space::{Action, Space};

const MIN_ACTION: f32 = -1.0;
const MAX_ACTION: f32 = 1.0;
const MIN_POSITION: f64 = -1.2;
const MAX_POSITION: f64 = 0.6;
const MAX_SPEED: f64 = 0.07;
const GOAL_POSITION: f64 = 0.45;
const GOAL_VELOCITY: f64 = 0.0;
const POWER: f64 = 0.0015;
/// Registered episode limit.
pub const MAX_EPISODE_STEPS: usize = 999;

/// MountainCarContinuous-v0. State `[position, velocity]` (also the observation); action a force in
/// `[-1, 1]`; reward `100` on reaching the goal minus `0.1 * action^2` (the unclipped action).
#[derive(Debug, Clone)]
pub struct MountainCarContinuous {
    position: f64,
    velocity: f64,
    /// True once the state holds float32 values (after a step); false for the f64 reset state.
    f32_state: bool,
    rng: ChaCha8Rng,
    observation_space: Space,
    action_space: Space,
}

impl Default for MountainCarContinuous {
    fn default() -> Self {
        Self::new()
    }
}

impl MountainCarContinuous {
    /// A new environment (call `reset` before stepping).
    pub fn new() -> Self {
        Self {
            position: 0.0,
            velocity: 0.0,
            f32_state: false,
            rng: ChaCha8Rng::seed_from_u64(0),
            observation_space: Space::Box {
                low: vec![MIN_POSITION as f32, -MAX_SPEED as f32],
                high: vec![MAX_POSITION as f32, MAX_SPEED as f32],
            },
            action_space: Space::uniform_box(1, MIN_ACTION, MAX_ACTION),
        }
    }

    fn obs(&self) -> Vec<f32> {
        vec![self.position as f32, self.velocity as f32]
    }

    /// The step on a float32 state (every step but the first after a reset).
    fn step_f32(&self, action: f32) -> (f64, f64, bool) {
        let pos = self.position as f32;
        let mut vel = self.velocity as f32;
        // `3 * position` is a float32 product; `math.cos` then works in f64.
        let gravity = 0.0025 * ((3.0f32 * pos) as f64).cos();
        vel += match clip_action(action) {
            Force::Float32(f) => f * POWER as f32 - gravity as f32,
            Force::Python(f) => (f * POWER - gravity) as f32,
        };
        let max_speed = MAX_SPEED as f32;
        vel = vel.clamp(-max_speed, max_speed);
        let mut pos = pos + vel;
        pos = pos.clamp(MIN_POSITION as f32, MAX_POSITION as f32);
        if pos == MIN_POSITION as f32 && vel < 0.0 {
            vel = 0.0;
        }
        let terminated = pos >= GOAL_POSITION as f32 && vel as f64 >= GOAL_VELOCITY;
        (pos as f64, vel as f64, terminated)
    }

    /// The step on the f64 state that `reset` (or `set_state` with non-float32 values) leaves.
    fn step_f64(&self, action: f32) -> (f64, f64, bool) {
        let pos = self.position;
        let mut vel = self.velocity;
        let gravity = 0.0025 * (3.0 * pos).cos();
        vel += match clip_action(action) {
            Force::Float32(f) => (f * POWER as f32 - gravity as f32) as f64,
            Force::Python(f) => f * POWER - gravity,
        };
        vel = vel.clamp(-MAX_SPEED, MAX_SPEED);
        let mut pos = pos + vel;
        pos = pos.clamp(MIN_POSITION, MAX_POSITION);
        if pos == MIN_POSITION && vel < 0.0 {
            vel = 0.0;
        }
        let terminated = pos >= GOAL_POSITION && vel >= GOAL_VELOCITY;
        (pos, vel, terminated)
    }
}

/// The force after `min(max(a, -1.0), 1.0)`: the float32 action itself, or a Python-float bound.
enum Force {
    Float32(f32),
    Python(f64),
}

fn clip_action(a: f32) -> Force {
    if MIN_ACTION > a {
        Force::Python(MIN_ACTION as f64)
    } else if MAX_ACTION < a {
        Force::Python(MAX_ACTION as f64)
    } else {
        Force::Float32(a)
    }
}

impl PhysicalState for MountainCarContinuous {
    fn state(&self) -> Vec<f64> {
        vec![self.position, self.velocity]
    }

    /// Sets `[position, velocity]`. A state whose two values are exact float32 values is treated as
    /// a stored (post-step, float32) state; any other as the f64 state a reset leaves.
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 2)?;
        self.position = state[0];
        self.velocity = state[1];
        self.f32_state = state.iter().all(|v| (*v as f32) as f64 == *v);
        Ok(())
    }
}

impl Env for MountainCarContinuous {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.position = uniform(&mut self.rng, -0.6, -0.4);
        self.velocity = 0.0;
        self.f32_state = false;
        Ok(self.obs())
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let a = action.values()[0];
        let (pos, vel, terminated) = if self.f32_state {
            self.step_f32(a)
        } else {
            self.step_f64(a)
        };
        // The state is stored as float32 after every step.
        self.position = pos as f32 as f64;
        self.velocity = vel as f32 as f64;
        self.f32_state = true;
        let goal = if terminated { 100.0 } else { 0.0 };
        let reward = goal - pow2(a as f64) * 0.1;
        Ok(Step {
            obs: self.obs(),
            reward,
            terminated,
            truncated: false,
        })
    }
}
