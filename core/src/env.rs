//! The Gymnasium-shaped environment trait, the time-limit wrapper and the shared determinism check.

use crate::space::{Action, Space};

/// What one environment step returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Vec<f32>,
    /// Reward of the step (evaluation only: learners never see it while learning).
    pub reward: f64,
    /// The episode ended inside the MDP (goal reached, pole fell, ...).
    pub terminated: bool,
    /// The episode was cut by a time limit.
    pub truncated: bool,
}

impl Step {
    /// True when the episode is over for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A Gymnasium-shaped environment that owns its seeded random number generator.
pub trait Env: Send {
    /// Space of the observations `reset` and `step` return.
    fn observation_space(&self) -> &Space;
    /// Space of the actions `step` accepts.
    fn action_space(&self) -> &Space;
    /// Starts a new episode; the same seed gives the same episode.
    fn reset(&mut self, seed: u64) -> Vec<f32>;
    /// Applies an action (already checked against the action space).
    fn step(&mut self, action: &Action) -> Step;
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn observation_space(&self) -> &Space {
        (**self).observation_space()
    }
    fn action_space(&self) -> &Space {
        (**self).action_space()
    }
    fn reset(&mut self, seed: u64) -> Vec<f32> {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &Action) -> Step {
        (**self).step(action)
    }
}
