//! The ledger's tables, the connection settings, and the migration from older layouts.
//!
//! Version 3 (this one): API keys have their own table, `api_keys` (hash, label, created,
//! revoked), so an account can hold several live keys and a key can be revoked; `accounts` no
//! longer carries a key. The initial budget's row of `topups` has the empty idempotency key (it
//! had `initial`, which a client could not use).
//!
//! Version 2: a charge row is also its idempotency record (it carries the key, the payload hash
//! and the response to replay), so a charge appends to `charges` and its two append-mostly indexes
//! only. The lookup by idempotency key is the writer's in-memory
//! [`KeyIndex`](super::idempotency_index::KeyIndex), rebuilt from `charges` at open: a B-tree index on random
//! client keys would dirty one random page per charge, which made up most of every group's WAL
//! write and fsync.
//!
//! Version 1 had a separate `idempotency` table with a primary key on `(account_id,
//! idempotency_key)`; [`prepare`] moves its responses into `charges` and drops it.
//!
//! Versions 1 and 2 kept each account's one key in `accounts.key_hash` (`NOT NULL UNIQUE`, which
//! SQLite cannot drop): [`prepare`] copies each into `api_keys` as the account's first key and
//! rebuilds `accounts` without the column (create, copy, drop, rename), with foreign key
//! enforcement off for the rebuild and `PRAGMA foreign_key_check` before the commit.

use std::path::Path;

use rusqlite::Connection;

/// `PRAGMA user_version` of the current layout.
pub(super) const VERSION: i64 = 3;

const TABLES: &str = "
CREATE TABLE IF NOT EXISTS accounts (
    account_id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    budget INTEGER NOT NULL,
    spent INTEGER NOT NULL DEFAULT 0,
    offline_price INTEGER,
    interactive_price INTEGER,
    created_at_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS api_keys (
    key_id TEXT PRIMARY KEY,
    account_id TEXT NOT NULL REFERENCES accounts(account_id),
    key_hash TEXT NOT NULL UNIQUE,
    label TEXT NOT NULL DEFAULT '',
    created_at_ms INTEGER NOT NULL,
    revoked_at_ms INTEGER
);
CREATE INDEX IF NOT EXISTS api_keys_by_account ON api_keys(account_id, created_at_ms);
CREATE TABLE IF NOT EXISTS topups (
    account_id TEXT NOT NULL REFERENCES accounts(account_id),
    idempotency_key TEXT NOT NULL,
    amount INTEGER NOT NULL,
    created_at_ms INTEGER NOT NULL,
    PRIMARY KEY (account_id, idempotency_key)
);
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    account_id TEXT NOT NULL REFERENCES accounts(account_id),
    expert TEXT NOT NULL,
    environment TEXT NOT NULL,
    offline_price INTEGER NOT NULL,
    interactive_price INTEGER NOT NULL,
    budget_cap INTEGER,
    spent INTEGER NOT NULL DEFAULT 0,
    closed INTEGER NOT NULL DEFAULT 0,
    label TEXT NOT NULL,
    created_at_ms INTEGER NOT NULL
);
CREATE INDEX IF NOT EXISTS runs_by_account ON runs(account_id, created_at_ms);
CREATE TABLE IF NOT EXISTS charges (
    entry_id INTEGER PRIMARY KEY,
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    account_id TEXT NOT NULL REFERENCES accounts(account_id),
    kind TEXT NOT NULL CHECK (kind IN ('offline', 'interactive')),
    count INTEGER NOT NULL,
    unit_price INTEGER NOT NULL,
    amount INTEGER NOT NULL,
    idempotency_key TEXT NOT NULL,
    payload_hash TEXT NOT NULL,
    created_at_ms INTEGER NOT NULL,
    response BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS charges_by_run ON charges(run_id, entry_id);
CREATE INDEX IF NOT EXISTS charges_by_account ON charges(account_id, created_at_ms);
";

/// Version 1 to 2: the responses move into `charges`, the keyed `idempotency` table goes.
/// (Version 1's `charges` keeps its `AUTOINCREMENT`; ids stay what they were.)
const FROM_V1: &str = "
ALTER TABLE charges ADD COLUMN response BLOB NOT NULL DEFAULT x'';
UPDATE charges SET response = (SELECT i.response FROM idempotency i WHERE i.entry_id = charges.entry_id)
    WHERE entry_id IN (SELECT entry_id FROM idempotency);
DROP TABLE idempotency;
";

/// Versions 1 and 2 to 3: each account's key becomes its first row of `api_keys` (labelled
/// `initial`, created with the account), then `accounts` is rebuilt without `key_hash`. Runs with
/// foreign key enforcement off (dropping the old `accounts` would otherwise delete-check every
/// row referencing it); the references of `topups`, `runs` and `charges` name `accounts`, which is
/// the new table after the rename, and [`prepare`] checks them before committing.
const KEYS_FROM_ACCOUNTS: &str = "
CREATE TABLE api_keys (
    key_id TEXT PRIMARY KEY,
    account_id TEXT NOT NULL REFERENCES accounts(account_id),
    key_hash TEXT NOT NULL UNIQUE,
    label TEXT NOT NULL DEFAULT '',
    created_at_ms INTEGER NOT NULL,
    revoked_at_ms INTEGER
);
INSERT INTO api_keys (key_id, account_id, key_hash, label, created_at_ms)
    SELECT 'key_' || lower(hex(randomblob(12))), account_id, key_hash, 'initial', created_at_ms
    FROM accounts;
CREATE TABLE accounts_v3 (
    account_id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    budget INTEGER NOT NULL,
    spent INTEGER NOT NULL DEFAULT 0,
    offline_price INTEGER,
    interactive_price INTEGER,
    created_at_ms INTEGER NOT NULL
);
INSERT INTO accounts_v3 (account_id, name, budget, spent, offline_price, interactive_price,
        created_at_ms)
    SELECT account_id, name, budget, spent, offline_price, interactive_price, created_at_ms
    FROM accounts;
DROP TABLE accounts;
ALTER TABLE accounts_v3 RENAME TO accounts;
";

/// Versions 1 and 2 to 3: the initial budget's top-up row had the key `initial`, which refused or
/// swallowed a client's top-up under that key; it now has the empty key, which no client's top-up
/// can have. (The row is the only one with that key: the primary key allowed no second.)
const INITIAL_TOPUP_KEY: &str = "
UPDATE topups SET idempotency_key = '' WHERE idempotency_key = 'initial';
";

/// Opens a connection with the ledger's settings: WAL, `synchronous=FULL` (every commit is
/// fsynced before it returns), foreign keys on.
pub(super) fn open_connection(path: &Path) -> rusqlite::Result<Connection> {
    let conn = Connection::open(path)?;
    conn.busy_timeout(std::time::Duration::from_secs(10))?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    conn.pragma_update(None, "synchronous", "FULL")?;
    conn.pragma_update(None, "foreign_keys", "ON")?;
    Ok(conn)
}

/// Why the file cannot be used as a ledger.
#[derive(Debug)]
pub(super) enum PrepareError {
    Sql(rusqlite::Error),
    /// Written by a newer version of the server.
    Newer(i64),
}

impl From<rusqlite::Error> for PrepareError {
    fn from(e: rusqlite::Error) -> Self {
        Self::Sql(e)
    }
}

/// Creates the tables of a new ledger or migrates an older one, in one transaction; returns the
/// version found.
pub(super) fn prepare(conn: &Connection) -> Result<i64, PrepareError> {
    let found: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    if found > VERSION {
        return Err(PrepareError::Newer(found));
    }
    if found == VERSION {
        return Ok(found);
    }
    let has_charges: bool = conn.query_row(
        "SELECT EXISTS (SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'charges')",
        [],
        |r| r.get(0),
    )?;
    let keys_in_accounts: bool = conn.query_row(
        "SELECT EXISTS (SELECT 1 FROM pragma_table_info('accounts') WHERE name = 'key_hash')",
        [],
        |r| r.get(0),
    )?;
    // Only outside a transaction does this pragma take effect.
    if keys_in_accounts {
        conn.pragma_update(None, "foreign_keys", "OFF")?;
    }
    conn.execute_batch("BEGIN IMMEDIATE")?;
    let steps = (|| {
        if has_charges && found < 2 {
            // Version 1 (which may also have been stamped 0 by a build that never set it).
            conn.execute_batch(FROM_V1)?;
        }
        if keys_in_accounts {
            conn.execute_batch(KEYS_FROM_ACCOUNTS)?;
            conn.execute_batch(INITIAL_TOPUP_KEY)?;
            foreign_keys_hold(conn)?;
        }
        conn.execute_batch(TABLES)?;
        conn.pragma_update(None, "user_version", VERSION)
    })();
    let ended = match steps {
        Ok(()) => conn.execute_batch("COMMIT").map_err(PrepareError::from),
        Err(e) => {
            let _ = conn.execute_batch("ROLLBACK");
            Err(e.into())
        }
    };
    if keys_in_accounts {
        conn.pragma_update(None, "foreign_keys", "ON")?;
    }
    ended.map(|()| found)
}

/// Fails if any row references a missing parent (`PRAGMA foreign_key_check`).
fn foreign_keys_hold(conn: &Connection) -> rusqlite::Result<()> {
    let broken: Option<String> = conn
        .prepare("PRAGMA foreign_key_check")?
        .query_map([], |r| r.get::<_, String>(0))?
        .next()
        .transpose()?;
    match broken {
        None => Ok(()),
        Some(table) => Err(rusqlite::Error::SqliteFailure(
            rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_CONSTRAINT_FOREIGNKEY),
            Some(format!(
                "a row of {table} references a row that does not exist; the migration to \
                 version {VERSION} was rolled back"
            )),
        )),
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// The version 1 layout, as the previous server created it, with two charges.
    pub(in crate::ledger::sqlite) const V1: &str = "
    CREATE TABLE accounts (account_id TEXT PRIMARY KEY, name TEXT NOT NULL,
        key_hash TEXT NOT NULL UNIQUE, budget INTEGER NOT NULL, spent INTEGER NOT NULL DEFAULT 0,
        offline_price INTEGER, interactive_price INTEGER, created_at_ms INTEGER NOT NULL);
    CREATE TABLE topups (account_id TEXT NOT NULL REFERENCES accounts(account_id),
        idempotency_key TEXT NOT NULL, amount INTEGER NOT NULL, created_at_ms INTEGER NOT NULL,
        PRIMARY KEY (account_id, idempotency_key));
    CREATE TABLE runs (run_id TEXT PRIMARY KEY, account_id TEXT NOT NULL REFERENCES accounts(account_id),
        expert TEXT NOT NULL, environment TEXT NOT NULL, offline_price INTEGER NOT NULL,
        interactive_price INTEGER NOT NULL, budget_cap INTEGER, spent INTEGER NOT NULL DEFAULT 0,
        closed INTEGER NOT NULL DEFAULT 0, label TEXT NOT NULL, created_at_ms INTEGER NOT NULL);
    CREATE TABLE charges (entry_id INTEGER PRIMARY KEY AUTOINCREMENT,
        run_id TEXT NOT NULL REFERENCES runs(run_id), account_id TEXT NOT NULL REFERENCES accounts(account_id),
        kind TEXT NOT NULL CHECK (kind IN ('offline', 'interactive')), count INTEGER NOT NULL,
        unit_price INTEGER NOT NULL, amount INTEGER NOT NULL, idempotency_key TEXT NOT NULL,
        payload_hash TEXT NOT NULL, created_at_ms INTEGER NOT NULL);
    CREATE TABLE idempotency (account_id TEXT NOT NULL, idempotency_key TEXT NOT NULL,
        payload_hash TEXT NOT NULL, response BLOB NOT NULL, amount INTEGER NOT NULL,
        entry_id INTEGER NOT NULL REFERENCES charges(entry_id), created_at_ms INTEGER NOT NULL,
        PRIMARY KEY (account_id, idempotency_key));
    INSERT INTO accounts VALUES ('a', 'a', 'h', 10, 3, NULL, NULL, 1);
    INSERT INTO runs VALUES ('r', 'a', 'cartpole', 'cartpole', 1, 1, NULL, 3, 0, '', 2);
    INSERT INTO charges VALUES (1, 'r', 'a', 'interactive', 1, 1, 1, 'k1', 'h1', 3);
    INSERT INTO charges VALUES (2, 'r', 'a', 'offline', 2, 1, 2, 'k2', 'h2', 4);
    INSERT INTO idempotency VALUES ('a', 'k1', 'h1', x'0102', 1, 1, 3);
    INSERT INTO idempotency VALUES ('a', 'k2', 'h2', x'', 2, 2, 4);
    PRAGMA user_version = 1;
    ";

    /// The version 2 layout, as the previous server created it: two accounts with their keys in
    /// `accounts.key_hash`, a top-up, a run and a charge.
    pub(in crate::ledger::sqlite) const V2: &str = "
    CREATE TABLE accounts (account_id TEXT PRIMARY KEY, name TEXT NOT NULL,
        key_hash TEXT NOT NULL UNIQUE, budget INTEGER NOT NULL, spent INTEGER NOT NULL DEFAULT 0,
        offline_price INTEGER, interactive_price INTEGER, created_at_ms INTEGER NOT NULL);
    CREATE TABLE topups (account_id TEXT NOT NULL REFERENCES accounts(account_id),
        idempotency_key TEXT NOT NULL, amount INTEGER NOT NULL, created_at_ms INTEGER NOT NULL,
        PRIMARY KEY (account_id, idempotency_key));
    CREATE TABLE runs (run_id TEXT PRIMARY KEY, account_id TEXT NOT NULL REFERENCES accounts(account_id),
        expert TEXT NOT NULL, environment TEXT NOT NULL, offline_price INTEGER NOT NULL,
        interactive_price INTEGER NOT NULL, budget_cap INTEGER, spent INTEGER NOT NULL DEFAULT 0,
        closed INTEGER NOT NULL DEFAULT 0, label TEXT NOT NULL, created_at_ms INTEGER NOT NULL);
    CREATE INDEX runs_by_account ON runs(account_id, created_at_ms);
    CREATE TABLE charges (entry_id INTEGER PRIMARY KEY,
        run_id TEXT NOT NULL REFERENCES runs(run_id), account_id TEXT NOT NULL REFERENCES accounts(account_id),
        kind TEXT NOT NULL CHECK (kind IN ('offline', 'interactive')), count INTEGER NOT NULL,
        unit_price INTEGER NOT NULL, amount INTEGER NOT NULL, idempotency_key TEXT NOT NULL,
        payload_hash TEXT NOT NULL, created_at_ms INTEGER NOT NULL, response BLOB NOT NULL);
    CREATE INDEX charges_by_run ON charges(run_id, entry_id);
    CREATE INDEX charges_by_account ON charges(account_id, created_at_ms);
    INSERT INTO accounts VALUES ('a', 'alice', 'ha', 10, 3, NULL, 2, 100);
    INSERT INTO accounts VALUES ('b', 'bob', 'hb', 5, 0, NULL, NULL, 200);
    INSERT INTO topups VALUES ('a', 'initial', 10, 100);
    INSERT INTO topups VALUES ('b', 'initial', 5, 200);
    INSERT INTO runs VALUES ('r', 'a', 'cartpole', 'cartpole', 1, 1, NULL, 3, 0, '', 101);
    INSERT INTO charges VALUES (1, 'r', 'a', 'interactive', 3, 1, 3, 'k1', 'h1', 102, x'07');
    PRAGMA user_version = 2;
    ";

    /// `(key_hash, account_id, label, created_at_ms, revoked_at_ms)` of every key.
    fn keys(conn: &Connection) -> Vec<(String, String, String, i64, Option<i64>)> {
        conn.prepare(
            "SELECT key_hash, account_id, label, created_at_ms, revoked_at_ms FROM api_keys \
             ORDER BY key_hash",
        )
        .unwrap()
        .query_map([], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
        })
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap()
    }

    fn has_key_column(conn: &Connection) -> bool {
        conn.query_row(
            "SELECT EXISTS (SELECT 1 FROM pragma_table_info('accounts') WHERE name = 'key_hash')",
            [],
            |r| r.get(0),
        )
        .unwrap()
    }

    #[test]
    fn version_2_keys_become_api_keys_and_accounts_lose_the_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v2.sqlite");
        open_connection(&path).unwrap().execute_batch(V2).unwrap();
        let conn = open_connection(&path).unwrap();
        assert_eq!(prepare(&conn).unwrap(), 2);
        assert_eq!(
            keys(&conn),
            vec![
                ("ha".into(), "a".into(), "initial".into(), 100, None),
                ("hb".into(), "b".into(), "initial".into(), 200, None),
            ]
        );
        assert!(!has_key_column(&conn));
        // The initial budgets' top-up rows give up the key `initial`.
        let topup_keys: Vec<(String, String)> = conn
            .prepare("SELECT account_id, idempotency_key FROM topups ORDER BY account_id")
            .unwrap()
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(
            topup_keys,
            vec![("a".into(), String::new()), ("b".into(), String::new())]
        );
        let account: (String, i64, i64, Option<i64>, i64) = conn
            .query_row(
                "SELECT name, budget, spent, interactive_price, created_at_ms FROM accounts \
                 WHERE account_id = 'a'",
                [],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)),
            )
            .unwrap();
        assert_eq!(account, ("alice".into(), 10, 3, Some(2), 100));
        let response: Vec<u8> = conn
            .query_row("SELECT response FROM charges WHERE entry_id = 1", [], |r| {
                r.get(0)
            })
            .unwrap();
        assert_eq!(response, vec![7]);
        // Foreign keys are enforced again, against the rebuilt table.
        let enforced: bool = conn
            .query_row("PRAGMA foreign_keys", [], |r| r.get(0))
            .unwrap();
        assert!(enforced);
        let orphan = conn.execute(
            "INSERT INTO runs VALUES ('s', 'nobody', 'cartpole', 'cartpole', 1, 1, NULL, 0, 0, '', 1)",
            [],
        );
        assert!(orphan.is_err(), "a run of an unknown account was accepted");
        conn.execute(
            "INSERT INTO runs VALUES ('s', 'b', 'cartpole', 'cartpole', 1, 1, NULL, 0, 0, '', 1)",
            [],
        )
        .unwrap();
        assert!(
            conn.execute(
                "INSERT INTO api_keys (key_id, account_id, key_hash, created_at_ms) \
                 VALUES ('k', 'nobody', 'hx', 1)",
                [],
            )
            .is_err()
        );
        // The two keys got distinct ids; preparing again is a no-op.
        let ids: i64 = conn
            .query_row("SELECT COUNT(DISTINCT key_id) FROM api_keys", [], |r| {
                r.get(0)
            })
            .unwrap();
        assert_eq!(ids, 2);
        assert_eq!(prepare(&conn).unwrap(), VERSION);
    }

    #[test]
    fn a_migration_that_would_break_a_reference_changes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v2.sqlite");
        let setup = open_connection(&path).unwrap();
        setup.execute_batch(V2).unwrap();
        // A run whose account is missing (written with enforcement off).
        setup.pragma_update(None, "foreign_keys", "OFF").unwrap();
        setup
            .execute(
                "INSERT INTO runs VALUES ('lost', 'gone', 'cartpole', 'cartpole', 1, 1, NULL, 0, 0, '', 1)",
                [],
            )
            .unwrap();
        drop(setup);
        let conn = open_connection(&path).unwrap();
        let e = prepare(&conn).unwrap_err();
        assert!(
            matches!(&e, PrepareError::Sql(s) if s.to_string().contains("runs")),
            "{e:?}"
        );
        let version: i64 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(version, 2);
        assert!(has_key_column(&conn));
        let api_keys: bool = conn
            .query_row(
                "SELECT EXISTS (SELECT 1 FROM sqlite_master WHERE name = 'api_keys')",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert!(!api_keys);
        let enforced: bool = conn
            .query_row("PRAGMA foreign_keys", [], |r| r.get(0))
            .unwrap();
        assert!(enforced);
    }

    #[test]
    fn version_1_ledgers_keep_their_charges_and_responses() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v1.sqlite");
        open_connection(&path).unwrap().execute_batch(V1).unwrap();
        let conn = open_connection(&path).unwrap();
        assert_eq!(prepare(&conn).unwrap(), 1);
        let rows: Vec<(i64, String, Vec<u8>)> = conn
            .prepare("SELECT entry_id, idempotency_key, response FROM charges ORDER BY entry_id")
            .unwrap()
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(
            rows,
            vec![(1, "k1".into(), vec![1, 2]), (2, "k2".into(), vec![])]
        );
        let idempotency_left: bool = conn
            .query_row(
                "SELECT EXISTS (SELECT 1 FROM sqlite_master WHERE name = 'idempotency')",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert!(!idempotency_left);
        // Its account's key is the account's first API key.
        assert_eq!(
            keys(&conn),
            vec![("h".into(), "a".into(), "initial".into(), 1, None)]
        );
        assert!(!has_key_column(&conn));
        // Preparing again is a no-op at the current version.
        assert_eq!(prepare(&conn).unwrap(), VERSION);
    }

    #[test]
    fn newer_ledgers_are_refused_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let conn = open_connection(&dir.path().join("new.sqlite")).unwrap();
        conn.pragma_update(None, "user_version", VERSION + 1)
            .unwrap();
        assert!(matches!(prepare(&conn), Err(PrepareError::Newer(v)) if v == VERSION + 1));
        let tables: i64 = conn
            .query_row("SELECT COUNT(*) FROM sqlite_master", [], |r| r.get(0))
            .unwrap();
        assert_eq!(tables, 0);
    }
}
