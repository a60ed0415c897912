//! Rows to records, and PostgreSQL's errors to the ledger's.

use stagger_core::AnnotationKind;
use tokio_postgres::Row;

use crate::ledger::{
    AccountRecord, ApiKeyRecord, LedgerEntry, LedgerError, LedgerResult, RunRecord, Totals,
};

/// The ledger's error for a database error: connection trouble (the server down, restarting,
/// refusing connections, the connection cut) is `Unavailable`, the rest `Storage`.
pub(super) fn pg_error(e: tokio_postgres::Error) -> LedgerError {
    if let Some(db) = e.as_db_error() {
        let code = db.code().code();
        // 08: connection exception; 57P: operator intervention (admin shutdown, crash shutdown,
        // cannot connect now); 53: insufficient resources (too many connections, disk full).
        let message = match db.detail() {
            Some(d) => format!("{} ({d})", db.message()),
            None => db.message().to_owned(),
        };
        if code.starts_with("08") || code.starts_with("57P") || code.starts_with("53") {
            return LedgerError::Unavailable(message);
        }
        return LedgerError::Storage(message);
    }
    let io = std::error::Error::source(&e).is_some_and(|s| s.is::<std::io::Error>());
    if e.is_closed() || io {
        LedgerError::Unavailable(e.to_string())
    } else {
        LedgerError::Storage(e.to_string())
    }
}

/// The ledger's error for a pool that could not hand out a connection.
pub(super) fn pool_error(e: deadpool_postgres::PoolError) -> LedgerError {
    match e {
        deadpool_postgres::PoolError::Backend(e) => pg_error(e),
        deadpool_postgres::PoolError::Closed => LedgerError::Closed,
        e => LedgerError::Unavailable(format!("no database connection: {e}")),
    }
}

/// `v` as a PostgreSQL bigint.
pub(super) fn to_i64(v: u64, what: &str) -> LedgerResult<i64> {
    i64::try_from(v).map_err(|_| LedgerError::Invalid(format!("{what} {v} exceeds i64::MAX")))
}

/// A stored kind.
pub(super) fn kind_from(s: &str) -> LedgerResult<AnnotationKind> {
    match s {
        "offline" => Ok(AnnotationKind::Offline),
        "interactive" => Ok(AnnotationKind::Interactive),
        other => Err(LedgerError::Storage(format!(
            "unknown charge kind {other:?}"
        ))),
    }
}

/// Adds rows of `(kind, count, cost)`, whose kind is column `first`, to `t`.
pub(super) fn totals_from(t: &mut Totals, rows: &[Row], first: usize) -> LedgerResult<()> {
    for r in rows {
        let kind = kind_from(r.get::<_, &str>(first))?;
        let count = r.get::<_, i64>(first + 1) as u64;
        let cost = r.get::<_, i64>(first + 2) as u64;
        t.add(kind, count, cost);
    }
    Ok(())
}

/// An `accounts` row (columns in the ledger's account order).
pub(super) fn account_row(r: &Row) -> AccountRecord {
    AccountRecord {
        account_id: r.get(0),
        name: r.get(1),
        budget: r.get::<_, i64>(2) as u64,
        spent: r.get::<_, i64>(3) as u64,
        offline_price: r.get::<_, Option<i64>>(4).map(|v| v as u64),
        interactive_price: r.get::<_, Option<i64>>(5).map(|v| v as u64),
        created_at_ms: r.get(6),
    }
}

/// A `runs` row.
pub(super) fn run_row(r: &Row) -> RunRecord {
    RunRecord {
        run_id: r.get(0),
        account_id: r.get(1),
        expert: r.get(2),
        environment: r.get(3),
        offline_price: r.get::<_, i64>(4) as u64,
        interactive_price: r.get::<_, i64>(5) as u64,
        budget_cap: r.get::<_, Option<i64>>(6).map(|v| v as u64),
        spent: r.get::<_, i64>(7) as u64,
        closed: r.get(8),
        label: r.get(9),
        created_at_ms: r.get(10),
    }
}

/// An `api_keys` row.
pub(super) fn key_row(r: &Row) -> ApiKeyRecord {
    ApiKeyRecord {
        key_id: r.get(0),
        account_id: r.get(1),
        key_hash: r.get(2),
        label: r.get(3),
        created_at_ms: r.get(4),
        revoked_at_ms: r.get(5),
    }
}

/// A `charges` row as a ledger entry.
pub(super) fn entry_row(r: &Row) -> LedgerResult<LedgerEntry> {
    Ok(LedgerEntry {
        entry_id: r.get::<_, i64>(0) as u64,
        run_id: r.get(1),
        account_id: r.get(2),
        kind: kind_from(r.get::<_, &str>(3))?,
        count: r.get::<_, i64>(4) as u64,
        unit_price: r.get::<_, i64>(5) as u64,
        amount: r.get::<_, i64>(6) as u64,
        idempotency_key: r.get(7),
        payload_hash: r.get(8),
        created_at_ms: r.get(9),
    })
}
