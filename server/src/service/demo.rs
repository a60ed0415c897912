//! Seeded expert rollouts for offline demonstrations, over core's one demonstration rollout
//! ([`stagger_core::roll_out_demonstration`]). The same (seed, episode, mode) always gives the same
//! trajectory, which is how replays regenerate a demonstration without storing it.

use stagger_core::Expert;

use super::types::{DemoMode, TrajectoryView};
use crate::catalog::EnvSpec;
use crate::error::ServiceError;

/// The environment seed of episode `episode` of a demonstration with seed `seed`.
pub use stagger_core::seed::demo_episode_seed as episode_seed;

/// Rolls `expert` out for `episodes` episodes in a fresh instance of `env`.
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
    stagger_core::roll_out_demonstration(
        instance.as_mut(),
        expert,
        episodes,
        seed,
        mode,
        price,
        env.horizon,
    )
    .map_err(|e| ServiceError::Internal(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use stagger_core::seed::demo_sampled_step;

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
