//! DAgger (seed 003, Algorithm 1): round 0 buys full expert trajectories; round `j` rolls out the
//! mixture in which the expert acts with probability `beta_j` at each step, labels every visited state
//! with the expert, aggregates and refits.
//!
//! A step where the expert acts needs its label at once, so that state is bought then (one
//! interactive annotation); the other visited states are bought together when the rollout ends. Each
//! visited state is paid exactly once.

use rand::Rng;
use stagger_core::{AnnotationKind, Model};

use crate::annotator::DemoMode;
use crate::config::{DaggerConfig, Selection};
use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Runs DAgger rounds until the budget is spent; returns (through the session) the last policy or
/// the best one on validation rollouts.
pub fn run(s: &mut Session<'_>, cfg: &DaggerConfig) -> Result<(), LearnerError> {
    let mut best: Option<(f64, Box<dyn Model>)> = None;
    if cfg.initial_demos > 0
        && let Some(trajectories) = s.demonstrate(cfg.initial_demos, DemoMode::Full)?
    {
        let new: usize = trajectories.iter().map(|t| t.steps.len()).sum();
        s.learn(new as u64)?;
        consider(s, cfg, &mut best)?;
    }
    let mut round = 0u32;
    while !s.stopped() {
        if s.affordable(AnnotationKind::Interactive) == 0 {
            s.stop(StopReason::BudgetSpent);
            break;
        }
        round += 1;
        let beta = cfg.schedule.beta(round);
        let new = mixture_round(s, beta)?;
        if new > 0 {
            s.learn(new)?;
            consider(s, cfg, &mut best)?;
        }
    }
    if let Some((_, model)) = best {
        s.set_model(model);
    }
    Ok(())
}

/// Keeps a checkpoint of the current policy when it is the best on validation so far.
fn consider(
    s: &mut Session<'_>,
    cfg: &DaggerConfig,
    best: &mut Option<(f64, Box<dyn Model>)>,
) -> Result<(), LearnerError> {
    if cfg.selection != Selection::BestOnValidation {
        return Ok(());
    }
    let candidate = s.model().boxed_clone();
    let score = s.validate(candidate.as_ref(), cfg.validation_episodes)?;
    if best.as_ref().is_none_or(|(b, _)| score > *b) {
        *best = Some((score, candidate));
    }
    Ok(())
}

/// One rollout of the mixture; returns how many states were bought.
fn mixture_round(s: &mut Session<'_>, beta: f64) -> Result<u64, LearnerError> {
    let (episode, mut obs) = s.reset_episode()?;
    let mut pending = Vec::new();
    let mut bought = 0u64;
    for t in 0..s.horizon() as u32 {
        let expert_acts = beta >= 1.0 || (beta > 0.0 && s.rng().random::<f64>() < beta);
        let action = if expert_acts {
            match s.annotate(vec![(obs.clone(), t, episode)])? {
                Some(mut a) => {
                    bought += 1;
                    a.remove(0)
                }
                None => return Ok(bought),
            }
        } else {
            pending.push((obs.clone(), t, episode));
            s.policy_act(&obs)
        };
        let step = s.env_step(&action)?;
        if step.done() {
            break;
        }
        obs = step.obs;
    }
    let affordable = s.affordable(AnnotationKind::Interactive) as usize;
    let truncated = pending.len() > affordable;
    pending.truncate(affordable);
    let n = pending.len() as u64;
    if n > 0 && s.annotate(pending)?.is_some() {
        bought += n;
    }
    if truncated {
        s.stop(StopReason::BudgetSpent);
    }
    Ok(bought)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use stagger_core::AnnotationKind;

    use super::super::testkit::{self, H, UNIT};
    use crate::annotator::Annotator;
    use crate::config::{BetaSchedule, DaggerConfig, Selection};

    fn steps_per_episode(data: &stagger_core::Dataset) -> BTreeMap<u64, Vec<u32>> {
        let mut m: BTreeMap<u64, Vec<u32>> = BTreeMap::new();
        for i in &data.items {
            m.entry(i.episode).or_default().push(i.t);
        }
        m
    }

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
        // Round 1 is the expert's own rollout: all H states, each bought when the expert acted.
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

    #[test]
    fn round_zero_is_offline_and_best_on_validation_returns_a_policy() {
        let cfg = DaggerConfig {
            initial_demos: 2,
            schedule: BetaSchedule::Exponential { p: 0.5 },
            selection: Selection::BestOnValidation,
            validation_episodes: 3,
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
}
