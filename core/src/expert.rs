//! The expert trait: labels a state with an action, deterministically; an expert with an action
//! distribution (a zoo model's Gaussian or softmax head) can also draw its action from it.
//!
//! [`SampledExpert`] is such an expert acting by draws from one seeded stream: the papers' code
//! labels with a "noisy" expert (the zoo Gaussian sampled), and a server can serve an expert that
//! way, the stream seeded from the run and the request so that a retry draws the same labels.

use std::sync::{Arc, Mutex};

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
    /// A draw from the expert's own action distribution on one state (a Gaussian head's mean plus
    /// its standard deviation times a normal draw, clipped to the action bounds; a softmax
    /// sample of a categorical head), or `None` for an expert without one (the default).
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Option<Action> {
        let _ = (obs, rng);
        None
    }
}

/// An expert that acts by draws from `inner`'s action distribution, in order, from one stream
/// seeded at construction: the same seed and the same sequence of states give the same actions.
/// An `inner` without a distribution acts by its deterministic action: check [`has_distribution`]
/// once where the expert is chosen (the server's catalogue does).
pub struct SampledExpert {
    inner: Arc<dyn Expert>,
    rng: Mutex<ChaCha8Rng>,
}

impl SampledExpert {
    /// `inner` sampled from the stream of `seed`.
    pub fn new(inner: Arc<dyn Expert>, seed: u64) -> Self {
        Self {
            inner,
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
        }
    }
}

/// Whether `expert` can draw its actions ([`Expert::sample`] answers on a probe state).
pub fn has_distribution(expert: &dyn Expert) -> bool {
    let probe = match expert.observation_space() {
        Space::Discrete { .. } => vec![0.0],
        Space::Box { low, high } => low
            .iter()
            .zip(high)
            .map(|(&l, &h)| {
                if l.is_finite() && h.is_finite() {
                    0.5 * (l + h)
                } else {
                    0.0
                }
            })
            .collect(),
    };
    expert
        .sample(&probe, &mut ChaCha8Rng::seed_from_u64(0))
        .is_some()
}

impl Expert for SampledExpert {
    fn observation_space(&self) -> &Space {
        self.inner.observation_space()
    }
    fn action_space(&self) -> &Space {
        self.inner.action_space()
    }
    fn act(&self, obs: &[f32]) -> Action {
        let mut rng = self.rng.lock().unwrap_or_else(|e| e.into_inner());
        self.inner
            .sample(obs, &mut *rng)
            .unwrap_or_else(|| self.inner.act(obs))
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Option<Action> {
        self.inner.sample(obs, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sampled_expert_replays_its_stream_and_rules_have_no_distribution() {
        let pendulum = crate::registry::make_expert("pendulum").unwrap();
        // Near upright, where the expert's actions are inside the torque bounds.
        let states: Vec<Vec<f32>> = (0..20)
            .map(|i| {
                let theta = 0.02 * i as f32 - 0.2;
                vec![theta.cos(), theta.sin(), 0.1]
            })
            .collect();
        let draw = |seed| {
            let e = SampledExpert::new(pendulum.clone(), seed);
            states.iter().map(|s| e.act(s)).collect::<Vec<_>>()
        };
        assert_eq!(draw(7), draw(7), "one seed, one sequence of labels");
        assert_ne!(draw(7), draw(8));
        assert_ne!(draw(7), pendulum.act_batch(&states), "not the mean");
        // The XOR expert is a rule: it has no distribution to draw from.
        let xor = crate::registry::make_expert("xor").unwrap();
        assert!(!has_distribution(xor.as_ref()));
        assert!(has_distribution(pendulum.as_ref()));
    }
}
