//! Expert demonstrations as the seller delivers them.

use serde::{Deserialize, Serialize};

use crate::space::Action;

/// How the seller samples states from each demonstration episode. As JSON: `"full"`,
/// `"one_state_per_episode"` or `{"subsampled": {"every": K}}`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DemoMode {
    /// Every state of every episode (one offline annotation per state).
    #[default]
    Full,
    /// One uniformly drawn state per episode (state-sampled behaviour cloning).
    OneStatePerEpisode,
    /// Every `every`-th state of each episode from a phase drawn per episode in `0..every`
    /// (steps `phase, phase + every, ...`), as the Bootstrap-DAgger code subsamples its
    /// demonstrations (`subsample_frequency`, 20). An episode that ends before its phase delivers
    /// nothing and costs nothing.
    Subsampled {
        /// The interval, at least 1 (1 is every state).
        every: u32,
    },
}

/// The schema of [`DemoMode`], written out because the derive leaves the subsampled variant's
/// object open to other keys, which the externally tagged form refuses, and cannot bound its
/// interval.
#[cfg(feature = "utoipa")]
impl utoipa::PartialSchema for DemoMode {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{AdditionalProperties, ObjectBuilder, OneOfBuilder, Type};
        let named = ObjectBuilder::new()
            .schema_type(Type::String)
            .enum_values(Some(["full", "one_state_per_episode"]))
            .description(Some(
                "full: every state of every episode; one_state_per_episode: one uniformly drawn \
                 state per episode.",
            ));
        let every = ObjectBuilder::new()
            .schema_type(Type::Integer)
            .minimum(Some(1))
            .maximum(Some(u32::MAX))
            .description(Some("The interval, at least 1 (1 is every state)."));
        let subsampled = ObjectBuilder::new()
            .property(
                "subsampled",
                ObjectBuilder::new()
                    .property("every", every)
                    .required("every"),
            )
            .required("subsampled")
            .additional_properties(Some(AdditionalProperties::FreeForm(false)))
            .description(Some(
                "Every `every`-th state of each episode from a phase drawn per episode in \
                 0..every; an episode that ends before its phase delivers nothing.",
            ));
        OneOfBuilder::new()
            .item(named)
            .item(subsampled)
            .description(Some(
                "How the seller samples states from each demonstration episode.",
            ))
            .into()
    }
}

#[cfg(feature = "utoipa")]
impl utoipa::ToSchema for DemoMode {}

impl DemoMode {
    /// Checks the mode's parameters: a subsampling interval is at least 1.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            DemoMode::Subsampled { every: 0 } => {
                Err("a subsampled demonstration needs an interval `every` of at least 1".into())
            }
            _ => Ok(()),
        }
    }

    /// Whether every episode delivers at least one state (so a request of `n` episodes costs at
    /// least `n` states).
    pub fn delivers_every_episode(&self) -> bool {
        !matches!(self, DemoMode::Subsampled { every } if *every > 1)
    }
}

/// One step of an expert demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
pub struct DemoStep {
    /// Time step in the episode (0 = reset state).
    pub t: u32,
    /// The state.
    pub state: Vec<f32>,
    /// The expert's action on it.
    pub action: Action,
    /// Reward of taking the action.
    pub reward: f64,
    /// The step ended the episode inside the MDP.
    pub terminated: bool,
    /// The step hit the time limit.
    pub truncated: bool,
}

/// One delivered expert trajectory, or in [`DemoMode::OneStatePerEpisode`] the one sampled step of
/// it, or in [`DemoMode::Subsampled`] its subsampled steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
pub struct DemoTrajectory {
    /// Episode index within the request.
    pub episode: u32,
    /// Environment seed of the episode.
    pub env_seed: u64,
    /// Delivered (charged) steps.
    pub steps: Vec<DemoStep>,
    /// Undiscounted return of the whole episode.
    pub episode_return: f64,
    /// Length of the whole episode.
    pub episode_length: u32,
    /// Credits charged for the delivered steps.
    pub charged: u64,
    /// True for an idempotent replay (nothing new was charged).
    pub replayed: bool,
}

/// Why a demonstration could not be rolled out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DemoError {
    /// The expert answered an action outside the environment's action space.
    #[error("expert returned an invalid action at step {t} of episode {episode}: {source}")]
    InvalidAction {
        /// Episode index within the request.
        episode: u32,
        /// Time step within the episode.
        t: u32,
        /// Why the action is not in the space.
        source: crate::space::SpaceError,
    },
    /// The environment failed during the rollout (nothing of the request may be charged).
    #[error(transparent)]
    Env(#[from] crate::env::EnvFault),
    /// The request's mode is not valid (a subsampling interval of 0).
    #[error("{0}")]
    Mode(String),
    /// The demonstration would deliver more than the buyer can pay for; the rollout stopped there.
    #[error("the demonstration delivers more than the {affordable} states that can be paid for")]
    Unaffordable {
        /// The most states that could be paid for.
        affordable: u64,
    },
}

/// What a demonstration request asks for: how many seeded episodes, and which of their states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DemoSpec {
    /// Number of episodes.
    pub episodes: u32,
    /// Seed of the request; episode `i` is reset with
    /// [`demo_episode_seed`](crate::seed::demo_episode_seed)`(seed, i)`.
    pub seed: u64,
    /// Which states are delivered.
    pub mode: DemoMode,
}

/// Rolls `expert` out in `env` for `spec.episodes` seeded episodes of at most `max_steps` steps, as
/// the seller delivers a demonstration: episode `i` is reset with
/// [`demo_episode_seed`](crate::seed::demo_episode_seed)`(seed, i)`, every state is labelled with the
/// expert's action, and in [`DemoMode::OneStatePerEpisode`] only the step
/// [`demo_sampled_step`](crate::seed::demo_sampled_step) picks is delivered (in
/// [`DemoMode::Subsampled`] the steps from the phase it picks in `0..every`). Each delivered state
/// costs `price`. The same arguments always give the same trajectories, which is how a replayed
/// demonstration is regenerated instead of stored.
///
/// With `affordable = Some(n)` the rollout stops with [`DemoError::Unaffordable`] as soon as it
/// would deliver more than `n` states, so a buyer who cannot pay for a demonstration cannot make
/// the seller roll out more of it than it could have paid for.
pub fn roll_out_demonstration(
    env: &mut dyn crate::Env,
    expert: &dyn crate::Expert,
    spec: DemoSpec,
    price: u64,
    max_steps: usize,
    affordable: Option<u64>,
) -> Result<Vec<DemoTrajectory>, DemoError> {
    use crate::seed::{demo_episode_seed, demo_sampled_step};
    let DemoSpec {
        episodes,
        seed,
        mode,
    } = spec;
    if let Err(e) = mode.validate() {
        return Err(DemoError::Mode(e));
    }
    let mut out = Vec::with_capacity(episodes as usize);
    let mut delivered = 0u64;
    let over = |delivered: u64| affordable.is_some_and(|n| delivered > n);
    for episode in 0..episodes {
        let env_seed = demo_episode_seed(seed, episode);
        let mut obs = env.reset(env_seed)?;
        let mut steps = Vec::new();
        // Subsampled: only steps `phase + j * every` are kept (and paid for).
        let keep = |t: u32| match mode {
            DemoMode::Subsampled { every } => {
                t % every == demo_sampled_step(env_seed, every as usize) as u32
            }
            _ => true,
        };
        let mut episode_return = 0.0;
        let mut episode_length = 0u32;
        let cap = max_steps.clamp(1, u32::MAX as usize) as u32;
        for t in 0..cap {
            let action = expert.act(&obs);
            env.action_space()
                .check_action(&action)
                .map_err(|source| DemoError::InvalidAction { episode, t, source })?;
            let step = env.step(&action)?;
            episode_return += step.reward;
            let done = step.done();
            let state = std::mem::replace(&mut obs, step.obs);
            episode_length = t + 1;
            if keep(t) {
                steps.push(DemoStep {
                    t,
                    state,
                    action,
                    reward: step.reward,
                    terminated: step.terminated,
                    truncated: step.truncated,
                });
            }
            if mode != DemoMode::OneStatePerEpisode && over(delivered + steps.len() as u64) {
                return Err(DemoError::Unaffordable {
                    affordable: affordable.unwrap_or(0),
                });
            }
            if done {
                break;
            }
        }
        if mode == DemoMode::OneStatePerEpisode && !steps.is_empty() {
            let k = demo_sampled_step(env_seed, steps.len());
            steps = vec![steps.swap_remove(k)];
        }
        delivered += steps.len() as u64;
        if over(delivered) {
            return Err(DemoError::Unaffordable {
                affordable: affordable.unwrap_or(0),
            });
        }
        out.push(DemoTrajectory {
            episode,
            env_seed,
            charged: steps.len() as u64 * price,
            steps,
            episode_return,
            episode_length,
            replayed: false,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{make_env, make_expert};
    use crate::seed::{demo_episode_seed, demo_sampled_step};

    #[test]
    fn one_state_per_episode_delivers_the_sampled_step_of_the_full_episode() {
        let mut env = make_env("cartpole").unwrap();
        let expert = make_expert("cartpole").unwrap();
        let full = roll_out_demonstration(
            env.as_mut(),
            expert.as_ref(),
            spec(3, DemoMode::Full),
            2,
            500,
            None,
        )
        .unwrap();
        let again = roll_out_demonstration(
            env.as_mut(),
            expert.as_ref(),
            spec(3, DemoMode::Full),
            2,
            500,
            None,
        )
        .unwrap();
        assert_eq!(full, again, "the same seed gives the same demonstration");
        let one = roll_out_demonstration(
            env.as_mut(),
            expert.as_ref(),
            spec(3, DemoMode::OneStatePerEpisode),
            2,
            500,
            None,
        )
        .unwrap();
        for (i, (f, o)) in full.iter().zip(&one).enumerate() {
            assert_eq!(f.env_seed, demo_episode_seed(11, i as u32));
            assert_eq!(f.episode_length as usize, f.steps.len());
            assert_eq!(f.charged, 2 * f.steps.len() as u64);
            assert_eq!(
                (o.episode_length, o.episode_return),
                (f.episode_length, f.episode_return)
            );
            assert_eq!(o.steps.len(), 1);
            assert_eq!(o.charged, 2);
            let k = demo_sampled_step(f.env_seed, f.steps.len());
            assert_eq!(o.steps[0], f.steps[k]);
        }
        // The cap holds even for an environment that would go on.
        let capped = roll_out_demonstration(
            env.as_mut(),
            expert.as_ref(),
            spec(1, DemoMode::Full),
            1,
            7,
            None,
        )
        .unwrap();
        assert_eq!(capped[0].steps.len(), 7);
    }

    #[test]
    fn a_subsampled_demonstration_delivers_every_kth_step_of_the_full_episode_from_its_phase() {
        let mut env = make_env("cartpole").unwrap();
        let expert = make_expert("cartpole").unwrap();
        let mut roll = |mode, affordable| {
            roll_out_demonstration(
                env.as_mut(),
                expert.as_ref(),
                spec(4, mode),
                3,
                500,
                affordable,
            )
        };
        let full = roll(DemoMode::Full, None).unwrap();
        let sub = roll(DemoMode::Subsampled { every: 20 }, None).unwrap();
        let mut phases = std::collections::HashSet::new();
        for (f, s) in full.iter().zip(&sub) {
            let phase = demo_sampled_step(f.env_seed, 20);
            phases.insert(phase);
            let want: Vec<&DemoStep> = f
                .steps
                .iter()
                .filter(|d| d.t as usize % 20 == phase)
                .collect();
            assert!(!want.is_empty());
            assert_eq!(s.steps.iter().collect::<Vec<_>>(), want);
            assert_eq!(s.charged, 3 * want.len() as u64);
            assert_eq!(
                (s.episode_length, s.episode_return),
                (f.episode_length, f.episode_return)
            );
        }
        assert!(
            phases.len() > 1,
            "the phase is drawn per episode: {phases:?}"
        );
        // Every state is the full demonstration; an interval of 0 is refused.
        let every = roll(DemoMode::Subsampled { every: 1 }, None).unwrap();
        assert_eq!(every, full);
        assert!(matches!(
            roll(DemoMode::Subsampled { every: 0 }, None),
            Err(DemoError::Mode(_))
        ));
        // It stops as soon as it would deliver more than can be paid for.
        let states: u64 = sub.iter().map(|t| t.steps.len() as u64).sum();
        assert_eq!(
            roll(DemoMode::Subsampled { every: 20 }, Some(states)).as_ref(),
            Ok(&sub)
        );
        assert_eq!(
            roll(DemoMode::Subsampled { every: 20 }, Some(states - 1)),
            Err(DemoError::Unaffordable {
                affordable: states - 1
            })
        );
    }

    fn spec(episodes: u32, mode: DemoMode) -> DemoSpec {
        DemoSpec {
            episodes,
            seed: 11,
            mode,
        }
    }

    #[test]
    fn an_unaffordable_demonstration_stops_once_it_delivers_more_than_can_be_paid_for() {
        let mut env = make_env("cartpole").unwrap();
        let expert = make_expert("cartpole").unwrap();
        let full = spec(3, DemoMode::Full);
        let all =
            roll_out_demonstration(env.as_mut(), expert.as_ref(), full, 1, 500, None).unwrap();
        let states: u64 = all.iter().map(|t| t.steps.len() as u64).sum();
        // Exactly affordable: delivered whole.
        let exact =
            roll_out_demonstration(env.as_mut(), expert.as_ref(), full, 1, 500, Some(states));
        assert_eq!(exact.as_ref(), Ok(&all));
        // One state short: refused, and the expert was asked about at most one state too many.
        struct Counting<'a>(&'a dyn crate::Expert, std::sync::atomic::AtomicU64);
        impl crate::Expert for Counting<'_> {
            fn observation_space(&self) -> &crate::Space {
                self.0.observation_space()
            }
            fn action_space(&self) -> &crate::Space {
                self.0.action_space()
            }
            fn act(&self, obs: &[f32]) -> crate::Action {
                self.1.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                self.0.act(obs)
            }
        }
        let counting = Counting(expert.as_ref(), std::sync::atomic::AtomicU64::new(0));
        let short = roll_out_demonstration(env.as_mut(), &counting, full, 1, 500, Some(10));
        assert_eq!(short, Err(DemoError::Unaffordable { affordable: 10 }));
        assert_eq!(counting.1.into_inner(), 11);
        // One state per episode costs one state each, however long the episodes are.
        let one = spec(3, DemoMode::OneStatePerEpisode);
        assert!(
            roll_out_demonstration(env.as_mut(), expert.as_ref(), one, 1, 500, Some(3)).is_ok()
        );
        assert_eq!(
            roll_out_demonstration(env.as_mut(), expert.as_ref(), one, 1, 500, Some(2)),
            Err(DemoError::Unaffordable { affordable: 2 })
        );
    }
}
