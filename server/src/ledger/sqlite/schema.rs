//! The ledger's tables, the connection settings, and the migration from older layouts.
//!
//! Version 2 (this one): a charge row is also its idempotency record (it carries the key, the
//! payload hash and the response to replay), so a charge appends to `charges` and its two
//! append-mostly indexes only. The lookup by idempotency key is the writer's in-memory
//! [`KeyIndex`](super::keys::KeyIndex), rebuilt from `charges` at open: a B-tree index on random
//! client keys would dirty one random page per charge, which made up most of every group's WAL
//! write and fsync.
//!
//! Version 1 had a separate `idempotency` table with a primary key on `(account_id,
//! idempotency_key)`; [`prepare`] moves its responses into `charges` and drops it.

use std::path::Path;

use rusqlite::Connection;

/// `PRAGMA user_version` of the current layout.
pub(super) const VERSION: i64 = 2;

const TABLES: &str = "
CREATE TABLE IF NOT EXISTS accounts (
    account_id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    key_hash TEXT NOT NULL UNIQUE,
    budget INTEGER NOT NULL,
    spent INTEGER NOT NULL DEFAULT 0,
    offline_price INTEGER,
    interactive_price INTEGER,
    created_at_ms INTEGER NOT NULL
);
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
    conn.execute_batch("BEGIN IMMEDIATE")?;
    let steps = (|| {
        if has_charges {
            // Version 1 (which may also have been stamped 0 by a build that never set it).
            conn.execute_batch(FROM_V1)?;
        }
        conn.execute_batch(TABLES)?;
        conn.pragma_update(None, "user_version", VERSION)
    })();
    match steps {
        Ok(()) => conn.execute_batch("COMMIT")?,
        Err(e) => {
            let _ = conn.execute_batch("ROLLBACK");
            return Err(e.into());
        }
    }
    Ok(found)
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
