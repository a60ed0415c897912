//! The durable ledger: accounts and their API keys, runs, append-only charges and idempotency
//! records.
//!
//! [`Ledger`] is the storage-neutral trait; two backends implement it:
//! - `sqlite`: [`SqliteLedger`], the embedded default in the data directory (one server process);
//! - `postgres`: [`PostgresLedger`], a shared PostgreSQL database that any number of server
//!   replicas use at once.
//!
//! The one operation that matters is [`Ledger::charge`]: idempotency check, budget check (account and run
//! cap) and insert happen atomically, and the returned future resolves only after the charge is durable.
//! [`Ledger::claim_key`] marks a key in flight for every server on the ledger, and [`Ledger::hold`]
//! sets credits aside for it before work that costs someone's time.

mod claim;
#[cfg(test)]
pub(crate) mod fixtures;
mod hold;
pub mod postgres;
mod sqlite;

pub use claim::KeyClaim;
pub use hold::{Hold, HoldRequest};
pub use postgres::PostgresLedger;
pub use sqlite::SqliteLedger;
/// Counts and costs by kind, what [`Ledger::totals`] sums the charges to.
pub use stagger_core::market::Totals;

use futures::future::BoxFuture;
use serde::{Deserialize, Serialize};
use stagger_core::AnnotationKind;

/// Why a ledger operation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LedgerError {
    /// Unknown account or run.
    #[error("{0} not found")]
    NotFound(String),
    /// The charge would overspend; nothing was written.
    #[error("budget exhausted: {scope} has {remaining} left, requested {requested}")]
    BudgetExhausted {
        /// "account" or "run".
        scope: &'static str,
        /// Credits left in that scope.
        remaining: u64,
        /// Credits the charge would cost.
        requested: u64,
    },
    /// The idempotency key exists with another payload hash.
    #[error("idempotency key {key:?} reused with another payload")]
    IdempotencyMismatch {
        /// The key.
        key: String,
    },
    /// The run is closed.
    #[error("run {run_id} is closed")]
    RunClosed {
        /// The run.
        run_id: String,
    },
    /// A value the ledger cannot store (for example a budget above `i64::MAX`).
    #[error("invalid: {0}")]
    Invalid(String),
    /// The ledger was shut down.
    #[error("the ledger is shut down")]
    Closed,
    /// The storage cannot be reached now (a database that is down, restarting or out of
    /// connections); nothing was written, or (for a charge whose commit was cut off) the outcome is
    /// unknown and a retry with the same idempotency key settles it.
    #[error("storage unavailable: {0}")]
    Unavailable(String),
    /// The storage backend failed.
    #[error("storage: {0}")]
    Storage(String),
}

/// Result of ledger operations.
pub type LedgerResult<T> = Result<T, LedgerError>;

/// The number of runs of an account.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunCounts {
    /// Every run.
    pub total: u64,
    /// Runs not closed.
    pub open: u64,
}

/// An account as stored.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AccountRecord {
    /// Identifier (`acc_...`).
    pub account_id: String,
    /// Display name.
    pub name: String,
    /// Total credits granted (initial budget plus top-ups).
    pub budget: u64,
    /// Credits spent (kept in the same transaction as the charges; equals their sum).
    pub spent: u64,
    /// Per-account offline price override.
    pub offline_price: Option<u64>,
    /// Per-account interactive price override.
    pub interactive_price: Option<u64>,
    /// Unix milliseconds.
    pub created_at_ms: i64,
}

/// A new account to insert.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NewAccount {
    /// Identifier chosen by the caller.
    pub account_id: String,
    /// Display name.
    pub name: String,
    /// Identifier of the account's first API key (`key_...`), chosen by the caller.
    pub key_id: String,
    /// SHA-256 hex of the first API key.
    pub key_hash: String,
    /// Initial budget.
    pub budget: u64,
    /// Offline price override.
    pub offline_price: Option<u64>,
    /// Interactive price override.
    pub interactive_price: Option<u64>,
    /// Unix milliseconds.
    pub created_at_ms: i64,
}

/// An API key as stored: only its hash, never the key.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ApiKeyRecord {
    /// Identifier (`key_...`), shown in listings; not a secret.
    pub key_id: String,
    /// The account the key authenticates.
    pub account_id: String,
    /// SHA-256 hex of the key (the service uses it to evict the key from its cache; it never
    /// leaves the server).
    pub key_hash: String,
    /// Free text naming the key's holder or use.
    pub label: String,
    /// Unix milliseconds.
    pub created_at_ms: i64,
    /// When the key was revoked (Unix milliseconds); a revoked key authenticates nothing.
    pub revoked_at_ms: Option<i64>,
}

/// A new API key to insert.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NewApiKey {
    /// Identifier chosen by the caller.
    pub key_id: String,
    /// Owning account (must exist).
    pub account_id: String,
    /// SHA-256 hex of the key.
    pub key_hash: String,
    /// Free text.
    pub label: String,
    /// Unix milliseconds.
    pub created_at_ms: i64,
}

/// A key rotation: which key is revoked and what replaces it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyRotation {
    /// Owning account.
    pub account_id: String,
    /// The key revoked.
    pub key_id: String,
    /// Identifier of the new key, chosen by the caller.
    pub new_key_id: String,
    /// SHA-256 hex of the new key.
    pub new_key_hash: String,
    /// Unix milliseconds: the revocation time and the new key's creation time.
    pub at_ms: i64,
}

/// A run as stored; its prices are fixed at open.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunRecord {
    /// Identifier (`run_...`).
    pub run_id: String,
    /// Owning account.
    pub account_id: String,
    /// Expert name.
    pub expert: String,
    /// Environment name (empty for experts without an environment).
    pub environment: String,
    /// Offline price per state.
    pub offline_price: u64,
    /// Interactive price per state.
    pub interactive_price: u64,
    /// Optional spending cap.
    pub budget_cap: Option<u64>,
    /// Credits spent on this run.
    pub spent: u64,
    /// Closed runs refuse charges.
    pub closed: bool,
    /// Free text.
    pub label: String,
    /// Unix milliseconds.
    pub created_at_ms: i64,
}

/// One charge to apply atomically.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChargeRequest {
    /// Run charged.
    pub run_id: String,
    /// Account charged (must own the run).
    pub account_id: String,
    /// Offline or interactive.
    pub kind: AnnotationKind,
    /// Number of states.
    pub count: u64,
    /// Price per state.
    pub unit_price: u64,
    /// Client-chosen idempotency key (scoped by account).
    pub idempotency_key: String,
    /// Hash of the request payload (hex).
    pub payload_hash: String,
    /// The response to replay for a retry with the same key and payload.
    pub response: Vec<u8>,
    /// Unix milliseconds.
    pub at_ms: i64,
}

impl ChargeRequest {
    /// Credits the charge costs (the price rule of `stagger_core::market`).
    pub fn amount(&self) -> u64 {
        stagger_core::market::prices::amount(self.count, self.unit_price)
    }
}

impl RunRecord {
    /// The run's prices, fixed at open.
    pub fn prices(&self) -> stagger_core::market::Prices {
        stagger_core::market::Prices {
            offline: self.offline_price,
            interactive: self.interactive_price,
        }
    }
}

/// A stored idempotency record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IdempotencyRecord {
    /// Hash of the payload that first used the key.
    pub payload_hash: String,
    /// The stored response.
    pub response: Vec<u8>,
    /// Credits charged by the original request.
    pub amount: u64,
}

/// What a charge did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChargeOutcome {
    /// Newly charged and durable.
    Charged {
        /// Ledger entry id.
        entry_id: u64,
        /// Credits charged.
        amount: u64,
    },
    /// The same key and payload were charged before: nothing charged now.
    Replayed(IdempotencyRecord),
}

/// One ledger entry (an applied charge).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct LedgerEntry {
    /// Monotonic entry id (the pagination cursor).
    pub entry_id: u64,
    /// Run charged.
    pub run_id: String,
    /// Account charged.
    pub account_id: String,
    /// Offline or interactive.
    pub kind: AnnotationKind,
    /// Number of states.
    pub count: u64,
    /// Price per state.
    pub unit_price: u64,
    /// count x unit_price.
    pub amount: u64,
    /// Idempotency key of the request.
    pub idempotency_key: String,
    /// Payload hash of the request.
    pub payload_hash: String,
    /// Unix milliseconds.
    pub created_at_ms: i64,
}

/// One bucket of a spending time series.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SeriesBucket {
    /// Bucket start, Unix milliseconds (a multiple of the bucket width).
    pub start_ms: i64,
    /// Totals of the charges inside the bucket.
    pub totals: Totals,
}

/// Which charges a query covers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Scope {
    /// All charges of an account.
    Account(String),
    /// All charges of a run.
    Run(String),
}

/// The storage of the service. Methods return boxed futures so the trait stays object-safe and a
/// network database can implement it without blocking threads.
pub trait Ledger: Send + Sync + 'static {
    /// Inserts an account with its first API key.
    fn create_account(&self, account: NewAccount) -> BoxFuture<'_, LedgerResult<AccountRecord>>;
    /// One account.
    fn account(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<Option<AccountRecord>>>;
    /// All accounts, oldest first.
    fn list_accounts(&self) -> BoxFuture<'_, LedgerResult<Vec<AccountRecord>>>;
    /// Adds credits; the same idempotency key applies the top-up once.
    fn top_up(
        &self,
        account_id: &str,
        amount: u64,
        idempotency_key: &str,
        at_ms: i64,
    ) -> BoxFuture<'_, LedgerResult<AccountRecord>>;
    /// Inserts a run.
    fn open_run(&self, run: RunRecord) -> BoxFuture<'_, LedgerResult<RunRecord>>;
    /// One run.
    fn run(&self, run_id: &str) -> BoxFuture<'_, LedgerResult<Option<RunRecord>>>;
    /// At most `limit` runs of an account, oldest first, starting after the run `after` (the
    /// order is by creation time, then run id); `after` must be a run of the account.
    fn runs_of(
        &self,
        account_id: &str,
        after: Option<&str>,
        limit: u32,
    ) -> BoxFuture<'_, LedgerResult<Vec<RunRecord>>>;
    /// How many runs an account has, and how many of them are open.
    fn run_counts(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<RunCounts>>;
    /// Marks a run closed (idempotent).
    fn close_run(&self, run_id: &str) -> BoxFuture<'_, LedgerResult<RunRecord>>;
    /// The idempotency record of `(account, key)`, if any.
    fn idempotency(
        &self,
        account_id: &str,
        key: &str,
    ) -> BoxFuture<'_, LedgerResult<Option<IdempotencyRecord>>>;
    /// Atomically: replay or refuse by idempotency key, check budgets, append the charge. Resolves
    /// only once the charge is durable.
    fn charge(&self, charge: ChargeRequest) -> BoxFuture<'_, LedgerResult<ChargeOutcome>>;
    /// Totals of the charges in `scope`, computed from the charges.
    fn totals(&self, scope: Scope) -> BoxFuture<'_, LedgerResult<Totals>>;
    /// Charges of a run with `entry_id > after`, oldest first, at most `limit`.
    fn entries(
        &self,
        run_id: &str,
        after: u64,
        limit: u32,
    ) -> BoxFuture<'_, LedgerResult<Vec<LedgerEntry>>>;
    /// Charges of a run with `entry_id < before`, newest first, at most `limit`.
    fn entries_before(
        &self,
        run_id: &str,
        before: u64,
        limit: u32,
    ) -> BoxFuture<'_, LedgerResult<Vec<LedgerEntry>>>;
    /// Non-empty buckets of width `bucket_ms` of the charges in `scope` within `[from_ms, to_ms)`.
    fn series(
        &self,
        scope: Scope,
        bucket_ms: i64,
        from_ms: i64,
        to_ms: i64,
    ) -> BoxFuture<'_, LedgerResult<Vec<SeriesBucket>>>;
    /// Adds an API key to an existing account (`NotFound` for an unknown account).
    fn create_key(&self, key: NewApiKey) -> BoxFuture<'_, LedgerResult<ApiKeyRecord>>;
    /// The API key hashing to `key_hash`, live or revoked.
    fn key_by_hash(&self, key_hash: &str) -> BoxFuture<'_, LedgerResult<Option<ApiKeyRecord>>>;
    /// The API keys of an account, live and revoked, oldest first (`NotFound` for an unknown
    /// account).
    fn list_keys(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<Vec<ApiKeyRecord>>>;
    /// Revokes key `key_id` of `account_id` at `at_ms`; a key revoked before keeps its first
    /// revocation time. `NotFound` for an unknown account, or a key it does not own.
    fn revoke_key(
        &self,
        account_id: &str,
        key_id: &str,
        at_ms: i64,
    ) -> BoxFuture<'_, LedgerResult<ApiKeyRecord>>;
    /// In one transaction: revokes the live key `rotation.key_id` of `rotation.account_id` and
    /// inserts its replacement, which takes the old key's label; returns `(revoked, created)`.
    /// `NotFound` as for [`Ledger::revoke_key`], `Invalid` if the key is revoked already (nothing
    /// is written).
    fn rotate_key(
        &self,
        rotation: KeyRotation,
    ) -> BoxFuture<'_, LedgerResult<(ApiKeyRecord, ApiKeyRecord)>>;
    /// Marks `(account, key)` in flight for every server on this ledger until the returned claim
    /// is dropped or the key's charge is decided; `None` if another server holds it now. A ledger
    /// only one process can open (SQLite) needs no shared claim: the service's own in-flight set
    /// covers it, and this default claims everything.
    fn claim_key(
        &self,
        _account_id: &str,
        _key: &str,
    ) -> BoxFuture<'_, LedgerResult<Option<KeyClaim>>> {
        Box::pin(std::future::ready(Ok(Some(KeyClaim::local()))))
    }
    /// Sets `request.amount` credits aside for the key in flight (claimed by this server with
    /// [`Ledger::claim_key`]), after checking them against what the account's budget and the
    /// run's cap leave once every charge and every other hold is counted; every charge and hold
    /// after it counts it in turn. The key's own charge consumes the hold in its transaction;
    /// dropping the [`Hold`] releases it otherwise. Refused with `NotFound` (no such run of the
    /// account), `RunClosed` or `BudgetExhausted`, holding nothing.
    fn hold(&self, request: HoldRequest) -> BoxFuture<'_, LedgerResult<Hold>>;
    /// Whether the storage answers now (the readiness probe asks). An embedded ledger that opened
    /// is always there: this default says so.
    fn ping(&self) -> BoxFuture<'_, LedgerResult<()>> {
        Box::pin(std::future::ready(Ok(())))
    }
    /// Stops accepting writes after the pending ones are committed.
    fn shutdown(&self) -> BoxFuture<'_, ()>;
}
