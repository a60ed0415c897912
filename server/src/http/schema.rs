//! The JSON wire types of the HTTP API, with their OpenAPI schemas, and the conversions from and to
//! the service types (the HTTP counterpart of `grpc/convert.rs`). Conversions destructure every
//! service type field by field, so a field added to the service breaks the build here instead of
//! silently missing from the API.
//!
//! Floats: states and actions are `f32` written in their shortest exact decimal form, so a state sent
//! over HTTP hashes to the same idempotency payload as over gRPC. JSON has no infinity: an unbounded
//! dimension of a box space is written `null`.

use serde::{Deserialize, Serialize};
use stagger_core::{Action, AnnotationKind, Space};
use utoipa::ToSchema;

use crate::ledger::LedgerEntry;
use crate::service::{
    AccountSummary, AccountView, Annotation, CatalogView, CreatedAccount, DemoMode, DemoStep,
    Demonstration, EntriesPage, EnvironmentInfo, ExpertInfo, Prices, RunView, SpendingBucket,
    SpendingSeries, TrajectoryView, UsageView,
};

// ------------------------------------------------------------------------------------ errors

/// Error response.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

/// What went wrong.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable snake_case code: `invalid_argument`, `malformed_request`, `unauthenticated`,
    /// `permission_denied`, `not_found`, `budget_exhausted`, `idempotency_mismatch`, `in_flight`,
    /// `run_closed`, `payload_too_large`, `unavailable`, `internal`, ...
    pub code: String,
    /// Human-readable message.
    pub message: String,
}

// ------------------------------------------------------------------------------------ core values

/// An observation or action space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum SpaceJson {
    /// Integers `0..n`; as an observation, a vector of length 1 holding the index.
    Discrete {
        /// Number of elements.
        n: u64,
    },
    /// Vectors of `low.len()` floats; `null` bounds are unbounded.
    Box {
        /// Lower bounds (`null` = minus infinity).
        low: Vec<Option<f32>>,
        /// Upper bounds (`null` = plus infinity).
        high: Vec<Option<f32>>,
    },
}

impl From<Space> for SpaceJson {
    fn from(s: Space) -> Self {
        let finite = |v: Vec<f32>| v.into_iter().map(|x| x.is_finite().then_some(x)).collect();
        match s {
            Space::Discrete { n } => SpaceJson::Discrete { n: n as u64 },
            Space::Box { low, high } => SpaceJson::Box {
                low: finite(low),
                high: finite(high),
            },
        }
    }
}

/// An expert action: a discrete index, or a vector for continuous action spaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum ActionJson {
    /// Index into a discrete action space.
    Discrete(u64),
    /// A point of a box action space.
    Continuous(Vec<f32>),
}

impl From<Action> for ActionJson {
    fn from(a: Action) -> Self {
        match a {
            Action::Discrete(i) => ActionJson::Discrete(i as u64),
            Action::Continuous(v) => ActionJson::Continuous(v),
        }
    }
}

/// Offline (demonstration states) or interactive (asked states).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum KindJson {
    /// A state inside an expert demonstration.
    Offline,
    /// A state the learner asked about.
    Interactive,
}

impl From<AnnotationKind> for KindJson {
    fn from(k: AnnotationKind) -> Self {
        match k {
            AnnotationKind::Offline => KindJson::Offline,
            AnnotationKind::Interactive => KindJson::Interactive,
        }
    }
}

// ------------------------------------------------------------------------------------ catalogue

/// Prices in integer credits per state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct PricesJson {
    /// Offline price (demonstration states).
    pub offline: u64,
    /// Interactive price (asked states).
    pub interactive: u64,
}

impl From<Prices> for PricesJson {
    fn from(p: Prices) -> Self {
        let Prices {
            offline,
            interactive,
        } = p;
        Self {
            offline,
            interactive,
        }
    }
}

/// One expert of the catalogue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExpertJson {
    /// Name.
    pub name: String,
    /// Its environment on this server, if any (otherwise interactive annotation only).
    pub environment: Option<String>,
    /// One-line description.
    pub description: String,
    /// States it labels.
    pub observation_space: SpaceJson,
    /// Actions it returns.
    pub action_space: SpaceJson,
    /// Prices before per-account overrides.
    pub default_prices: PricesJson,
    /// The expert's mean return over 20 seeded episodes in the server's environment; absent
    /// without an environment.
    pub reference_return: Option<f64>,
}

/// One environment of the catalogue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EnvironmentJson {
    /// Name.
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Observation space.
    pub observation_space: SpaceJson,
    /// Action space.
    pub action_space: SpaceJson,
    /// Time limit `H`.
    pub horizon: u32,
}

/// The experts and environments this server serves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CatalogJson {
    /// Experts.
    pub experts: Vec<ExpertJson>,
    /// Environments.
    pub environments: Vec<EnvironmentJson>,
}

impl From<CatalogView> for CatalogJson {
    fn from(c: CatalogView) -> Self {
        let CatalogView {
            experts,
            environments,
        } = c;
        Self {
            experts: experts
                .into_iter()
                .map(|e| {
                    let ExpertInfo {
                        name,
                        environment,
                        description,
                        observation_space,
                        action_space,
                        default_prices,
                        reference_return,
                    } = e;
                    ExpertJson {
                        name,
                        environment,
                        description,
                        observation_space: observation_space.into(),
                        action_space: action_space.into(),
                        default_prices: default_prices.into(),
                        reference_return,
                    }
                })
                .collect(),
            environments: environments
                .into_iter()
                .map(|e| {
                    let EnvironmentInfo {
                        name,
                        description,
                        observation_space,
                        action_space,
                        horizon,
                    } = e;
                    EnvironmentJson {
                        name,
                        description,
                        observation_space: observation_space.into(),
                        action_space: action_space.into(),
                        horizon,
                    }
                })
                .collect(),
        }
    }
}

// ------------------------------------------------------------------------------------ usage, runs

/// Spending of an account or a run, computed from the ledger.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct UsageJson {
    /// Credits available in this scope (account budget, or the run's cap when it has one).
    pub budget: u64,
    /// Credits spent in this scope.
    pub spent: u64,
    /// Credits that can still be spent (for a run, also bounded by the account).
    pub remaining: u64,
    /// Offline states charged.
    pub offline_count: u64,
    /// Interactive states charged.
    pub interactive_count: u64,
    /// Credits for offline states.
    pub offline_cost: u64,
    /// Credits for interactive states.
    pub interactive_cost: u64,
}

impl From<UsageView> for UsageJson {
    fn from(u: UsageView) -> Self {
        let UsageView {
            budget,
            spent,
            remaining,
            offline_count,
            interactive_count,
            offline_cost,
            interactive_cost,
        } = u;
        Self {
            budget,
            spent,
            remaining,
            offline_count,
            interactive_count,
            offline_cost,
            interactive_cost,
        }
    }
}

/// A run (session) with its fixed prices and its usage.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct RunJson {
    /// Identifier.
    pub run_id: String,
    /// Owning account.
    pub account_id: String,
    /// Expert.
    pub expert: String,
    /// Environment (empty when the expert has none).
    pub environment: String,
    /// Prices fixed when the run opened.
    pub prices: PricesJson,
    /// Spending cap of the run.
    pub budget_cap: Option<u64>,
    /// Closed runs refuse new charges.
    pub closed: bool,
    /// Free text.
    pub label: String,
    /// Unix milliseconds.
    pub created_at_ms: i64,
    /// Spending so far.
    pub usage: UsageJson,
}

impl From<RunView> for RunJson {
    fn from(r: RunView) -> Self {
        let RunView {
            run_id,
            account_id,
            expert,
            environment,
            prices,
            budget_cap,
            closed,
            label,
            created_at_ms,
            usage,
        } = r;
        Self {
            run_id,
            account_id,
            expert,
            environment,
            prices: prices.into(),
            budget_cap,
            closed,
            label,
            created_at_ms,
            usage: usage.into(),
        }
    }
}

/// Body of `POST /v1/runs`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct OpenRunBody {
    /// Expert name (see the catalogue).
    pub expert: String,
    /// Environment name; absent or empty: the expert's own.
    #[serde(default)]
    pub environment: Option<String>,
    /// Spending cap of the run, in credits.
    #[serde(default)]
    pub budget_cap: Option<u64>,
    /// Free text shown on dashboards.
    #[serde(default)]
    pub label: String,
}

impl From<OpenRunBody> for crate::service::OpenRun {
    fn from(b: OpenRunBody) -> Self {
        Self {
            expert: b.expert,
            environment: b.environment,
            budget_cap: b.budget_cap,
            label: b.label,
        }
    }
}

// ------------------------------------------------------------------------------------ annotation

/// Body of `POST /v1/runs/{run_id}/annotate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AnnotateBody {
    /// Client-chosen idempotency key: a retry with the same key and states replays the stored
    /// labels without charging again; the same key with other states is refused with 422.
    pub idempotency_key: String,
    /// States to label, each a vector of finite numbers in the expert's observation space.
    pub states: Vec<Vec<f32>>,
}

/// Labels of an annotate request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AnnotationJson {
    /// The request's idempotency key.
    pub idempotency_key: String,
    /// One action per state, in order.
    pub actions: Vec<ActionJson>,
    /// Credits the request cost (also on replays, where nothing new was charged).
    pub charged: u64,
    /// True for an idempotent replay.
    pub replayed: bool,
}

impl From<Annotation> for AnnotationJson {
    fn from(a: Annotation) -> Self {
        let Annotation {
            idempotency_key,
            actions,
            charged,
            replayed,
        } = a;
        Self {
            idempotency_key,
            actions: actions.into_iter().map(Into::into).collect(),
            charged,
            replayed,
        }
    }
}

/// How demonstration episodes are sampled.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum DemoModeJson {
    /// Every state of every episode.
    #[default]
    Full,
    /// One uniformly drawn state per episode.
    OneStatePerEpisode,
}

impl From<DemoModeJson> for DemoMode {
    fn from(m: DemoModeJson) -> Self {
        match m {
            DemoModeJson::Full => DemoMode::Full,
            DemoModeJson::OneStatePerEpisode => DemoMode::OneStatePerEpisode,
        }
    }
}

/// Body of `POST /v1/runs/{run_id}/demonstrate`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DemonstrateBody {
    /// Client-chosen idempotency key (same rules as for annotate).
    pub idempotency_key: String,
    /// Number of episodes the server rolls out.
    pub episodes: u32,
    /// Rollout seed; the same seed gives the same trajectories.
    pub seed: u64,
    /// Sampling mode (default `full`).
    #[serde(default)]
    pub mode: DemoModeJson,
}

/// One step of a demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DemoStepJson {
    /// Time step in the episode (0 = reset state).
    pub t: u32,
    /// The state.
    pub state: Vec<f32>,
    /// The expert's action on it.
    pub action: ActionJson,
    /// Reward of taking the action.
    pub reward: f64,
    /// The step ended the episode inside the MDP.
    pub terminated: bool,
    /// The step hit the time limit.
    pub truncated: bool,
}

/// One delivered trajectory (or its one sampled step).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrajectoryJson {
    /// Episode index within the request.
    pub episode: u32,
    /// Environment seed of the episode.
    pub env_seed: u64,
    /// Delivered (charged) steps.
    pub steps: Vec<DemoStepJson>,
    /// Undiscounted return of the whole episode.
    pub episode_return: f64,
    /// Length of the whole episode.
    pub episode_length: u32,
    /// Credits charged for the delivered steps.
    pub charged: u64,
    /// True for an idempotent replay.
    pub replayed: bool,
}

/// All trajectories of a demonstrate request (charged and committed before they were sent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DemonstrationJson {
    /// The trajectories, by episode.
    pub trajectories: Vec<TrajectoryJson>,
    /// Credits of the whole request.
    pub charged: u64,
    /// True for an idempotent replay.
    pub replayed: bool,
}

impl From<Demonstration> for DemonstrationJson {
    fn from(d: Demonstration) -> Self {
        let Demonstration {
            trajectories,
            charged,
            replayed,
        } = d;
        Self {
            trajectories: trajectories.into_iter().map(trajectory).collect(),
            charged,
            replayed,
        }
    }
}

fn trajectory(t: TrajectoryView) -> TrajectoryJson {
    let TrajectoryView {
        episode,
        env_seed,
        steps,
        episode_return,
        episode_length,
        charged,
        replayed,
    } = t;
    TrajectoryJson {
        episode,
        env_seed,
        steps: steps
            .into_iter()
            .map(|s| {
                let DemoStep {
                    t,
                    state,
                    action,
                    reward,
                    terminated,
                    truncated,
                } = s;
                DemoStepJson {
                    t,
                    state,
                    action: action.into(),
                    reward,
                    terminated,
                    truncated,
                }
            })
            .collect(),
        episode_return,
        episode_length,
        charged,
        replayed,
    }
}

// ------------------------------------------------------------------------------------ admin

/// An account, without its key.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct AccountJson {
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

impl From<AccountView> for AccountJson {
    fn from(a: AccountView) -> Self {
        let AccountView {
            account_id,
            name,
            budget,
            spent,
            offline_price,
            interactive_price,
            created_at_ms,
        } = a;
        Self {
            account_id,
            name,
            budget,
            spent,
            offline_price,
            interactive_price,
            created_at_ms,
        }
    }
}

/// Body of `POST /v1/admin/accounts`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewAccountBody {
    /// Display name.
    pub name: String,
    /// Initial budget in credits.
    pub budget: u64,
    /// Offline price override for this account's new runs.
    #[serde(default)]
    pub offline_price: Option<u64>,
    /// Interactive price override for this account's new runs.
    #[serde(default)]
    pub interactive_price: Option<u64>,
}

impl From<NewAccountBody> for crate::service::NewAccountParams {
    fn from(b: NewAccountBody) -> Self {
        Self {
            name: b.name,
            budget: b.budget,
            offline_price: b.offline_price,
            interactive_price: b.interactive_price,
        }
    }
}

/// A created account and its API key (shown once; the server keeps only its hash).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct CreatedAccountJson {
    /// The account.
    pub account: AccountJson,
    /// Its API key.
    pub api_key: String,
}

impl From<CreatedAccount> for CreatedAccountJson {
    fn from(c: CreatedAccount) -> Self {
        let CreatedAccount { account, api_key } = c;
        Self {
            account: account.into(),
            api_key,
        }
    }
}

/// Body of `POST /v1/admin/accounts/{account_id}/top-up`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TopUpBody {
    /// Credits to add (positive).
    pub amount: u64,
    /// When given, the top-up is applied once however often it is retried.
    #[serde(default)]
    pub idempotency_key: String,
}

/// All accounts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct AccountListJson {
    /// Accounts, oldest first.
    pub accounts: Vec<AccountJson>,
}

// ------------------------------------------------------------------------------------ dashboard

/// Dashboard: one account with its spending.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct AccountSummaryJson {
    /// The account.
    pub account: AccountJson,
    /// Budget, spent, remaining, counts and cost by kind, from the ledger.
    pub usage: UsageJson,
    /// Number of runs.
    pub run_count: u64,
    /// Number of open runs.
    pub open_runs: u64,
}

impl From<AccountSummary> for AccountSummaryJson {
    fn from(s: AccountSummary) -> Self {
        let AccountSummary {
            account,
            usage,
            run_count,
            open_runs,
        } = s;
        Self {
            account: account.into(),
            usage: usage.into(),
            run_count,
            open_runs,
        }
    }
}

/// Dashboard: account summaries (the admin sees every account, an account only itself).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct AccountSummariesJson {
    /// Summaries, oldest account first.
    pub accounts: Vec<AccountSummaryJson>,
}

/// Dashboard: runs of one account.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct RunListJson {
    /// Runs, oldest first.
    pub runs: Vec<RunJson>,
}

/// Dashboard: one bucket of spending.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct SpendingBucketJson {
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

/// Dashboard: spending over time (non-empty buckets only, oldest first).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct SpendingSeriesJson {
    /// Account covered.
    pub account_id: Option<String>,
    /// Run covered.
    pub run_id: Option<String>,
    /// Bucket width in milliseconds.
    pub bucket_ms: i64,
    /// Buckets.
    pub buckets: Vec<SpendingBucketJson>,
}

impl From<SpendingSeries> for SpendingSeriesJson {
    fn from(s: SpendingSeries) -> Self {
        let SpendingSeries {
            account_id,
            run_id,
            bucket_ms,
            buckets,
        } = s;
        Self {
            account_id,
            run_id,
            bucket_ms,
            buckets: buckets
                .into_iter()
                .map(|b| {
                    let SpendingBucket {
                        start_ms,
                        offline_count,
                        interactive_count,
                        offline_cost,
                        interactive_cost,
                        spent,
                        cumulative,
                    } = b;
                    SpendingBucketJson {
                        start_ms,
                        offline_count,
                        interactive_count,
                        offline_cost,
                        interactive_cost,
                        spent,
                        cumulative,
                    }
                })
                .collect(),
        }
    }
}

/// Dashboard: one ledger entry (an applied charge).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct LedgerEntryJson {
    /// Monotonic entry id (the pagination cursor).
    pub entry_id: u64,
    /// Run charged.
    pub run_id: String,
    /// Account charged.
    pub account_id: String,
    /// Offline or interactive.
    pub kind: KindJson,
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

/// Dashboard: one page of a run's ledger entries.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct EntriesPageJson {
    /// Run.
    pub run_id: String,
    /// Entries, oldest first.
    pub entries: Vec<LedgerEntryJson>,
    /// Pass as `after` to get the next page; `null` when this page is the last.
    pub next_after: Option<u64>,
}

impl From<EntriesPage> for EntriesPageJson {
    fn from(p: EntriesPage) -> Self {
        let EntriesPage {
            run_id,
            entries,
            next_after,
        } = p;
        Self {
            run_id,
            entries: entries
                .into_iter()
                .map(|e| {
                    let LedgerEntry {
                        entry_id,
                        run_id,
                        account_id,
                        kind,
                        count,
                        unit_price,
                        amount,
                        idempotency_key,
                        payload_hash,
                        created_at_ms,
                    } = e;
                    LedgerEntryJson {
                        entry_id,
                        run_id,
                        account_id,
                        kind: kind.into(),
                        count,
                        unit_price,
                        amount,
                        idempotency_key,
                        payload_hash,
                        created_at_ms,
                    }
                })
                .collect(),
            next_after,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaces_and_actions_serialize_like_the_core_types() {
        let s = Space::Box {
            low: vec![-1.5, f32::NEG_INFINITY],
            high: vec![1.5, f32::INFINITY],
        };
        let ours = serde_json::to_value(SpaceJson::from(s.clone())).unwrap();
        assert_eq!(ours, serde_json::to_value(&s).unwrap());
        assert_eq!(ours["low"][1], serde_json::Value::Null);
        let d = Space::Discrete { n: 3 };
        assert_eq!(
            serde_json::to_value(SpaceJson::from(d.clone())).unwrap(),
            serde_json::to_value(&d).unwrap()
        );
        for a in [Action::Discrete(2), Action::Continuous(vec![0.25, -1.0])] {
            assert_eq!(
                serde_json::to_value(ActionJson::from(a.clone())).unwrap(),
                serde_json::to_value(&a).unwrap()
            );
        }
        assert_eq!(
            serde_json::to_value(KindJson::from(AnnotationKind::Interactive)).unwrap(),
            serde_json::to_value(AnnotationKind::Interactive).unwrap()
        );
    }

    #[test]
    fn request_bodies_refuse_unknown_fields() {
        let e = serde_json::from_str::<AnnotateBody>(
            r#"{"idempotency_key":"k","states":[[1.0]],"stats":[]}"#,
        );
        assert!(e.is_err());
        let b: DemonstrateBody =
            serde_json::from_str(r#"{"idempotency_key":"k","episodes":2,"seed":7}"#).unwrap();
        assert_eq!(b.mode, DemoModeJson::Full);
    }
}
