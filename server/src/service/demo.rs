//! Seeded expert rollouts for offline demonstrations. The same (seed, episode, mode) always gives
//! the same trajectory, which is how replays regenerate a demonstration without storing it.

use stagger_core::Expert;
use stagger_core::seed::demo_sampled_step;

use super::types::{DemoMode, DemoStep, TrajectoryView};
use crate::catalog::EnvSpec;
use crate::error::ServiceError;

/// The environment seed of episode `episode` of a demonstration with seed `seed`.
pub use stagger_core::seed::demo_episode_seed as episode_seed;

/// Rolls `expert` out for `episodes` episodes in fresh instances of `env`.
pub(super) fn roll_out(
    env: &EnvSpec,
    expert: &dyn Expert,
    episodes: u32,
    seed: u64,
    mode: DemoMode,
    price: u64,
) -> Result<Vec<TrajectoryView>, ServiceError> {
    let mut instance = (env.factory)().map_err(|e| {
        ServiceError::Internal(format!("cannot make environment {}: {e}", env.name))
    })?;
    // The environment is time-limited; the cap only guards against a broken wrapper.
    let cap = env.horizon.max(1);
    let mut out = Vec::with_capacity(episodes as usize);
    for episode in 0..episodes {
        let env_seed = episode_seed(seed, episode);
        let mut obs = instance.reset(env_seed);
        let mut steps = Vec::new();
        let mut ret = 0.0;
        for t in 0..cap {
            let action = expert.act(&obs);
            instance.action_space().check_action(&action).map_err(|e| {
                ServiceError::Internal(format!("expert returned an invalid action: {e}"))
            })?;
            let step = instance.step(&action);
            ret += step.reward;
            let done = step.done();
            steps.push(DemoStep {
                t: t as u32,
                state: std::mem::replace(&mut obs, step.obs),
                action,
                reward: step.reward,
                terminated: step.terminated,
                truncated: step.truncated,
            });
            if done {
                break;
            }
        }
        let length = steps.len() as u32;
        if mode == DemoMode::OneStatePerEpisode && !steps.is_empty() {
            let k = demo_sampled_step(env_seed, steps.len());
            steps = vec![steps.swap_remove(k)];
        }
        out.push(TrajectoryView {
            episode,
            env_seed,
            charged: steps.len() as u64 * price,
            steps,
            episode_return: ret,
            episode_length: length,
            replayed: false,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_differ_by_episode_and_are_stable() {
        assert_eq!(episode_seed(7, 3), episode_seed(7, 3));
        assert_ne!(episode_seed(7, 3), episode_seed(7, 4));
        assert_ne!(episode_seed(7, 3), episode_seed(8, 3));
        for len in [1usize, 2, 17, 500] {
            assert!(demo_sampled_step(episode_seed(1, 2), len) < len);
        }
    }
}
