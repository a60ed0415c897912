//! The schema's versioned migrations (`server/migrations/postgres/V<n>__<name>.sql`, embedded in
//! the binary and applied by refinery, which records them in `refinery_schema_history` with their
//! checksums).
//!
//! Replicas starting together take a session advisory lock first, so one of them migrates and the
//! others find the work done. A database that holds a migration this server does not know (a newer
//! server migrated it) is refused before anything is applied: an older server could misread its
//! tables.

use crate::ledger::{LedgerError, LedgerResult};

use super::rows::pg_error;

mod embedded {
    refinery::embed_migrations!("migrations/postgres");
}

/// The newest migration this server knows (the schema version it creates).
pub const VERSION: i32 = 2;

/// Key of the advisory lock migrations run under ("stagger\0" as a number).
const MIGRATION_LOCK: i64 = 0x7374_6167_6765_7200;

/// Brings the database's schema to [`VERSION`].
pub(super) async fn run(client: &mut tokio_postgres::Client) -> LedgerResult<()> {
    client
        .execute("SELECT pg_advisory_lock($1)", &[&MIGRATION_LOCK])
        .await
        .map_err(pg_error)?;
    let outcome = migrate(client).await;
    let unlocked = client
        .execute("SELECT pg_advisory_unlock($1)", &[&MIGRATION_LOCK])
        .await
        .map_err(pg_error);
    outcome.and(unlocked.map(|_| ()))
}

async fn migrate(client: &mut tokio_postgres::Client) -> LedgerResult<()> {
    let found = applied_version(client).await?;
    if let Some(v) = found
        && v > VERSION
    {
        return Err(LedgerError::Storage(format!(
            "the database has ledger schema version {v}, newer than this server's {VERSION}; \
             use a newer server"
        )));
    }
    let report = embedded::migrations::runner()
        .set_abort_divergent(true)
        .set_abort_missing(true)
        .run_async(client)
        .await
        .map_err(|e| LedgerError::Storage(format!("migrating the ledger schema: {e}")))?;
    for m in report.applied_migrations() {
        tracing::info!(
            version = m.version(),
            name = m.name(),
            "ledger schema migrated"
        );
    }
    Ok(())
}

/// The newest migration recorded in the database, if it has any.
async fn applied_version(client: &tokio_postgres::Client) -> LedgerResult<Option<i32>> {
    let row = client
        .query_one(
            "SELECT to_regclass('refinery_schema_history') IS NOT NULL",
            &[],
        )
        .await
        .map_err(pg_error)?;
    if !row.get::<_, bool>(0) {
        return Ok(None);
    }
    let row = client
        .query_one("SELECT max(version) FROM refinery_schema_history", &[])
        .await
        .map_err(pg_error)?;
    Ok(row.get::<_, Option<i32>>(0))
}

#[cfg(test)]
mod tests {
    #[test]
    fn version_is_the_newest_embedded_migration() {
        let newest = super::embedded::migrations::runner()
            .get_migrations()
            .iter()
            .map(|m| m.version())
            .max();
        assert_eq!(newest, Some(super::VERSION));
    }
}
