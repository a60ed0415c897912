//! A policy that acts by draws from its action distribution: the Stagger code samples its learner's
//! Gaussian head in rollouts and evaluations, where the default acts by the mean.

use rand::RngCore;
use stagger_core::{Action, Policy};

/// `inner`, every action a draw ([`Policy::sample_at`]) instead of its deterministic action (a
/// non-stationary policy draws from its policy of the step); an episode mixture inside draws its
/// component per step.
pub struct Sampling<'a> {
    /// The policy whose draws act.
    pub inner: &'a dyn Policy,
}

impl Policy for Sampling<'_> {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.inner.sample(obs, rng)
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.inner.sample(obs, rng)
    }
    fn act_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.inner.sample_at(t, obs, rng)
    }
    fn sample_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.inner.sample_at(t, obs, rng)
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use stagger_core::{MlpConfig, MlpModel, Space};

    use super::*;

    #[test]
    fn acts_by_draws_around_the_mean() {
        let obs = Space::Box {
            low: vec![-1.0],
            high: vec![1.0],
        };
        let act = Space::Box {
            low: vec![-10.0],
            high: vec![10.0],
        };
        let model = MlpModel::new(MlpConfig::default(), &obs, &act, 3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let Action::Continuous(mean) = model.act(&[0.3], &mut rng) else {
            panic!()
        };
        let drawn = Sampling { inner: &model };
        let draws: Vec<f32> = (0..500)
            .map(|t| match drawn.act_at(t, &[0.3], &mut rng) {
                Action::Continuous(v) => v[0],
                a => panic!("{a:?}"),
            })
            .collect();
        assert!(draws.iter().filter(|&&d| d != mean[0]).count() > 490);
        let avg = draws.iter().sum::<f32>() / 500.0;
        assert!((avg - mean[0]).abs() < 0.1, "{avg} vs {}", mean[0]);
    }
}
