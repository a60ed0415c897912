//! DAgger (seed 003, Algorithm 1): round 0 buys full expert trajectories; round `j` rolls out the
//! mixture in which the expert acts with probability `beta_j` at each step, labels every visited state
//! with the expert, aggregates and refits.
//!
//! A step where the expert acts needs its label at once, so that state is bought then (one
//! interactive annotation); the other visited states are bought together when the rollout ends. Each
//! visited state is paid exactly once. With `label_every = K` only one state the learner acted in
//! every K steps is bought, from an offset drawn per rollout, as the Bootstrap-DAgger paper's code
//! runs DAgger (with no offline round and no mixing: `initial_demos = 0`, the default schedule).

use rand::Rng;
use stagger_core::AnnotationKind;

use super::labelled_rollout::{Actor, labelled_rollout};
use crate::annotator::DemoMode;
use crate::config::DaggerConfig;
use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Runs DAgger rounds until the budget is spent: round 0 buys `initial_demos` expert trajectories
/// offline, round `j >= 1` rolls out the mixture `beta * expert + (1 - beta) * pi_{j-1}`
/// `rollouts` times, buys a label for every visited state and refits. With round 0, round 0 is the
/// schedule's first round (the expert's own trajectories, `beta_1 = 1`), so round `j` uses
/// `beta_{j+1}`; the default schedule (`none`) never mixes: seed 003's Algorithm 1.
pub fn run(s: &mut Session<'_>, cfg: &DaggerConfig) -> Result<(), LearnerError> {
    let offset = if cfg.initial_demos > 0 {
        match s.demonstrate(cfg.initial_demos, DemoMode::Full)? {
            Some(trajectories) => {
                let new: usize = trajectories.iter().map(|t| t.steps.len()).sum();
                s.learn(new as u64)?;
            }
            None => return Ok(()),
        }
        1
    } else {
        0
    };
    let mut round = 0u32;
    while !s.stopped() {
        if s.affordable(AnnotationKind::Interactive) == 0 {
            s.stop(StopReason::BudgetSpent);
            break;
        }
        round += 1;
        let beta = cfg.schedule.beta(round + offset);
        let mut new = 0;
        for _ in 0..cfg.rollouts {
            if s.stopped() {
                break;
            }
            new += mixture_rollout(s, beta, cfg.label_every)?;
        }
        if new > 0 {
            s.learn(new)?;
            s.checkpoint()?;
        }
    }
    Ok(())
}

/// One rollout of the mixture, every visited state labelled (or, with `every = Some(K)`, one of the
/// learner's states every K steps from an offset drawn now); returns how many states were bought.
fn mixture_rollout(
    s: &mut Session<'_>,
    beta: f64,
    every: Option<usize>,
) -> Result<u64, LearnerError> {
    let (every, offset) = match every {
        Some(k) if k > 1 => (k, s.rng().random_range(0..k)),
        _ => (1, 0),
    };
    labelled_rollout(
        s,
        |s, t, obs| {
            if beta >= 1.0 || (beta > 0.0 && s.rng().random::<f64>() < beta) {
                Actor::Expert
            } else {
                Actor::Learner(s.policy_act(t, obs))
            }
        },
        |t| t % every == offset,
    )
}

#[cfg(test)]
mod tests {
    use stagger_core::AnnotationKind;

    use super::super::testkit::{self, H, UNIT, steps_per_episode};
    use crate::annotator::Annotator;
    use crate::config::{BetaSchedule, DaggerConfig};

    #[test]
    fn labels_every_visited_state_and_pays_each_once() {
        let cfg = DaggerConfig {
            initial_demos: 0,
            schedule: BetaSchedule::FirstRound,
            ..DaggerConfig::default()
        };
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with(&mut ann, 60, 4, |s| super::run(s, &cfg)).unwrap();
        assert_eq!(out.tally.offline, 0);
        assert_eq!(out.tally.interactive as usize, out.data.len());
        assert!(out.tally.matches(&ann.usage().unwrap()));
        let per = steps_per_episode(&out.data);
        // Without round 0, round 1 is the expert's own rollout: all H states, each bought when the
        // expert acted.
        assert_eq!(
            per.values().next().unwrap(),
            &(0..H as u32).collect::<Vec<_>>()
        );
        // Every rollout is labelled on all its visited states 0..len (the last may be cut by budget).
        for ts in per.values() {
            assert_eq!(ts, &(0..ts.len() as u32).collect::<Vec<_>>());
        }
        assert!(
            out.data
                .items
                .iter()
                .all(|i| i.kind == AnnotationKind::Interactive)
        );
    }

    /// Requests a run makes: one per demonstration, and per interactive rollout one per state the
    /// expert acted at plus the batches (of at most 4 in the testkit) of the learner's states.
    fn learner_rollout_requests(data: &stagger_core::Dataset) -> u64 {
        steps_per_episode(&stagger_core::Dataset {
            items: data
                .items
                .iter()
                .filter(|i| i.kind == AnnotationKind::Interactive)
                .cloned()
                .collect(),
        })
        .values()
        .map(|ts| ts.len().div_ceil(4) as u64)
        .sum()
    }

    #[test]
    fn by_default_the_first_interactive_round_rolls_out_the_learner() {
        // Seed 003's Algorithm 1: round 0 offline, then rollouts of the previous policy with no
        // mixing, so no state of round 1 is labelled as the expert acts (that would be a second
        // expert trajectory, bought interactively).
        let mut ann = testkit::annotator(UNIT, 1_000);
        let cfg = DaggerConfig::default();
        let out = testkit::run_with(&mut ann, 2 * H as u64, 4, |s| super::run(s, &cfg)).unwrap();
        assert_eq!(out.tally.offline, H as u64);
        assert!(out.tally.interactive > 0);
        assert_eq!(ann.requests(), 1 + learner_rollout_requests(&out.data));
        // The old behaviour: schedule `first` counted from round 1 made round 1 the expert's.
        let mut ann = testkit::annotator(UNIT, 1_000);
        let cfg = DaggerConfig {
            schedule: BetaSchedule::Exponential { p: 0.0 },
            ..DaggerConfig::default()
        };
        let out = testkit::run_with(&mut ann, 2 * H as u64, 4, |s| super::run(s, &cfg)).unwrap();
        // exp:0 gives beta_1 = 1, beta_2 = 0: with round 0 as the first round, round 1 is the learner's.
        assert_eq!(ann.requests(), 1 + learner_rollout_requests(&out.data));
    }

    #[test]
    fn round_zero_is_offline_then_rounds_of_several_rollouts() {
        let cfg = DaggerConfig {
            initial_demos: 2,
            schedule: BetaSchedule::Exponential { p: 0.5 },
            rollouts: 3,
            label_every: None,
        };
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with(&mut ann, 50, 4, |s| super::run(s, &cfg)).unwrap();
        assert_eq!(out.tally.offline, 2 * H as u64);
        assert_eq!(out.tally.cost(), 50);
        let first_interactive = out
            .data
            .items
            .iter()
            .position(|i| i.kind == AnnotationKind::Interactive)
            .unwrap();
        assert_eq!(first_interactive, 2 * H);
        assert!(out.tally.matches(&ann.usage().unwrap()));
    }

    #[test]
    fn the_bootstrap_dagger_codes_dagger_labels_one_state_every_k_steps_cold() {
        // No offline round, no mixing, one state every 3 steps from an offset per rollout.
        let cfg = DaggerConfig {
            initial_demos: 0,
            label_every: Some(3),
            ..DaggerConfig::default()
        };
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with(&mut ann, 40, 3, |s| super::run(s, &cfg)).unwrap();
        assert_eq!((out.tally.offline, out.tally.interactive), (0, 40));
        assert!(out.tally.matches(&ann.usage().unwrap()));
        let per = steps_per_episode(&out.data);
        let mut offsets = std::collections::BTreeSet::new();
        for ts in per.values() {
            assert!(ts[0] < 3, "{ts:?}");
            assert!(ts.windows(2).all(|w| w[1] == w[0] + 3), "{ts:?}");
            offsets.insert(ts[0]);
        }
        assert!(offsets.len() > 1, "one offset per rollout: {offsets:?}");
        // The learner acted at every step: each rollout's labels are bought together at its end.
        assert_eq!(ann.requests(), learner_rollout_requests(&out.data));
        // Every state, as before, when K is 1 or unset: the same run, draw for draw.
        let dense = |every| {
            let cfg = DaggerConfig {
                label_every: every,
                ..DaggerConfig::default()
            };
            let mut ann = testkit::annotator(UNIT, 1_000);
            testkit::run_with(&mut ann, 2 * H as u64, 4, |s| super::run(s, &cfg))
                .unwrap()
                .data
        };
        assert_eq!(dense(None), dense(Some(1)));
    }
}
