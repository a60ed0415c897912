//! Spending: what was bought, by kind, and how it stands against a budget.

use serde::{Deserialize, Serialize};

use crate::AnnotationKind;

/// Counts and costs of charged states by kind (what a ledger sums its charges to).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Totals {
    /// Offline states charged.
    pub offline_count: u64,
    /// Interactive states charged.
    pub interactive_count: u64,
    /// Credits for offline states.
    pub offline_cost: u64,
    /// Credits for interactive states.
    pub interactive_cost: u64,
}

impl Totals {
    /// Credits spent in total.
    pub fn spent(&self) -> u64 {
        self.offline_cost + self.interactive_cost
    }

    /// Adds `count` states of `kind` that cost `cost` credits.
    pub fn add(&mut self, kind: AnnotationKind, count: u64, cost: u64) {
        let (n, c) = match kind {
            AnnotationKind::Offline => (&mut self.offline_count, &mut self.offline_cost),
            AnnotationKind::Interactive => {
                (&mut self.interactive_count, &mut self.interactive_cost)
            }
        };
        *n = n.saturating_add(count);
        *c = c.saturating_add(cost);
    }
}

/// Spending of an account or a run, as the seller's ledger reports it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
pub struct Usage {
    /// Credits available in this scope (account budget, or the run's cap when it has one).
    pub budget: u64,
    /// Credits spent in this scope.
    pub spent: u64,
    /// Credits that can still be spent in this scope (for a run, also bounded by the account).
    pub remaining: u64,
    /// Offline states charged.
    pub offline_count: u64,
    /// Interactive states charged.
    pub interactive_count: u64,
    /// Credits for offline states.
    pub offline_cost: u64,
    /// Credits for interactive states.
    pub interactive_cost: u64,
}

impl Usage {
    /// A usage of `budget` with `remaining` credits left, spent as `t` says.
    pub fn from_totals(budget: u64, remaining: u64, t: Totals) -> Self {
        Self {
            budget,
            spent: t.spent(),
            remaining,
            offline_count: t.offline_count,
            interactive_count: t.interactive_count,
            offline_cost: t.offline_cost,
            interactive_cost: t.interactive_cost,
        }
    }

    /// The counts and costs by kind, without the budget.
    pub fn totals(&self) -> Totals {
        Totals {
            offline_count: self.offline_count,
            interactive_count: self.interactive_count,
            offline_cost: self.offline_cost,
            interactive_cost: self.interactive_cost,
        }
    }
}

impl std::ops::Add for Usage {
    type Output = Usage;

    /// The usage of two disjoint scopes together (several runs of one load, say).
    fn add(self, o: Usage) -> Usage {
        Usage {
            budget: self.budget + o.budget,
            spent: self.spent + o.spent,
            remaining: self.remaining + o.remaining,
            offline_count: self.offline_count + o.offline_count,
            interactive_count: self.interactive_count + o.interactive_count,
            offline_cost: self.offline_cost + o.offline_cost,
            interactive_cost: self.interactive_cost + o.interactive_cost,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn usage_keeps_the_totals_and_sums_the_spending() {
        let t = Totals {
            offline_count: 3,
            interactive_count: 2,
            offline_cost: 3,
            interactive_cost: 4,
        };
        let u = Usage::from_totals(10, 3, t);
        assert_eq!(u.spent, 7);
        assert_eq!((u.budget, u.remaining), (10, 3));
        assert_eq!(u.totals(), t);
    }
}
