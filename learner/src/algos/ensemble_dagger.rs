//! Bootstrap-DAgger (BD-K) and MFTPL-P (MP-K(m)): DAgger with an ensemble of K policies (built by
//! the run's setup as a [`crate::policies::Ensemble`], resampled by bootstrap or perturbed with pool
//! states). Every round rolls the ensemble out once, acting with a uniformly drawn member at every
//! step, buys the labels of one state every `k` steps from a uniformly drawn offset (the papers' 50
//! labels per 1000-step rollout), aggregates and refits every member. There is no offline round:
//! the first rollout acts with the unfitted members, as in the papers' plots, whose annotation axis
//! starts at 0.
//!
//! MFTPL-P's pool of perturbation states is either given (a file) or bought first: `demos:N`
//! buys N full expert trajectories at the offline price, used only as the pool.

use rand::Rng;
use stagger_core::AnnotationKind;

use super::labelled_rollout::{Actor, labelled_rollout};
use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Runs rounds until the budget is spent; `interval` is the `k` of "one label every k steps".
pub fn run(s: &mut Session<'_>, interval: usize) -> Result<(), LearnerError> {
    let interval = interval.max(1);
    while !s.stopped() {
        if s.affordable(AnnotationKind::Interactive) == 0 {
            s.stop(StopReason::BudgetSpent);
            break;
        }
        let offset = s.rng().random_range(0..interval);
        let new = labelled_rollout(
            s,
            |s, _, obs| Actor::Learner(s.policy_sample(obs)),
            |t| t % interval == offset,
        )?;
        if new > 0 {
            s.learn(new)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use stagger_core::{AnnotationKind, Model};

    use super::super::testkit::{self, Memo, Options, UNIT, steps_per_episode};
    use crate::annotator::Annotator;
    use crate::policies::{Combine, Ensemble, Resample};

    fn ensemble(k: usize) -> Box<dyn Model> {
        let members: Vec<Box<dyn Model>> = (0..k)
            .map(|i| {
                Box::new(Memo {
                    bias: Some(i % 3),
                    ..Memo::default()
                }) as Box<dyn Model>
            })
            .collect();
        Box::new(Ensemble::new(members, Resample::Bootstrap, Combine::Mean, 7).unwrap())
    }

    #[test]
    fn labels_one_state_every_k_steps_from_an_offset_and_pays_each_once() {
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with_options(&mut ann, 40, 3, Options::model(ensemble(5)), |s| {
            super::run(s, 3)
        })
        .unwrap();
        assert_eq!(out.tally.offline, 0);
        assert_eq!(out.tally.interactive, 40);
        assert!(out.tally.matches(&ann.usage().unwrap()));
        assert!(
            out.data
                .items
                .iter()
                .all(|i| i.kind == AnnotationKind::Interactive)
        );
        let per = steps_per_episode(&out.data);
        let mut offsets = std::collections::BTreeSet::new();
        for ts in per.values() {
            // One offset per rollout, then every third step.
            assert!(ts[0] < 3, "{ts:?}");
            assert!(ts.windows(2).all(|w| w[1] == w[0] + 3), "{ts:?}");
            offsets.insert(ts[0]);
        }
        assert!(
            offsets.len() > 1,
            "the offset is drawn per rollout: {offsets:?}"
        );
        // One request per rollout that bought anything (its labels are bought together, in
        // batches of at most 4).
        let batches: u64 = per.values().map(|ts| ts.len().div_ceil(4) as u64).sum();
        assert_eq!(ann.requests(), batches);
    }

    #[test]
    fn the_same_seed_gives_the_same_run() {
        let run = |seed| {
            let mut ann = testkit::annotator(UNIT, 1_000);
            let out =
                testkit::run_with_options(&mut ann, 30, seed, Options::model(ensemble(3)), |s| {
                    super::run(s, 2)
                })
                .unwrap();
            (out.curve, out.data)
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5).1, run(6).1);
    }
}
