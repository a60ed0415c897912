//! The embedded SQLite ledger (WAL) with group commit.
//!
//! - `schema`: the tables, connection settings (WAL, `synchronous=FULL`), migrations.
//! - `writer`: the one writer thread (group commit) and the checkpoint thread.
//! - `charge`: the atomic charge the writer applies (idempotency, budgets, append).
//! - `idempotency_index`: the writer's in-memory index of idempotency keys.
//! - `balances`: the writer's cache of account and run budget state.
//! - `api_keys`: the accounts' API keys (hashes), created, listed, revoked and rotated.
//!
//! Durability: `journal_mode=WAL` with `synchronous=FULL`, so every commit is fsynced before it
//! returns. With WAL, `synchronous=NORMAL` could lose the last commits on power loss, and those
//! commits' labels may already have been delivered, which rule 1 forbids. Group commit pays one
//! fsync per group instead of one per charge, which is where the speed comes from: with `c`
//! clients each waiting for its answer, throughput is at most about `c / commit latency` charges
//! per second, so a group's commit is kept small: a charge appends one row to `charges` (and to
//! its two append-mostly indexes), and the group writes each touched account and run row once.
//! No B-tree is keyed by the clients' random idempotency keys (see `idempotency_index`).
//!
//! Reads use a small pool of separate connections (WAL readers never block the writer).
//!
//! Checkpoints: the writer's connection has `wal_autocheckpoint` off, so no commit ever pays for
//! copying the WAL back into the database file; a separate checkpoint thread with its own
//! connection runs PASSIVE checkpoints (which never block the writer) at most every 50 ms while
//! commits happen. A checkpoint only moves already-durable WAL frames, so it has no bearing on
//! rule 1.

mod api_keys;
mod balances;
mod charge;
mod holds;
mod idempotency_index;
mod schema;
mod writer;

use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc;
use std::thread::JoinHandle;

use futures::future::BoxFuture;
use parking_lot::Mutex;
use rusqlite::{Connection, OptionalExtension, params};
use stagger_core::AnnotationKind;
use tokio::sync::oneshot;

use super::{
    AccountRecord, ApiKeyRecord, ChargeOutcome, ChargeRequest, Hold, HoldRequest,
    IdempotencyRecord, KeyRotation, Ledger, LedgerEntry, LedgerError, LedgerResult, NewAccount,
    NewApiKey, RunCounts, RunRecord, Scope, SeriesBucket, Totals,
};
use schema::open_connection;
use writer::{JobKind, Msg, Writer};

/// The embedded SQLite ledger.
pub struct SqliteLedger {
    tx: mpsc::Sender<Msg>,
    holds: Arc<Mutex<holds::Holds>>,
    readers: Arc<Mutex<Vec<Connection>>>,
    path: std::path::PathBuf,
    writer: Mutex<Option<JoinHandle<()>>>,
}

impl std::fmt::Debug for SqliteLedger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SqliteLedger")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

fn storage(e: rusqlite::Error) -> LedgerError {
    LedgerError::Storage(e.to_string())
}

fn to_i64(v: u64, what: &str) -> LedgerResult<i64> {
    i64::try_from(v).map_err(|_| LedgerError::Invalid(format!("{what} {v} exceeds i64::MAX")))
}

fn kind_from(s: &str) -> rusqlite::Result<AnnotationKind> {
    match s {
        "offline" => Ok(AnnotationKind::Offline),
        "interactive" => Ok(AnnotationKind::Interactive),
        other => Err(rusqlite::Error::InvalidColumnType(
            0,
            format!("kind {other}"),
            rusqlite::types::Type::Text,
        )),
    }
}

macro_rules! account_cols {
    () => {
        "account_id, name, budget, spent, offline_price, interactive_price, created_at_ms"
    };
}

fn account_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<AccountRecord> {
    Ok(AccountRecord {
        account_id: r.get(0)?,
        name: r.get(1)?,
        budget: r.get::<_, i64>(2)? as u64,
        spent: r.get::<_, i64>(3)? as u64,
        offline_price: r.get::<_, Option<i64>>(4)?.map(|v| v as u64),
        interactive_price: r.get::<_, Option<i64>>(5)?.map(|v| v as u64),
        created_at_ms: r.get(6)?,
    })
}

macro_rules! run_cols {
    () => {
        "run_id, account_id, expert, environment, offline_price, interactive_price, budget_cap, \
         spent, closed, label, created_at_ms"
    };
}

fn run_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<RunRecord> {
    Ok(RunRecord {
        run_id: r.get(0)?,
        account_id: r.get(1)?,
        expert: r.get(2)?,
        environment: r.get(3)?,
        offline_price: r.get::<_, i64>(4)? as u64,
        interactive_price: r.get::<_, i64>(5)? as u64,
        budget_cap: r.get::<_, Option<i64>>(6)?.map(|v| v as u64),
        spent: r.get::<_, i64>(7)? as u64,
        closed: r.get::<_, i64>(8)? != 0,
        label: r.get(9)?,
        created_at_ms: r.get(10)?,
    })
}

/// One row of `SELECT entry_id, run_id, account_id, kind, count, unit_price, amount,
/// idempotency_key, payload_hash, created_at_ms FROM charges`.
fn entry_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<LedgerEntry> {
    Ok(LedgerEntry {
        entry_id: r.get::<_, i64>(0)? as u64,
        run_id: r.get(1)?,
        account_id: r.get(2)?,
        kind: kind_from(&r.get::<_, String>(3)?)?,
        count: r.get::<_, i64>(4)? as u64,
        unit_price: r.get::<_, i64>(5)? as u64,
        amount: r.get::<_, i64>(6)? as u64,
        idempotency_key: r.get(7)?,
        payload_hash: r.get(8)?,
        created_at_ms: r.get(9)?,
    })
}

fn get_account(conn: &Connection, id: &str) -> rusqlite::Result<Option<AccountRecord>> {
    conn.prepare_cached(concat!(
        "SELECT ",
        account_cols!(),
        " FROM accounts WHERE account_id = ?1"
    ))?
    .query_row([id], account_row)
    .optional()
}

fn get_run(conn: &Connection, id: &str) -> rusqlite::Result<Option<RunRecord>> {
    conn.prepare_cached(concat!(
        "SELECT ",
        run_cols!(),
        " FROM runs WHERE run_id = ?1"
    ))?
    .query_row([id], run_row)
    .optional()
}

/// Takes the exclusive lock of the ledger at `path` (an advisory lock on `<path>.lock`): the
/// writer's key index and cached balances are only exact while it is the ledger's only writer, so a
/// second server process on the same data directory is refused instead of double-charging. The
/// operating system drops the lock when the process ends, however it ends.
fn lock(path: &Path) -> LedgerResult<std::fs::File> {
    let mut name = path.as_os_str().to_owned();
    name.push(".lock");
    let lock_path = std::path::PathBuf::from(name);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(|e| LedgerError::Storage(format!("cannot open {}: {e}", lock_path.display())))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(LedgerError::Storage(format!(
            "the ledger {} is in use by another server (it holds {}); one server per data directory",
            path.display(),
            lock_path.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(LedgerError::Storage(format!(
            "cannot lock {}: {e}",
            lock_path.display()
        ))),
    }
}

impl SqliteLedger {
    /// Opens (creating or migrating if needed) the ledger at `path`; `max_group` bounds a group
    /// commit.
    pub fn open(path: &Path, max_group: usize) -> LedgerResult<Self> {
        if let Some(dir) = path.parent()
            && !dir.as_os_str().is_empty()
        {
            crate::private_files::create_dir(dir).map_err(|e| {
                LedgerError::Storage(format!("cannot create {}: {e}", dir.display()))
            })?;
        }
        let lock = lock(path)?;
        // Created private before SQLite opens it, so its WAL and shared-memory files are too.
        crate::private_files::create_file(path)
            .map_err(|e| LedgerError::Storage(format!("cannot create {}: {e}", path.display())))?;
        crate::private_files::warn_if_shared(path, "ledger");
        let conn = open_connection(path).map_err(storage)?;
        match schema::prepare(&conn) {
            Ok(found) if found != schema::VERSION && found != 0 => tracing::info!(
                path = %path.display(),
                from = found,
                to = schema::VERSION,
                "ledger migrated"
            ),
            Ok(_) => {}
            Err(schema::PrepareError::Sql(e)) => return Err(storage(e)),
            Err(schema::PrepareError::Newer(v)) => {
                return Err(LedgerError::Storage(format!(
                    "{} has ledger version {v}, newer than this server's {}; use a newer server",
                    path.display(),
                    schema::VERSION
                )));
            }
        }
        conn.pragma_update(None, "wal_autocheckpoint", 0)
            .map_err(storage)?;
        let keys = idempotency_index::KeyIndex::load(&conn).map_err(storage)?;
        let checkpoint_conn = open_connection(path).map_err(storage)?;
        let (checkpoint_tx, checkpoint_rx) = mpsc::sync_channel(1);
        let checkpoint_thread = std::thread::Builder::new()
            .name("stagger-ledger-checkpoint".into())
            .spawn(move || writer::checkpoint_loop(checkpoint_conn, checkpoint_rx))
            .map_err(|e| {
                LedgerError::Storage(format!("cannot start the checkpoint thread: {e}"))
            })?;
        let (tx, rx) = mpsc::channel();
        let max_group = max_group.max(1);
        let holds = Arc::new(Mutex::new(holds::Holds::default()));
        let state = Writer {
            conn,
            keys,
            balances: Default::default(),
            holds: holds.clone(),
            added: Vec::new(),
            _lock: lock,
        };
        let writer = std::thread::Builder::new()
            .name("stagger-ledger-writer".into())
            .spawn(move || {
                writer::writer_loop(state, rx, max_group, (checkpoint_tx, checkpoint_thread))
            })
            .map_err(|e| LedgerError::Storage(format!("cannot start the writer thread: {e}")))?;
        Ok(Self {
            tx,
            holds,
            readers: Arc::new(Mutex::new(Vec::new())),
            path: path.to_owned(),
            writer: Mutex::new(Some(writer)),
        })
    }

    /// Queues plain SQL (in its own savepoint) and resolves with its result after the group's
    /// commit.
    fn write<T, F>(&self, f: F) -> BoxFuture<'static, LedgerResult<T>>
    where
        T: Send + 'static,
        F: FnOnce(&Connection) -> LedgerResult<T> + Send + 'static,
    {
        self.queue(move |w: &mut Writer| f(&w.conn), JobKind::Plain)
    }

    /// Queues a job of the given kind.
    fn queue<T, F>(&self, f: F, kind: JobKind) -> BoxFuture<'static, LedgerResult<T>>
    where
        T: Send + 'static,
        F: FnOnce(&mut Writer) -> LedgerResult<T> + Send + 'static,
    {
        let (msg, rx) = writer::job(f, kind);
        let sent = self.tx.send(msg);
        Box::pin(async move {
            sent.map_err(|_| LedgerError::Closed)?;
            rx.await.map_err(|_| LedgerError::Closed)?
        })
    }

    /// Runs a read on a pooled connection in the blocking pool.
    fn read<T, F>(&self, f: F) -> BoxFuture<'static, LedgerResult<T>>
    where
        T: Send + 'static,
        F: FnOnce(&Connection) -> rusqlite::Result<T> + Send + 'static,
    {
        let pool = self.readers.clone();
        let path = self.path.clone();
        Box::pin(async move {
            tokio::task::spawn_blocking(move || {
                let conn = pool.lock().pop();
                let conn = match conn {
                    Some(c) => c,
                    None => open_connection(&path).map_err(storage)?,
                };
                let out = f(&conn).map_err(storage);
                pool.lock().push(conn);
                out
            })
            .await
            .map_err(|e| LedgerError::Storage(format!("read task failed: {e}")))?
        })
    }
}

fn totals_query(conn: &Connection, sql: &str, id: &str) -> rusqlite::Result<Totals> {
    let mut t = Totals::default();
    let mut stmt = conn.prepare_cached(sql)?;
    let mut rows = stmt.query([id])?;
    while let Some(r) = rows.next()? {
        let kind = kind_from(&r.get::<_, String>(0)?)?;
        let (count, cost) = (r.get::<_, i64>(1)? as u64, r.get::<_, i64>(2)? as u64);
        t.add(kind, count, cost);
    }
    Ok(t)
}

/// A run's charges after a cursor, oldest first, and before one, newest first (`?1` run, `?2`
/// cursor, `?3` limit).
const ENTRIES_AFTER: &str = "SELECT entry_id, run_id, account_id, kind, count, unit_price, amount, \
     idempotency_key, payload_hash, created_at_ms FROM charges \
     WHERE run_id = ?1 AND entry_id > ?2 ORDER BY entry_id LIMIT ?3";
const ENTRIES_BEFORE: &str = "SELECT entry_id, run_id, account_id, kind, count, unit_price, amount, \
     idempotency_key, payload_hash, created_at_ms FROM charges \
     WHERE run_id = ?1 AND entry_id < ?2 ORDER BY entry_id DESC LIMIT ?3";

impl SqliteLedger {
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
        self.read(move |conn| {
            conn.prepare_cached(sql)?
                .query_map(params![id, cursor, limit as i64], entry_row)?
                .collect()
        })
    }
}

impl Ledger for SqliteLedger {
    fn create_account(&self, a: NewAccount) -> BoxFuture<'_, LedgerResult<AccountRecord>> {
        self.write(move |conn| {
            let budget = to_i64(a.budget, "budget")?;
            let op = a.offline_price.map(|v| to_i64(v, "price")).transpose()?;
            let ip = a
                .interactive_price
                .map(|v| to_i64(v, "price"))
                .transpose()?;
            conn.prepare_cached(
                "INSERT INTO accounts (account_id, name, budget, spent, offline_price, \
                 interactive_price, created_at_ms) VALUES (?1, ?2, ?3, 0, ?4, ?5, ?6)",
            )
            .and_then(|mut s| {
                s.execute(params![
                    a.account_id,
                    a.name,
                    budget,
                    op,
                    ip,
                    a.created_at_ms
                ])
            })
            .map_err(storage)?;
            api_keys::insert(
                conn,
                &NewApiKey {
                    key_id: a.key_id.clone(),
                    account_id: a.account_id.clone(),
                    key_hash: a.key_hash.clone(),
                    label: "initial".into(),
                    created_at_ms: a.created_at_ms,
                },
            )
            .map_err(storage)?;
            // The initial budget's row has the empty key, which no client's top-up can have
            // (the service gives a top-up without a key a fresh one).
            conn.prepare_cached(
                "INSERT INTO topups (account_id, idempotency_key, amount, created_at_ms) \
                 VALUES (?1, '', ?2, ?3)",
            )
            .and_then(|mut s| s.execute(params![a.account_id, budget, a.created_at_ms]))
            .map_err(storage)?;
            get_account(conn, &a.account_id)
                .map_err(storage)?
                .ok_or_else(|| LedgerError::Storage("inserted account vanished".into()))
        })
    }

    fn account(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<Option<AccountRecord>>> {
        let id = account_id.to_owned();
        self.read(move |conn| get_account(conn, &id))
    }

    fn list_accounts(&self) -> BoxFuture<'_, LedgerResult<Vec<AccountRecord>>> {
        self.read(|conn| {
            let mut stmt = conn.prepare_cached(concat!(
                "SELECT ",
                account_cols!(),
                " FROM accounts ORDER BY created_at_ms, account_id"
            ))?;
            stmt.query_map([], account_row)?.collect()
        })
    }

    fn top_up(
        &self,
        account_id: &str,
        amount: u64,
        idempotency_key: &str,
        at_ms: i64,
    ) -> BoxFuture<'_, LedgerResult<AccountRecord>> {
        let (id, key) = (account_id.to_owned(), idempotency_key.to_owned());
        self.write(move |conn| {
            let amount_i = to_i64(amount, "amount")?;
            let account = get_account(conn, &id)
                .map_err(storage)?
                .ok_or_else(|| LedgerError::NotFound(format!("account {id:?}")))?;
            let previous: Option<i64> = conn
                .prepare_cached(
                    "SELECT amount FROM topups WHERE account_id = ?1 AND idempotency_key = ?2",
                )
                .and_then(|mut s| s.query_row([&id, &key], |r| r.get(0)).optional())
                .map_err(storage)?;
            match previous {
                Some(p) if p == amount_i => return Ok(account),
                Some(_) => return Err(LedgerError::IdempotencyMismatch { key }),
                None => {}
            }
            to_i64(
                account.budget.saturating_add(amount),
                "budget after the top-up",
            )?;
            conn.prepare_cached(
                "INSERT INTO topups (account_id, idempotency_key, amount, created_at_ms) \
                 VALUES (?1, ?2, ?3, ?4)",
            )
            .and_then(|mut s| s.execute(params![id, key, amount_i, at_ms]))
            .map_err(storage)?;
            conn.prepare_cached("UPDATE accounts SET budget = budget + ?1 WHERE account_id = ?2")
                .and_then(|mut s| s.execute(params![amount_i, id]))
                .map_err(storage)?;
            get_account(conn, &id)
                .map_err(storage)?
                .ok_or_else(|| LedgerError::NotFound(format!("account {id:?}")))
        })
    }

    fn open_run(&self, run: RunRecord) -> BoxFuture<'_, LedgerResult<RunRecord>> {
        self.write(move |conn| {
            if get_account(conn, &run.account_id)
                .map_err(storage)?
                .is_none()
            {
                return Err(LedgerError::NotFound(format!("account {}", run.account_id)));
            }
            let cap = run
                .budget_cap
                .map(|v| to_i64(v, "budget_cap"))
                .transpose()?;
            conn.prepare_cached(concat!(
                "INSERT INTO runs (",
                run_cols!(),
                ") VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, 0, 0, ?8, ?9)"
            ))
            .and_then(|mut s| {
                s.execute(params![
                    run.run_id,
                    run.account_id,
                    run.expert,
                    run.environment,
                    to_i64(run.offline_price, "price").unwrap_or(i64::MAX),
                    to_i64(run.interactive_price, "price").unwrap_or(i64::MAX),
                    cap,
                    run.label,
                    run.created_at_ms
                ])
            })
            .map_err(storage)?;
            get_run(conn, &run.run_id)
                .map_err(storage)?
                .ok_or_else(|| LedgerError::Storage("inserted run vanished".into()))
        })
    }

    fn run(&self, run_id: &str) -> BoxFuture<'_, LedgerResult<Option<RunRecord>>> {
        let id = run_id.to_owned();
        self.read(move |conn| get_run(conn, &id))
    }

    fn runs_of(
        &self,
        account_id: &str,
        after: Option<&str>,
        limit: u32,
    ) -> BoxFuture<'_, LedgerResult<Vec<RunRecord>>> {
        let (id, after) = (account_id.to_owned(), after.map(str::to_owned));
        self.read(move |conn| {
            let mut stmt = conn.prepare_cached(concat!(
                "SELECT ",
                run_cols!(),
                " FROM runs WHERE account_id = ?1 AND (?2 IS NULL OR (created_at_ms, run_id) > \
                 (SELECT created_at_ms, run_id FROM runs WHERE run_id = ?2)) \
                 ORDER BY created_at_ms, run_id LIMIT ?3"
            ))?;
            stmt.query_map(params![id, after, limit], run_row)?
                .collect()
        })
    }

    fn run_counts(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<RunCounts>> {
        let id = account_id.to_owned();
        self.read(move |conn| {
            conn.prepare_cached(
                "SELECT COUNT(*), COALESCE(SUM(closed = 0), 0) FROM runs WHERE account_id = ?1",
            )?
            .query_row([id], |r| {
                Ok(RunCounts {
                    total: r.get::<_, i64>(0)? as u64,
                    open: r.get::<_, i64>(1)? as u64,
                })
            })
        })
    }

    fn close_run(&self, run_id: &str) -> BoxFuture<'_, LedgerResult<RunRecord>> {
        let id = run_id.to_owned();
        self.write(move |conn| {
            conn.prepare_cached("UPDATE runs SET closed = 1 WHERE run_id = ?1")
                .and_then(|mut s| s.execute([&id]))
                .map_err(storage)?;
            get_run(conn, &id)
                .map_err(storage)?
                .ok_or_else(|| LedgerError::NotFound(format!("run {id:?}")))
        })
    }

    fn idempotency(
        &self,
        account_id: &str,
        key: &str,
    ) -> BoxFuture<'_, LedgerResult<Option<IdempotencyRecord>>> {
        // Served by the writer: only it has the key index.
        let (a, k) = (account_id.to_owned(), key.to_owned());
        self.queue(
            move |w: &mut Writer| {
                let fp = w.keys.fingerprint(&a, &k);
                charge::find_key(w, fp, &a, &k)
            },
            JobKind::Charge,
        )
    }

    fn charge(&self, charge: ChargeRequest) -> BoxFuture<'_, LedgerResult<ChargeOutcome>> {
        // A charge refuses only before its first write, so it needs no savepoint.
        self.queue(
            move |w: &mut Writer| charge::apply(w, &charge),
            JobKind::Charge,
        )
    }

    fn hold(&self, request: HoldRequest) -> BoxFuture<'_, LedgerResult<Hold>> {
        let holds = self.holds.clone();
        let (account, key) = (request.account_id.clone(), request.idempotency_key.clone());
        // Made by the writer between charges, so its check and theirs see each other.
        let granted = self.queue(
            move |w: &mut Writer| holds::take(w, &request),
            JobKind::Charge,
        );
        Box::pin(async move {
            let g = granted.await?;
            Ok(Hold::new(g.left, g.scope, move || {
                holds.lock().remove(&account, &key, Some(g.token));
            }))
        })
    }

    fn totals(&self, scope: Scope) -> BoxFuture<'_, LedgerResult<Totals>> {
        self.read(move |conn| match &scope {
            Scope::Run(id) => totals_query(
                conn,
                "SELECT kind, SUM(count), SUM(amount) FROM charges WHERE run_id = ?1 GROUP BY kind",
                id,
            ),
            Scope::Account(id) => totals_query(
                conn,
                "SELECT kind, SUM(count), SUM(amount) FROM charges WHERE account_id = ?1 \
                 GROUP BY kind",
                id,
            ),
        })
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
        self.read(move |conn| {
            let (column, id) = match &scope {
                Scope::Run(id) => ("run_id", id),
                Scope::Account(id) => ("account_id", id),
            };
            let sql = format!(
                "SELECT (created_at_ms / ?2) * ?2 AS b, kind, SUM(count), SUM(amount) FROM charges \
                 WHERE {column} = ?1 AND created_at_ms >= ?3 AND created_at_ms < ?4 \
                 GROUP BY b, kind ORDER BY b"
            );
            let mut stmt = conn.prepare_cached(&sql)?;
            let mut rows = stmt.query(params![id, bucket_ms, from_ms, to_ms])?;
            let mut out: Vec<SeriesBucket> = Vec::new();
            while let Some(r) = rows.next()? {
                let start_ms: i64 = r.get(0)?;
                let kind = kind_from(&r.get::<_, String>(1)?)?;
                let (count, cost) = (r.get::<_, i64>(2)? as u64, r.get::<_, i64>(3)? as u64);
                if out.last().is_none_or(|b| b.start_ms != start_ms) {
                    out.push(SeriesBucket {
                        start_ms,
                        totals: Totals::default(),
                    });
                }
                let t = &mut out.last_mut().expect("pushed above").totals;
                t.add(kind, count, cost);
            }
            Ok(out)
        })
    }

    fn create_key(&self, key: NewApiKey) -> BoxFuture<'_, LedgerResult<ApiKeyRecord>> {
        self.write(move |conn| api_keys::create(conn, &key))
    }

    fn key_by_hash(&self, key_hash: &str) -> BoxFuture<'_, LedgerResult<Option<ApiKeyRecord>>> {
        let h = key_hash.to_owned();
        self.read(move |conn| api_keys::by_hash(conn, &h))
    }

    fn list_keys(&self, account_id: &str) -> BoxFuture<'_, LedgerResult<Vec<ApiKeyRecord>>> {
        let id = account_id.to_owned();
        let found = self.read(move |conn| {
            Ok(match get_account(conn, &id)? {
                Some(_) => Some(api_keys::of_account(conn, &id)?),
                None => None,
            })
        });
        let id = account_id.to_owned();
        Box::pin(async move {
            found
                .await?
                .ok_or_else(|| LedgerError::NotFound(format!("account {id:?}")))
        })
    }

    fn revoke_key(
        &self,
        account_id: &str,
        key_id: &str,
        at_ms: i64,
    ) -> BoxFuture<'_, LedgerResult<ApiKeyRecord>> {
        let (a, k) = (account_id.to_owned(), key_id.to_owned());
        self.write(move |conn| api_keys::revoke(conn, &a, &k, at_ms))
    }

    fn rotate_key(
        &self,
        rotation: KeyRotation,
    ) -> BoxFuture<'_, LedgerResult<(ApiKeyRecord, ApiKeyRecord)>> {
        self.write(move |conn| api_keys::rotate(conn, &rotation))
    }

    fn shutdown(&self) -> BoxFuture<'_, ()> {
        let (ack, done) = oneshot::channel();
        let sent = self.tx.send(Msg::Stop(ack)).is_ok();
        let handle = self.writer.lock().take();
        Box::pin(async move {
            if sent {
                let _ = done.await;
            }
            if let Some(h) = handle {
                let _ = tokio::task::spawn_blocking(move || h.join()).await;
            }
        })
    }
}

impl Drop for SqliteLedger {
    fn drop(&mut self) {
        // Let the writer finish what is queued and release the database file.
        let (ack, _done) = oneshot::channel();
        let _ = self.tx.send(Msg::Stop(ack));
        if let Some(h) = self.writer.lock().take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// The live (unrevoked) API key hashing to `hash`, as authentication finds it.
    pub(in crate::ledger::sqlite) async fn live_key(
        l: &SqliteLedger,
        hash: &str,
    ) -> Option<ApiKeyRecord> {
        l.key_by_hash(hash)
            .await
            .unwrap()
            .filter(|k| k.revoked_at_ms.is_none())
    }

    use crate::ledger::fixtures::{
        account, charge, check_charge_contract, check_hold_contract, run,
    };

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn holds_count_against_other_charges_until_charged_or_released() {
        let dir = tempfile::tempdir().unwrap();
        let l = SqliteLedger::open(&dir.path().join("ledger.sqlite"), 64).unwrap();
        check_hold_contract(&l).await;
        assert_eq!(l.holds.lock().len(), 0);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn charges_are_atomic_idempotent_and_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ledger.sqlite");
        {
            let l = SqliteLedger::open(&path, 64).unwrap();
            check_charge_contract(&l).await;
        }
        let l = SqliteLedger::open(&path, 64).unwrap();
        let t = l.totals(Scope::Run("r".into())).await.unwrap();
        assert_eq!((t.interactive_count, t.interactive_cost), (3, 6));
        assert_eq!(l.account("a").await.unwrap().unwrap().spent, 6);
        assert_eq!(l.run("r").await.unwrap().unwrap().spent, 6);
        assert!(matches!(
            l.charge(charge("r", "a", "k1", 3, 15)).await.unwrap(),
            ChargeOutcome::Replayed(_)
        ));
        assert_eq!(live_key(&l, "hash-a").await.unwrap().account_id, "a");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn group_commit_keeps_budget_checks_exact_under_concurrency() {
        let dir = tempfile::tempdir().unwrap();
        let l = Arc::new(SqliteLedger::open(&dir.path().join("l.sqlite"), 16).unwrap());
        l.create_account(account("a", 1_000)).await.unwrap();
        l.open_run(run("r", "a", Some(500))).await.unwrap();
        let mut tasks = Vec::new();
        for i in 0..200 {
            let l = l.clone();
            tasks.push(tokio::spawn(async move {
                l.charge(charge("r", "a", &format!("k{i}"), 3, i)).await
            }));
        }
        let mut granted = 0;
        for t in tasks {
            match t.await.unwrap() {
                Ok(ChargeOutcome::Charged { amount, .. }) => granted += amount,
                Err(LedgerError::BudgetExhausted { scope: "run", .. }) => {}
                other => panic!("unexpected {other:?}"),
            }
        }
        // The run cap (500) binds before the account budget; 6 credits per charge.
        assert_eq!(granted, 498);
        let t = l.totals(Scope::Account("a".into())).await.unwrap();
        assert_eq!(t.spent(), granted);
        assert_eq!(l.run("r").await.unwrap().unwrap().spent, granted);
    }

    #[tokio::test]
    async fn runs_page_in_creation_order_and_count() {
        let dir = tempfile::tempdir().unwrap();
        let l = SqliteLedger::open(&dir.path().join("l.sqlite"), 8).unwrap();
        l.create_account(account("a", 100)).await.unwrap();
        l.create_account(account("b", 100)).await.unwrap();
        // Creation times tie for some runs: the run id breaks the tie.
        for (id, at) in [("r3", 5), ("r1", 5), ("r2", 9), ("r0", 1)] {
            l.open_run(RunRecord {
                created_at_ms: at,
                ..run(id, "a", None)
            })
            .await
            .unwrap();
        }
        l.open_run(run("x", "b", None)).await.unwrap();
        l.close_run("r1").await.unwrap();
        let ids = |runs: Vec<RunRecord>| runs.into_iter().map(|r| r.run_id).collect::<Vec<_>>();
        assert_eq!(
            ids(l.runs_of("a", None, 10).await.unwrap()),
            ["r0", "r1", "r3", "r2"]
        );
        assert_eq!(ids(l.runs_of("a", None, 2).await.unwrap()), ["r0", "r1"]);
        assert_eq!(
            ids(l.runs_of("a", Some("r1"), 2).await.unwrap()),
            ["r3", "r2"]
        );
        assert!(l.runs_of("a", Some("r2"), 2).await.unwrap().is_empty());
        assert_eq!(
            l.run_counts("a").await.unwrap(),
            RunCounts { total: 4, open: 3 }
        );
        assert_eq!(l.run_counts("nobody").await.unwrap(), RunCounts::default());
    }

    #[tokio::test]
    async fn runs_close_top_ups_are_idempotent_and_queries_page_and_bucket() {
        let dir = tempfile::tempdir().unwrap();
        let l = SqliteLedger::open(&dir.path().join("l.sqlite"), 8).unwrap();
        l.create_account(account("a", 100)).await.unwrap();
        assert_eq!(l.top_up("a", 50, "t", 3).await.unwrap().budget, 150);
        assert_eq!(l.top_up("a", 50, "t", 4).await.unwrap().budget, 150);
        assert!(matches!(
            l.top_up("a", 60, "t", 5).await,
            Err(LedgerError::IdempotencyMismatch { .. })
        ));
        assert!(matches!(
            l.top_up("nobody", 1, "t", 5).await,
            Err(LedgerError::NotFound(_))
        ));
        assert!(matches!(
            l.top_up("a", i64::MAX as u64, "big", 5).await,
            Err(LedgerError::Invalid(_))
        ));
        assert_eq!(l.account("a").await.unwrap().unwrap().budget, 150);
        l.open_run(run("r", "a", None)).await.unwrap();
        for (i, at) in [(0, 1_000), (1, 1_500), (2, 2_100), (3, 5_000)] {
            l.charge(charge("r", "a", &format!("k{i}"), 1, at))
                .await
                .unwrap();
        }
        let page = l.entries("r", 0, 3).await.unwrap();
        assert_eq!(page.len(), 3);
        let rest = l.entries("r", page[2].entry_id, 3).await.unwrap();
        assert_eq!(rest.len(), 1);
        assert_eq!(rest[0].idempotency_key, "k3");
        let b = l
            .series(Scope::Run("r".into()), 1_000, 0, i64::MAX)
            .await
            .unwrap();
        let starts: Vec<(i64, u64)> = b
            .iter()
            .map(|b| (b.start_ms, b.totals.interactive_count))
            .collect();
        assert_eq!(starts, vec![(1_000, 2), (2_000, 1), (5_000, 1)]);
        let b = l
            .series(Scope::Account("a".into()), 1_000, 2_000, 5_000)
            .await
            .unwrap();
        assert_eq!(b.len(), 1);
        let closed = l.close_run("r").await.unwrap();
        assert!(closed.closed);
        assert_eq!(
            l.charge(charge("r", "a", "k9", 1, 6_000))
                .await
                .unwrap_err(),
            LedgerError::RunClosed { run_id: "r".into() }
        );
        assert_eq!(l.runs_of("a", None, 10).await.unwrap().len(), 1);
        assert_eq!(l.list_accounts().await.unwrap().len(), 1);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn top_ups_and_closing_between_charges_keep_cached_balances_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.sqlite");
        let l = Arc::new(SqliteLedger::open(&path, 32).unwrap());
        l.create_account(account("a", 100)).await.unwrap();
        l.open_run(run("r", "a", None)).await.unwrap();
        l.open_run(run("s", "a", Some(40))).await.unwrap();
        // Charges on two runs race with a top-up and with closing run "r".
        let mut tasks = Vec::new();
        for i in 0..120 {
            let l = l.clone();
            tasks.push(tokio::spawn(async move {
                match i {
                    30 => l.top_up("a", 50, "t1", 1).await.map(|_| 0),
                    60 => l.close_run("r").await.map(|_| 0),
                    _ => {
                        let r = if i % 2 == 0 { "r" } else { "s" };
                        match l.charge(charge(r, "a", &format!("k{i}"), 1, i)).await {
                            Ok(ChargeOutcome::Charged { amount, .. }) => Ok(amount),
                            Ok(other) => panic!("unexpected {other:?}"),
                            Err(
                                LedgerError::BudgetExhausted { .. } | LedgerError::RunClosed { .. },
                            ) => Ok(0),
                            Err(e) => Err(e),
                        }
                    }
                }
            }));
        }
        let mut granted = 0;
        for t in tasks {
            granted += t.await.unwrap().unwrap();
        }
        let acc = l.account("a").await.unwrap().unwrap();
        assert_eq!(acc.budget, 150);
        assert_eq!(acc.spent, granted);
        let totals = l.totals(Scope::Account("a".into())).await.unwrap();
        assert_eq!(totals.spent(), granted);
        for r in ["r", "s"] {
            let rec = l.run(r).await.unwrap().unwrap();
            let t = l.totals(Scope::Run(r.into())).await.unwrap();
            assert_eq!(rec.spent, t.spent(), "run {r}");
        }
        assert!(l.run("s").await.unwrap().unwrap().spent <= 40);
        assert!(l.run("r").await.unwrap().unwrap().closed);
        // The same numbers after reopening (the cache was never the only copy).
        l.shutdown().await;
        drop(l);
        let l = SqliteLedger::open(&path, 32).unwrap();
        assert_eq!(l.account("a").await.unwrap().unwrap().spent, granted);
        let s_spent = l.run("s").await.unwrap().unwrap().spent;
        let fresh = l.charge(charge("s", "a", "fresh", 1, 500)).await;
        if s_spent + 2 <= 40 && granted + 2 <= 150 {
            assert!(matches!(
                fresh,
                Ok(ChargeOutcome::Charged { amount: 2, .. })
            ));
        } else {
            assert!(matches!(fresh, Err(LedgerError::BudgetExhausted { .. })));
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_failed_group_leaves_no_charge_no_key_and_no_spending() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.sqlite");
        let l = Arc::new(SqliteLedger::open(&path, 64).unwrap());
        l.create_account(account("a", 1_000)).await.unwrap();
        l.open_run(run("r", "a", None)).await.unwrap();
        // A storage failure on one insert (a trigger stands in for a full disk).
        open_connection(&path)
            .unwrap()
            .execute_batch(
                "CREATE TRIGGER boom BEFORE INSERT ON charges WHEN NEW.idempotency_key = 'boom' \
                 BEGIN SELECT RAISE(ABORT, 'disk full'); END;",
            )
            .unwrap();
        let mut tasks = Vec::new();
        for i in 0..40 {
            let l = l.clone();
            let key = if i == 20 {
                "boom".to_owned()
            } else {
                format!("k{i}")
            };
            tasks.push(tokio::spawn(async move {
                (key.clone(), l.charge(charge("r", "a", &key, 1, i)).await)
            }));
        }
        let mut granted = 0;
        let mut failed = Vec::new();
        for t in tasks {
            match t.await.unwrap() {
                (_, Ok(ChargeOutcome::Charged { amount, .. })) => granted += amount,
                (key, Err(LedgerError::Storage(_))) => failed.push(key),
                other => panic!("unexpected {other:?}"),
            }
        }
        assert!(failed.contains(&"boom".to_owned()));
        let t = l.totals(Scope::Run("r".into())).await.unwrap();
        assert_eq!(t.spent(), granted);
        assert_eq!(l.account("a").await.unwrap().unwrap().spent, granted);
        for key in &failed {
            assert!(l.idempotency("a", key).await.unwrap().is_none(), "{key}");
        }
        // The failed keys are free: retried without the fault they charge (not replay), once.
        open_connection(&path)
            .unwrap()
            .execute_batch("DROP TRIGGER boom")
            .unwrap();
        for key in &failed {
            let i = key.trim_start_matches('k').parse().unwrap_or(20);
            assert!(matches!(
                l.charge(charge("r", "a", key, 1, i)).await.unwrap(),
                ChargeOutcome::Charged { amount: 2, .. }
            ));
            granted += 2;
        }
        assert_eq!(l.account("a").await.unwrap().unwrap().spent, granted);
        assert_eq!(granted, 80);
        assert_eq!(
            l.totals(Scope::Account("a".into())).await.unwrap().spent(),
            80
        );
    }

    #[tokio::test]
    async fn a_version_1_ledger_opens_migrated_and_replays_its_old_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v1.sqlite");
        open_connection(&path)
            .unwrap()
            .execute_batch(schema::tests::V1)
            .unwrap();
        let l = SqliteLedger::open(&path, 8).unwrap();
        let old = ChargeRequest {
            payload_hash: "h1".into(),
            unit_price: 1,
            ..charge("r", "a", "k1", 1, 10)
        };
        match l.charge(old.clone()).await.unwrap() {
            ChargeOutcome::Replayed(rec) => assert_eq!((rec.response, rec.amount), (vec![1, 2], 1)),
            other => panic!("expected a replay, got {other:?}"),
        }
        assert!(matches!(
            l.charge(ChargeRequest {
                payload_hash: "other".into(),
                ..old
            })
            .await,
            Err(LedgerError::IdempotencyMismatch { .. })
        ));
        // New charges continue after the old entry ids; 3 of 10 credits were spent before.
        match l.charge(charge("r", "a", "k3", 2, 11)).await.unwrap() {
            ChargeOutcome::Charged { entry_id, amount } => assert_eq!((entry_id, amount), (3, 4)),
            other => panic!("expected a charge, got {other:?}"),
        }
        assert_eq!(l.account("a").await.unwrap().unwrap().spent, 7);
        assert_eq!(l.totals(Scope::Run("r".into())).await.unwrap().spent(), 7);
        // Its account's key still finds the account (now as the account's first API key).
        assert_eq!(live_key(&l, "h").await.unwrap().account_id, "a");
    }

    #[tokio::test]
    async fn a_second_writer_on_the_same_ledger_is_refused_until_the_first_shuts_down() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.sqlite");
        let first = SqliteLedger::open(&path, 8).unwrap();
        first.create_account(account("a", 10)).await.unwrap();
        match SqliteLedger::open(&path, 8) {
            Err(LedgerError::Storage(msg)) => assert!(msg.contains("in use"), "{msg}"),
            other => panic!("expected the ledger to be in use, got {other:?}"),
        }
        // Reads of the first keep working; after its shutdown the file is free.
        first.shutdown().await;
        assert_eq!(first.account("a").await.unwrap().unwrap().budget, 10);
        let second = SqliteLedger::open(&path, 8).unwrap();
        assert_eq!(second.account("a").await.unwrap().unwrap().budget, 10);
    }
}
