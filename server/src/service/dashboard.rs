//! Read queries behind the dashboard endpoints. Every number comes from the ledger (the rule
//! "the ledger is the source of truth", docs/ARCHITECTURE.md); an account sees only its own data, the admin sees everything.

use super::Service;
use super::types::*;
use super::validate::check_id;
use crate::error::ServiceError;
use crate::ledger::Scope;

/// Default and largest page of ledger entries and of runs.
const DEFAULT_PAGE: u32 = 100;
const MAX_PAGE: u32 = 1000;
/// Default bucket width of the spending series, and the most buckets one query may span.
const DEFAULT_BUCKET_MS: i64 = 60_000;
const MAX_BUCKETS: i64 = 100_000;

impl Service {
    /// Budget, spending and run counts of one account.
    pub async fn account_summary(
        &self,
        caller: &Caller,
        account_id: &str,
    ) -> Result<AccountSummary, ServiceError> {
        Self::require_reader(caller, account_id)?;
        check_id("account", account_id)?;
        let account = self
            .ledger
            .account(account_id)
            .await?
            .ok_or_else(|| ServiceError::NotFound(format!("account {account_id:?}")))?;
        let usage = self.account_usage(account_id).await?;
        let counts = self.ledger.run_counts(account_id).await?;
        Ok(AccountSummary {
            account: account.into(),
            usage,
            run_count: counts.total,
            open_runs: counts.open,
        })
    }

    /// One page of the runs of one account with their usage, oldest first.
    pub async fn list_runs(
        &self,
        caller: &Caller,
        account_id: &str,
        page: RunsQuery,
    ) -> Result<RunsPage, ServiceError> {
        Self::require_reader(caller, account_id)?;
        let limit = page_limit(page.limit)?;
        check_id("account", account_id)?;
        if self.ledger.account(account_id).await?.is_none() {
            return Err(ServiceError::NotFound(format!("account {account_id:?}")));
        }
        if let Some(after) = &page.after {
            check_id("run", after)?;
            // A cursor is a run of this account; another names nothing here (not an empty page).
            match self.ledger.run(after).await? {
                Some(r) if r.account_id == account_id => {}
                _ => {
                    return Err(ServiceError::NotFound(format!(
                        "run {after:?} (the cursor `after`) of account {account_id}"
                    )));
                }
            }
        }
        // One extra row tells whether another page follows.
        let mut runs = self
            .ledger
            .runs_of(account_id, page.after.as_deref(), limit + 1)
            .await?;
        let more = runs.len() > limit as usize;
        runs.truncate(limit as usize);
        let next_after = if more {
            runs.last().map(|r| r.run_id.clone())
        } else {
            None
        };
        let mut views = Vec::with_capacity(runs.len());
        for r in runs {
            views.push(self.run_view(r).await?);
        }
        Ok(RunsPage {
            account_id: account_id.to_owned(),
            runs: views,
            next_after,
        })
    }

    /// One run with its expert, environment, prices and usage.
    pub async fn run_summary(
        &self,
        caller: &Caller,
        run_id: &str,
    ) -> Result<RunView, ServiceError> {
        self.get_run(caller, run_id).await
    }

    /// Spending over time in buckets, for an account or one run.
    pub async fn spending_series(
        &self,
        caller: &Caller,
        q: SeriesQuery,
    ) -> Result<SpendingSeries, ServiceError> {
        let bucket_ms = q.bucket_ms.unwrap_or(DEFAULT_BUCKET_MS);
        if bucket_ms < 1 {
            return Err(ServiceError::InvalidArgument(
                "bucket_ms must be at least 1".into(),
            ));
        }
        let from_ms = q.from_ms.unwrap_or(0);
        let to_ms = q.to_ms.unwrap_or(i64::MAX);
        let scope = match (&q.run_id, &q.account_id) {
            (Some(run_id), account) => {
                let r = self.readable_run(caller, run_id).await?;
                if let Some(a) = account
                    && a != &r.account_id
                {
                    return Err(ServiceError::NotFound(format!(
                        "run {run_id:?} of account {a:?}"
                    )));
                }
                Scope::Run(run_id.clone())
            }
            (None, Some(a)) => {
                Self::require_reader(caller, a)?;
                check_id("account", a)?;
                Scope::Account(a.clone())
            }
            (None, None) => match caller {
                Caller::Account(a) => Scope::Account(a.clone()),
                Caller::Admin => {
                    return Err(ServiceError::InvalidArgument(
                        "give account_id or run_id".into(),
                    ));
                }
            },
        };
        // An empty range holds no charges.
        let raw = if from_ms < to_ms {
            self.ledger
                .series(scope.clone(), bucket_ms, from_ms, to_ms)
                .await?
        } else {
            Vec::new()
        };
        if let (Some(first), Some(last)) = (raw.first(), raw.last())
            && (last.start_ms - first.start_ms) / bucket_ms > MAX_BUCKETS
        {
            return Err(ServiceError::InvalidArgument(format!(
                "the series spans more than {MAX_BUCKETS} buckets; use a wider bucket_ms"
            )));
        }
        let mut cumulative = 0;
        let buckets = raw
            .into_iter()
            .map(|b| {
                cumulative += b.totals.spent();
                SpendingBucket {
                    start_ms: b.start_ms,
                    offline_count: b.totals.offline_count,
                    interactive_count: b.totals.interactive_count,
                    offline_cost: b.totals.offline_cost,
                    interactive_cost: b.totals.interactive_cost,
                    spent: b.totals.spent(),
                    cumulative,
                }
            })
            .collect();
        let (account_id, run_id) = match scope {
            Scope::Account(a) => (Some(a), None),
            Scope::Run(r) => (q.account_id, Some(r)),
        };
        Ok(SpendingSeries {
            account_id,
            run_id,
            bucket_ms,
            buckets,
        })
    }

    /// One page of a run's ledger entries with an `entry_id` between `after` and `before`
    /// (exclusive, either optional), oldest first (paged with `after`) or newest first (paged with
    /// `before`); the other bound is where the pages end.
    pub async fn ledger_entries(
        &self,
        caller: &Caller,
        run_id: &str,
        page: PageQuery,
    ) -> Result<EntriesPage, ServiceError> {
        let limit = page_limit(page.limit)?;
        self.readable_run(caller, run_id).await?;
        let after = page.after.unwrap_or(0);
        let before = page.before.unwrap_or(u64::MAX);
        // One extra row tells whether another page follows. The pages run from the cursor's
        // bound towards the other, so the entries past the other bound come last: cut them.
        let mut entries = match page.order {
            EntryOrder::Oldest => {
                let mut e = self.ledger.entries(run_id, after, limit + 1).await?;
                e.retain(|e| e.entry_id < before);
                e
            }
            EntryOrder::Newest => {
                let mut e = self
                    .ledger
                    .entries_before(run_id, before, limit + 1)
                    .await?;
                e.retain(|e| e.entry_id > after);
                e
            }
        };
        let more = entries.len() > limit as usize;
        entries.truncate(limit as usize);
        let cursor = if more {
            entries.last().map(|e| e.entry_id)
        } else {
            None
        };
        let (next_after, next_before) = match page.order {
            EntryOrder::Oldest => (cursor, None),
            EntryOrder::Newest => (None, cursor),
        };
        Ok(EntriesPage {
            run_id: run_id.to_owned(),
            entries,
            next_after,
            next_before,
        })
    }
}

/// The page size asked for, or the default; refused outside 1..=MAX_PAGE.
fn page_limit(limit: Option<u32>) -> Result<u32, ServiceError> {
    match limit.unwrap_or(DEFAULT_PAGE) {
        l @ 1..=MAX_PAGE => Ok(l),
        _ => Err(ServiceError::InvalidArgument(format!(
            "limit must be between 1 and {MAX_PAGE}"
        ))),
    }
}
