//! The transport-free annotation service: authenticate -> validate -> charge -> label.
//!
//! The gRPC and HTTP adapters both call [`Service`]; they only convert types and map
//! [`ServiceError`] categories to codes. Every charging operation follows the same order:
//! validate the whole request (nothing is charged for bad input), take the in-flight slot of its
//! idempotency key, replay a stored response if the key was used with the same payload, compute the
//! labels, then charge the whole request in one ledger charge, which resolves only after the commit;
//! only then do the labels leave.
//!
//! Submodules: [`types`] (the plain serde types), `demo` (seeded expert rollouts), `dashboard`
//! (the read queries of the dashboard endpoints).

mod dashboard;
mod demo;
pub mod types;

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{SystemTime, UNIX_EPOCH};

use sha2::{Digest, Sha256};
use stagger_core::{Action, AnnotationKind};

use crate::auth;
use crate::catalog::Catalog;
use crate::config::ServerConfig;
use crate::error::ServiceError;
use crate::ledger::{ChargeOutcome, ChargeRequest, Ledger, NewAccount, RunRecord, Scope};

pub use demo::episode_seed;
pub use types::*;

/// Longest accepted idempotency key, label or account name.
const MAX_TEXT: usize = 256;
/// States labelled inline; larger batches go to the blocking pool.
const INLINE_BATCH: usize = 32;

/// The annotation service. Cheap to share behind an `Arc`.
pub struct Service {
    config: Arc<ServerConfig>,
    catalog: Catalog,
    ledger: Arc<dyn Ledger>,
    admin_key_hash: String,
    /// API key hash -> account id; keys never change, so a hit is always right.
    keys: RwLock<HashMap<String, String>>,
    /// Immutable part of runs (owner, expert, prices, cap) and the closed flag, which only goes
    /// from false to true; the ledger checks `closed` again inside the charge transaction.
    runs: RwLock<HashMap<String, RunRecord>>,
    /// (account, idempotency key) of requests being processed.
    in_flight: Mutex<HashSet<(String, String)>>,
}

impl std::fmt::Debug for Service {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Service")
            .field("catalog", &self.catalog)
            .finish_non_exhaustive()
    }
}

/// Removes an idempotency key from the in-flight set when the request ends, however it ends.
struct InFlightGuard<'a> {
    set: &'a Mutex<HashSet<(String, String)>>,
    slot: (String, String),
}

impl Drop for InFlightGuard<'_> {
    fn drop(&mut self) {
        self.set
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(&self.slot);
    }
}

/// Unix milliseconds now.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

fn new_id(prefix: &str) -> String {
    let mut b = [0u8; 12];
    rand::RngCore::fill_bytes(&mut rand::rng(), &mut b);
    format!("{prefix}{}", hex::encode(b))
}

fn check_text(what: &str, s: &str, required: bool) -> Result<(), ServiceError> {
    if required && s.trim().is_empty() {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} must not be empty"
        )));
    }
    if s.len() > MAX_TEXT {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} is longer than {MAX_TEXT} bytes"
        )));
    }
    Ok(())
}

/// Credits are stored as SQL integers: anything above `i64::MAX` is refused up front.
fn check_credits(what: &str, v: u64) -> Result<(), ServiceError> {
    if v > i64::MAX as u64 {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} {v} is larger than {}",
            i64::MAX
        )));
    }
    Ok(())
}

/// Stored response of an annotate request (replayed byte for byte).
#[derive(serde::Serialize, serde::Deserialize)]
struct StoredAnnotation {
    actions: Vec<Action>,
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
            config: Arc::new(config),
            catalog,
            ledger,
            admin_key_hash: auth::hash_key(admin_key),
            keys: RwLock::new(HashMap::new()),
            runs: RwLock::new(HashMap::new()),
            in_flight: Mutex::new(HashSet::new()),
        }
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
        self.in_flight
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .len()
    }

    // ---------------------------------------------------------------- authentication

    /// Authenticates an `authorization` header value (`Bearer <key>`): the admin key or an
    /// account key.
    pub async fn authenticate(&self, authorization: Option<&str>) -> Result<Caller, ServiceError> {
        let key = auth::parse_bearer(authorization)?;
        let hash = auth::hash_key(key);
        if auth::same_secret(&hash, &self.admin_key_hash) {
            return Ok(Caller::Admin);
        }
        if let Some(id) = self
            .keys
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .get(&hash)
        {
            return Ok(Caller::Account(id.clone()));
        }
        match self.ledger.account_by_key_hash(&hash).await? {
            Some(a) => {
                self.keys
                    .write()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(hash, a.account_id.clone());
                Ok(Caller::Account(a.account_id))
            }
            None => Err(ServiceError::Unauthenticated("unknown API key".into())),
        }
    }

    fn require_account(caller: &Caller) -> Result<&str, ServiceError> {
        match caller {
            Caller::Account(id) => Ok(id),
            Caller::Admin => Err(ServiceError::PermissionDenied(
                "the admin key has no account; use an account's API key".into(),
            )),
        }
    }

    fn require_admin(caller: &Caller) -> Result<(), ServiceError> {
        match caller {
            Caller::Admin => Ok(()),
            Caller::Account(_) => Err(ServiceError::PermissionDenied(
                "this operation needs the admin key".into(),
            )),
        }
    }

    /// Checks the caller may read `account_id`'s data.
    fn require_reader(caller: &Caller, account_id: &str) -> Result<(), ServiceError> {
        match caller {
            Caller::Admin => Ok(()),
            Caller::Account(id) if id == account_id => Ok(()),
            Caller::Account(_) => Err(ServiceError::PermissionDenied(
                "this belongs to another account".into(),
            )),
        }
    }

    // ---------------------------------------------------------------- catalogue

    /// The experts and environments, with default prices and each expert's reference return
    /// (computed by rolling it out on the first call, in the blocking pool).
    pub async fn catalog(&self) -> CatalogView {
        let pending: Vec<_> = self
            .catalog
            .experts()
            .filter(|e| e.computed_reference_return().is_none())
            .filter_map(|e| {
                let env = self.catalog.env(e.environment.as_deref()?)?;
                Some((e.clone(), env.clone()))
            })
            .collect();
        if !pending.is_empty() {
            let computed = tokio::task::spawn_blocking(move || {
                for (e, env) in &pending {
                    e.reference_return(env);
                }
            })
            .await;
            if let Err(e) = computed {
                tracing::warn!(error = %e, "computing reference returns failed");
            }
        }
        let prices = &self.config.prices;
        CatalogView {
            experts: self
                .catalog
                .experts()
                .map(|e| {
                    let (offline, interactive) = prices.for_expert(&e.name);
                    ExpertInfo {
                        name: e.name.clone(),
                        environment: e.environment.clone(),
                        description: e.description.clone(),
                        observation_space: e.expert.observation_space().clone(),
                        action_space: e.expert.action_space().clone(),
                        default_prices: Prices {
                            offline,
                            interactive,
                        },
                        reference_return: e.computed_reference_return().flatten(),
                    }
                })
                .collect(),
            environments: self
                .catalog
                .envs()
                .map(|e| EnvironmentInfo {
                    name: e.name.clone(),
                    description: e.description.clone(),
                    observation_space: e.observation_space.clone(),
                    action_space: e.action_space.clone(),
                    horizon: e.horizon as u32,
                })
                .collect(),
        }
    }

    // ---------------------------------------------------------------- runs

    async fn run_record(&self, run_id: &str) -> Result<RunRecord, ServiceError> {
        if let Some(r) = self
            .runs
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .get(run_id)
        {
            return Ok(r.clone());
        }
        if run_id.is_empty() {
            return Err(ServiceError::InvalidArgument(
                "run_id must not be empty".into(),
            ));
        }
        let r = self
            .ledger
            .run(run_id)
            .await?
            .ok_or_else(|| ServiceError::NotFound(format!("run {run_id:?}")))?;
        self.runs
            .write()
            .unwrap_or_else(|p| p.into_inner())
            .insert(run_id.to_owned(), r.clone());
        Ok(r)
    }

    /// The run if the caller may read it.
    async fn readable_run(&self, caller: &Caller, run_id: &str) -> Result<RunRecord, ServiceError> {
        let r = self.run_record(run_id).await?;
        Self::require_reader(caller, &r.account_id)?;
        Ok(r)
    }

    /// The run if it belongs to the calling account.
    async fn own_run(&self, caller: &Caller, run_id: &str) -> Result<RunRecord, ServiceError> {
        let account = Self::require_account(caller)?;
        let r = self.run_record(run_id).await?;
        if r.account_id != account {
            return Err(ServiceError::PermissionDenied(format!(
                "run {run_id} belongs to another account"
            )));
        }
        Ok(r)
    }

    async fn run_usage(&self, r: &RunRecord) -> Result<UsageView, ServiceError> {
        let totals = self.ledger.totals(Scope::Run(r.run_id.clone())).await?;
        let account =
            self.ledger.account(&r.account_id).await?.ok_or_else(|| {
                ServiceError::Internal(format!("run {} has no account", r.run_id))
            })?;
        let account_left = account.budget.saturating_sub(account.spent);
        let (budget, remaining) = match r.budget_cap {
            Some(cap) => (cap, cap.saturating_sub(totals.spent()).min(account_left)),
            None => (account.budget, account_left),
        };
        Ok(UsageView::from_totals(budget, remaining, totals))
    }

    async fn run_view(&self, r: RunRecord) -> Result<RunView, ServiceError> {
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
        let expert = self.catalog.expert(&p.expert).ok_or_else(|| {
            ServiceError::NotFound(format!(
                "expert {:?}; known experts: {}",
                p.expert,
                self.catalog.expert_names().join(", ")
            ))
        })?;
        let environment = match p.environment.as_deref().filter(|s| !s.is_empty()) {
            None => expert.environment.clone().unwrap_or_default(),
            Some(name) => {
                let env = self.catalog.env(name).ok_or_else(|| {
                    ServiceError::NotFound(format!(
                        "environment {name:?}; known environments: {}",
                        self.catalog.env_names().join(", ")
                    ))
                })?;
                if &env.observation_space != expert.expert.observation_space()
                    || &env.action_space != expert.expert.action_space()
                {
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
        self.runs
            .write()
            .unwrap_or_else(|p| p.into_inner())
            .insert(record.run_id.clone(), record.clone());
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
        self.runs
            .write()
            .unwrap_or_else(|p| p.into_inner())
            .insert(r.run_id.clone(), r.clone());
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

    async fn account_usage(&self, account_id: &str) -> Result<UsageView, ServiceError> {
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

    // ---------------------------------------------------------------- charging

    fn enter_flight(&self, account: &str, key: &str) -> Result<InFlightGuard<'_>, ServiceError> {
        let slot = (account.to_owned(), key.to_owned());
        let mut set = self.in_flight.lock().unwrap_or_else(|p| p.into_inner());
        if !set.insert(slot.clone()) {
            return Err(ServiceError::InFlight {
                key: key.to_owned(),
            });
        }
        Ok(InFlightGuard {
            set: &self.in_flight,
            slot,
        })
    }

    /// Interactive annotation: labels a batch of states, charging each at the run's interactive
    /// price, or replays the stored labels of an earlier request with the same key and payload.
    pub async fn annotate(
        &self,
        caller: &Caller,
        p: AnnotateParams,
    ) -> Result<Annotation, ServiceError> {
        let account = Self::require_account(caller)?;
        check_text("idempotency_key", &p.idempotency_key, true)?;
        if p.states.is_empty() {
            return Err(ServiceError::InvalidArgument(
                "no states to annotate".into(),
            ));
        }
        if p.states.len() > self.config.limits.max_batch {
            return Err(ServiceError::InvalidArgument(format!(
                "batch of {} states exceeds the limit of {}",
                p.states.len(),
                self.config.limits.max_batch
            )));
        }
        let run = self.own_run(caller, &p.run_id).await?;
        let expert = self
            .catalog
            .expert(&run.expert)
            .ok_or_else(|| {
                ServiceError::Unavailable(format!("expert {} is not served now", run.expert))
            })?
            .expert
            .clone();
        let space = expert.observation_space();
        for (index, s) in p.states.iter().enumerate() {
            space
                .check(s)
                .map_err(|source| ServiceError::InvalidState { index, source })?;
        }
        let hash = annotate_hash(&run.run_id, &p.states);
        // No separate idempotency read: the charge checks the key atomically and hands back the
        // stored response on a replay (labelling again is cheaper than a round trip to the ledger).
        let _guard = self.enter_flight(account, &p.idempotency_key)?;
        let count = p.states.len() as u64;
        let states = p.states;
        let actions = if states.len() <= INLINE_BATCH {
            expert.act_batch(&states)
        } else {
            tokio::task::spawn_blocking(move || expert.act_batch(&states))
                .await
                .map_err(|e| ServiceError::Internal(format!("labelling task failed: {e}")))?
        };
        let stored = StoredAnnotation { actions };
        let response = serde_json::to_vec(&stored)
            .map_err(|e| ServiceError::Internal(format!("encoding response: {e}")))?;
        let outcome = self
            .ledger
            .charge(ChargeRequest {
                run_id: run.run_id.clone(),
                account_id: account.to_owned(),
                kind: AnnotationKind::Interactive,
                count,
                unit_price: run.interactive_price,
                idempotency_key: p.idempotency_key.clone(),
                payload_hash: hash.clone(),
                response,
                at_ms: now_ms(),
            })
            .await?;
        match outcome {
            ChargeOutcome::Charged { amount, .. } => {
                record_charge(AnnotationKind::Interactive, count, amount);
                Ok(Annotation {
                    idempotency_key: p.idempotency_key,
                    actions: stored.actions,
                    charged: amount,
                    replayed: false,
                })
            }
            ChargeOutcome::Replayed(rec) => replay_annotation(&p.idempotency_key, &hash, rec),
        }
    }

    /// Offline demonstrations: rolls the run's expert out in its environment for `episodes` seeded
    /// episodes, charges every delivered state at the offline price in one charge, and returns the
    /// trajectories. A replay regenerates the same trajectories from the stored request.
    pub async fn demonstrate(
        &self,
        caller: &Caller,
        p: DemonstrateParams,
    ) -> Result<Demonstration, ServiceError> {
        let account = Self::require_account(caller)?;
        check_text("idempotency_key", &p.idempotency_key, true)?;
        let max = self.config.limits.max_demo_episodes;
        if p.episodes == 0 || p.episodes > max {
            return Err(ServiceError::InvalidArgument(format!(
                "episodes must be between 1 and {max}, got {}",
                p.episodes
            )));
        }
        let run = self.own_run(caller, &p.run_id).await?;
        let expert = self
            .catalog
            .expert(&run.expert)
            .ok_or_else(|| {
                ServiceError::Unavailable(format!("expert {} is not served now", run.expert))
            })?
            .expert
            .clone();
        if run.environment.is_empty() {
            return Err(ServiceError::InvalidArgument(format!(
                "expert {} has no environment on this server: demonstrations need one",
                run.expert
            )));
        }
        let env = self
            .catalog
            .env(&run.environment)
            .ok_or_else(|| {
                ServiceError::Unavailable(format!(
                    "environment {} is not served now",
                    run.environment
                ))
            })?
            .clone();
        let hash = demonstrate_hash(&run.run_id, &p);
        let _guard = self.enter_flight(account, &p.idempotency_key)?;
        let previous = self.ledger.idempotency(account, &p.idempotency_key).await?;
        if let Some(rec) = &previous
            && rec.payload_hash != hash
        {
            return Err(ServiceError::IdempotencyMismatch {
                key: p.idempotency_key,
            });
        }
        if previous.is_none() && run.closed {
            return Err(ServiceError::RunClosed { run_id: run.run_id });
        }
        let price = run.offline_price;
        let (episodes, seed, mode) = (p.episodes, p.seed, p.mode);
        let mut trajectories = tokio::task::spawn_blocking(move || {
            demo::roll_out(&env, expert.as_ref(), episodes, seed, mode, price)
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("rollout task failed: {e}")))??;
        let count: u64 = trajectories.iter().map(|t| t.steps.len() as u64).sum();
        if let Some(rec) = previous {
            return Ok(replayed_demo(trajectories, rec.amount));
        }
        let outcome = self
            .ledger
            .charge(ChargeRequest {
                run_id: run.run_id.clone(),
                account_id: account.to_owned(),
                kind: AnnotationKind::Offline,
                count,
                unit_price: price,
                idempotency_key: p.idempotency_key.clone(),
                payload_hash: hash.clone(),
                response: Vec::new(),
                at_ms: now_ms(),
            })
            .await?;
        match outcome {
            ChargeOutcome::Charged { amount, .. } => {
                record_charge(AnnotationKind::Offline, count, amount);
                for t in &mut trajectories {
                    t.replayed = false;
                }
                Ok(Demonstration {
                    trajectories,
                    charged: amount,
                    replayed: false,
                })
            }
            ChargeOutcome::Replayed(rec) if rec.payload_hash == hash => {
                Ok(replayed_demo(trajectories, rec.amount))
            }
            ChargeOutcome::Replayed(_) => Err(ServiceError::IdempotencyMismatch {
                key: p.idempotency_key,
            }),
        }
    }

    // ---------------------------------------------------------------- admin

    /// Creates an account (admin only); the API key is returned once and stored hashed.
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
        let record = self
            .ledger
            .create_account(NewAccount {
                account_id: new_id("acc_"),
                name: p.name,
                key_hash: auth::hash_key(&api_key),
                budget: p.budget,
                offline_price: p.offline_price,
                interactive_price: p.interactive_price,
                created_at_ms: now_ms(),
            })
            .await?;
        Ok(CreatedAccount {
            account: record.into(),
            api_key,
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

fn replay_annotation(
    key: &str,
    hash: &str,
    rec: crate::ledger::IdempotencyRecord,
) -> Result<Annotation, ServiceError> {
    if rec.payload_hash != hash {
        return Err(ServiceError::IdempotencyMismatch {
            key: key.to_owned(),
        });
    }
    let stored: StoredAnnotation = serde_json::from_slice(&rec.response).map_err(|e| {
        ServiceError::Internal(format!("stored response of key {key:?} is unreadable: {e}"))
    })?;
    Ok(Annotation {
        idempotency_key: key.to_owned(),
        actions: stored.actions,
        charged: rec.amount,
        replayed: true,
    })
}

fn replayed_demo(mut trajectories: Vec<TrajectoryView>, charged: u64) -> Demonstration {
    for t in &mut trajectories {
        t.replayed = true;
    }
    Demonstration {
        trajectories,
        charged,
        replayed: true,
    }
}

fn record_charge(kind: AnnotationKind, count: u64, amount: u64) {
    metrics::counter!("stagger_annotations_total", "kind" => kind.as_str()).increment(count);
    metrics::counter!("stagger_credits_total", "kind" => kind.as_str()).increment(amount);
}

/// Payload hash of an annotate request: the run and every state's exact bits.
fn annotate_hash(run_id: &str, states: &[Vec<f32>]) -> String {
    let mut h = Sha256::new();
    h.update(b"annotate\0");
    h.update(run_id.as_bytes());
    h.update([0]);
    h.update((states.len() as u64).to_le_bytes());
    for s in states {
        h.update((s.len() as u64).to_le_bytes());
        for v in s {
            h.update(v.to_bits().to_le_bytes());
        }
    }
    hex::encode(h.finalize())
}

/// Payload hash of a demonstrate request.
fn demonstrate_hash(run_id: &str, p: &DemonstrateParams) -> String {
    let mut h = Sha256::new();
    h.update(b"demonstrate\0");
    h.update(run_id.as_bytes());
    h.update([0]);
    h.update(p.episodes.to_le_bytes());
    h.update(p.seed.to_le_bytes());
    h.update([match p.mode {
        DemoMode::Full => 0u8,
        DemoMode::OneStatePerEpisode => 1,
    }]);
    hex::encode(h.finalize())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ledger::SqliteLedger;

    async fn service(dir: &std::path::Path) -> Service {
        let config = ServerConfig::with_data_dir(dir);
        let catalog = Catalog::builtin(Some(&["cartpole".to_string()])).unwrap();
        let ledger = Arc::new(SqliteLedger::open(&config.ledger_path(), 64).unwrap());
        Service::new(config, catalog, ledger, "admin-key-for-tests")
    }

    async fn account(s: &Service, name: &str, budget: u64) -> (Caller, String) {
        let created = s
            .create_account(
                &Caller::Admin,
                NewAccountParams {
                    name: name.into(),
                    budget,
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        let caller = s
            .authenticate(Some(&format!("Bearer {}", created.api_key)))
            .await
            .unwrap();
        (caller, created.account.account_id)
    }

    fn params(run_id: &str, key: &str, n: usize) -> AnnotateParams {
        AnnotateParams {
            run_id: run_id.into(),
            idempotency_key: key.into(),
            states: vec![vec![0.01, 0.0, 0.02, 0.0]; n],
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_key_in_flight_is_aborted_then_free_again() {
        let dir = tempfile::tempdir().unwrap();
        let s = service(dir.path()).await;
        let (caller, account_id) = account(&s, "a", 100).await;
        let run = s
            .open_run(
                &caller,
                OpenRun {
                    expert: "cartpole".into(),
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        let guard = s.enter_flight(&account_id, "k").unwrap();
        let e = s
            .annotate(&caller, params(&run.run_id, "k", 2))
            .await
            .unwrap_err();
        assert_eq!(e, ServiceError::InFlight { key: "k".into() });
        assert_eq!(s.usage(&caller, None).await.unwrap().spent, 0);
        drop(guard);
        let a = s
            .annotate(&caller, params(&run.run_id, "k", 2))
            .await
            .unwrap();
        assert_eq!((a.charged, a.replayed), (2, false));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn dashboard_queries_come_from_the_ledger_and_respect_ownership() {
        let dir = tempfile::tempdir().unwrap();
        let s = service(dir.path()).await;
        let (alice, alice_id) = account(&s, "alice", 1_000).await;
        let (bob, bob_id) = account(&s, "bob", 1_000).await;
        let run = s
            .open_run(
                &alice,
                OpenRun {
                    expert: "cartpole".into(),
                    label: "dash".into(),
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        for i in 0..5 {
            s.annotate(&alice, params(&run.run_id, &format!("k{i}"), i + 1))
                .await
                .unwrap();
        }
        let demo = s
            .demonstrate(
                &alice,
                DemonstrateParams {
                    run_id: run.run_id.clone(),
                    idempotency_key: "d".into(),
                    episodes: 3,
                    seed: 5,
                    mode: DemoMode::OneStatePerEpisode,
                },
            )
            .await
            .unwrap();
        assert_eq!(demo.charged, 3);

        let sum = s.account_summary(&alice, &alice_id).await.unwrap();
        assert_eq!(sum.usage.interactive_count, 15);
        assert_eq!(sum.usage.offline_count, 3);
        assert_eq!(sum.usage.spent, 18);
        assert_eq!(sum.usage.remaining, 982);
        assert_eq!((sum.run_count, sum.open_runs), (1, 1));
        assert_eq!(sum.account.spent, 18);

        let runs = s.list_runs(&Caller::Admin, &alice_id).await.unwrap();
        assert_eq!(runs.len(), 1);
        assert_eq!(runs[0].usage.spent, 18);
        assert_eq!(runs[0].label, "dash");
        let summary = s.run_summary(&alice, &run.run_id).await.unwrap();
        assert_eq!(
            (summary.expert.as_str(), summary.environment.as_str()),
            ("cartpole", "cartpole")
        );

        let series = s
            .spending_series(
                &alice,
                SeriesQuery {
                    bucket_ms: Some(3_600_000),
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        let total: u64 = series.buckets.iter().map(|b| b.spent).sum();
        assert_eq!(total, 18);
        assert_eq!(series.buckets.last().unwrap().cumulative, 18);

        let mut after = None;
        let mut seen = 0;
        loop {
            let page = s
                .ledger_entries(
                    &alice,
                    &run.run_id,
                    PageQuery {
                        after,
                        limit: Some(4),
                    },
                )
                .await
                .unwrap();
            assert!(page.entries.len() <= 4);
            seen += page.entries.len();
            match page.next_after {
                Some(a) => after = Some(a),
                None => break,
            }
        }
        assert_eq!(seen, 6);

        // Bob sees none of it; the admin sees all of it.
        for e in [
            s.account_summary(&bob, &alice_id).await.err(),
            s.run_summary(&bob, &run.run_id).await.err(),
            s.ledger_entries(&bob, &run.run_id, PageQuery::default())
                .await
                .err(),
            s.spending_series(
                &bob,
                SeriesQuery {
                    run_id: Some(run.run_id.clone()),
                    ..Default::default()
                },
            )
            .await
            .err(),
        ] {
            assert!(
                matches!(e, Some(ServiceError::PermissionDenied(_))),
                "{e:?}"
            );
        }
        assert_eq!(
            s.account_summary(&bob, &bob_id).await.unwrap().usage.spent,
            0
        );
        assert!(s.account_summary(&Caller::Admin, &alice_id).await.is_ok());
        assert!(matches!(
            s.spending_series(&Caller::Admin, SeriesQuery::default())
                .await,
            Err(ServiceError::InvalidArgument(_))
        ));
        assert!(matches!(
            s.ledger_entries(
                &alice,
                &run.run_id,
                PageQuery {
                    after: None,
                    limit: Some(0)
                }
            )
            .await,
            Err(ServiceError::InvalidArgument(_))
        ));
        assert!(matches!(
            s.top_up(&alice, &alice_id, 5, "t").await,
            Err(ServiceError::PermissionDenied(_))
        ));
        assert!(matches!(
            s.annotate(&Caller::Admin, params(&run.run_id, "x", 1))
                .await,
            Err(ServiceError::PermissionDenied(_))
        ));
    }
}
