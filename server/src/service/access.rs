//! Authentication (with its caches of API key hashes) and the checks of what a caller may do.
//!
//! The cache maps a key's hash to its account, so a request costs one SHA-256 and one map lookup,
//! not a ledger read. Keys can be revoked, so an entry is trusted for [`KEY_CACHE_TTL`] only and
//! then checked against the ledger again; a revocation through this process evicts its key at
//! once ([`Service::forget_key`]). The TTL bounds how long a key revoked by *another* process on
//! the same ledger (a shared PostgreSQL backend) keeps working here.
//!
//! A key the ledger does not know, or knows as revoked, is remembered too (the negative cache),
//! for [`NEGATIVE_KEY_CACHE_TTL`], in at most [`NEGATIVE_KEY_CACHE_CAPACITY`] entries (the least
//! used go first): a client that repeats a wrong or revoked key, or an attacker replaying a list
//! of keys, costs a hash and a cache lookup per request, not a ledger read. A key never seen before
//! still costs one ledger read (a rate limit in front of the server bounds those). A key created
//! through this process is evicted from the negative cache when its creation commits, so it works
//! at once even if it was tried before; one created through another process on the same ledger
//! works here within [`NEGATIVE_KEY_CACHE_TTL`] of a failed attempt (and at once without one).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use parking_lot::Mutex;

use super::Service;
use super::types::Caller;
use crate::auth;
use crate::error::ServiceError;

/// How long a cached API key is trusted before the ledger is asked again.
pub const KEY_CACHE_TTL: Duration = Duration::from_secs(5);
/// How long a key the ledger did not know (or knew as revoked) is refused without asking again.
pub const NEGATIVE_KEY_CACHE_TTL: Duration = Duration::from_secs(5);
/// Most unknown or revoked keys remembered at once (about 150 bytes each).
pub const NEGATIVE_KEY_CACHE_CAPACITY: usize = 16_384;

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

/// Key hashes the ledger did not know or knew as revoked, bounded in size and age.
pub(super) struct NegativeKeyCache {
    misses: quick_cache::sync::Cache<String, Miss>,
    /// Counts the keys created through this process; a lookup that began before one may have
    /// missed that very key, so it must not remember the miss. Held while a miss is remembered,
    /// so a creation cannot slip between the check and the insert.
    creations: Mutex<u64>,
}

#[derive(Debug, Clone, Copy)]
struct Miss {
    revoked: bool,
    at: Instant,
}

impl std::fmt::Debug for NegativeKeyCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NegativeKeyCache")
            .field("len", &self.misses.len())
            .finish_non_exhaustive()
    }
}

impl NegativeKeyCache {
    /// An empty cache of at most `capacity` keys.
    pub(super) fn new(capacity: usize) -> Self {
        Self {
            misses: quick_cache::sync::Cache::new(capacity),
            creations: Mutex::new(0),
        }
    }

    /// The refusal of `hash` if it missed less than `ttl` ago.
    fn refusal(&self, hash: &str, ttl: Duration) -> Option<ServiceError> {
        let miss = self.misses.get(hash)?;
        (miss.at.elapsed() < ttl).then(|| refusal(miss.revoked))
    }

    /// Remembers that `hash` missed, unless a key was created since `creations` was read.
    fn remember(&self, hash: String, revoked: bool, creations: u64) {
        let now = self.creations.lock();
        if *now == creations {
            let at = Instant::now();
            self.misses.insert(hash, Miss { revoked, at });
        }
    }

    /// The number of keys created so far, read before a ledger lookup.
    fn creations(&self) -> u64 {
        *self.creations.lock()
    }

    /// `hash` belongs to a key just created: forget any miss of it, and of lookups in progress.
    fn created(&self, hash: &str) {
        let mut creations = self.creations.lock();
        *creations += 1;
        self.misses.remove(hash);
    }

    /// Keys remembered now.
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.misses.len()
    }
}

/// The refusal of a key the ledger does not know, or knows as revoked. A revoked key is refused
/// with a message saying so: only a holder of the key can learn it, and it tells the owner to
/// switch to the new key rather than hunt for a typo.
fn refusal(revoked: bool) -> ServiceError {
    ServiceError::Unauthenticated(if revoked {
        "this API key was revoked; use the account's new key".into()
    } else {
        "unknown API key".into()
    })
}

impl Service {
    /// Authenticates an `authorization` header value (`Bearer <key>`): the admin key or a live
    /// account key (a revoked key is refused saying so). The call counts against the account's
    /// request rate.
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
        if let Some(refused) = self.misses.refusal(&hash, self.negative_key_ttl) {
            return Err(refused);
        }
        let creations = self.misses.creations();
        let found = self.ledger.key_by_hash(&hash).await?;
        let result = match &found {
            Some(k) if k.revoked_at_ms.is_none() => "live",
            Some(_) => "revoked",
            None => "unknown",
        };
        metrics::counter!(crate::metrics::KEY_LOOKUPS, "result" => result).increment(1);
        match found {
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
                self.misses.remember(hash, true, creations);
                Err(refusal(true))
            }
            None => {
                self.misses.remember(hash, false, creations);
                Err(refusal(false))
            }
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

    /// Evicts a key from the negative cache (after its creation was committed), so it
    /// authenticates in this process at once even if it was tried before.
    pub(super) fn key_created(&self, key_hash: &str) {
        self.misses.created(key_hash);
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
