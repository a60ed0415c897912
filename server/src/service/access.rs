//! Authentication (with its cache of API key hashes) and the checks of what a caller may do.

use super::Service;
use super::types::Caller;
use crate::auth;
use crate::error::ServiceError;

impl Service {
    /// Authenticates an `authorization` header value (`Bearer <key>`): the admin key or an
    /// account key. The call counts against the account's request rate.
    pub async fn authenticate(&self, authorization: Option<&str>) -> Result<Caller, ServiceError> {
        let caller = self.identify(authorization).await?;
        self.admit(&caller)?;
        Ok(caller)
    }

    /// Counts one more request of `caller` (a message of a stream) against its rate.
    pub fn admit(&self, caller: &Caller) -> Result<(), ServiceError> {
        match caller {
            Caller::Admin => Ok(()),
            Caller::Account(id) => self.admission.admit(id),
        }
    }

    /// The caller an `authorization` header value names.
    async fn identify(&self, authorization: Option<&str>) -> Result<Caller, ServiceError> {
        let key = auth::parse_bearer(authorization)?;
        let hash = auth::hash_key(key);
        if auth::same_secret(&hash, &self.admin_key_hash) {
            return Ok(Caller::Admin);
        }
        if let Some(id) = self.keys.read().get(&hash) {
            return Ok(Caller::Account(id.clone()));
        }
        match self.ledger.account_by_key_hash(&hash).await? {
            Some(a) => {
                self.keys.write().insert(hash, a.account_id.clone());
                Ok(Caller::Account(a.account_id))
            }
            None => Err(ServiceError::Unauthenticated("unknown API key".into())),
        }
    }

    /// The calling account; the admin key has none.
    pub(super) fn require_account(caller: &Caller) -> Result<&str, ServiceError> {
        match caller {
            Caller::Account(id) => Ok(id),
            Caller::Admin => Err(ServiceError::PermissionDenied(
                "the admin key has no account; use an account's API key".into(),
            )),
        }
    }

    /// Checks the caller is the admin.
    pub(super) fn require_admin(caller: &Caller) -> Result<(), ServiceError> {
        match caller {
            Caller::Admin => Ok(()),
            Caller::Account(_) => Err(ServiceError::PermissionDenied(
                "this operation needs the admin key".into(),
            )),
        }
    }

    /// Checks the caller may read `account_id`'s data.
    pub(super) fn require_reader(caller: &Caller, account_id: &str) -> Result<(), ServiceError> {
        match caller {
            Caller::Admin => Ok(()),
            Caller::Account(id) if id == account_id => Ok(()),
            Caller::Account(_) => Err(ServiceError::PermissionDenied(
                "this belongs to another account".into(),
            )),
        }
    }
}
