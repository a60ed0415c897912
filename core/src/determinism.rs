//! The determinism check every environment passes: the same seed gives the same trajectory, and
//! different seeds give different ones where the environment is stochastic.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::env::{Env, EnvFault};
use crate::space::Action;

/// One recorded episode: reset observation, then per step the action, observation, reward and flags.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// Observation returned by `reset`.
    pub initial_obs: Vec<f32>,
    /// `(action, obs, reward, terminated, truncated)` per step.
    pub steps: Vec<(Action, Vec<f32>, f64, bool, bool)>,
}

impl Recorded {
    /// Bitwise equality (so that `-0.0 != 0.0` and NaN equals NaN with the same bits).
    pub fn same_bits(&self, other: &Self) -> bool {
        let obs_eq = |a: &[f32], b: &[f32]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
        };
        obs_eq(&self.initial_obs, &other.initial_obs)
            && self.steps.len() == other.steps.len()
            && self.steps.iter().zip(&other.steps).all(|(a, b)| {
                a.0 == b.0
                    && obs_eq(&a.1, &b.1)
                    && a.2.to_bits() == b.2.to_bits()
                    && a.3 == b.3
                    && a.4 == b.4
            })
    }
}

/// Runs one episode from `reset(seed)` for at most `max_steps` steps, with actions drawn uniformly
/// from the action space by a generator seeded with `action_seed`.
pub fn record(
    env: &mut dyn Env,
    seed: u64,
    action_seed: u64,
    max_steps: usize,
) -> Result<Recorded, EnvFault> {
    let mut rng = ChaCha8Rng::seed_from_u64(action_seed);
    let initial_obs = env.reset(seed)?;
    let mut steps = Vec::new();
    for _ in 0..max_steps {
        let action = env.action_space().sample(&mut rng);
        let s = env.step(&action)?;
        let done = s.done();
        steps.push((action, s.obs, s.reward, s.terminated, s.truncated));
        if done {
            break;
        }
    }
    Ok(Recorded { initial_obs, steps })
}

/// What the determinism check found wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeterminismError {
    /// Two fresh instances gave different trajectories for one seed.
    #[error("seed {seed}: two fresh environments gave different trajectories")]
    FreshInstancesDiffer {
        /// The seed.
        seed: u64,
    },
    /// Resetting a used instance with a seed did not reproduce that seed's trajectory.
    #[error("seed {seed}: resetting a used environment did not reproduce the trajectory")]
    ResetDoesNotRestart {
        /// The seed.
        seed: u64,
    },
    /// Every seed gave the same trajectory although the environment was declared stochastic.
    #[error("seeds {seeds:?} all gave the same trajectory")]
    SeedsIgnored {
        /// The seeds tried.
        seeds: Vec<u64>,
    },
    /// The environment failed.
    #[error(transparent)]
    Fault(#[from] EnvFault),
    /// An observation left the observation space.
    #[error("seed {seed}: observation {obs:?} is outside the observation space")]
    ObservationOutOfSpace {
        /// The seed.
        seed: u64,
        /// The observation.
        obs: Vec<f32>,
    },
}

/// Checks determinism on `seeds` (same seed, same trajectory, bit for bit, in two fresh instances and
/// after re-use) and, when `stochastic`, that the seeds do not all give the same trajectory. Also
/// checks that every observation lies in the observation space.
pub fn check_determinism<E: Env>(
    make: impl Fn() -> E,
    seeds: &[u64],
    max_steps: usize,
    stochastic: bool,
) -> Result<(), DeterminismError> {
    let mut reused = make();
    for &seed in seeds {
        let action_seed = seed ^ 0x5eed;
        let a = record(&mut make(), seed, action_seed, max_steps)?;
        let b = record(&mut make(), seed, action_seed, max_steps)?;
        if !a.same_bits(&b) {
            return Err(DeterminismError::FreshInstancesDiffer { seed });
        }
        // Dirty the reused instance with another episode first.
        record(
            &mut reused,
            seed.wrapping_add(1),
            action_seed,
            max_steps / 2,
        )?;
        if !record(&mut reused, seed, action_seed, max_steps)?.same_bits(&a) {
            return Err(DeterminismError::ResetDoesNotRestart { seed });
        }
        let space = reused.observation_space().clone();
        for obs in std::iter::once(&a.initial_obs).chain(a.steps.iter().map(|s| &s.1)) {
            if !space.contains(obs) {
                return Err(DeterminismError::ObservationOutOfSpace {
                    seed,
                    obs: obs.clone(),
                });
            }
        }
    }
    if stochastic && seeds.len() > 1 {
        // Use one action sequence for every seed so that only the environment's RNG differs.
        let same_actions: Vec<_> = seeds
            .iter()
            .map(|&s| record(&mut make(), s, 0, max_steps))
            .collect::<Result<_, _>>()?;
        if same_actions.windows(2).all(|w| w[0].same_bits(&w[1])) {
            return Err(DeterminismError::SeedsIgnored {
                seeds: seeds.to_vec(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Step;
    use crate::envs::CartPole;
    use crate::space::Space;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// An environment whose resets ignore the seed and follow a process-wide counter instead.
    struct Leaky {
        space: Space,
        actions: Space,
        value: f32,
    }

    static COUNTER: AtomicU64 = AtomicU64::new(0);

    impl Env for Leaky {
        fn observation_space(&self) -> &Space {
            &self.space
        }
        fn action_space(&self) -> &Space {
            &self.actions
        }
        fn reset(&mut self, _seed: u64) -> Result<Vec<f32>, EnvFault> {
            self.value = COUNTER.fetch_add(1, Ordering::Relaxed) as f32;
            Ok(vec![self.value])
        }
        fn step(&mut self, _action: &Action) -> Result<Step, EnvFault> {
            Ok(Step {
                obs: vec![self.value],
                reward: 0.0,
                terminated: true,
                truncated: false,
            })
        }
    }

    /// An environment that ignores its seed entirely.
    struct Constant(Space, Space);

    impl Env for Constant {
        fn observation_space(&self) -> &Space {
            &self.0
        }
        fn action_space(&self) -> &Space {
            &self.1
        }
        fn reset(&mut self, _seed: u64) -> Result<Vec<f32>, EnvFault> {
            Ok(vec![0.0])
        }
        fn step(&mut self, _action: &Action) -> Result<Step, EnvFault> {
            Ok(Step {
                obs: vec![0.0],
                reward: 1.0,
                terminated: true,
                truncated: false,
            })
        }
    }

    fn spaces() -> (Space, Space) {
        (Space::uniform_box(1, -1e9, 1e9), Space::Discrete { n: 2 })
    }

    #[test]
    fn a_real_environment_passes() {
        check_determinism(CartPole::new, &[0, 1, 2], 50, true).expect("cartpole");
    }

    #[test]
    fn hidden_state_across_instances_is_caught() {
        let err = check_determinism(
            || {
                let (space, actions) = spaces();
                Leaky {
                    space,
                    actions,
                    value: 0.0,
                }
            },
            &[0],
            5,
            false,
        )
        .unwrap_err();
        assert_eq!(err, DeterminismError::FreshInstancesDiffer { seed: 0 });
    }

    #[test]
    fn ignored_seeds_are_caught_only_when_stochastic() {
        let make = || {
            let (a, b) = spaces();
            Constant(a, b)
        };
        assert!(matches!(
            check_determinism(make, &[0, 1], 5, true),
            Err(DeterminismError::SeedsIgnored { .. })
        ));
        assert!(check_determinism(make, &[0, 1], 5, false).is_ok());
    }

    #[test]
    fn observations_outside_the_space_are_caught() {
        let make = || Constant(Space::uniform_box(1, 1.0, 2.0), Space::Discrete { n: 2 });
        assert!(matches!(
            check_determinism(make, &[0], 5, false),
            Err(DeterminismError::ObservationOutOfSpace { .. })
        ));
    }
}
