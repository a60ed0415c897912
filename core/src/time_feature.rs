//! The time-feature wrapper: appends `1 - t / max_steps` to every observation, as rl-baselines-zoo's
//! `TimeFeatureWrapper` does for the experts trained with it (HalfCheetah, Walker2D and Ant on
//! PyBullet), so that such an expert sees exactly what it was trained on.

use crate::env::{Env, EnvFault, Step};
use crate::space::{Action, Space};

/// Wraps a box-observation environment and appends the remaining-time feature.
#[derive(Debug, Clone)]
pub struct TimeFeature<E> {
    inner: E,
    max_steps: usize,
    t: usize,
    observation_space: Space,
}

impl<E: Env> TimeFeature<E> {
    /// Wraps `inner` (whose observations must be a box) with a feature that falls from 1 at reset to
    /// 0 after `max_steps` steps.
    pub fn new(inner: E, max_steps: usize) -> Result<Self, String> {
        let observation_space = match inner.observation_space() {
            Space::Box { low, high } => {
                let (mut low, mut high) = (low.clone(), high.clone());
                low.push(0.0);
                high.push(1.0);
                Space::Box { low, high }
            }
            other => {
                return Err(format!(
                    "a time feature needs box observations, not {other:?}"
                ));
            }
        };
        if max_steps == 0 {
            return Err("a time feature needs a positive number of steps".into());
        }
        Ok(Self {
            inner,
            max_steps,
            t: 0,
            observation_space,
        })
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    fn feature(&self) -> f32 {
        (1.0 - self.t as f64 / self.max_steps as f64).max(0.0) as f32
    }
}

impl<E: Env> Env for TimeFeature<E> {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        self.inner.action_space()
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        let mut obs = self.inner.reset(seed)?;
        self.t = 0;
        obs.push(self.feature());
        Ok(obs)
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let mut step = self.inner.step(action)?;
        self.t += 1;
        step.obs.push(self.feature());
        Ok(step)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::Pendulum;

    #[test]
    fn the_feature_counts_down_from_one() {
        let mut env = TimeFeature::new(Pendulum::new(), 4).unwrap();
        assert_eq!(env.observation_space().dim(), 4);
        let obs = env.reset(1).unwrap();
        assert_eq!(obs[3], 1.0);
        let fs: Vec<f32> = (0..5)
            .map(|_| env.step(&Action::Continuous(vec![0.0])).unwrap().obs[3])
            .collect();
        assert_eq!(fs, vec![0.75, 0.5, 0.25, 0.0, 0.0]);
        assert_eq!(env.reset(1).unwrap(), obs);
        assert!(TimeFeature::new(crate::envs::CartPole::new(), 0).is_err());
    }
}
