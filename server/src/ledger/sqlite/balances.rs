//! The writer's cache of what a budget check needs: each account's budget and spending, each run's
//! owner, cap, spending and whether it is closed.
//!
//! Only the writer thread writes the ledger, so the cache is exact. A charge updates it in memory;
//! [`Balances::flush`] writes each touched row once per group (one `UPDATE` per account and run
//! instead of two per charge), inside the group's transaction before its commit. Jobs that write
//! accounts or runs with plain SQL (top-ups, closing a run, ...) run after a flush and drop the
//! cache, which reloads on demand; a rolled-back group drops it too.

use std::collections::HashMap;

use rusqlite::{Connection, OptionalExtension, params};

/// Most cached rows kept between groups.
const MAX_CACHED: usize = 4096;

/// An account's budget state.
pub(super) struct AccountBalance {
    pub budget: u64,
    pub spent: u64,
    dirty: bool,
}

/// A run's budget state.
pub(super) struct RunBalance {
    pub account_id: String,
    pub closed: bool,
    pub cap: Option<u64>,
    pub spent: u64,
    dirty: bool,
}

/// Cached account and run state; see the module docs.
#[derive(Default)]
pub(super) struct Balances {
    accounts: HashMap<String, AccountBalance>,
    runs: HashMap<String, RunBalance>,
    dirty_accounts: Vec<String>,
    dirty_runs: Vec<String>,
}

impl Balances {
    /// The run `run_id` (None if it does not exist), loaded into the cache on first use.
    pub(super) fn load_run(
        &mut self,
        conn: &Connection,
        run_id: &str,
    ) -> rusqlite::Result<Option<&RunBalance>> {
        if !self.runs.contains_key(run_id) {
            let row = conn
                .prepare_cached(
                    "SELECT account_id, closed, budget_cap, spent FROM runs WHERE run_id = ?1",
                )?
                .query_row([run_id], |r| {
                    Ok(RunBalance {
                        account_id: r.get(0)?,
                        closed: r.get::<_, i64>(1)? != 0,
                        cap: r.get::<_, Option<i64>>(2)?.map(|v| v as u64),
                        spent: r.get::<_, i64>(3)? as u64,
                        dirty: false,
                    })
                })
                .optional()?;
            match row {
                Some(r) => self.runs.insert(run_id.to_owned(), r),
                None => return Ok(None),
            };
        }
        Ok(self.runs.get(run_id))
    }

    /// The account `account_id` (None if it does not exist), loaded into the cache on first use.
    pub(super) fn load_account(
        &mut self,
        conn: &Connection,
        account_id: &str,
    ) -> rusqlite::Result<Option<&AccountBalance>> {
        if !self.accounts.contains_key(account_id) {
            let row = conn
                .prepare_cached("SELECT budget, spent FROM accounts WHERE account_id = ?1")?
                .query_row([account_id], |r| {
                    Ok(AccountBalance {
                        budget: r.get::<_, i64>(0)? as u64,
                        spent: r.get::<_, i64>(1)? as u64,
                        dirty: false,
                    })
                })
                .optional()?;
            match row {
                Some(a) => self.accounts.insert(account_id.to_owned(), a),
                None => return Ok(None),
            };
        }
        Ok(self.accounts.get(account_id))
    }

    /// Adds `amount` to the spending of a loaded run and its loaded account.
    pub(super) fn spend(&mut self, run_id: &str, account_id: &str, amount: u64) {
        if let Some(a) = self.accounts.get_mut(account_id) {
            a.spent += amount;
            if !a.dirty {
                a.dirty = true;
                self.dirty_accounts.push(account_id.to_owned());
            }
        }
        if let Some(r) = self.runs.get_mut(run_id) {
            r.spent += amount;
            if !r.dirty {
                r.dirty = true;
                self.dirty_runs.push(run_id.to_owned());
            }
        }
    }

    /// Writes the spending of every touched row (inside the open transaction).
    pub(super) fn flush(&mut self, conn: &Connection) -> rusqlite::Result<()> {
        for id in std::mem::take(&mut self.dirty_accounts) {
            if let Some(a) = self.accounts.get_mut(&id) {
                conn.prepare_cached("UPDATE accounts SET spent = ?1 WHERE account_id = ?2")?
                    .execute(params![a.spent as i64, id])?;
                a.dirty = false;
            }
        }
        for id in std::mem::take(&mut self.dirty_runs) {
            if let Some(r) = self.runs.get_mut(&id) {
                conn.prepare_cached("UPDATE runs SET spent = ?1 WHERE run_id = ?2")?
                    .execute(params![r.spent as i64, id])?;
                r.dirty = false;
            }
        }
        Ok(())
    }

    /// Forgets everything (after plain-SQL writes or a rollback).
    pub(super) fn clear(&mut self) {
        *self = Self::default();
    }

    /// Forgets everything if the cache has grown past its bound (call after a flush).
    pub(super) fn trim(&mut self) {
        if self.accounts.len() + self.runs.len() > MAX_CACHED {
            self.clear();
        }
    }
}
