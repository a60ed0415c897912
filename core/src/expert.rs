//! The expert trait: labels a state with an action, deterministically.

use crate::space::{Action, Space};

/// An expert policy `pi_E`: deterministic and stationary.
pub trait Expert: Send + Sync {
    /// Space of the states the expert labels (the policy input).
    fn observation_space(&self) -> &Space;
    /// Space of the actions it returns.
    fn action_space(&self) -> &Space;
    /// The expert's action on one state (already checked against the observation space).
    fn act(&self, obs: &[f32]) -> Action;
    /// Labels a batch of states; implementations may vectorise.
    fn act_batch(&self, states: &[Vec<f32>]) -> Vec<Action> {
        states.iter().map(|s| self.act(s)).collect()
    }
    /// Labels a batch of states, or says why it cannot: an expert that can fail after it loaded
    /// (a model runtime) reports the failure here instead of returning actions outside its space.
    /// The server labels paid requests through this method.
    fn try_act_batch(&self, states: &[Vec<f32>]) -> Result<Vec<Action>, String> {
        Ok(self.act_batch(states))
    }
}
