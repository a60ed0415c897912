//! Rollouts of a policy in an environment, and the adapter that lets an expert act as a policy.

use std::ops::Deref;

use rand::RngCore;

use crate::env::{Env, EnvFault};
use crate::expert::Expert;
use crate::policy::Policy;
use crate::space::Action;
use crate::trajectory::{Trajectory, TrajectoryStep};

/// Options of [`rollout_with`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RolloutOptions {
    /// Stop after this many steps even if the environment has not ended the episode (the last step is
    /// then marked truncated). `None` trusts the environment's own time limit.
    pub max_steps: Option<usize>,
    /// Sample from the policy's distribution ([`Policy::sample`]) instead of its deterministic action.
    pub sample: bool,
}

/// One episode of `policy` from `env.reset(seed)` until it terminates or is truncated; `rng` is what
/// the policy may randomise with. An environment fault ends the episode with that fault.
pub fn rollout(
    env: &mut dyn Env,
    policy: &dyn Policy,
    seed: u64,
    rng: &mut dyn RngCore,
) -> Result<Trajectory, EnvFault> {
    rollout_with(env, policy, seed, rng, RolloutOptions::default())
}

/// [`rollout`] with a step cap and/or sampled actions.
pub fn rollout_with(
    env: &mut dyn Env,
    policy: &dyn Policy,
    seed: u64,
    rng: &mut dyn RngCore,
    options: RolloutOptions,
) -> Result<Trajectory, EnvFault> {
    let mut obs = env.reset(seed)?;
    let policy = policy.episode_policy(rng).unwrap_or(policy);
    let mut steps = Vec::new();
    loop {
        if options.max_steps.is_some_and(|m| steps.len() >= m) {
            if let Some(last) = steps.last_mut() {
                let last: &mut TrajectoryStep = last;
                last.truncated = true;
            }
            break;
        }
        let action = if options.sample {
            policy.sample(&obs, rng)
        } else {
            policy.act_at(steps.len(), &obs, rng)
        };
        let step = env.step(&action)?;
        let done = step.done();
        steps.push(TrajectoryStep {
            obs: std::mem::replace(&mut obs, step.obs),
            action,
            reward: step.reward,
            terminated: step.terminated,
            truncated: step.truncated,
        });
        if done {
            break;
        }
    }
    Ok(Trajectory {
        seed,
        steps,
        final_obs: obs,
    })
}

/// An expert used as a policy (for expert rollouts, DAgger mixtures, evaluation of the expert). Holds
/// anything that dereferences to an expert: `&dyn Expert`, `Arc<dyn Expert>`, `Box<dyn Expert>`.
#[derive(Debug, Clone)]
pub struct ExpertPolicy<E>(pub E);

impl<E> Policy for ExpertPolicy<E>
where
    E: Deref + Send + Sync,
    E::Target: Expert,
{
    fn act(&self, obs: &[f32], _rng: &mut dyn RngCore) -> Action {
        self.0.act(obs)
    }
}
