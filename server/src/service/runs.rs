//! Runs: the cache of their records, opening, reading and closing them, and usage.

use super::Service;
use super::types::*;
use super::validate::{check_credits, check_id, check_text, new_id, now_ms};
use crate::error::ServiceError;
use crate::ledger::{RunRecord, Scope};

impl Service {
    /// The record of a run, from the cache or else from the ledger (then cached).
    async fn run_record(&self, run_id: &str) -> Result<RunRecord, ServiceError> {
        if let Some(r) = self.runs.get(run_id) {
            return Ok(r);
        }
        if run_id.is_empty() {
            return Err(ServiceError::InvalidArgument(
                "run_id must not be empty".into(),
            ));
        }
        check_id("run", run_id)?;
        let r = self
            .ledger
            .run(run_id)
            .await?
            .ok_or_else(|| ServiceError::NotFound(format!("run {run_id:?}")))?;
        self.cache_run(r.clone());
        Ok(r)
    }

    /// Remembers the latest record of a run.
    fn cache_run(&self, r: RunRecord) {
        self.runs.insert(r.run_id.clone(), r);
    }

    /// The run if the caller may read it.
    pub(super) async fn readable_run(
        &self,
        caller: &Caller,
        run_id: &str,
    ) -> Result<RunRecord, ServiceError> {
        let r = self.run_record(run_id).await?;
        Self::require_reader(caller, &r.account_id)?;
        Ok(r)
    }

    /// The run if it belongs to the calling account.
    pub(super) async fn own_run(
        &self,
        caller: &Caller,
        run_id: &str,
    ) -> Result<RunRecord, ServiceError> {
        let account = Self::require_account(caller)?;
        let r = self.run_record(run_id).await?;
        if r.account_id != account {
            return Err(ServiceError::PermissionDenied(format!(
                "run {run_id} belongs to another account"
            )));
        }
        Ok(r)
    }

    /// Budget, remaining credits and totals of one run.
    async fn run_usage(&self, r: &RunRecord) -> Result<UsageView, ServiceError> {
        Ok(self.run_budget(r).await?.0)
    }

    /// [`Self::run_usage`], and the scope that binds what is left: `"run"` when the run's cap
    /// leaves less than the account, else `"account"`.
    pub(super) async fn run_budget(
        &self,
        r: &RunRecord,
    ) -> Result<(UsageView, &'static str), ServiceError> {
        let totals = self.ledger.totals(Scope::Run(r.run_id.clone())).await?;
        let account =
            self.ledger.account(&r.account_id).await?.ok_or_else(|| {
                ServiceError::Internal(format!("run {} has no account", r.run_id))
            })?;
        let account_left = account.budget.saturating_sub(account.spent);
        let (budget, remaining, scope) = match r.budget_cap {
            Some(cap) if cap.saturating_sub(totals.spent()) < account_left => {
                (cap, cap.saturating_sub(totals.spent()), "run")
            }
            Some(cap) => (cap, account_left, "account"),
            None => (account.budget, account_left, "account"),
        };
        Ok((UsageView::from_totals(budget, remaining, totals), scope))
    }

    /// A run with its usage.
    pub(super) async fn run_view(&self, r: RunRecord) -> Result<RunView, ServiceError> {
        let usage = self.run_usage(&r).await?;
        Ok(RunView::new(r, usage))
    }

    /// Opens a run of the calling account; its prices are fixed now.
    pub async fn open_run(&self, caller: &Caller, p: OpenRun) -> Result<RunView, ServiceError> {
        let account_id = Self::require_account(caller)?;
        check_text("label", &p.label, false)?;
        if let Some(cap) = p.budget_cap {
            check_credits("budget_cap", cap)?;
        }
        let expert = self.expert_named(&p.expert)?;
        let environment = match p.environment.as_deref().filter(|s| !s.is_empty()) {
            None => expert.environment.clone().unwrap_or_default(),
            Some(name) => {
                let env = self.environment_named(name)?;
                // The states are checked against the expert's own space when it labels them, so
                // observation bounds may differ (Gymnasium 1.x writes infinity where older
                // versions wrote f32::MAX); the kind and length may not, nor the actions.
                if !crate::catalog::spaces_fit(
                    (&env.observation_space, &env.action_space),
                    (&expert.observation_space, &expert.action_space),
                ) {
                    return Err(ServiceError::InvalidArgument(format!(
                        "expert {:?} does not act in environment {name:?} (spaces differ)",
                        p.expert
                    )));
                }
                name.to_owned()
            }
        };
        let account = self
            .ledger
            .account(account_id)
            .await?
            .ok_or_else(|| ServiceError::NotFound(format!("account {account_id}")))?;
        let (offline, interactive) = self.config.prices.for_expert(&p.expert);
        let record = RunRecord {
            run_id: new_id("run_"),
            account_id: account_id.to_owned(),
            expert: p.expert,
            environment,
            offline_price: account.offline_price.unwrap_or(offline),
            interactive_price: account.interactive_price.unwrap_or(interactive),
            budget_cap: p.budget_cap,
            spent: 0,
            closed: false,
            label: p.label,
            created_at_ms: now_ms(),
        };
        let record = self.ledger.open_run(record).await?;
        self.cache_run(record.clone());
        self.run_view(record).await
    }

    /// One run of the calling account (the admin may read any).
    pub async fn get_run(&self, caller: &Caller, run_id: &str) -> Result<RunView, ServiceError> {
        let r = self.readable_run(caller, run_id).await?;
        let fresh = self.ledger.run(&r.run_id).await?.unwrap_or(r);
        self.run_view(fresh).await
    }

    /// Closes a run of the calling account; later charges on it are refused (replays still work).
    pub async fn close_run(&self, caller: &Caller, run_id: &str) -> Result<RunView, ServiceError> {
        self.own_run(caller, run_id).await?;
        let r = self.ledger.close_run(run_id).await?;
        self.cache_run(r.clone());
        self.run_view(r).await
    }

    /// Usage of one run (`Some`) or of the calling account (`None`).
    pub async fn usage(
        &self,
        caller: &Caller,
        run_id: Option<&str>,
    ) -> Result<UsageView, ServiceError> {
        match run_id.filter(|s| !s.is_empty()) {
            Some(id) => {
                let r = self.readable_run(caller, id).await?;
                self.run_usage(&r).await
            }
            None => {
                let account_id = Self::require_account(caller)?;
                self.account_usage(account_id).await
            }
        }
    }

    /// Budget, remaining credits and totals of one account.
    pub(super) async fn account_usage(&self, account_id: &str) -> Result<UsageView, ServiceError> {
        let account = self
            .ledger
            .account(account_id)
            .await?
            .ok_or_else(|| ServiceError::NotFound(format!("account {account_id}")))?;
        let totals = self
            .ledger
            .totals(Scope::Account(account_id.to_owned()))
            .await?;
        Ok(UsageView::from_totals(
            account.budget,
            account.budget.saturating_sub(totals.spent()),
            totals,
        ))
    }
}
