//! Throwaway databases: each test or bench gets a fresh, empty ledger database of its own on a
//! shared PostgreSQL server, dropped when it is done.

use std::time::{SystemTime, UNIX_EPOCH};

use tokio_postgres::NoTls;

use super::rows::pg_error;
use super::{CONNECT_TIMEOUT, describe, parse_url};
use crate::ledger::{LedgerError, LedgerResult};

/// Names of scratch databases start with this, then the creation time in Unix seconds.
const PREFIX: &str = "stagger_scratch_";

/// Scratch databases older than this are dropped when a new one is made (left by a killed test).
const STALE_SECS: u64 = 6 * 3600;

/// The variable naming the PostgreSQL server the tests use (an admin database URL).
pub const TEST_SERVER_VAR: &str = "STAGGER_TEST_POSTGRES";

/// The test suites' server when [`TEST_SERVER_VAR`] is not set: the local one, trust auth.
pub const DEFAULT_TEST_SERVER: &str = "postgres://postgres@127.0.0.1:5432/postgres";

/// The variable choosing the ledger the service test suites run on: `sqlite` (the default) or
/// `postgres`.
pub const TEST_LEDGER_VAR: &str = "STAGGER_TEST_LEDGER";

/// True if the test suites are to run on PostgreSQL ([`TEST_LEDGER_VAR`] is `postgres`); panics
/// on a value that names no backend, so that a typo cannot run the wrong suite.
pub fn tests_use_postgres() -> bool {
    match std::env::var(TEST_LEDGER_VAR).as_deref() {
        Err(_) | Ok("") | Ok("sqlite") => false,
        Ok("postgres") => true,
        Ok(other) => panic!("{TEST_LEDGER_VAR}={other:?}: expected sqlite or postgres"),
    }
}

/// A fresh database, dropped (its connections cut) when this is dropped.
#[derive(Debug)]
pub struct ScratchDatabase {
    admin_url: String,
    name: String,
    url: String,
}

impl ScratchDatabase {
    /// Creates a fresh database on the server of `admin_url` (which names a database the caller
    /// may connect to and create databases from, such as `postgres`).
    pub async fn create(admin_url: &str) -> LedgerResult<Self> {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let name = format!("{PREFIX}{now}_{:016x}", rand::random::<u64>());
        let client = admin(admin_url).await?;
        // Left behind by runs that were killed before they could drop theirs.
        let old = client
            .query(
                "SELECT datname FROM pg_database WHERE datname LIKE $1",
                &[&format!("{PREFIX}%")],
            )
            .await
            .map_err(pg_error)?;
        for row in old {
            let old: String = row.get(0);
            let created = old
                .strip_prefix(PREFIX)
                .and_then(|rest| rest.split('_').next())
                .and_then(|t| t.parse::<u64>().ok());
            if created.is_some_and(|t| t + STALE_SECS < now) {
                let _ = client
                    .batch_execute(&format!("DROP DATABASE IF EXISTS {old} WITH (FORCE)"))
                    .await;
            }
        }
        client
            .batch_execute(&format!("CREATE DATABASE {name}"))
            .await
            .map_err(pg_error)?;
        let mut config = parse_url(admin_url)?;
        config.dbname(&name);
        Ok(Self {
            admin_url: admin_url.to_owned(),
            url: to_url(&config),
            name,
        })
    }

    /// A fresh database on the tests' server ([`TEST_SERVER_VAR`], default
    /// [`DEFAULT_TEST_SERVER`]); fails with what to do when no PostgreSQL answers there.
    pub async fn for_tests() -> LedgerResult<Self> {
        let admin = std::env::var(TEST_SERVER_VAR).unwrap_or_else(|_| DEFAULT_TEST_SERVER.into());
        Self::create(&admin).await.map_err(|e| {
            LedgerError::Unavailable(format!(
                "{e}. The PostgreSQL tests need a server: start one, or point {TEST_SERVER_VAR} at \
                 one (an admin database URL, default {DEFAULT_TEST_SERVER})"
            ))
        })
    }

    /// The database's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The database's name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// A connection to the admin database (its connection task runs on the current runtime).
async fn admin(admin_url: &str) -> LedgerResult<tokio_postgres::Client> {
    let mut config = parse_url(admin_url)?;
    config.connect_timeout(CONNECT_TIMEOUT);
    let (client, connection) = config.connect(NoTls).await.map_err(|e| {
        LedgerError::Unavailable(format!(
            "no PostgreSQL answers at {}: {e}",
            describe(&config)
        ))
    })?;
    tokio::spawn(connection);
    Ok(client)
}

impl Drop for ScratchDatabase {
    fn drop(&mut self) {
        let (admin_url, name) = (self.admin_url.clone(), self.name.clone());
        // A thread of its own: a drop may run inside or outside a runtime.
        let dropped = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .ok()?;
            rt.block_on(async {
                let client = admin(&admin_url).await.ok()?;
                client
                    .batch_execute(&format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
                    .await
                    .ok()
            })
        });
        let _ = dropped.join();
    }
}

/// A `postgres://` URL of a TCP configuration (user, host, port, database).
pub(super) fn to_url(config: &tokio_postgres::Config) -> String {
    let host = match config.get_hosts().first() {
        Some(tokio_postgres::config::Host::Tcp(h)) => h.clone(),
        _ => "localhost".into(),
    };
    let port = config.get_ports().first().copied().unwrap_or(5432);
    let user = config.get_user().unwrap_or("postgres");
    let auth = match config.get_password() {
        Some(p) => format!("{user}:{}", String::from_utf8_lossy(p)),
        None => user.to_owned(),
    };
    format!(
        "postgres://{auth}@{host}:{port}/{}",
        config.get_dbname().unwrap_or("postgres")
    )
}
