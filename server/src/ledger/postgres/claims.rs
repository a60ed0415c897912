//! Idempotency keys in flight, shared by every replica: the `key_claims` table.
//!
//! Each server holds one connection for its claims, and a claim names that connection (its
//! backend pid and start time) as its holder. A claim is stale, and the next request for its key
//! takes it over, when its holder connection is gone (the server died or lost the database: the
//! work it protected can no longer be charged by that connection's server before it claims again)
//! or when it is older than [`CLAIM_TTL`] (a release that never arrived). A server's own
//! in-flight set refuses a second request with the same key before it gets here, so a claim held
//! by this server's own connection is a leftover and is taken again too.
//!
//! One task per server sends the claims and releases waiting at once as one statement each; the
//! table is unlogged, so neither waits for a WAL flush.

use std::collections::HashSet;
use std::time::Duration;

use tokio::sync::{mpsc, oneshot};
use tokio_postgres::{Client, NoTls};

use super::rows::pg_error;
use super::{CONNECT_TIMEOUT, OP_TIMEOUT};
use crate::ledger::{Hold, HoldRequest, KeyClaim, LedgerError, LedgerResult};

/// Age after which a claim is stale whoever holds it (longer than any request's work).
pub const CLAIM_TTL: Duration = Duration::from_secs(600);

/// Most messages handled in one round.
const MAX_ROUND: usize = 1024;

enum Msg {
    Claim {
        account: String,
        key: String,
        reply: oneshot::Sender<LedgerResult<bool>>,
    },
    Release {
        account: String,
        key: String,
    },
    Hold {
        request: HoldRequest,
        reply: oneshot::Sender<LedgerResult<Hold>>,
    },
    Stop(oneshot::Sender<()>),
}

/// The handle of the claims task.
pub(super) struct Claims {
    tx: mpsc::UnboundedSender<Msg>,
}

impl Claims {
    /// Connects the claims connection and starts its task.
    pub(super) async fn start(config: tokio_postgres::Config) -> LedgerResult<Self> {
        let client = connect(&config).await?;
        let (tx, rx) = mpsc::unbounded_channel();
        tokio::spawn(claims_loop(config, Some(client), rx));
        Ok(Self { tx })
    }

    /// Claims `(account, key)`: `None` if another server holds it.
    pub(super) fn claim(
        &self,
        account: &str,
        key: &str,
    ) -> impl Future<Output = LedgerResult<Option<KeyClaim>>> + Send + 'static {
        let (reply, answer) = oneshot::channel();
        let sent = self.tx.send(Msg::Claim {
            account: account.to_owned(),
            key: key.to_owned(),
            reply,
        });
        let tx = self.tx.clone();
        let (account, key) = (account.to_owned(), key.to_owned());
        async move {
            sent.map_err(|_| LedgerError::Closed)?;
            let claimed = answer.await.map_err(|_| LedgerError::Closed)??;
            Ok(claimed.then(|| {
                KeyClaim::shared(move || {
                    let _ = tx.send(Msg::Release { account, key });
                })
            }))
        }
    }

    /// Holds credits for a key this server claimed (see [`Ledger::hold`](crate::ledger::Ledger::hold)):
    /// on the claims connection, which holds the claim whose row carries the hold.
    pub(super) fn hold(
        &self,
        request: HoldRequest,
    ) -> impl Future<Output = LedgerResult<Hold>> + Send + 'static {
        let (reply, answer) = oneshot::channel();
        let sent = self.tx.send(Msg::Hold { request, reply });
        async move {
            sent.map_err(|_| LedgerError::Closed)?;
            answer.await.map_err(|_| LedgerError::Closed)?
        }
    }

    /// Sends the releases queued and stops the task.
    pub(super) async fn stop(&self) {
        let (ack, done) = oneshot::channel();
        if self.tx.send(Msg::Stop(ack)).is_ok() {
            let _ = done.await;
        }
    }
}

/// A claims connection and its identity as a holder.
struct Holder {
    client: Client,
    pid: i32,
    start: String,
    claim: tokio_postgres::Statement,
    release: tokio_postgres::Statement,
    hold: tokio_postgres::Statement,
}

async fn connect(config: &tokio_postgres::Config) -> LedgerResult<Holder> {
    let (client, connection) = tokio::time::timeout(CONNECT_TIMEOUT, config.connect(NoTls))
        .await
        .map_err(|_| LedgerError::Unavailable("connecting to the database timed out".into()))?
        .map_err(pg_error)?;
    tokio::spawn(async move {
        if let Err(e) = connection.await {
            tracing::debug!(error = %e, "ledger claims connection ended");
        }
    });
    let me = client.query_one(WHO_AM_I, &[]).await.map_err(pg_error)?;
    let claim = client.prepare(CLAIM).await.map_err(pg_error)?;
    let release = client.prepare(RELEASE).await.map_err(pg_error)?;
    let hold = client.prepare(HOLD).await.map_err(pg_error)?;
    Ok(Holder {
        hold,
        pid: me.get(0),
        start: me.get(1),
        client,
        claim,
        release,
    })
}

/// The claims connection's own identity, read once per connection: (pid, backend start).
const WHO_AM_I: &str = "\
SELECT pid, backend_start::text FROM pg_stat_activity WHERE pid = pg_backend_pid()";

const CLAIM: &str = "\
INSERT INTO key_claims AS c (account_id, idempotency_key, holder_pid, holder_start, claimed_at)
SELECT u.a, u.k, $4, $5::text::timestamptz, now()
FROM unnest($1::text[], $2::text[]) AS u(a, k)
ON CONFLICT (account_id, idempotency_key) DO UPDATE
SET holder_pid = EXCLUDED.holder_pid, holder_start = EXCLUDED.holder_start,
    claimed_at = EXCLUDED.claimed_at, held = 0, run_id = NULL
WHERE (c.holder_pid = EXCLUDED.holder_pid AND c.holder_start = EXCLUDED.holder_start)
   OR c.claimed_at < now() - make_interval(secs => $3)
   OR NOT EXISTS (SELECT 1 FROM pg_stat_activity s
                  WHERE s.pid = c.holder_pid AND s.backend_start = c.holder_start)
RETURNING c.account_id, c.idempotency_key";

const RELEASE: &str = "\
DELETE FROM key_claims c USING unnest($1::text[], $2::text[]) AS u(a, k)
WHERE c.account_id = u.a AND c.idempotency_key = u.k AND c.holder_pid = pg_backend_pid()";

const HOLD: &str = "SELECT outcome, remaining, scope FROM stagger_hold($1, $2, $3, $4)";

async fn claims_loop(
    config: tokio_postgres::Config,
    mut client: Option<Holder>,
    mut rx: mpsc::UnboundedReceiver<Msg>,
) {
    while let Some(first) = rx.recv().await {
        let mut claims: Vec<(String, String, oneshot::Sender<LedgerResult<bool>>)> = Vec::new();
        let mut releases: Vec<(String, String)> = Vec::new();
        let mut holds: Vec<(HoldRequest, oneshot::Sender<LedgerResult<Hold>>)> = Vec::new();
        let mut stop = None;
        let mut next = Some(first);
        let mut handled = 0;
        while let Some(m) = next.take() {
            match m {
                Msg::Claim {
                    account,
                    key,
                    reply,
                } => claims.push((account, key, reply)),
                Msg::Release { account, key } => releases.push((account, key)),
                Msg::Hold { request, reply } => holds.push((request, reply)),
                Msg::Stop(ack) => {
                    stop = Some(ack);
                    break;
                }
            }
            handled += 1;
            if handled < MAX_ROUND {
                next = rx.try_recv().ok();
            }
        }
        let result =
            tokio::time::timeout(OP_TIMEOUT, round(&config, &mut client, &releases, &claims))
                .await
                .unwrap_or_else(|_| {
                    Err(LedgerError::Unavailable(
                        "the database did not answer a claim in time".into(),
                    ))
                });
        match result {
            Ok(mut claimed) => {
                // Removed once given: a pair asked for twice is claimed by the first only.
                for (account, key, reply) in claims {
                    let _ = reply.send(Ok(claimed.remove(&(account, key))));
                }
            }
            Err(e) => {
                // A fresh connection next round; the old one's claims are stale with it.
                client = None;
                for (_, _, reply) in claims {
                    let _ = reply.send(Err(e.clone()));
                }
            }
        }
        // Holds after the round's claims and releases, one statement each (each locks its
        // account and run rows).
        for (request, reply) in holds {
            let held = tokio::time::timeout(OP_TIMEOUT, hold(&client, &request))
                .await
                .unwrap_or_else(|_| {
                    Err(LedgerError::Unavailable(
                        "the database did not answer a hold in time".into(),
                    ))
                });
            let _ = reply.send(held);
        }
        if let Some(ack) = stop {
            let _ = ack.send(());
            return;
        }
    }
}

/// Sends the round's releases, then its claims; the keys claimed.
async fn round(
    config: &tokio_postgres::Config,
    client: &mut Option<Holder>,
    releases: &[(String, String)],
    claims: &[(String, String, oneshot::Sender<LedgerResult<bool>>)],
) -> LedgerResult<HashSet<(String, String)>> {
    if client.as_ref().is_none_or(|h| h.client.is_closed()) {
        if claims.is_empty() {
            // The releases' claims died with the connection that held them.
            *client = None;
            return Ok(HashSet::new());
        }
        *client = Some(connect(config).await?);
    }
    let holder = client.as_ref().expect("connected above");
    let c = &holder.client;
    if !releases.is_empty() {
        let (a, k): (Vec<&str>, Vec<&str>) = releases
            .iter()
            .map(|(a, k)| (a.as_str(), k.as_str()))
            .unzip();
        c.execute(&holder.release, &[&a, &k])
            .await
            .map_err(pg_error)?;
    }
    if claims.is_empty() {
        return Ok(HashSet::new());
    }
    // One row per pair: ON CONFLICT cannot touch a row twice in one statement. A pair asked for
    // twice in a round is claimed once; the second request sees it held.
    let mut seen = HashSet::new();
    let (a, k): (Vec<&str>, Vec<&str>) = claims
        .iter()
        .filter(|(a, k, _)| seen.insert((a.as_str(), k.as_str())))
        .map(|(a, k, _)| (a.as_str(), k.as_str()))
        .unzip();
    let ttl = CLAIM_TTL.as_secs_f64();
    let rows = c
        .query(&holder.claim, &[&a, &k, &ttl, &holder.pid, &holder.start])
        .await
        .map_err(pg_error)?;
    Ok(rows
        .iter()
        .map(|r| (r.get::<_, String>(0), r.get::<_, String>(1)))
        .collect())
}

/// Runs one hold on the claims connection.
async fn hold(client: &Option<Holder>, h: &HoldRequest) -> LedgerResult<Hold> {
    let Some(holder) = client.as_ref().filter(|h| !h.client.is_closed()) else {
        // The connection that held the key's claim is gone, and the claim with it.
        return Err(lost(h));
    };
    let amount = i64::try_from(h.amount).unwrap_or(i64::MAX);
    let row = holder
        .client
        .query_one(
            &holder.hold,
            &[&h.account_id, &h.run_id, &h.idempotency_key, &amount],
        )
        .await
        .map_err(pg_error)?;
    let outcome: String = row.get(0);
    let remaining = row.get::<_, Option<i64>>(1).unwrap_or(0).max(0) as u64;
    let scope = match row.get::<_, Option<String>>(2).as_deref() {
        Some("run") => "run",
        _ => "account",
    };
    match outcome.as_str() {
        "held" => Ok(Hold::carried(remaining, scope)),
        "no_run" => Err(LedgerError::NotFound(format!("run {}", h.run_id))),
        "closed" => Err(LedgerError::RunClosed {
            run_id: h.run_id.clone(),
        }),
        "account_budget" | "run_budget" => Err(LedgerError::BudgetExhausted {
            scope,
            remaining,
            requested: h.amount,
        }),
        "lost" => Err(lost(h)),
        other => Err(LedgerError::Storage(format!(
            "stagger_hold answered {other:?}"
        ))),
    }
}

fn lost(h: &HoldRequest) -> LedgerError {
    LedgerError::Unavailable(format!(
        "the claim of key {:?} was lost with its database connection; retry",
        h.idempotency_key
    ))
}
