//! Admin operations: creating and listing accounts, topping them up.

use super::Service;
use super::types::*;
use super::validate::{check_credits, check_id, check_text, new_id, now_ms};
use crate::auth;
use crate::error::ServiceError;
use crate::ledger::NewAccount;

impl Service {
    /// Creates an account (admin only) with its first API key (labelled `initial`); the key is
    /// returned once and stored hashed.
    pub async fn create_account(
        &self,
        caller: &Caller,
        p: NewAccountParams,
    ) -> Result<CreatedAccount, ServiceError> {
        Self::require_admin(caller)?;
        check_text("name", &p.name, true)?;
        check_credits("budget", p.budget)?;
        for price in [p.offline_price, p.interactive_price].into_iter().flatten() {
            check_credits("price", price)?;
        }
        let api_key = auth::generate_key(auth::ACCOUNT_KEY_PREFIX);
        let key_id = new_id("key_");
        let key_hash = auth::hash_key(&api_key);
        let record = self
            .ledger
            .create_account(NewAccount {
                account_id: new_id("acc_"),
                name: p.name,
                key_id: key_id.clone(),
                key_hash: key_hash.clone(),
                budget: p.budget,
                offline_price: p.offline_price,
                interactive_price: p.interactive_price,
                created_at_ms: now_ms(),
            })
            .await?;
        self.key_created(&key_hash);
        Ok(CreatedAccount {
            account: record.into(),
            api_key,
            key_id,
        })
    }

    /// Adds credits to an account (admin only); a non-empty idempotency key applies it once.
    pub async fn top_up(
        &self,
        caller: &Caller,
        account_id: &str,
        amount: u64,
        idempotency_key: &str,
    ) -> Result<AccountView, ServiceError> {
        Self::require_admin(caller)?;
        check_id("account", account_id)?;
        check_text("idempotency_key", idempotency_key, false)?;
        if amount == 0 {
            return Err(ServiceError::InvalidArgument(
                "amount must be positive".into(),
            ));
        }
        check_credits("amount", amount)?;
        let key = if idempotency_key.is_empty() {
            new_id("auto_")
        } else {
            idempotency_key.to_owned()
        };
        Ok(self
            .ledger
            .top_up(account_id, amount, &key, now_ms())
            .await?
            .into())
    }

    /// All accounts (admin only).
    pub async fn list_accounts(&self, caller: &Caller) -> Result<Vec<AccountView>, ServiceError> {
        Self::require_admin(caller)?;
        Ok(self
            .ledger
            .list_accounts()
            .await?
            .into_iter()
            .map(Into::into)
            .collect())
    }
}
