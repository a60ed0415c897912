//! The types of the service API, with their OpenAPI schemas: the HTTP adapter serves them as they
//! are and the gRPC adapter converts them to messages. The values the learner shares (prices, usage,
//! demonstrations) are defined once in [`stagger_core::market`] and re-exported here.
//!
//! Request types refuse unknown fields, so a misspelt optional field is an error, not a default.
//!
//! Floats: states and actions are `f32` written in their shortest exact decimal form, so a state sent
//! over HTTP hashes to the same idempotency payload as over gRPC. JSON has no infinity: an unbounded
//! dimension of a box space is written `null`.

use serde::{Deserialize, Serialize};
use stagger_core::{Action, Space};
use utoipa::ToSchema;

use crate::ledger::{AccountRecord, ApiKeyRecord, LedgerEntry, RunRecord};

pub use stagger_core::market::{DemoMode, DemoStep, DemoTrajectory, Prices, Usage};

/// Spending of an account or a run (the service's name for [`Usage`]).
pub type UsageView = Usage;

/// One delivered trajectory (the service's name for [`DemoTrajectory`]).
pub type TrajectoryView = DemoTrajectory;

/// Who is calling, after authentication.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "type", content = "account_id", rename_all = "snake_case")]
pub enum Caller {
    /// The operator, with the server's admin key: reads everything, charges nothing.
    Admin,
    /// An account, with its own API key: sees only its own runs.
    Account(String),
}

/// One expert of the catalogue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExpertInfo {
    /// Name.
    pub name: String,
    /// Its environment, if the server has it (otherwise interactive annotation only).
    pub environment: Option<String>,
    /// One-line description: the operator's, or the expert's kind; never a file path or an
    /// address of the server's.
    pub description: String,
    /// States it labels.
    pub observation_space: Space,
    /// Actions it returns.
    pub action_space: Space,
    /// Prices before per-account overrides.
    pub default_prices: Prices,
    /// The expert's mean return over 20 seeded episodes in the server's environment
    /// (`stagger_core::expert_reference`); absent without an environment.
    pub reference_return: Option<f64>,
}

/// One environment of the catalogue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EnvironmentInfo {
    /// Name.
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Observation space.
    pub observation_space: Space,
    /// Action space.
    pub action_space: Space,
    /// Time limit `H`.
    pub horizon: u32,
}

/// The catalogue: the experts and environments this server serves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CatalogView {
    /// Experts by name.
    pub experts: Vec<ExpertInfo>,
    /// Environments by name.
    pub environments: Vec<EnvironmentInfo>,
}

/// An account, without its key, as the API shows it. The same fields as the ledger's
/// [`AccountRecord`] today, kept a type of its own on purpose: the wire shape (and its OpenAPI
/// schema) must not change when what the ledger stores does.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct AccountView {
    /// Identifier.
    pub account_id: String,
    /// Display name.
    pub name: String,
    /// Credits granted (initial budget plus top-ups).
    pub budget: u64,
    /// Credits spent.
    pub spent: u64,
    /// Offline price override.
    pub offline_price: Option<u64>,
    /// Interactive price override.
    pub interactive_price: Option<u64>,
    /// Unix milliseconds.
    pub created_at_ms: i64,
}

impl From<AccountRecord> for AccountView {
    fn from(a: AccountRecord) -> Self {
        Self {
            account_id: a.account_id,
            name: a.name,
            budget: a.budget,
            spent: a.spent,
            offline_price: a.offline_price,
            interactive_price: a.interactive_price,
            created_at_ms: a.created_at_ms,
        }
    }
}

/// A run (session) with its fixed prices and its usage.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct RunView {
    /// Identifier.
    pub run_id: String,
    /// Owning account.
    pub account_id: String,
    /// Expert.
    pub expert: String,
    /// Environment (empty when the expert has none).
    pub environment: String,
    /// Prices fixed when the run opened.
    pub prices: Prices,
    /// Spending cap of the run.
    pub budget_cap: Option<u64>,
    /// Closed runs refuse new charges.
    pub closed: bool,
    /// Free text.
    pub label: String,
    /// Unix milliseconds.
    pub created_at_ms: i64,
    /// Spending so far.
    pub usage: UsageView,
}

impl RunView {
    /// Combines a stored run with its usage.
    pub fn new(r: RunRecord, usage: UsageView) -> Self {
        Self {
            run_id: r.run_id,
            account_id: r.account_id,
            expert: r.expert,
            environment: r.environment,
            prices: Prices {
                offline: r.offline_price,
                interactive: r.interactive_price,
            },
            budget_cap: r.budget_cap,
            closed: r.closed,
            label: r.label,
            created_at_ms: r.created_at_ms,
            usage,
        }
    }
}

/// Parameters of opening a run (the body of `POST /v1/runs`).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct OpenRun {
    /// Expert name (see the catalogue; another name: 404).
    pub expert: String,
    /// Environment name; absent or empty: the expert's own.
    #[serde(default)]
    pub environment: Option<String>,
    /// Spending cap of the run, in credits.
    #[serde(default)]
    #[schema(maximum = 9223372036854775807_i64)]
    pub budget_cap: Option<u64>,
    /// Free text shown on dashboards (at most 256 characters).
    #[serde(default)]
    #[schema(value_type = super::validate::Text)]
    pub label: String,
}

/// Parameters of an interactive annotation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AnnotateParams {
    /// Run charged.
    pub run_id: String,
    /// Client-chosen idempotency key.
    pub idempotency_key: String,
    /// States to label.
    pub states: Vec<Vec<f32>>,
}

/// Result of an interactive annotation: the labels of an annotate request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Annotation {
    /// The request's key.
    pub idempotency_key: String,
    /// One action per state, in order.
    pub actions: Vec<Action>,
    /// Credits the request cost (also on replays, where nothing new was charged).
    pub charged: u64,
    /// True for an idempotent replay.
    pub replayed: bool,
}

/// Parameters of an offline demonstration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DemonstrateParams {
    /// Run charged.
    pub run_id: String,
    /// Client-chosen idempotency key.
    pub idempotency_key: String,
    /// Number of episodes.
    pub episodes: u32,
    /// Rollout seed; episode `i` uses [`crate::service::episode_seed`]`(seed, i)`.
    pub seed: u64,
    /// Sampling mode.
    #[serde(default)]
    pub mode: DemoMode,
}

/// Result of an offline demonstration: all trajectories of a demonstrate request (charged and
/// committed before they were sent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Demonstration {
    /// The trajectories, by episode.
    pub trajectories: Vec<TrajectoryView>,
    /// Credits of the whole request.
    pub charged: u64,
    /// True for an idempotent replay.
    pub replayed: bool,
}

/// Parameters of creating an account (the body of `POST /v1/admin/accounts`).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewAccountParams {
    /// Display name (not blank, at most 256 characters).
    #[schema(value_type = super::validate::RequiredText)]
    pub name: String,
    /// Initial budget in credits.
    #[schema(maximum = 9223372036854775807_i64)]
    pub budget: u64,
    /// Offline price override for this account's new runs.
    #[serde(default)]
    #[schema(maximum = 9223372036854775807_i64)]
    pub offline_price: Option<u64>,
    /// Interactive price override for this account's new runs.
    #[serde(default)]
    #[schema(maximum = 9223372036854775807_i64)]
    pub interactive_price: Option<u64>,
}

/// A created account and its key (shown once).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct CreatedAccount {
    /// The account.
    pub account: AccountView,
    /// Its API key; the server keeps only the hash.
    pub api_key: String,
    /// The key's identifier (to list, revoke or rotate it).
    pub key_id: String,
}

/// An API key of an account, without the key (which is shown only when it is created).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct KeyView {
    /// Identifier (`key_...`); not a secret.
    pub key_id: String,
    /// The account it authenticates.
    pub account_id: String,
    /// Free text naming the key's holder or use (`initial` for an account's first key).
    pub label: String,
    /// Unix milliseconds.
    pub created_at_ms: i64,
    /// When it was revoked (Unix milliseconds); absent (`null`) while the key is live.
    pub revoked_at_ms: Option<i64>,
}

impl From<ApiKeyRecord> for KeyView {
    fn from(k: ApiKeyRecord) -> Self {
        Self {
            key_id: k.key_id,
            account_id: k.account_id,
            label: k.label,
            created_at_ms: k.created_at_ms,
            revoked_at_ms: k.revoked_at_ms,
        }
    }
}

/// A new API key (shown once).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct CreatedKey {
    /// The key's record.
    pub key: KeyView,
    /// The API key itself; the server keeps only the hash.
    pub api_key: String,
}

/// A rotation: the new key (shown once) and the revoked one.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct RotatedKey {
    /// The new key's record (with the old key's label).
    pub key: KeyView,
    /// The new API key itself; the server keeps only the hash.
    pub api_key: String,
    /// The old key, revoked now.
    pub revoked: KeyView,
}

/// Dashboard: one account with its spending.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct AccountSummary {
    /// The account.
    pub account: AccountView,
    /// Budget, spent, remaining, counts and cost by kind, computed from the ledger.
    pub usage: UsageView,
    /// Number of runs.
    pub run_count: u64,
    /// Number of open runs.
    pub open_runs: u64,
}

/// Dashboard: a spending time series query.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SeriesQuery {
    /// Account (default: the caller's; required for the admin unless `run_id` is given).
    #[serde(default)]
    pub account_id: Option<String>,
    /// Restrict to one run.
    #[serde(default)]
    pub run_id: Option<String>,
    /// Bucket width in milliseconds (default 60 000).
    #[serde(default)]
    pub bucket_ms: Option<i64>,
    /// Start, Unix milliseconds inclusive (default: everything).
    #[serde(default)]
    pub from_ms: Option<i64>,
    /// End, Unix milliseconds exclusive (default: everything).
    #[serde(default)]
    pub to_ms: Option<i64>,
}

/// Dashboard: one bucket of spending.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct SpendingBucket {
    /// Bucket start, Unix milliseconds (a multiple of the bucket width).
    pub start_ms: i64,
    /// Offline states charged in the bucket.
    pub offline_count: u64,
    /// Interactive states charged in the bucket.
    pub interactive_count: u64,
    /// Offline credits in the bucket.
    pub offline_cost: u64,
    /// Interactive credits in the bucket.
    pub interactive_cost: u64,
    /// All credits in the bucket.
    pub spent: u64,
    /// Credits spent up to the end of this bucket (within the query range).
    pub cumulative: u64,
}

/// Dashboard: a spending time series (non-empty buckets only, oldest first).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct SpendingSeries {
    /// Account covered.
    pub account_id: Option<String>,
    /// Run covered.
    pub run_id: Option<String>,
    /// Bucket width in milliseconds.
    pub bucket_ms: i64,
    /// Buckets.
    pub buckets: Vec<SpendingBucket>,
}

/// Dashboard: the order of a page of ledger entries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EntryOrder {
    /// Oldest first, paged forward with `after` / `next_after` (the default).
    #[default]
    Oldest,
    /// Newest first, paged back in time with `before` / `next_before` (a dashboard's "latest").
    Newest,
}

/// Dashboard: a page request over ledger entries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PageQuery {
    /// Only entries with an `entry_id` greater than this: oldest first, the previous page's
    /// `next_after`; newest first, where the pages end.
    #[serde(default)]
    pub after: Option<u64>,
    /// Only entries with an `entry_id` smaller than this: newest first, the previous page's
    /// `next_before`; oldest first, where the pages end.
    #[serde(default)]
    pub before: Option<u64>,
    /// Page size (default 100, at most 1000).
    #[serde(default)]
    pub limit: Option<u32>,
    /// Order of the entries (default oldest first).
    #[serde(default)]
    pub order: EntryOrder,
}

/// Dashboard: a page request over an account's runs.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RunsQuery {
    /// Return the runs after this one (the previous page's `next_after`).
    #[serde(default)]
    pub after: Option<String>,
    /// Page size (default 100, at most 1000).
    #[serde(default)]
    pub limit: Option<u32>,
}

/// Dashboard: one page of an account's runs with their usage, oldest first.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct RunsPage {
    /// Account.
    pub account_id: String,
    /// Runs, oldest first.
    pub runs: Vec<RunView>,
    /// Pass as `after` to get the next page; absent (`null`) when this page is the last.
    pub next_after: Option<String>,
}

/// Dashboard: one page of a run's ledger entries.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct EntriesPage {
    /// Run.
    pub run_id: String,
    /// Entries, in the order asked for (oldest first by default).
    pub entries: Vec<LedgerEntry>,
    /// Oldest first: pass as `after` to get the next page; `null` when this page is the last
    /// (and always for newest first).
    pub next_after: Option<u64>,
    /// Newest first: pass as `before` to get the next (older) page; `null` when this page is the
    /// last (and always for oldest first).
    pub next_before: Option<u64>,
}
