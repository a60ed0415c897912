//! The PostgreSQL ledger: one database shared by any number of server replicas.
//!
//! - `migrate`: the versioned schema (`server/migrations/postgres/`), applied at start under an
//!   advisory lock, and the refusal of a database migrated by a newer server.
//! - `writer`: group commit of charges (one `stagger_charge` call per group).
//! - `claims`: idempotency keys in flight, shared by every replica.
//! - `rows`: conversions between rows and the ledger's records, and the error mapping.
//! - `scratch`: throwaway databases for tests and benches (feature `test-support`; not in a
//!   production build).
//!
//! The database owns every invariant that must hold across replicas (the replicas keep no state of
//! their own that a charge relies on): the `UNIQUE (account_id, idempotency_key)` constraint makes
//! a key charge once, however many replicas race with it; a charge locks its account and run rows
//! in one global order before it checks the budgets (row locks in READ COMMITTED, rather than
//! SERIALIZABLE transactions: the hot rows are the few accounts being spent, and a lock makes a
//! second replica wait for the first's commit instead of failing and retrying a whole group), and
//! `CHECK (spent <= budget)` refuses any write that would overspend whatever the code above does.
//!
//! Durability: a charge's group is one autocommit statement, so its future resolves after
//! PostgreSQL's commit, which with the default `synchronous_commit = on` is flushed to its WAL
//! (and to synchronous standbys, if the operator configures any). A commit whose answer is lost
//! (the connection drops during it) is reported as unavailable; its charge may stand, and the
//! client's retry with the same idempotency key replays it instead of charging again.
//!
//! The connection to the database is plain TCP (no TLS): run it on a private network or a local
//! socket, or put a TLS tunnel in front.

mod claims;
mod migrate;
mod rows;
#[cfg(any(test, feature = "test-support"))]
mod scratch;
mod writer;

use std::str::FromStr;
use std::time::Duration;

use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod};
use futures::future::BoxFuture;
use tokio::sync::mpsc;
use tokio_postgres::NoTls;

use super::{
    AccountRecord, ApiKeyRecord, ChargeOutcome, ChargeRequest, Hold, HoldRequest,
    IdempotencyRecord, KeyClaim, KeyRotation, Ledger, LedgerEntry, LedgerError, LedgerResult,
    NewAccount, NewApiKey, RunCounts, RunRecord, Scope, SeriesBucket, Totals,
};
use rows::{account_row, key_row, pg_error, run_row, to_i64, totals_from};

pub use claims::CLAIM_TTL;
pub use migrate::VERSION;
#[cfg(any(test, feature = "test-support"))]
pub use scratch::{
    DEFAULT_TEST_SERVER, ScratchDatabase, TEST_LEDGER_VAR, TEST_SERVER_VAR, tests_use_postgres,
};

/// How long a new connection may take (a database that does not answer is unavailable).
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a request waits for a pooled connection.
const POOL_WAIT: Duration = Duration::from_secs(5);
/// How long one statement (or a group's charge) may take before the request is answered
/// unavailable.
const OP_TIMEOUT: Duration = Duration::from_secs(10);

/// How long the readiness probe waits for the database.
const PING_TIMEOUT: Duration = Duration::from_secs(2);

/// Settings of a [`PostgresLedger`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PostgresOptions {
    /// Most charges in one group commit.
    pub max_group: usize,
    /// Most pooled connections (reads, plain writes, the charge groups); each replica also holds
    /// one connection for its claims.
    pub pool_size: usize,
}

impl Default for PostgresOptions {
    fn default() -> Self {
        Self {
            max_group: 512,
            pool_size: 16,
        }
    }
}

/// The PostgreSQL ledger.
pub struct PostgresLedger {
    pool: Pool,
    charges: mpsc::Sender<writer::Job>,
    claims: claims::Claims,
    target: String,
}

impl std::fmt::Debug for PostgresLedger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PostgresLedger")
            .field("target", &self.target)
            .finish_non_exhaustive()
    }
}

/// Parses a `postgres://` URL (or a libpq key=value string), naming what is wrong.
pub fn parse_url(url: &str) -> LedgerResult<tokio_postgres::Config> {
    let config = tokio_postgres::Config::from_str(url).map_err(|e| {
        LedgerError::Invalid(format!("the PostgreSQL ledger URL is not valid: {e}"))
    })?;
    if config.get_hosts().is_empty() {
        return Err(LedgerError::Invalid(
            "the PostgreSQL ledger URL names no host".into(),
        ));
    }
    Ok(config)
}

/// The TCP host and port a `postgres://` URL names (an error for a Unix socket).
pub fn host_and_port(url: &str) -> LedgerResult<(String, u16)> {
    let config = parse_url(url)?;
    let port = config.get_ports().first().copied().unwrap_or(5432);
    match config.get_hosts().first() {
        Some(tokio_postgres::config::Host::Tcp(h)) => Ok((h.clone(), port)),
        _ => Err(LedgerError::Invalid(format!(
            "{} names no TCP host",
            describe(&config)
        ))),
    }
}

/// "host:port/database" of a configuration, for messages (never the password).
fn describe(config: &tokio_postgres::Config) -> String {
    let host = match config.get_hosts().first() {
        Some(tokio_postgres::config::Host::Tcp(h)) => h.clone(),
        Some(tokio_postgres::config::Host::Unix(p)) => p.display().to_string(),
        None => "?".into(),
    };
    let port = config.get_ports().first().copied().unwrap_or(5432);
    format!(
        "{host}:{port}/{}",
        config.get_dbname().unwrap_or("(default database)")
    )
}

impl PostgresLedger {
    /// Connects to the database at `url`, creates or migrates its schema, and starts the charge
    /// writer and the claims connection. A wrong URL, a database that refuses the connection and a
    /// schema newer than this server's are clear errors here.
    pub async fn connect(url: &str, options: PostgresOptions) -> LedgerResult<Self> {
        let mut config = parse_url(url)?;
        config.connect_timeout(CONNECT_TIMEOUT);
        config.keepalives(true);
        config.keepalives_idle(Duration::from_secs(30));
        if config.get_application_name().is_none() {
            config.application_name("stagger-server");
        }
        let target = describe(&config);
        let unreachable = |e: LedgerError| match e {
            LedgerError::Unavailable(m) | LedgerError::Storage(m) => {
                LedgerError::Storage(format!("cannot use the PostgreSQL ledger at {target}: {m}"))
            }
            e => e,
        };
        let manager = Manager::from_config(
            config.clone(),
            NoTls,
            ManagerConfig {
                recycling_method: RecyclingMethod::Fast,
            },
        );
        let pool = Pool::builder(manager)
            .max_size(options.pool_size.max(2))
            .wait_timeout(Some(POOL_WAIT))
            .create_timeout(Some(CONNECT_TIMEOUT))
            .runtime(deadpool_postgres::Runtime::Tokio1)
            .build()
            .map_err(|e| LedgerError::Storage(format!("cannot build the connection pool: {e}")))?;
        {
            let mut conn = pool
                .get()
                .await
                .map_err(rows::pool_error)
                .map_err(unreachable)?;
            migrate::run(&mut conn).await.map_err(unreachable)?;
        }
        let claims = claims::Claims::start(config.clone())
            .await
            .map_err(unreachable)?;
        let charges = writer::start(pool.clone(), options.max_group.max(1));
        tracing::info!(ledger = %target, version = VERSION, "PostgreSQL ledger ready");
        Ok(Self {
            pool,
            charges,
            claims,
            target,
        })
    }

    /// Where the ledger is ("host:port/database").
    pub fn target(&self) -> &str {
        &self.target
    }

    async fn conn(&self) -> LedgerResult<deadpool_postgres::Object> {
        self.pool.get().await.map_err(rows::pool_error)
    }

    /// Runs `f` on a pooled connection within [`OP_TIMEOUT`].
    async fn with<T>(
        &self,
        f: impl AsyncFnOnce(&mut deadpool_postgres::Object) -> LedgerResult<T>,
    ) -> LedgerResult<T> {
        let work = async {
            let mut conn = self.conn().await?;
            f(&mut conn).await
        };
        match tokio::time::timeout(OP_TIMEOUT, work).await {
            Ok(r) => r,
            Err(_) => Err(LedgerError::Unavailable(format!(
                "the database did not answer within {OP_TIMEOUT:?}"
            ))),
        }
    }
}

const ACCOUNT_COLS: &str =
    "account_id, name, budget, spent, offline_price, interactive_price, created_at_ms";
const RUN_COLS: &str = "run_id, account_id, expert, environment, offline_price, \
                        interactive_price, budget_cap, spent, closed, label, created_at_ms";
const KEY_COLS: &str = "key_id, account_id, key_hash, label, created_at_ms, revoked_at_ms";

async fn get_account(
    c: &impl deadpool_postgres::GenericClient,
    id: &str,
) -> LedgerResult<Option<AccountRecord>> {
    let sql = format!("SELECT {ACCOUNT_COLS} FROM accounts WHERE account_id = $1");
    let stmt = c.prepare_cached(&sql).await.map_err(pg_error)?;
    let row = c.query_opt(&stmt, &[&id]).await.map_err(pg_error)?;
    Ok(row.as_ref().map(account_row))
}

async fn get_run(
    c: &impl deadpool_postgres::GenericClient,
    id: &str,
) -> LedgerResult<Option<RunRecord>> {
    let sql = format!("SELECT {RUN_COLS} FROM runs WHERE run_id = $1");
    let stmt = c.prepare_cached(&sql).await.map_err(pg_error)?;
    let row = c.query_opt(&stmt, &[&id]).await.map_err(pg_error)?;
    Ok(row.as_ref().map(run_row))
}

async fn get_key_by_id(
    c: &impl deadpool_postgres::GenericClient,
    key_id: &str,
) -> LedgerResult<Option<ApiKeyRecord>> {
    let sql = format!("SELECT {KEY_COLS} FROM api_keys WHERE key_id = $1");
    let row = c.query_opt(&sql, &[&key_id]).await.map_err(pg_error)?;
    Ok(row.as_ref().map(key_row))
}

/// Inserts a key; `NotFound` unless its account exists.
async fn insert_key(c: &impl deadpool_postgres::GenericClient, k: &NewApiKey) -> LedgerResult<()> {
    if get_account(c, &k.account_id).await?.is_none() {
        return Err(LedgerError::NotFound(format!("account {:?}", k.account_id)));
    }
    c.execute(
        "INSERT INTO api_keys (key_id, account_id, key_hash, label, created_at_ms) \
         VALUES ($1, $2, $3, $4, $5)",
        &[
            &k.key_id,
            &k.account_id,
            &k.key_hash,
            &k.label,
            &k.created_at_ms,
        ],
    )
    .await
    .map_err(pg_error)?;
    Ok(())
}

/// Key `key_id` of `account_id` (`NotFound` for an unknown account, or a key it does not own).
async fn owned_key(
    c: &impl deadpool_postgres::GenericClient,
    account_id: &str,
    key_id: &str,
) -> LedgerResult<ApiKeyRecord> {
    if get_account(c, account_id).await?.is_none() {
        return Err(LedgerError::NotFound(format!("account {account_id:?}")));
    }
    match get_key_by_id(c, key_id).await? {
        Some(k) if k.account_id == account_id => Ok(k),
        _ => Err(LedgerError::NotFound(format!(
            "API key {key_id:?} of account {account_id:?}"
        ))),
    }
}

/// Revokes a key (a revoked key keeps its first revocation time).
async fn revoke(
    c: &impl deadpool_postgres::GenericClient,
    account_id: &str,
    key_id: &str,
    at_ms: i64,
) -> LedgerResult<ApiKeyRecord> {
    owned_key(c, account_id, key_id).await?;
    c.execute(
        "UPDATE api_keys SET revoked_at_ms = $1 WHERE key_id = $2 AND revoked_at_ms IS NULL",
        &[&at_ms, &key_id],
    )
    .await
    .map_err(pg_error)?;
    get_key_by_id(c, key_id)
        .await?
        .ok_or_else(|| LedgerError::NotFound(format!("API key {key_id:?}")))
}

/// A run's charges after a cursor, oldest first, and before one, newest first (`$1` run, `$2`
/// cursor, `$3` limit).
const ENTRIES_AFTER: &str = "SELECT entry_id, run_id, account_id, kind, count, unit_price, amount, \
     idempotency_key, payload_hash, created_at_ms FROM charges \
     WHERE run_id = $1 AND entry_id > $2 ORDER BY entry_id LIMIT $3";
const ENTRIES_BEFORE: &str = "SELECT entry_id, run_id, account_id, kind, count, unit_price, amount, \
     idempotency_key, payload_hash, created_at_ms FROM charges \
     WHERE run_id = $1 AND entry_id < $2 ORDER BY entry_id DESC LIMIT $3";

impl PostgresLedger {
    /// One page of a run's charges by `sql` ([`ENTRIES_AFTER`] or [`ENTRIES_BEFORE`]).
    fn entries_page(
        &self,
        sql: &'static str,
        run_id: &str,
        cursor: u64,
        limit: u32,
    ) -> BoxFuture<'_, LedgerResult<Vec<LedgerEntry>>> {
        let id = run_id.to_owned();
        let cursor = i64::try_from(cursor).unwrap_or(i64::MAX);
        Box::pin(self.with(async move |conn| {
            let stmt = conn.prepare_cached(sql).await.map_err(pg_error)?;
            let rows = conn
                .query(&stmt, &[&id, &cursor, &i64::from(limit)])
                .await
                .map_err(pg_error)?;
            rows.iter().map(rows::entry_row).collect()
        }))
    }
}

impl Ledger for PostgresLedger {
    fn create_account(&self, a: NewAccount) -> BoxFuture<'_, LedgerResult<AccountRecord>> {
        Box::pin(self.with(async move |conn| {
            let budget = to_i64(a.budget, "budget")?;
            let op = a.offline_price.map(|v| to_i64(v, "price")).transpose()?;
            let ip = a
                .interactive_price
                .map(|v| to_i64(v, "price"))
                .transpose()?;
            let tx = conn.transaction().await.map_err(pg_error)?;
            tx.execute(
                "INSERT INTO accounts (account_id, name, budget, spent, offline_price, \
                 interactive_price, created_at_ms) VALUES ($1, $2, $3, 0, $4, $5, $6)",
                &[&a.account_id, &a.name, &budget, &op, &ip, &a.created_at_ms],
            )
            .await
            .map_err(pg_error)?;
            insert_key(
                &tx,
                &NewApiKey {
                    key_id: a.key_id.clone(),
                    account_id: a.account_id.clone(),
                    key_hash: a.key_hash.clone(),
                    label: "initial".into(),
                    created_at_ms: a.created_at_ms,
                },
            )
            .await?;
            tx.execute(
                "INSERT INTO topups (account_id, idempotency_key, amount, created_at_ms) \
                 VALUES ($1, '', $2, $3)",
                &[&a.account_id, &budget, &a.created_at_ms],
            )
            .await
            .map_err(pg_error)?;
            let account = get_account(&tx, &a.account_id)
                .await?
                .ok_or_else(|| LedgerError::Storage("inserted account vanished".into()))?;
            tx.commit().await.map_err(pg_error)?;
            Ok(account)
        }))
    }

    fn account(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<Option<AccountRecord>>> {
        let id = account_id.to_owned();
        Box::pin(self.with(async move |conn| get_account(&*conn, &id).await))
    }

    fn list_accounts(&self) -> BoxFuture<'_, LedgerResult<Vec<AccountRecord>>> {
        Box::pin(self.with(async move |conn| {
            let sql =
                format!("SELECT {ACCOUNT_COLS} FROM accounts ORDER BY created_at_ms, account_id");
            let rows = conn.query(&sql, &[]).await.map_err(pg_error)?;
            Ok(rows.iter().map(account_row).collect())
        }))
    }

    fn top_up(
        &self,
        account_id: &str,
        amount: u64,
        idempotency_key: &str,
        at_ms: i64,
    ) -> BoxFuture<'_, LedgerResult<AccountRecord>> {
        let (id, key) = (account_id.to_owned(), idempotency_key.to_owned());
        Box::pin(self.with(async move |conn| {
            let amount_i = to_i64(amount, "amount")?;
            let tx = conn.transaction().await.map_err(pg_error)?;
            // The account's row lock orders concurrent top-ups (on every replica) with the same
            // key: the second one sees the first's row.
            let sql = format!(
                "SELECT {ACCOUNT_COLS} FROM accounts WHERE account_id = $1 FOR NO KEY UPDATE"
            );
            let account = tx
                .query_opt(&sql, &[&id])
                .await
                .map_err(pg_error)?
                .as_ref()
                .map(account_row)
                .ok_or_else(|| LedgerError::NotFound(format!("account {id:?}")))?;
            let previous: Option<i64> = tx
                .query_opt(
                    "SELECT amount FROM topups WHERE account_id = $1 AND idempotency_key = $2",
                    &[&id, &key],
                )
                .await
                .map_err(pg_error)?
                .map(|r| r.get(0));
            match previous {
                Some(p) if p == amount_i => return Ok(account),
                Some(_) => return Err(LedgerError::IdempotencyMismatch { key }),
                None => {}
            }
            to_i64(
                account.budget.saturating_add(amount),
                "budget after the top-up",
            )?;
            tx.execute(
                "INSERT INTO topups (account_id, idempotency_key, amount, created_at_ms) \
                 VALUES ($1, $2, $3, $4)",
                &[&id, &key, &amount_i, &at_ms],
            )
            .await
            .map_err(pg_error)?;
            tx.execute(
                "UPDATE accounts SET budget = budget + $1 WHERE account_id = $2",
                &[&amount_i, &id],
            )
            .await
            .map_err(pg_error)?;
            let account = get_account(&tx, &id)
                .await?
                .ok_or_else(|| LedgerError::NotFound(format!("account {id:?}")))?;
            tx.commit().await.map_err(pg_error)?;
            Ok(account)
        }))
    }

    fn open_run(&self, run: RunRecord) -> BoxFuture<'_, LedgerResult<RunRecord>> {
        Box::pin(self.with(async move |conn| {
            if get_account(&*conn, &run.account_id).await?.is_none() {
                return Err(LedgerError::NotFound(format!("account {}", run.account_id)));
            }
            let cap = run
                .budget_cap
                .map(|v| to_i64(v, "budget_cap"))
                .transpose()?;
            let sql = format!(
                "INSERT INTO runs ({RUN_COLS}) VALUES ($1, $2, $3, $4, $5, $6, $7, 0, false, $8, \
                 $9) RETURNING {RUN_COLS}"
            );
            let row = conn
                .query_one(
                    &sql,
                    &[
                        &run.run_id,
                        &run.account_id,
                        &run.expert,
                        &run.environment,
                        &to_i64(run.offline_price, "price").unwrap_or(i64::MAX),
                        &to_i64(run.interactive_price, "price").unwrap_or(i64::MAX),
                        &cap,
                        &run.label,
                        &run.created_at_ms,
                    ],
                )
                .await
                .map_err(pg_error)?;
            Ok(run_row(&row))
        }))
    }

    fn run(&self, run_id: &str) -> BoxFuture<'_, LedgerResult<Option<RunRecord>>> {
        let id = run_id.to_owned();
        Box::pin(self.with(async move |conn| get_run(&*conn, &id).await))
    }

    fn runs_of(
        &self,
        account_id: &str,
        after: Option<&str>,
        limit: u32,
    ) -> BoxFuture<'_, LedgerResult<Vec<RunRecord>>> {
        let (id, after) = (account_id.to_owned(), after.map(str::to_owned));
        Box::pin(self.with(async move |conn| {
            let sql = format!(
                "SELECT {RUN_COLS} FROM runs WHERE account_id = $1 AND ($2::text IS NULL OR \
                 (created_at_ms, run_id) > (SELECT created_at_ms, run_id FROM runs WHERE run_id \
                 = $2)) ORDER BY created_at_ms, run_id LIMIT $3"
            );
            let stmt = conn.prepare_cached(&sql).await.map_err(pg_error)?;
            let rows = conn
                .query(&stmt, &[&id, &after, &i64::from(limit)])
                .await
                .map_err(pg_error)?;
            Ok(rows.iter().map(run_row).collect())
        }))
    }

    fn run_counts(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<RunCounts>> {
        let id = account_id.to_owned();
        Box::pin(self.with(async move |conn| {
            let row = conn
                .query_one(
                    "SELECT COUNT(*), COUNT(*) FILTER (WHERE NOT closed) FROM runs \
                     WHERE account_id = $1",
                    &[&id],
                )
                .await
                .map_err(pg_error)?;
            Ok(RunCounts {
                total: row.get::<_, i64>(0) as u64,
                open: row.get::<_, i64>(1) as u64,
            })
        }))
    }

    fn close_run(&self, run_id: &str) -> BoxFuture<'_, LedgerResult<RunRecord>> {
        let id = run_id.to_owned();
        Box::pin(self.with(async move |conn| {
            let sql =
                format!("UPDATE runs SET closed = true WHERE run_id = $1 RETURNING {RUN_COLS}");
            conn.query_opt(&sql, &[&id])
                .await
                .map_err(pg_error)?
                .as_ref()
                .map(run_row)
                .ok_or_else(|| LedgerError::NotFound(format!("run {id:?}")))
        }))
    }

    fn idempotency(
        &self,
        account_id: &str,
        key: &str,
    ) -> BoxFuture<'_, LedgerResult<Option<IdempotencyRecord>>> {
        let (a, k) = (account_id.to_owned(), key.to_owned());
        Box::pin(self.with(async move |conn| {
            let stmt = conn
                .prepare_cached(
                    "SELECT payload_hash, response, amount FROM charges \
                     WHERE account_id = $1 AND idempotency_key = $2",
                )
                .await
                .map_err(pg_error)?;
            let row = conn.query_opt(&stmt, &[&a, &k]).await.map_err(pg_error)?;
            Ok(row.map(|r| IdempotencyRecord {
                payload_hash: r.get(0),
                response: r.get(1),
                amount: r.get::<_, i64>(2) as u64,
            }))
        }))
    }

    fn charge(&self, charge: ChargeRequest) -> BoxFuture<'_, LedgerResult<ChargeOutcome>> {
        let sent = writer::submit(&self.charges, charge);
        Box::pin(sent)
    }

    fn totals(&self, scope: Scope) -> BoxFuture<'_, LedgerResult<Totals>> {
        Box::pin(self.with(async move |conn| {
            let (column, id) = match &scope {
                Scope::Run(id) => ("run_id", id),
                Scope::Account(id) => ("account_id", id),
            };
            let sql = format!(
                "SELECT kind, SUM(count)::bigint, SUM(amount)::bigint FROM charges \
                 WHERE {column} = $1 GROUP BY kind"
            );
            let stmt = conn.prepare_cached(&sql).await.map_err(pg_error)?;
            let rows = conn.query(&stmt, &[id]).await.map_err(pg_error)?;
            let mut t = Totals::default();
            totals_from(&mut t, &rows, 0)?;
            Ok(t)
        }))
    }

    fn entries(
        &self,
        run_id: &str,
        after: u64,
        limit: u32,
    ) -> BoxFuture<'_, LedgerResult<Vec<LedgerEntry>>> {
        self.entries_page(ENTRIES_AFTER, run_id, after, limit)
    }

    fn entries_before(
        &self,
        run_id: &str,
        before: u64,
        limit: u32,
    ) -> BoxFuture<'_, LedgerResult<Vec<LedgerEntry>>> {
        self.entries_page(ENTRIES_BEFORE, run_id, before, limit)
    }

    fn series(
        &self,
        scope: Scope,
        bucket_ms: i64,
        from_ms: i64,
        to_ms: i64,
    ) -> BoxFuture<'_, LedgerResult<Vec<SeriesBucket>>> {
        let bucket_ms = bucket_ms.max(1);
        Box::pin(self.with(async move |conn| {
            let (column, id) = match &scope {
                Scope::Run(id) => ("run_id", id),
                Scope::Account(id) => ("account_id", id),
            };
            // Floor division, as SQLite's for the non-negative times a ledger holds.
            let sql = format!(
                "SELECT (created_at_ms / $2) * $2 AS b, kind, SUM(count)::bigint, \
                 SUM(amount)::bigint FROM charges WHERE {column} = $1 AND created_at_ms >= $3 \
                 AND created_at_ms < $4 GROUP BY b, kind ORDER BY b"
            );
            let rows = conn
                .query(&sql, &[id, &bucket_ms, &from_ms, &to_ms])
                .await
                .map_err(pg_error)?;
            let mut out: Vec<SeriesBucket> = Vec::new();
            for r in &rows {
                let start_ms: i64 = r.get(0);
                if out.last().is_none_or(|b| b.start_ms != start_ms) {
                    out.push(SeriesBucket {
                        start_ms,
                        totals: Totals::default(),
                    });
                }
                let t = &mut out.last_mut().expect("pushed above").totals;
                totals_from(t, std::slice::from_ref(r), 1)?;
            }
            Ok(out)
        }))
    }

    fn create_key(&self, key: NewApiKey) -> BoxFuture<'_, LedgerResult<ApiKeyRecord>> {
        Box::pin(self.with(async move |conn| {
            insert_key(&*conn, &key).await?;
            get_key_by_id(&*conn, &key.key_id)
                .await?
                .ok_or_else(|| LedgerError::Storage("inserted API key vanished".into()))
        }))
    }

    fn key_by_hash(&self, key_hash: &str) -> BoxFuture<'_, LedgerResult<Option<ApiKeyRecord>>> {
        let h = key_hash.to_owned();
        Box::pin(self.with(async move |conn| {
            let sql = format!("SELECT {KEY_COLS} FROM api_keys WHERE key_hash = $1");
            let stmt = conn.prepare_cached(&sql).await.map_err(pg_error)?;
            let row = conn.query_opt(&stmt, &[&h]).await.map_err(pg_error)?;
            Ok(row.as_ref().map(key_row))
        }))
    }

    fn list_keys(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<Vec<ApiKeyRecord>>> {
        let id = account_id.to_owned();
        Box::pin(self.with(async move |conn| {
            if get_account(&*conn, &id).await?.is_none() {
                return Err(LedgerError::NotFound(format!("account {id:?}")));
            }
            let sql = format!(
                "SELECT {KEY_COLS} FROM api_keys WHERE account_id = $1 \
                 ORDER BY created_at_ms, key_id"
            );
            let rows = conn.query(&sql, &[&id]).await.map_err(pg_error)?;
            Ok(rows.iter().map(key_row).collect())
        }))
    }

    fn revoke_key(
        &self,
        account_id: &str,
        key_id: &str,
        at_ms: i64,
    ) -> BoxFuture<'_, LedgerResult<ApiKeyRecord>> {
        let (a, k) = (account_id.to_owned(), key_id.to_owned());
        Box::pin(self.with(async move |conn| revoke(&*conn, &a, &k, at_ms).await))
    }

    fn rotate_key(
        &self,
        r: KeyRotation,
    ) -> BoxFuture<'_, LedgerResult<(ApiKeyRecord, ApiKeyRecord)>> {
        Box::pin(self.with(async move |conn| {
            let tx = conn.transaction().await.map_err(pg_error)?;
            // Locked, so two rotations of one key (on any replicas) cannot both succeed.
            let sql = format!("SELECT {KEY_COLS} FROM api_keys WHERE key_id = $1 FOR UPDATE");
            tx.query_opt(&sql, &[&r.key_id]).await.map_err(pg_error)?;
            let old = owned_key(&tx, &r.account_id, &r.key_id).await?;
            if old.revoked_at_ms.is_some() {
                return Err(LedgerError::Invalid(format!(
                    "API key {:?} is already revoked; create a new key instead of rotating it",
                    r.key_id
                )));
            }
            insert_key(
                &tx,
                &NewApiKey {
                    key_id: r.new_key_id.clone(),
                    account_id: r.account_id.clone(),
                    key_hash: r.new_key_hash.clone(),
                    label: old.label,
                    created_at_ms: r.at_ms,
                },
            )
            .await?;
            let created = get_key_by_id(&tx, &r.new_key_id)
                .await?
                .ok_or_else(|| LedgerError::Storage("inserted API key vanished".into()))?;
            let revoked = revoke(&tx, &r.account_id, &r.key_id, r.at_ms).await?;
            tx.commit().await.map_err(pg_error)?;
            Ok((revoked, created))
        }))
    }

    fn claim_key(
        &self,
        account_id: &str,
        key: &str,
    ) -> BoxFuture<'_, LedgerResult<Option<KeyClaim>>> {
        Box::pin(self.claims.claim(account_id, key))
    }

    fn hold(&self, request: HoldRequest) -> BoxFuture<'_, LedgerResult<Hold>> {
        Box::pin(self.claims.hold(request))
    }

    fn ping(&self) -> BoxFuture<'_, LedgerResult<()>> {
        Box::pin(async move {
            let probe = async {
                let conn = self.conn().await?;
                conn.simple_query("SELECT 1").await.map_err(pg_error)?;
                Ok(())
            };
            tokio::time::timeout(PING_TIMEOUT, probe)
                .await
                .unwrap_or_else(|_| {
                    Err(LedgerError::Unavailable(format!(
                        "the database did not answer within {PING_TIMEOUT:?}"
                    )))
                })
        })
    }

    fn shutdown(&self) -> BoxFuture<'_, ()> {
        Box::pin(async move {
            writer::stop(&self.charges).await;
            self.claims.stop().await;
            self.pool.close();
        })
    }
}

#[cfg(test)]
mod tests;
