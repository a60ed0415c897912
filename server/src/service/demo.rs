//! Seeded expert rollouts for offline demonstrations, over core's one demonstration rollout
//! ([`stagger_core::roll_out_demonstration`]). The same (seed, episode, mode) always gives the same
//! trajectory, which is how replays regenerate a demonstration without storing it.

use stagger_core::{DemoError, DemoSpec, EnvFault, Expert, FaultKind};

use super::idempotency::Left;
use super::types::TrajectoryView;
use crate::catalog::EnvSpec;
use crate::error::ServiceError;

/// The environment seed of episode `episode` of a demonstration with seed `seed`.
pub use stagger_core::seed::demo_episode_seed as episode_seed;

/// Rolls `expert` out for `spec` in a fresh instance of `env`. Given the credits `left` to a fresh
/// request, it stops with `BudgetExhausted` as soon as it delivers more states than they pay for.
pub(super) fn roll_out(
    env: &EnvSpec,
    expert: &dyn Expert,
    spec: DemoSpec,
    price: u64,
    left: Option<Left>,
) -> Result<Vec<TrajectoryView>, ServiceError> {
    let mut instance = (env.factory)().map_err(env_fault)?;
    let affordable = left.and_then(|l| l.credits.checked_div(price));
    // The environment is time-limited; the cap only guards against a broken wrapper.
    stagger_core::roll_out_demonstration(
        instance.as_mut(),
        expert,
        spec,
        price,
        env.horizon,
        affordable,
    )
    .map_err(|e| match (e, left) {
        (DemoError::Unaffordable { affordable }, Some(left)) => ServiceError::BudgetExhausted {
            scope: left.scope,
            remaining: left.credits,
            // The least the demonstration costs: one state more than can be paid for.
            requested: affordable.saturating_add(1).saturating_mul(price),
        },
        (DemoError::Env(fault), _) => env_fault(fault),
        (DemoError::Mode(m), _) => ServiceError::InvalidArgument(m),
        (e, _) => ServiceError::Internal(e.to_string()),
    })
}

/// An environment that cannot start or stopped answering is the service being unavailable (the
/// request may succeed later, and nothing was charged); anything else it does wrong is internal.
fn env_fault(fault: EnvFault) -> ServiceError {
    match fault.kind {
        FaultKind::Unavailable | FaultKind::Died | FaultKind::Timeout => {
            ServiceError::Unavailable(fault.to_string())
        }
        FaultKind::Malformed | FaultKind::Failed => ServiceError::Internal(fault.to_string()),
    }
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
