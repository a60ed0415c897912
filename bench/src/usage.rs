//! The final check: the server's usage, read through the API before and after the load, must have
//! grown by exactly the labels the clients received (state counts) and the credits the responses
//! reported (spending). Anything else, a charge whose answer never arrived, a label that was not
//! charged, is a mismatch.

use serde::Serialize;

/// Spending of a run or an account, as `GetUsage` and `GET /v1/.../usage` report it.
pub use stagger_core::market::Usage;

/// What the clients received in responses that were not replays (a replay charges nothing).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Received {
    /// Interactive labels (one per annotated state).
    pub interactive: u64,
    /// Offline labels (demonstration steps).
    pub offline: u64,
    /// Credits the responses said they charged.
    pub charged: u64,
}

/// The outcome of comparing the usage growth with what was received.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct UsageCheck {
    /// Usage before the load.
    pub before: Usage,
    /// Usage after the load.
    pub after: Usage,
    /// What the clients received.
    pub received: Received,
    /// One line per quantity that does not match; empty when the check passed.
    pub mismatches: Vec<String>,
}

impl UsageCheck {
    /// Compares the growth from `before` to `after` with `received`.
    pub fn new(before: Usage, after: Usage, received: Received) -> Self {
        let mut mismatches = Vec::new();
        let mut compare = |what: &str, before: u64, after: u64, expected: u64| {
            let grew = i128::from(after) - i128::from(before);
            if grew != i128::from(expected) {
                mismatches.push(format!(
                    "{what} grew by {grew} ({before} -> {after}), the clients received {expected}"
                ));
            }
        };
        compare(
            "interactive states",
            before.interactive_count,
            after.interactive_count,
            received.interactive,
        );
        compare(
            "offline states",
            before.offline_count,
            after.offline_count,
            received.offline,
        );
        compare("spent credits", before.spent, after.spent, received.charged);
        Self {
            before,
            after,
            received,
            mismatches,
        }
    }

    /// True when the usage grew by exactly what was received.
    pub fn passed(&self) -> bool {
        self.mismatches.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn usage(spent: u64, interactive: u64, offline: u64) -> Usage {
        Usage {
            budget: 1000,
            spent,
            remaining: 1000 - spent,
            offline_count: offline,
            interactive_count: interactive,
            offline_cost: offline,
            interactive_cost: spent - offline,
        }
    }

    #[test]
    fn exact_growth_passes() {
        let c = UsageCheck::new(
            usage(10, 10, 0),
            usage(110, 60, 50),
            Received {
                interactive: 50,
                offline: 50,
                charged: 100,
            },
        );
        assert!(c.passed(), "{:?}", c.mismatches);
    }

    #[test]
    fn a_charge_without_labels_is_a_mismatch() {
        // The server charged 3 states whose answers never arrived.
        let c = UsageCheck::new(
            usage(0, 0, 0),
            usage(103, 103, 0),
            Received {
                interactive: 100,
                offline: 0,
                charged: 100,
            },
        );
        assert!(!c.passed());
        assert_eq!(c.mismatches.len(), 2, "{:?}", c.mismatches);
        assert!(c.mismatches[0].contains("interactive states grew by 103"));
        assert!(c.mismatches[1].contains("spent credits grew by 103"));
    }

    #[test]
    fn labels_without_a_charge_or_a_shrinking_usage_are_mismatches() {
        let c = UsageCheck::new(
            usage(50, 50, 0),
            usage(40, 40, 0),
            Received {
                interactive: 5,
                offline: 0,
                charged: 5,
            },
        );
        assert!(!c.passed());
        assert!(
            c.mismatches[0].contains("grew by -10"),
            "{:?}",
            c.mismatches
        );
        // Counts right but the credits reported by the responses differ from the spending.
        let c = UsageCheck::new(
            usage(0, 0, 0),
            usage(20, 10, 0),
            Received {
                interactive: 10,
                offline: 0,
                charged: 10,
            },
        );
        assert_eq!(c.mismatches.len(), 1);
        assert!(c.mismatches[0].starts_with("spent credits"));
    }

    #[test]
    fn usages_of_several_runs_add_up() {
        let sum = usage(10, 10, 0) + usage(5, 3, 2);
        assert_eq!(sum.spent, 15);
        assert_eq!(sum.interactive_count, 13);
        assert_eq!(sum.offline_count, 2);
    }
}
