//! A weighted mixture of policies, drawn per step (SMILe's stochastic mixing policy, MFTPL-P's
//! output) or per episode (the uniform mixture of Stagger's iterates: one iterate plays a whole
//! episode, so the mixture's expected return is the iterates' average, as in the theory).

use std::sync::Arc;

use rand::{Rng, RngCore};
use stagger_core::{Action, Dataset, FitError, FitReport, Model, Policy};

use super::bundle_models;

/// When the mixture draws its component.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Draw {
    /// At every step.
    PerStep,
    /// Once per episode (a direct `act` outside an episode draws per call).
    PerEpisode,
}

/// A mixture of already fitted models with fixed weights; it is an output, not refitted.
#[derive(Clone)]
pub struct Mixture {
    members: Vec<Arc<dyn Model>>,
    /// Cumulative normalised weights; the last is 1.
    cumulative: Vec<f64>,
    draw: Draw,
}

impl Mixture {
    /// A mixture of `members` with `weights` (non-negative, not all zero; normalised here).
    ///
    /// # Panics
    /// When `members` is empty or the lengths differ (the algorithms always build one of each).
    pub fn new(members: Vec<Arc<dyn Model>>, weights: &[f64], draw: Draw) -> Self {
        assert!(!members.is_empty() && members.len() == weights.len());
        let total: f64 = weights.iter().sum();
        let mut acc = 0.0;
        let mut cumulative: Vec<f64> = weights
            .iter()
            .map(|w| {
                acc += w / total;
                acc
            })
            .collect();
        *cumulative.last_mut().expect("non-empty") = 1.0;
        Self {
            members,
            cumulative,
            draw,
        }
    }

    /// The uniform mixture, one member per episode.
    pub fn uniform_per_episode(members: Vec<Arc<dyn Model>>) -> Self {
        let weights = vec![1.0; members.len()];
        Self::new(members, &weights, Draw::PerEpisode)
    }

    /// The normalised weight of each member.
    pub fn weights(&self) -> Vec<f64> {
        let mut prev = 0.0;
        self.cumulative
            .iter()
            .map(|c| {
                let w = c - prev;
                prev = *c;
                w
            })
            .collect()
    }

    fn pick(&self, rng: &mut dyn RngCore) -> &dyn Model {
        let u: f64 = rng.random();
        let i = self.cumulative.partition_point(|c| *c <= u);
        self.members[i.min(self.members.len() - 1)].as_ref()
    }
}

impl Policy for Mixture {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.pick(rng).act(obs, rng)
    }
    fn act_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.pick(rng).act_at(t, obs, rng)
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.pick(rng).sample(obs, rng)
    }
    fn sample_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.pick(rng).sample_at(t, obs, rng)
    }
    fn episode_policy(&self, rng: &mut dyn RngCore) -> Option<&dyn Policy> {
        match self.draw {
            Draw::PerEpisode => {
                let member: &dyn Model = self.pick(rng);
                Some(member as &dyn Policy)
            }
            Draw::PerStep => None,
        }
    }
}

impl Model for Mixture {
    fn fit(&mut self, _data: &Dataset) -> Result<FitReport, FitError> {
        Err(FitError::Config(
            "a mixture is an algorithm's output and is not refitted".into(),
        ))
    }
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.fit(data)
    }
    fn boxed_clone(&self) -> Box<dyn Model> {
        Box::new(self.clone())
    }
    /// Every member under `member.<i>`, with the weights in the metadata of the parts' order.
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        let format = format!(
            "stagger-mixture/v1 weights={:?} draw={:?}",
            self.weights(),
            self.draw
        );
        bundle_models(
            &format,
            "member",
            self.members.iter().map(|m| m.as_ref()).enumerate(),
        )
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use stagger_core::{Space, TabularConfig, TabularModel};

    use super::*;

    /// A fitted tabular model on one state that always answers `a`.
    fn constant(a: usize) -> Arc<dyn Model> {
        let mut m = TabularModel::new(
            TabularConfig::default(),
            &Space::Discrete { n: 1 },
            &Space::Discrete { n: 3 },
        )
        .unwrap();
        let mut d = Dataset::new();
        d.push(stagger_core::LabeledState {
            state: vec![0.0],
            action: Action::Discrete(a),
            kind: stagger_core::AnnotationKind::Interactive,
            t: 0,
            episode: 0,
        });
        m.fit(&d).unwrap();
        Arc::new(m)
    }

    #[test]
    fn draws_by_weight_per_step_or_once_per_episode() {
        let members = vec![constant(0), constant(1), constant(2)];
        let m = Mixture::new(members.clone(), &[1.0, 2.0, 1.0], Draw::PerStep);
        assert_eq!(m.weights(), vec![0.25, 0.5, 0.25]);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut counts = [0usize; 3];
        for _ in 0..4000 {
            counts[m.act(&[0.0], &mut rng).index()] += 1;
        }
        assert!((counts[1] as f64 / 4000.0 - 0.5).abs() < 0.05, "{counts:?}");
        assert!(m.episode_policy(&mut rng).is_none());
        let e = Mixture::uniform_per_episode(members);
        for _ in 0..20 {
            let p = e.episode_policy(&mut rng).expect("a member per episode");
            let a = p.act_at(0, &[0.0], &mut rng);
            // The drawn member plays the whole episode.
            assert!((1..50).all(|t| p.act_at(t, &[0.0], &mut rng) == a));
        }
        assert!(e.clone().fit(&Dataset::new()).is_err());
    }
}
