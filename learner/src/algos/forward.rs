//! Forward Training (seed 003, 2.2.1): a non-stationary policy `pi_1..pi_H` (the run's setup builds
//! a [`crate::policies::PerStep`]). Iteration `t` rolls out `pi_1..pi_{t-1}` for `t - 1` steps,
//! `rollouts` times, buys the expert's label of each step-`t` state, and fits `pi_t` on those
//! states only; `H` iterations. An episode that ends before step `t` buys nothing and is redrawn;
//! when no episode reaches step `t` in [`MAX_REDRAWS`] tries, the run finishes (the policies before
//! never get there, so no later step can be trained on the learner's own states).

use stagger_core::AnnotationKind;

use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Episodes drawn in a row without reaching the iteration's step before the run finishes.
pub const MAX_REDRAWS: usize = 1000;

/// Runs the `H` iterations (or until the budget is spent).
pub fn run(s: &mut Session<'_>, rollouts: u32) -> Result<(), LearnerError> {
    for t in 0..s.horizon() {
        let mut states = Vec::with_capacity(rollouts as usize);
        for _ in 0..rollouts {
            match reach(s, t)? {
                Some(state) => states.push(state),
                None => {
                    s.stop(StopReason::Finished);
                    break;
                }
            }
        }
        if states.is_empty() {
            break;
        }
        let affordable = s.affordable(AnnotationKind::Interactive) as usize;
        if states.len() > affordable {
            states.truncate(affordable);
            s.stop(StopReason::BudgetSpent);
        }
        let n = states.len() as u64;
        if n == 0 || s.annotate(states)?.is_none() {
            break;
        }
        s.learn(n)?;
        if s.stopped() {
            break;
        }
    }
    s.stop(StopReason::Finished);
    Ok(())
}

/// The state at step `t` (0-based) of a fresh rollout of the policies of steps `0..t`, with its
/// step and episode; `None` after [`MAX_REDRAWS`] episodes that all ended before it.
fn reach(s: &mut Session<'_>, t: usize) -> Result<Option<(Vec<f32>, u32, u64)>, LearnerError> {
    for _ in 0..MAX_REDRAWS {
        if let Some((obs, episode)) = s.roll_to(t)? {
            return Ok(Some((obs, t as u32, episode)));
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use stagger_core::{AnnotationKind, Model};

    use super::super::testkit::{self, H, Memo, Options, UNIT};
    use crate::annotator::Annotator;
    use crate::policies::PerStep;
    use crate::run_loop::StopReason;

    fn per_step() -> Box<dyn Model> {
        Box::new(PerStep::new(Box::new(Memo::default()), H))
    }

    #[test]
    fn iteration_t_buys_the_step_t_states_of_rollouts_of_the_earlier_policies() {
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with_options(&mut ann, 1_000, 2, Options::model(per_step()), |s| {
            super::run(s, 2)
        })
        .unwrap();
        // H iterations of 2 rollouts, one label each: 2H interactive labels, then finished.
        assert_eq!(out.stop, StopReason::Finished);
        assert_eq!(out.tally.interactive, 2 * H as u64);
        assert_eq!(out.tally.offline, 0);
        assert!(out.tally.matches(&ann.usage().unwrap()));
        let ts: Vec<u32> = out.data.items.iter().map(|i| i.t).collect();
        let expected: Vec<u32> = (0..H as u32).flat_map(|t| [t, t]).collect();
        assert_eq!(ts, expected);
        // Each label comes from its own episode (a rollout to step t buys only that state).
        let mut episodes: Vec<u64> = out.data.items.iter().map(|i| i.episode).collect();
        episodes.dedup();
        assert_eq!(episodes.len(), out.data.len());
        assert!(
            out.data
                .items
                .iter()
                .all(|i| i.kind == AnnotationKind::Interactive)
        );
        // Step t's policy was trained on the step-t labels: it repeats them at step t.
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        for i in &out.data.items {
            assert_eq!(out.model.act_at(i.t as usize, &i.state, &mut rng), i.action);
        }
    }

    #[test]
    fn a_small_budget_stops_after_the_affordable_iterations() {
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with_options(&mut ann, 5, 2, Options::model(per_step()), |s| {
            super::run(s, 2)
        })
        .unwrap();
        assert_eq!(out.tally.interactive, 5);
        assert_eq!(out.stop, StopReason::BudgetSpent);
    }
}
