//! Authentication (with its cache of API key hashes) and the checks of what a caller may do.
//!
//! The cache maps a key's hash to its account, so a request costs one SHA-256 and one map lookup,
//! not a ledger read. Keys can be revoked, so an entry is trusted for [`KEY_CACHE_TTL`] only and
//! then checked against the ledger again; a revocation through this process evicts its key at
//! once ([`Service::forget_key`]). The TTL bounds how long a key revoked by *another* process on
//! the same ledger (a shared PostgreSQL backend) keeps working here.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use super::Service;
use super::types::Caller;
use crate::auth;
use crate::error::ServiceError;

/// How long a cached API key is trusted before the ledger is asked again.
pub const KEY_CACHE_TTL: Duration = Duration::from_secs(5);

/// API key hash -> account, with the time each entry was checked against the ledger.
#[derive(Debug, Default)]
pub(super) struct KeyCache {
    entries: HashMap<String, CachedKey>,
    /// Counts evictions: a ledger lookup that began before one may have read the key as live, so
    /// it must not put the key back.
    evictions: u64,
}

#[derive(Debug)]
struct CachedKey {
    account_id: String,
    checked: Instant,
}

impl Service {
    /// Authenticates an `authorization` header value (`Bearer <key>`): the admin key or a live
    /// account key. A revoked key is refused with a message saying so: only a holder of the key
    /// can learn it, and it tells the owner to switch to the new key rather than hunt for a typo.
    /// The call counts against the account's request rate.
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
        let evictions = {
            let cache = self.keys.read();
            if let Some(c) = cache.entries.get(&hash)
                && c.checked.elapsed() < self.key_ttl
            {
                return Ok(Caller::Account(c.account_id.clone()));
            }
            cache.evictions
        };
        match self.ledger.key_by_hash(&hash).await? {
            Some(k) if k.revoked_at_ms.is_none() => {
                let mut cache = self.keys.write();
                if cache.evictions == evictions {
                    let entry = CachedKey {
                        account_id: k.account_id.clone(),
                        checked: Instant::now(),
                    };
                    cache.entries.insert(hash, entry);
                }
                Ok(Caller::Account(k.account_id))
            }
            Some(_) => {
                // Revoked elsewhere (another process): drop what this one still remembered.
                self.keys.write().entries.remove(&hash);
                Err(ServiceError::Unauthenticated(
                    "this API key was revoked; use the account's new key".into(),
                ))
            }
            None => Err(ServiceError::Unauthenticated("unknown API key".into())),
        }
    }

    /// Checks that the `authorization` a long-lived call (an annotation stream) started with
    /// still authenticates `caller`; normally a cache hit. A call whose key was revoked since is
    /// refused from its next message on.
    pub async fn reauthenticate(
        &self,
        caller: &Caller,
        authorization: Option<&str>,
    ) -> Result<(), ServiceError> {
        if &self.authenticate(authorization).await? == caller {
            Ok(())
        } else {
            Err(ServiceError::Unauthenticated(
                "the API key of this call no longer authenticates its caller".into(),
            ))
        }
    }

    /// Evicts a key from the cache (after its revocation was committed), so it stops
    /// authenticating in this process at once.
    pub(super) fn forget_key(&self, key_hash: &str) {
        let mut cache = self.keys.write();
        cache.entries.remove(key_hash);
        cache.evictions += 1;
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
