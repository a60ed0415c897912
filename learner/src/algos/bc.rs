//! Behaviour cloning: buy full expert trajectories one request at a time, fit on all their pairs.

use stagger_core::AnnotationKind;

use crate::annotator::DemoMode;
use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Buys `episodes_per_request` full expert trajectories per round and updates the policy after each,
/// until the budget cannot pay for another trajectory.
pub fn run(s: &mut Session<'_>, episodes_per_request: u32) -> Result<(), LearnerError> {
    while !s.stopped() {
        let affordable = s.affordable(AnnotationKind::Offline);
        if affordable == 0 {
            s.stop(StopReason::BudgetSpent);
            break;
        }
        // Episodes can end before H, so a request the budget may not cover is still tried: the
        // server refuses it whole (nothing charged) and the run stops there.
        let full = (affordable / s.horizon() as u64).max(1);
        let episodes = u64::from(episodes_per_request).min(full) as u32;
        match s.demonstrate(episodes, DemoMode::Full)? {
            Some(trajectories) => {
                let new: usize = trajectories.iter().map(|t| t.steps.len()).sum();
                s.learn(new as u64)?;
            }
            None => break,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use stagger_core::AnnotationKind;

    use super::super::testkit::{self, H, UNIT};
    use crate::annotator::Annotator;
    use crate::run_loop::StopReason;

    #[test]
    fn buys_h_offline_states_per_full_trajectory() {
        let mut ann = testkit::annotator(UNIT, 1_000);
        let budget = 3 * H as u64 + 5;
        let out = testkit::run_with(&mut ann, budget, 1, |s| super::run(s, 1)).unwrap();
        assert_eq!(out.tally.offline, 3 * H as u64);
        assert_eq!(out.tally.interactive, 0);
        // The fourth trajectory did not fit: refused whole, nothing charged.
        assert!(
            matches!(out.stop, StopReason::BudgetExhausted { .. }),
            "{:?}",
            out.stop
        );
        assert!(out.tally.matches(&ann.usage().unwrap()));
        assert_eq!(ann.usage().unwrap().spent, 3 * H as u64);
        for e in 0..3 {
            let ts: Vec<u32> = out
                .data
                .items
                .iter()
                .filter(|i| i.episode == e)
                .map(|i| i.t)
                .collect();
            assert_eq!(ts, (0..H as u32).collect::<Vec<_>>());
        }
        assert!(
            out.data
                .items
                .iter()
                .all(|i| i.kind == AnnotationKind::Offline)
        );
    }

    #[test]
    fn prices_scale_the_cost() {
        let prices = crate::annotator::Prices {
            offline: 3,
            interactive: 5,
        };
        let mut ann = testkit::annotator(prices, 1_000);
        let out = testkit::run_with(&mut ann, 2 * 3 * H as u64, 1, |s| super::run(s, 1)).unwrap();
        assert_eq!(out.tally.offline, 2 * H as u64);
        assert_eq!(out.tally.offline_cost, 6 * H as u64);
        assert_eq!(out.stop, StopReason::BudgetSpent);
    }
}
