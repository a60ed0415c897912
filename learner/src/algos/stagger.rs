//! Stagger (state-wise DAgger): per round, draw `t` uniformly in `1..=H`, roll the current policy out
//! to step `t` (if the episode ends first, draw a fresh episode and `t`: nothing is bought), buy the
//! expert's label of that one state, aggregate and refit.
//!
//! The returned policy is the last refit, as in the papers' code, or (`--stagger-output mixture`) the
//! theory's uniform mixture of the iterates `pi_1..pi_N`, one drawn per episode, which the session
//! keeps and evaluates (see [`SessionParts::mixture_of_iterates`](crate::run_loop::SessionParts)).

use stagger_core::AnnotationKind;

use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Runs Stagger rounds until the budget cannot pay for another interactive label.
pub fn run(s: &mut Session<'_>) -> Result<(), LearnerError> {
    while !s.stopped() {
        if s.affordable(AnnotationKind::Interactive) == 0 {
            s.stop(StopReason::BudgetSpent);
            break;
        }
        let (state, t, episode) = draw_state(s)?;
        match s.annotate(vec![(state, t, episode)])? {
            Some(_) => s.learn(1)?,
            None => break,
        }
    }
    Ok(())
}

/// The state at a uniformly drawn step `t` of a fresh rollout of the current policy, with its time
/// index (0-based) and episode. Episodes that end before `t` are discarded and redrawn; `t = 1` (the
/// reset state) always exists, so this terminates.
pub fn draw_state(s: &mut Session<'_>) -> Result<(Vec<f32>, u32, u64), LearnerError> {
    loop {
        let t = s.draw_step();
        if let Some((obs, episode)) = s.roll_to(t - 1)? {
            return Ok((obs, (t - 1) as u32, episode));
        }
    }
}

#[cfg(test)]
mod tests {
    use stagger_core::AnnotationKind;

    use super::super::testkit::{self, UNIT};
    use crate::annotator::Annotator;
    use crate::run_loop::StopReason;

    #[test]
    fn buys_exactly_one_interactive_state_per_round_and_nothing_for_early_endings() {
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with(&mut ann, 30, 5, super::run).unwrap();
        assert_eq!(out.tally.interactive, 30);
        assert_eq!(out.tally.offline, 0);
        assert_eq!(out.tally.cost(), 30);
        assert_eq!(out.stop, StopReason::BudgetSpent);
        // One request per round: the discarded early-ending episodes bought nothing.
        assert_eq!(ann.requests(), 30);
        assert!(out.tally.matches(&ann.usage().unwrap()));
        assert_eq!(out.data.len(), 30);
        assert!(
            out.data
                .items
                .iter()
                .all(|i| i.kind == AnnotationKind::Interactive)
        );
        assert!(out.data.items.iter().all(|i| (i.t as usize) < testkit::H));
        // Rounds draw fresh episodes; at least some were redrawn because the random early policy
        // made a mistake before the drawn step.
        let max_episode = out.data.items.iter().map(|i| i.episode).max().unwrap();
        assert!(max_episode + 1 > 30, "episodes used: {}", max_episode + 1);
        // Every 5 annotations one evaluation, starting at 5.
        let costs: Vec<u64> = out.curve.iter().map(|p| p.cost).collect();
        assert_eq!(costs, vec![5, 10, 15, 20, 25, 30]);
        // More labels, a better memorising learner (the random first policy errs often).
        assert!(
            out.final_eval.mean >= out.curve[0].eval.mean,
            "{:?}",
            out.curve
        );
        assert!(out.final_eval.mean > 4.0, "{:?}", out.final_eval);
    }

    #[test]
    fn the_same_seed_gives_the_same_curve() {
        let run = |seed| {
            let mut ann = testkit::annotator(UNIT, 1_000);
            let out = testkit::run_with(&mut ann, 12, seed, super::run).unwrap();
            (out.curve, out.data)
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3).1, run(4).1);
    }

    #[test]
    fn selection_holds_out_labels_it_never_trains_on() {
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with_options(
            &mut ann,
            40,
            5,
            testkit::Options {
                holdout: Some(0.25),
                ..Default::default()
            },
            super::run,
        )
        .unwrap();
        // Every label is paid for; about a quarter is held out of the aggregate.
        assert_eq!(out.tally.interactive, 40);
        assert!(out.tally.matches(&ann.usage().unwrap()));
        let held_out = 40 - out.data.len();
        assert!((3..=18).contains(&held_out), "{held_out}");
        // Without selection every label is trained on.
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with(&mut ann, 40, 5, super::run).unwrap();
        assert_eq!(out.data.len(), 40);
    }

    #[test]
    fn the_mixture_output_plays_one_iterate_per_episode() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut ann = testkit::annotator(UNIT, 1_000);
        let last = testkit::run_with(&mut ann, 12, 5, super::run).unwrap();
        assert!(last.model.episode_policy(&mut rng).is_none());
        let mut ann = testkit::annotator(UNIT, 1_000);
        let mixed = testkit::run_with_options(
            &mut ann,
            12,
            5,
            testkit::Options {
                mixture_of_iterates: true,
                ..Default::default()
            },
            super::run,
        )
        .unwrap();
        // The same labels were bought; the returned policy draws an iterate per episode.
        assert_eq!(mixed.data, last.data);
        assert!(mixed.model.episode_policy(&mut rng).is_some());
    }
}
