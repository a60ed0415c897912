//! Behaviour cloning: buy full expert trajectories one request at a time, fit on all their pairs;
//! with `label_every = K`, every K-th state of each trajectory from a phase drawn per trajectory
//! (the server's subsampled demonstrations, as the Bootstrap-DAgger code's BC keeps one state in
//! 20).

use stagger_core::AnnotationKind;

use crate::annotator::DemoMode;
use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Buys `episodes_per_request` expert trajectories per round (whole, or every `label_every`-th
/// state of each) and updates the policy after each, until the budget cannot pay for another.
pub fn run(
    s: &mut Session<'_>,
    episodes_per_request: u32,
    label_every: Option<u32>,
) -> Result<(), LearnerError> {
    let (mode, per_episode) = match label_every {
        Some(every) => (
            DemoMode::Subsampled { every },
            (s.horizon() as u64).div_ceil(u64::from(every.max(1))),
        ),
        None => (DemoMode::Full, s.horizon() as u64),
    };
    while !s.stopped() {
        let affordable = s.affordable(AnnotationKind::Offline);
        if affordable == 0 {
            s.stop(StopReason::BudgetSpent);
            break;
        }
        // Episodes can end before H, so a request the budget may not cover is still tried: the
        // server refuses it whole (nothing charged) and the run stops there.
        let full = (affordable / per_episode.max(1)).max(1);
        let episodes = u64::from(episodes_per_request).min(full) as u32;
        match s.demonstrate(episodes, mode)? {
            Some(trajectories) => {
                let new: usize = trajectories.iter().map(|t| t.steps.len()).sum();
                // A subsampled episode that ended before its phase delivered nothing (and cost
                // nothing): nothing to learn from.
                if new > 0 {
                    s.learn(new as u64)?;
                }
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
        let out = testkit::run_with(&mut ann, budget, 1, |s| super::run(s, 1, None)).unwrap();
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
        let out =
            testkit::run_with(&mut ann, 2 * 3 * H as u64, 1, |s| super::run(s, 1, None)).unwrap();
        assert_eq!(out.tally.offline, 2 * H as u64);
        assert_eq!(out.tally.offline_cost, 6 * H as u64);
        assert_eq!(out.stop, StopReason::BudgetSpent);
    }

    #[test]
    fn with_label_every_k_buys_every_kth_state_of_each_trajectory_from_its_phase() {
        let mut ann = testkit::annotator(UNIT, 1_000);
        let k = 3u32;
        let out = testkit::run_with(&mut ann, 40, 1, |s| super::run(s, 1, Some(k))).unwrap();
        assert!(out.tally.matches(&ann.usage().unwrap()));
        assert!(out.tally.offline > 0 && out.tally.offline <= 40);
        assert_eq!(out.tally.interactive, 0);
        let mut episodes = std::collections::BTreeMap::<u64, Vec<u32>>::new();
        for i in &out.data.items {
            assert_eq!(i.kind, AnnotationKind::Offline);
            episodes.entry(i.episode).or_default().push(i.t);
        }
        assert!(episodes.len() > 1);
        for ts in episodes.values() {
            assert!(ts[0] < k, "the phase is in 0..k: {ts:?}");
            assert!(ts.windows(2).all(|w| w[1] - w[0] == k), "{ts:?}");
        }
    }
}
