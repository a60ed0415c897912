//! The expert's recoverability `mu`: how much one wrong step costs when the expert acts before and
//! after it. Stagger's and DAgger's bounds pay `mu H` where behaviour cloning pays `H^2`; `mu` is
//! `max over s, a of V^E(s) - Q^E(s, a)` (in reward: the return the expert loses by taking `a`
//! once at `s` and acting itself ever after).
//!
//! Estimated by Monte Carlo on the expert's own state distribution, with common random numbers: a
//! state is the one at a uniformly drawn step `t` of an expert episode reset with its own seed; each
//! deviation (every other action of a discrete space, `box_actions` uniform draws inside a bounded
//! box) is a second episode reset with the same seed, the expert's recorded actions replayed up to
//! `t` (so the same state), the deviation at `t`, the expert after it. The gap is the reference
//! episode's return from `t` on minus the deviation's, one sample of `V^E(s_t) - Q^E(s_t, a)` whose
//! environment randomness after `t` starts from the same generator state in both (exactly the same
//! draws when the deviation does not change how many the environment takes). A state's gap is its
//! worst deviation's. The estimate reports the maximum and the 95th percentile of the states' gaps,
//! each with a seeded percentile-bootstrap 95 % interval over the states; the maximum of a sample
//! can only miss worse states, so it is a lower estimate of `mu`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::env::Env;
use crate::evaluate::{EvalError, quantile};
use crate::expert::Expert;
use crate::seed::{derive_seed, eval_episode_seed};
use crate::space::{Action, Space};

/// The stream tag of the recoverability estimate's own draws (steps and box deviations).
const STREAM: u64 = 11;

/// How the estimate is drawn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecoverabilityConfig {
    /// States sampled (one per expert episode).
    pub states: usize,
    /// Deviations per state in a box action space (a discrete space tries every other action).
    pub box_actions: usize,
    /// Seed of the episodes, the steps and the deviations.
    pub seed: u64,
    /// Bootstrap resamples of the intervals.
    pub resamples: usize,
}

impl Default for RecoverabilityConfig {
    fn default() -> Self {
        Self {
            states: 200,
            box_actions: 8,
            seed: 0,
            resamples: 2000,
        }
    }
}

/// A statistic of the states' gaps with its interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GapStatistic {
    /// The statistic of the sampled states.
    pub value: f64,
    /// Lower end of its 95 % bootstrap interval.
    pub lo: f64,
    /// Upper end of its 95 % bootstrap interval.
    pub hi: f64,
}

/// The estimate of `mu`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Recoverability {
    /// States sampled.
    pub states: usize,
    /// Deviation episodes run.
    pub deviations: usize,
    /// The largest gap of a state (the estimate of `mu`).
    pub max: GapStatistic,
    /// The 95th percentile of the states' gaps.
    pub p95: GapStatistic,
    /// The mean of the states' gaps.
    pub mean: f64,
    /// Each state's gap, in sampling order.
    pub gaps: Vec<f64>,
}

/// One episode: reset with `seed`, `prefix` replayed, then `first` (if any), then the expert until
/// the episode ends. Returns the actions taken and the rewards of each step.
fn episode(
    env: &mut dyn Env,
    expert: &dyn Expert,
    seed: u64,
    prefix: &[Action],
    first: Option<&Action>,
) -> Result<(Vec<Action>, Vec<f64>), EvalError> {
    let mut obs = env.reset(seed)?;
    let (mut actions, mut rewards) = (Vec::new(), Vec::new());
    let mut deviated = first.is_none();
    loop {
        let t = actions.len();
        let action = if t < prefix.len() {
            prefix[t].clone()
        } else if !deviated {
            deviated = true;
            first.cloned().expect("a deviation")
        } else {
            expert.act(&obs)
        };
        let step = env.step(&action)?;
        actions.push(action);
        rewards.push(step.reward);
        if step.done() {
            return Ok((actions, rewards));
        }
        obs = step.obs;
    }
}

/// The deviations tried at a state where the expert takes `taken`.
fn deviations(space: &Space, taken: &Action, n: usize, rng: &mut ChaCha8Rng) -> Vec<Action> {
    match space {
        Space::Discrete { n: k } => (0..*k)
            .map(Action::Discrete)
            .filter(|a| a != taken)
            .collect(),
        Space::Box { low, high } => {
            if low.iter().chain(high).any(|v| !v.is_finite()) {
                return Vec::new();
            }
            (0..n)
                .map(|_| {
                    Action::Continuous(
                        low.iter()
                            .zip(high)
                            .map(|(&l, &h)| if l < h { rng.random_range(l..=h) } else { l })
                            .collect(),
                    )
                })
                .collect()
        }
    }
}

/// The statistic `f` of `gaps` and its percentile-bootstrap 95 % interval.
fn statistic(gaps: &[f64], f: impl Fn(&[f64]) -> f64, resamples: usize, seed: u64) -> GapStatistic {
    let mut sorted = gaps.to_vec();
    sorted.sort_by(f64::total_cmp);
    let value = f(&sorted);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut stats: Vec<f64> = (0..resamples.max(1))
        .map(|_| {
            let mut r: Vec<f64> = (0..gaps.len())
                .map(|_| gaps[rng.random_range(0..gaps.len())])
                .collect();
            r.sort_by(f64::total_cmp);
            f(&r)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    GapStatistic {
        value,
        lo: quantile(&stats, 0.025),
        hi: quantile(&stats, 0.975),
    }
}

/// Estimates the recoverability of `expert` in `env` (see the module documentation). Fails when the
/// environment fails, when the expert's action space has nothing to deviate to (one discrete
/// action, an unbounded box) or when no state was asked for.
pub fn estimate(
    env: &mut dyn Env,
    expert: &dyn Expert,
    config: &RecoverabilityConfig,
) -> Result<Recoverability, EvalError> {
    if config.states == 0 {
        return Err(EvalError::Empty("no state to sample"));
    }
    let space = env.action_space().clone();
    let mut gaps = Vec::with_capacity(config.states);
    let mut runs = 0;
    for i in 0..config.states {
        let seed = eval_episode_seed(config.seed, i as u64);
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(config.seed, STREAM, i as u64));
        let (actions, rewards) = episode(env, expert, seed, &[], None)?;
        let t = rng.random_range(0..actions.len());
        let from_t = |r: &[f64]| r[t..].iter().sum::<f64>();
        let reference = from_t(&rewards);
        let tried = deviations(&space, &actions[t], config.box_actions, &mut rng);
        if tried.is_empty() {
            return Err(EvalError::Invalid(format!(
                "no deviation to try in the action space {space:?}"
            )));
        }
        let mut worst = f64::NEG_INFINITY;
        for a in &tried {
            let (_, r) = episode(env, expert, seed, &actions[..t], Some(a))?;
            worst = worst.max(reference - from_t(&r));
            runs += 1;
        }
        gaps.push(worst);
    }
    let resample_seed = derive_seed(config.seed, STREAM, u64::MAX);
    let max = statistic(
        &gaps,
        |v| *v.last().expect("a gap"),
        config.resamples,
        resample_seed,
    );
    let p95 = statistic(
        &gaps,
        |v| quantile(v, 0.95),
        config.resamples,
        resample_seed ^ 1,
    );
    let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
    Ok(Recoverability {
        states: gaps.len(),
        deviations: runs,
        max,
        p95,
        mean,
        gaps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry;

    fn estimate_of(name: &str, states: usize) -> Recoverability {
        let mut env = registry::make_env(name).unwrap();
        let expert = registry::make_expert(name).unwrap();
        let config = RecoverabilityConfig {
            states,
            seed: 3,
            ..RecoverabilityConfig::default()
        };
        estimate(env.as_mut(), expert.as_ref(), &config).unwrap()
    }

    #[test]
    fn on_xor_a_mistake_costs_every_remaining_step() {
        // The expert never recovers: a wrong press at step t loses the T - t steps from t on, so
        // mu = T = 10 (a mistake at the first step).
        let r = estimate_of("xor", 200);
        let horizon = registry::horizon("xor").unwrap() as f64;
        assert_eq!(r.max.value, horizon);
        assert!(
            r.gaps
                .iter()
                .all(|g| (1.0..=horizon).contains(g) && g.fract() == 0.0)
        );
        assert!(r.max.lo <= r.max.value && r.max.value <= r.max.hi);
        assert!(
            r.mean > 4.0 && r.mean < 7.0,
            "uniform t: mean about 5.5, {}",
            r.mean
        );
        assert_eq!(r, estimate_of("xor", 200), "same seed, same estimate");
    }

    #[test]
    fn on_xor_feedback_a_mistake_costs_one_step() {
        let r = estimate_of("xor-feedback", 100);
        assert!(r.gaps.iter().all(|&g| g == 1.0), "{:?}", r.gaps);
        assert_eq!((r.max.value, r.max.lo, r.max.hi), (1.0, 1.0, 1.0));
        assert_eq!((r.p95.value, r.mean), (1.0, 1.0));
    }

    #[test]
    fn on_the_hybrid_toy_the_good_states_do_not_recover_and_the_recovery_states_do() {
        // A wrong action in a good state leads to the absorbing bad state: the whole remaining
        // return is lost, up to the expert's return from the start (92.4 over 20 episodes). In a
        // recovery state the expert is back in a good state two steps later: 1 or 2 lost.
        let r = estimate_of("hybrid-toy", 60);
        assert!((85.0..=100.0).contains(&r.max.value), "{:?}", r.max);
        assert!(r.p95.value > 50.0, "{:?}", r.p95);
        let small = r.gaps.iter().filter(|&&g| g <= 2.0).count();
        assert!(
            small > 0 && r.gaps.iter().all(|&g| g >= 1.0),
            "{:?}",
            r.gaps
        );
        assert!(
            r.gaps.iter().all(|&g| g <= 2.0 || g >= 3.0),
            "a gap is a recovery's (at most 2) or a lost episode's: {:?}",
            r.gaps
        );
    }

    #[test]
    fn an_action_space_with_nothing_to_deviate_to_is_an_error() {
        let mut env = registry::make_env("xor").unwrap();
        let expert = registry::make_expert("xor").unwrap();
        let none = RecoverabilityConfig {
            states: 0,
            ..RecoverabilityConfig::default()
        };
        assert!(estimate(env.as_mut(), expert.as_ref(), &none).is_err());
        let space = Space::Box {
            low: vec![f32::NEG_INFINITY],
            high: vec![1.0],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(deviations(&space, &Action::Continuous(vec![0.0]), 4, &mut rng).is_empty());
        let bounded = Space::Box {
            low: vec![-1.0, 2.0],
            high: vec![1.0, 2.0],
        };
        let d = deviations(&bounded, &Action::Continuous(vec![0.0, 2.0]), 4, &mut rng);
        assert_eq!(d.len(), 4);
        assert!(d.iter().all(|a| bounded.check_action(a).is_ok()), "{d:?}");
    }
}
