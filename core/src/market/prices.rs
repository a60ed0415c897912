//! Prices of annotated states: the one place that says what a state costs.
//!
//! Every side computes a cost here: the server's service (the unit price of a charge, the least a
//! request can cost before its work), both ledgers (a charge's amount), and the learner (its
//! budget checks and its own tally against the server's). A new pricing rule is this file and its
//! tests.

use serde::{Deserialize, Serialize};

use crate::AnnotationKind;

/// Prices in integer credits per annotated state, fixed when a run opens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
pub struct Prices {
    /// Price of one state inside an expert demonstration (offline).
    pub offline: u64,
    /// Price of one state the learner asks about (interactive).
    pub interactive: u64,
}

/// Credits for `count` states at `unit_price` each (saturating: an amount no budget can hold is
/// refused as over budget, never wrapped).
pub fn amount(count: u64, unit_price: u64) -> u64 {
    count.saturating_mul(unit_price)
}

impl Prices {
    /// The price of one state of `kind`.
    pub fn of(&self, kind: AnnotationKind) -> u64 {
        match kind {
            AnnotationKind::Offline => self.offline,
            AnnotationKind::Interactive => self.interactive,
        }
    }

    /// Credits for `count` states of `kind`.
    pub fn cost(&self, kind: AnnotationKind, count: u64) -> u64 {
        amount(count, self.of(kind))
    }

    /// Credits for `offline` offline and `interactive` interactive states.
    pub fn cost_of(&self, offline: u64, interactive: u64) -> u64 {
        self.cost(AnnotationKind::Offline, offline)
            .saturating_add(self.cost(AnnotationKind::Interactive, interactive))
    }

    /// How many states of `kind` `credits` pay for (`u64::MAX` when they are free).
    pub fn affordable(&self, kind: AnnotationKind, credits: u64) -> u64 {
        credits.checked_div(self.of(kind)).unwrap_or(u64::MAX)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn costs_follow_the_kind_and_saturate() {
        let p = Prices {
            offline: 1,
            interactive: 3,
        };
        assert_eq!(p.of(AnnotationKind::Offline), 1);
        assert_eq!(p.cost(AnnotationKind::Interactive, 4), 12);
        assert_eq!(p.cost_of(10, 2), 16);
        assert_eq!(p.cost(AnnotationKind::Interactive, u64::MAX), u64::MAX);
        assert_eq!(p.cost_of(u64::MAX, 1), u64::MAX);
        assert_eq!(p.affordable(AnnotationKind::Interactive, 10), 3);
        let free = Prices {
            offline: 0,
            interactive: 0,
        };
        assert_eq!(free.affordable(AnnotationKind::Offline, 0), u64::MAX);
    }
}
