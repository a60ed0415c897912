//! The transport-free annotation service: authenticate -> validate -> charge -> label.
//!
//! The gRPC and HTTP adapters both call [`Service`]; they only convert types and map
//! [`ServiceError`](crate::error::ServiceError) categories to codes. Every charging operation
//! follows the same order: validate the whole request (nothing is charged for bad input), take the
//! in-flight slot of its idempotency key, compute the labels, then charge the whole request in one
//! ledger charge, which resolves only after the commit; a key used before with the same payload
//! replays the first answer instead, and one used with another payload is refused (one protocol
//! for all of it, in `idempotency`). Only then do the labels leave.
//!
//! One file per operation group, each its own `impl Service` block:
//! - `access`: authentication, the API key caches (live keys, and unknown or revoked ones) and the
//!   caller checks (`require_*`).
//! - `admission`: the per-account request rate and the caps on demonstrations in progress.
//! - `catalog`: the catalogue view and the lookup of a run's served expert and environment.
//! - `runs`: the run cache, opening, reading and closing runs, usage.
//! - `charging`: the charging operations, annotate and demonstrate.
//! - `idempotency`: the in-flight guard, the one idempotency protocol of every charge, payload hashes.
//! - `admin`: accounts and top-ups.
//! - `api_keys`: an account's API keys: creating, listing, revoking and rotating them.
//! - `dashboard`: the read queries of the dashboard endpoints.
//! - `human`: the annotation page's operations (annotators, the waiting states, labels) and the
//!   human experts' counters.
//! - `validate`: input checks shared by the operations, new ids and the clock.
//! - `demo`: seeded expert rollouts; [`types`]: the plain serde types.

mod access;
mod admin;
mod admission;
mod api_keys;
mod catalog;
mod charging;
mod dashboard;
mod demo;
mod human;
mod idempotency;
mod runs;
pub mod types;
mod validate;

#[cfg(test)]
mod tests;

use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

// parking_lot locks do not poison: a panic while holding one of these short critical sections
// (plain map inserts and lookups) cannot leave a map half-updated, so there is nothing to recover.
use parking_lot::{Mutex, RwLock};

use crate::auth;
use crate::catalog::Catalog;
use crate::config::ServerConfig;
use crate::ledger::{Ledger, RunRecord};

pub use access::{KEY_CACHE_TTL, NEGATIVE_KEY_CACHE_CAPACITY, NEGATIVE_KEY_CACHE_TTL};
pub use demo::episode_seed;
pub use human::MAX_QUEUE_PAGE;
pub use types::*;
pub use validate::{MAX_TEXT, RequiredText, Text, now_ms};

/// Most runs the service keeps in memory (about 200 bytes each).
pub const RUN_CACHE_CAPACITY: usize = 65_536;

/// The annotation service. Cheap to share behind an `Arc`.
pub struct Service {
    config: Arc<ServerConfig>,
    catalog: Catalog,
    ledger: Arc<dyn Ledger>,
    admin_key_hash: String,
    /// API key hash -> account id, each entry trusted for `key_ttl` (see `access`).
    keys: RwLock<access::KeyCache>,
    /// How long a cached key is trusted before the ledger is asked again.
    key_ttl: Duration,
    /// Key hashes the ledger did not know or knew as revoked (see `access`).
    misses: access::NegativeKeyCache,
    /// How long such a key is refused without asking the ledger again.
    negative_key_ttl: Duration,
    /// Immutable part of runs (owner, expert, prices, cap) and the closed flag, which only goes
    /// from false to true; the ledger checks `closed` again inside the charge transaction. Holds
    /// at most [`RUN_CACHE_CAPACITY`] runs (the ones in use; the others are read again).
    runs: quick_cache::sync::Cache<String, RunRecord>,
    /// (account, idempotency key) of requests being processed.
    in_flight: Mutex<HashSet<(String, String)>>,
    /// Request rates and the caps on expensive work.
    admission: admission::Admission,
}

impl std::fmt::Debug for Service {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Service")
            .field("catalog", &self.catalog)
            .finish_non_exhaustive()
    }
}

impl Service {
    /// A service over a catalogue and a ledger; `admin_key` is the plain admin key.
    pub fn new(
        config: ServerConfig,
        catalog: Catalog,
        ledger: Arc<dyn Ledger>,
        admin_key: &str,
    ) -> Self {
        Self {
            catalog,
            ledger,
            admin_key_hash: auth::hash_key(admin_key),
            keys: RwLock::new(access::KeyCache::default()),
            key_ttl: KEY_CACHE_TTL,
            misses: access::NegativeKeyCache::new(NEGATIVE_KEY_CACHE_CAPACITY),
            negative_key_ttl: NEGATIVE_KEY_CACHE_TTL,
            runs: quick_cache::sync::Cache::new(RUN_CACHE_CAPACITY),
            in_flight: Mutex::new(HashSet::new()),
            admission: admission::Admission::new(&config.limits),
            config: Arc::new(config),
        }
    }

    /// The same service trusting a cached API key for `ttl` instead of [`KEY_CACHE_TTL`] (how
    /// late a key revoked by another process on the same ledger stops working here), and
    /// remembering an unknown or revoked one for `ttl` instead of [`NEGATIVE_KEY_CACHE_TTL`] (how
    /// late a key created by another process works here after a failed attempt).
    pub fn with_key_cache_ttl(mut self, ttl: Duration) -> Self {
        self.key_ttl = ttl;
        self.negative_key_ttl = ttl;
        self
    }

    /// The configuration the service runs with.
    pub fn config(&self) -> &Arc<ServerConfig> {
        &self.config
    }

    /// The catalogue.
    pub fn catalog_ref(&self) -> &Catalog {
        &self.catalog
    }

    /// The ledger (for shutdown and for tests that inspect it).
    pub fn ledger(&self) -> &Arc<dyn Ledger> {
        &self.ledger
    }

    /// Number of charging requests being processed now (for shutdown and tests).
    pub fn in_flight_requests(&self) -> usize {
        self.in_flight.lock().len()
    }
}
