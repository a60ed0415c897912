//! Credits held for requests in flight ([`Ledger::hold`](crate::ledger::Ledger::hold)), in memory.
//!
//! One process opens a SQLite ledger, so the holds of its requests in flight are all there is: they
//! live in memory, not in the file (a crash ends the requests with them). The writer thread makes
//! every hold and every charge, one at a time, so a hold's budget check and a charge's see each
//! other exactly; a release may come from any thread and only ever frees credits.

use std::collections::HashMap;

use rusqlite::Connection;

use super::balances::Balances;
use super::storage;
use super::writer::Writer;
use crate::ledger::{HoldRequest, LedgerError, LedgerResult};

/// One hold.
struct Entry {
    run_id: String,
    amount: u64,
    /// Which hold of the key this is (a release names it, so it never frees a later one).
    token: u64,
}

/// The holds, by `(account, key)`, with their sums by account and by run.
#[derive(Default)]
pub(super) struct Holds {
    by_key: HashMap<(String, String), Entry>,
    accounts: HashMap<String, u64>,
    runs: HashMap<String, u64>,
    next_token: u64,
}

impl Holds {
    /// Credits held on the account.
    pub(super) fn of_account(&self, account: &str) -> u64 {
        self.accounts.get(account).copied().unwrap_or(0)
    }

    /// Credits held on the run.
    pub(super) fn of_run(&self, run: &str) -> u64 {
        self.runs.get(run).copied().unwrap_or(0)
    }

    fn insert(&mut self, account: &str, run: &str, key: &str, amount: u64) -> u64 {
        self.remove(account, key, None);
        self.next_token += 1;
        let token = self.next_token;
        self.by_key.insert(
            (account.to_owned(), key.to_owned()),
            Entry {
                run_id: run.to_owned(),
                amount,
                token,
            },
        );
        *self.accounts.entry(account.to_owned()).or_default() += amount;
        *self.runs.entry(run.to_owned()).or_default() += amount;
        token
    }

    /// Removes the hold of `(account, key)`: the one with `token`, or whichever it is (`None`, the
    /// key's charge).
    pub(super) fn remove(&mut self, account: &str, key: &str, token: Option<u64>) {
        // Every charge asks; without holds (in-process experts never take one) it costs nothing.
        if self.by_key.is_empty() {
            return;
        }
        let slot = (account.to_owned(), key.to_owned());
        let Some(e) = self.by_key.get(&slot) else {
            return;
        };
        if token.is_some_and(|t| t != e.token) {
            return;
        }
        let e = self.by_key.remove(&slot).expect("looked up above");
        for (sums, id) in [(&mut self.accounts, account), (&mut self.runs, &e.run_id)] {
            if let Some(v) = sums.get_mut(id) {
                *v -= e.amount;
                if *v == 0 {
                    sums.remove(id);
                }
            }
        }
    }

    /// Number of holds (for tests).
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.by_key.len()
    }
}

/// What the account and the run leave to a new charge or hold, after their charges and every
/// hold in `holds`.
pub(super) struct Left {
    account: u64,
    run: Option<u64>,
}

impl Left {
    /// What the account and the run (owned by `account_id`, open) leave; `NotFound` or
    /// `RunClosed` otherwise.
    pub(super) fn of(
        balances: &mut Balances,
        conn: &Connection,
        holds: &Holds,
        account_id: &str,
        run_id: &str,
    ) -> LedgerResult<Self> {
        let run = balances
            .load_run(conn, run_id)
            .map_err(storage)?
            .filter(|r| r.account_id == account_id)
            .ok_or_else(|| LedgerError::NotFound(format!("run {run_id}")))?;
        if run.closed {
            return Err(LedgerError::RunClosed {
                run_id: run_id.to_owned(),
            });
        }
        let run = run.cap.map(|cap| {
            cap.saturating_sub(run.spent)
                .saturating_sub(holds.of_run(run_id))
        });
        let account = balances
            .load_account(conn, account_id)
            .map_err(storage)?
            .ok_or_else(|| LedgerError::NotFound(format!("account {account_id}")))?;
        let account = account
            .budget
            .saturating_sub(account.spent)
            .saturating_sub(holds.of_account(account_id));
        Ok(Self { account, run })
    }

    /// Refuses `amount` when the account (checked first) or the run cannot pay it.
    pub(super) fn check(&self, amount: u64) -> LedgerResult<()> {
        let refuse = |scope, remaining| LedgerError::BudgetExhausted {
            scope,
            remaining,
            requested: amount,
        };
        if amount > self.account {
            return Err(refuse("account", self.account));
        }
        match self.run {
            Some(run) if amount > run => Err(refuse("run", run)),
            _ => Ok(()),
        }
    }

    /// The least of the two, and which budget it is.
    fn least(&self) -> (u64, &'static str) {
        match self.run {
            Some(r) if r < self.account => (r, "run"),
            _ => (self.account, "account"),
        }
    }
}

/// What a hold granted: its token, the credits left to its request and their scope.
pub(super) struct Granted {
    pub token: u64,
    pub left: u64,
    pub scope: &'static str,
}

/// Checks and records a hold; run by the writer, between charges.
pub(super) fn take(w: &mut Writer, h: &HoldRequest) -> LedgerResult<Granted> {
    let mut holds = w.holds.lock();
    // A key holds once: what it held before (none, for a key in flight) is not counted against it.
    holds.remove(&h.account_id, &h.idempotency_key, None);
    let left = Left::of(&mut w.balances, &w.conn, &holds, &h.account_id, &h.run_id)?;
    left.check(h.amount)?;
    let token = holds.insert(&h.account_id, &h.run_id, &h.idempotency_key, h.amount);
    let (left, scope) = left.least();
    Ok(Granted { token, left, scope })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_follow_inserts_and_token_checked_removals() {
        let mut h = Holds::default();
        let t1 = h.insert("a", "r1", "k1", 20);
        h.insert("a", "r2", "k2", 5);
        assert_eq!(
            (h.of_account("a"), h.of_run("r1"), h.of_run("r2")),
            (25, 20, 5)
        );
        // A stale token frees nothing.
        h.remove("a", "k2", Some(t1));
        assert_eq!(h.of_account("a"), 25);
        h.remove("a", "k1", Some(t1));
        assert_eq!((h.of_account("a"), h.of_run("r1")), (5, 0));
        // The charge removes whichever hold the key has.
        h.remove("a", "k2", None);
        assert_eq!((h.of_account("a"), h.len()), (0, 0));
        assert!(h.accounts.is_empty() && h.runs.is_empty());
    }
}
