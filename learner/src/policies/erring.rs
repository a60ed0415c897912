//! A learner whose error rate is set: the lecture's argument about behaviour cloning (an error rate
//! `epsilon` per step compounds into `T^2 epsilon`) assumes a classifier that errs with a given
//! probability; this wrapper makes any policy over discrete actions such a learner.

use rand::{Rng, RngCore};
use stagger_core::{Action, Policy};

/// With probability `epsilon`, `action` replaced by another of the `n` actions, drawn uniformly;
/// otherwise `action`. Draws from `rng` only when `epsilon > 0`, so a run without errors is the run
/// it always was.
pub fn err(action: Action, n: usize, epsilon: f64, rng: &mut dyn RngCore) -> Action {
    if epsilon <= 0.0 || n < 2 {
        return action;
    }
    match action {
        Action::Discrete(a) if rng.random_bool(epsilon) => {
            let other = rng.random_range(0..n - 1);
            Action::Discrete(if other >= a { other + 1 } else { other })
        }
        a => a,
    }
}

/// `inner`, erring with probability `epsilon` at every step (see [`err`]). An episode mixture
/// inside (Stagger's mixture of iterates) draws its component per step here, not per episode.
pub struct Erring<'a> {
    /// The policy that errs.
    pub inner: &'a dyn Policy,
    /// Number of discrete actions.
    pub actions: usize,
    /// Probability of a wrong action at each step.
    pub epsilon: f64,
}

impl Policy for Erring<'_> {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        let a = self.inner.act(obs, rng);
        err(a, self.actions, self.epsilon, rng)
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        let a = self.inner.sample(obs, rng);
        err(a, self.actions, self.epsilon, rng)
    }
    fn act_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        let a = self.inner.act_at(t, obs, rng);
        err(a, self.actions, self.epsilon, rng)
    }
    fn sample_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        let a = self.inner.sample_at(t, obs, rng);
        err(a, self.actions, self.epsilon, rng)
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn errs_at_the_set_rate_and_always_to_another_action() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 100_000;
        let mut wrong = 0;
        for i in 0..n {
            let a = i % 3;
            match err(Action::Discrete(a), 3, 0.1, &mut rng) {
                Action::Discrete(b) if b != a => {
                    assert!(b < 3);
                    wrong += 1;
                }
                _ => {}
            }
        }
        let rate = wrong as f64 / n as f64;
        assert!((rate - 0.1).abs() < 0.005, "{rate}");
        // No error rate: the action, and nothing drawn.
        let before = rng.clone().next_u64();
        assert_eq!(
            err(Action::Discrete(2), 3, 0.0, &mut rng),
            Action::Discrete(2)
        );
        assert_eq!(rng.next_u64(), before);
    }
}
