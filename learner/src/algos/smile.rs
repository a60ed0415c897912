//! SMILe (seed 003, 2.2.2): the policy starts as the expert; iteration `i` rolls out the current
//! mixture `pi^{i-1}` `rollouts` times (at each step the expert acts with its share
//! `(1 - alpha)^{i-1}`, otherwise a learned policy drawn by its weight), buys the expert's labels
//! of every visited state, trains a fresh `pi_hat_i` on this iteration's states only, and mixes:
//! `pi^i = (1 - alpha) pi^{i-1} + alpha pi_hat_i`. So `pi_hat_j` has weight
//! `alpha (1 - alpha)^{i-j}` in `pi^i`, the newest the most. The returned (and evaluated) policy
//! drops the expert's share and renormalises the learned ones; it is a per-step mixture.

use std::sync::Arc;

use rand::Rng;
use stagger_core::{AnnotationKind, Dataset, Model};

use super::labelled_rollout::{Actor, labelled_rollout};
use crate::config::IterativeConfig;
use crate::error::LearnerError;
use crate::policies::{Draw, Mixture};
use crate::run_loop::{Session, StopReason};

/// Makes a fresh, unfitted model of the run's class for iteration `i`.
pub type ModelMaker<'a> = &'a dyn Fn(u64) -> Result<Box<dyn Model>, LearnerError>;

/// Runs SMILe iterations until the budget is spent.
pub fn run(
    s: &mut Session<'_>,
    cfg: &IterativeConfig,
    make_model: ModelMaker<'_>,
) -> Result<(), LearnerError> {
    let alpha = cfg.alpha;
    let mut learned: Vec<Arc<dyn Model>> = Vec::new();
    let mut weights: Vec<f64> = Vec::new();
    let mut iteration = 0u64;
    while !s.stopped() {
        if s.affordable(AnnotationKind::Interactive) == 0 {
            s.stop(StopReason::BudgetSpent);
            break;
        }
        iteration += 1;
        // The expert's share of pi^{i-1}: (1 - alpha)^{i-1}, what the learned weights leave.
        let expert_share = (1.0 - alpha).powi(learned.len() as i32);
        let start = s.data().len();
        for _ in 0..cfg.rollouts {
            if s.stopped() {
                break;
            }
            labelled_rollout(
                s,
                |s, t, obs| {
                    if expert_share >= 1.0 || s.rng().random::<f64>() < expert_share {
                        Actor::Expert
                    } else {
                        Actor::Learner(s.policy_act(t, obs))
                    }
                },
                |_| true,
            )?;
        }
        let fresh = Dataset {
            items: s.data().items[start..].to_vec(),
        };
        if fresh.is_empty() {
            break;
        }
        let mut model = make_model(iteration)?;
        model.fit(&fresh)?;
        for w in &mut weights {
            *w *= 1.0 - alpha;
        }
        weights.push(alpha);
        learned.push(Arc::from(model));
        s.adopt(Box::new(Mixture::new(
            learned.clone(),
            &weights,
            Draw::PerStep,
        )))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use stagger_core::{AnnotationKind, Model};

    use super::super::testkit::{self, H, Memo, UNIT};
    use crate::annotator::Annotator;
    use crate::config::IterativeConfig;
    use crate::error::LearnerError;

    fn make(_: u64) -> Result<Box<dyn Model>, LearnerError> {
        Ok(Box::new(Memo::default()))
    }

    #[test]
    fn starts_as_the_expert_then_mixes_in_the_learned_policies() {
        let cfg = IterativeConfig {
            rollouts: 1,
            alpha: 0.5,
        };
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out =
            testkit::run_with(&mut ann, 3 * H as u64, 4, |s| super::run(s, &cfg, &make)).unwrap();
        assert_eq!(out.tally.interactive, 3 * H as u64);
        assert!(out.tally.matches(&ann.usage().unwrap()));
        assert!(
            out.data
                .items
                .iter()
                .all(|i| i.kind == AnnotationKind::Interactive)
        );
        // Iteration 1 is the expert's own rollout: H single-state requests, all H steps.
        let first: Vec<u32> = out.data.items[..H].iter().map(|i| i.t).collect();
        assert_eq!(first, (0..H as u32).collect::<Vec<_>>());
        // Later iterations mix in the learner (its states are bought in batches of 4 at the end),
        // so the whole run made fewer than one request per state.
        assert!(ann.requests() < 3 * H as u64, "{}", ann.requests());
        assert!(ann.requests() >= H as u64);
        // The returned mixture (the expert's share dropped) imitates the labels above the 1/3 of
        // a random policy: each component memorised its own iteration's states.
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        let agree = out
            .data
            .items
            .iter()
            .filter(|i| out.model.act(&i.state, &mut rng) == i.action)
            .count();
        assert!(
            agree * 5 > out.data.len() * 2,
            "{agree} of {}",
            out.data.len()
        );
    }
}
