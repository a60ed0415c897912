//! Warm-Stagger (WSD): offline expert demonstrations first, then Stagger on the union.
//!
//! The offline part is either a number of full trajectories, or "WSD (1/k)": the first `1/k` of the
//! run's annotations are offline states, one uniformly drawn state per expert trajectory (the
//! papers' meaning), or, as an option, the first `1/k` of the budget's credits.

use stagger_core::AnnotationKind;

use crate::annotator::{DemoMode, Prices};
use crate::config::WarmStart;
use crate::error::LearnerError;
use crate::run_loop::Session;

/// Most episodes asked for in one demonstration request.
const MAX_EPISODES_PER_REQUEST: u64 = 64;

/// Checks, before anything is bought, that the budget pays for the requested offline part.
pub fn check_budget(
    start: WarmStart,
    budget: u64,
    prices: Prices,
    horizon: usize,
) -> Result<(), LearnerError> {
    match start {
        WarmStart::Episodes { episodes } => {
            let needed = prices.cost(
                AnnotationKind::Offline,
                u64::from(episodes) * horizon as u64,
            );
            if needed > budget {
                return Err(LearnerError::BudgetTooSmall {
                    what: format!(
                        "{episodes} offline trajectories of up to {horizon} states at {} credits",
                        prices.offline
                    ),
                    needed,
                    budget,
                });
            }
        }
        WarmStart::Fraction { k } | WarmStart::CreditFraction { k } => {
            if offline_states(start, budget, prices) == 0 {
                return Err(LearnerError::BudgetTooSmall {
                    what: format!(
                        "1/{k} of the budget in offline states at {} credits",
                        prices.offline
                    ),
                    needed: u64::from(k) * prices.offline.max(1),
                    budget,
                });
            }
        }
    }
    Ok(())
}

/// Offline states of a fractional start: with `N` annotations in all, `N / k` offline and the rest
/// interactive within budget `B`, `N / k = floor(B / (c_off + (k - 1) c_int))`; by credits, the first
/// `B / k` credits at the offline price.
fn offline_states(start: WarmStart, budget: u64, prices: Prices) -> u64 {
    match start {
        WarmStart::Fraction { k } => {
            let per_offline = prices.offline + u64::from(k.max(1) - 1) * prices.interactive;
            budget / per_offline.max(1)
        }
        WarmStart::CreditFraction { k } => (budget / u64::from(k.max(1))) / prices.offline.max(1),
        WarmStart::Episodes { .. } => 0,
    }
}

/// Buys the offline part, then runs Stagger on the union.
pub fn run(s: &mut Session<'_>, start: WarmStart, chunk: u64) -> Result<(), LearnerError> {
    check_budget(start, s.budget(), s.prices(), s.horizon())?;
    let (mut left, mode, per_request) = match start {
        WarmStart::Episodes { episodes } => (
            u64::from(episodes),
            DemoMode::Full,
            MAX_EPISODES_PER_REQUEST,
        ),
        WarmStart::Fraction { .. } | WarmStart::CreditFraction { .. } => (
            offline_states(start, s.budget(), s.prices()),
            DemoMode::OneStatePerEpisode,
            chunk.clamp(1, MAX_EPISODES_PER_REQUEST),
        ),
    };
    while left > 0 && !s.stopped() {
        let episodes = left.min(per_request);
        match s.demonstrate(episodes as u32, mode)? {
            Some(trajectories) => {
                let new: usize = trajectories.iter().map(|t| t.steps.len()).sum();
                s.learn(new as u64)?;
            }
            None => return Ok(()),
        }
        left -= episodes;
    }
    super::stagger::run(s)
}

#[cfg(test)]
mod tests {
    use stagger_core::AnnotationKind;

    use super::super::testkit::{self, H};
    use crate::annotator::{Annotator, Prices};
    use crate::config::WarmStart;
    use crate::error::LearnerError;

    const C2: Prices = Prices {
        offline: 1,
        interactive: 2,
    };

    #[test]
    fn buys_offline_first_then_interactive_at_their_prices() {
        let mut ann = testkit::annotator(C2, 1_000);
        let start = WarmStart::Episodes { episodes: 2 };
        let budget = 2 * H as u64 + 2 * 7;
        let out = testkit::run_with(&mut ann, budget, 8, |s| super::run(s, start, 5)).unwrap();
        assert_eq!(out.tally.offline, 2 * H as u64);
        assert_eq!(out.tally.interactive, 7);
        assert_eq!(out.tally.offline_cost, 2 * H as u64);
        assert_eq!(out.tally.interactive_cost, 14);
        let kinds: Vec<AnnotationKind> = out.data.items.iter().map(|i| i.kind).collect();
        let split = 2 * H;
        assert!(kinds[..split].iter().all(|k| *k == AnnotationKind::Offline));
        assert!(
            kinds[split..]
                .iter()
                .all(|k| *k == AnnotationKind::Interactive)
        );
        assert!(out.tally.matches(&ann.usage().unwrap()));
    }

    #[test]
    fn fraction_makes_one_kth_of_the_annotations_offline() {
        // WSD (1/2) at C = 2 with 60 credits: 20 offline + 20 interactive annotations (half of
        // the 40), not 30 offline credits (30 offline + 15 interactive, 2/3 of them offline).
        let mut ann = testkit::annotator(C2, 1_000);
        let out = testkit::run_with(&mut ann, 60, 8, |s| {
            super::run(s, WarmStart::Fraction { k: 2 }, 5)
        })
        .unwrap();
        assert_eq!((out.tally.offline, out.tally.interactive), (20, 20));
        assert_eq!(out.tally.cost(), 60);
        // WSD (1/4): 48 credits = 8 offline + 24 interactive annotations, a quarter offline.
        let mut ann = testkit::annotator(C2, 1_000);
        let out = testkit::run_with(&mut ann, 56, 8, |s| {
            super::run(s, WarmStart::Fraction { k: 4 }, 5)
        })
        .unwrap();
        assert_eq!((out.tally.offline, out.tally.interactive), (8, 24));
        assert_eq!(out.tally.cost(), 56);
    }

    #[test]
    fn credit_fraction_spends_one_kth_of_the_credits_offline() {
        let mut ann = testkit::annotator(C2, 1_000);
        let out = testkit::run_with(&mut ann, 40, 8, |s| {
            super::run(s, WarmStart::CreditFraction { k: 4 }, 5)
        })
        .unwrap();
        assert_eq!(out.tally.offline, 10);
        assert_eq!(out.tally.interactive, 15);
        assert_eq!(out.tally.cost(), 40);
    }

    #[test]
    fn a_budget_too_small_for_the_demonstrations_is_refused_before_any_charge() {
        let mut ann = testkit::annotator(C2, 1_000);
        let start = WarmStart::Episodes { episodes: 3 };
        let err = testkit::run_with(&mut ann, 3 * H as u64 - 1, 8, |s| super::run(s, start, 5))
            .err()
            .unwrap();
        assert!(matches!(err, LearnerError::BudgetTooSmall { .. }), "{err}");
        assert_eq!(ann.requests(), 0);
        assert_eq!(ann.usage().unwrap().spent, 0);
    }
}
