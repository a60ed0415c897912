//! Group commit of charges: one task per server takes the charges waiting, applies them with one
//! `stagger_charge` call (one statement, one transaction, one WAL flush), and answers each waiter
//! after the commit. While a group commits, the next one gathers; two groups are in flight at
//! most, each on its own pooled connection.
//!
//! A group is sorted by (account, run) before it is sent, so that every group on every replica
//! takes its row locks in one order (see the migration's comment on `stagger_charge`).

use std::sync::Arc;

use deadpool_postgres::Pool;
use tokio::sync::{Semaphore, mpsc, oneshot};

use super::OP_TIMEOUT;
use super::rows::{pg_error, pool_error};
use crate::ledger::{ChargeOutcome, ChargeRequest, IdempotencyRecord, LedgerError, LedgerResult};

/// Groups committing at once.
const GROUPS_IN_FLIGHT: usize = 1;

/// A charge waiting for its group, or the request to stop.
pub(super) enum Job {
    Charge(ChargeRequest, oneshot::Sender<LedgerResult<ChargeOutcome>>),
    Stop(oneshot::Sender<()>),
}

/// Starts the writer task; charges go to the returned sender.
pub(super) fn start(pool: Pool, max_group: usize) -> mpsc::Sender<Job> {
    let (tx, rx) = mpsc::channel(max_group.saturating_mul(4).max(64));
    tokio::spawn(writer_loop(pool, rx, max_group));
    tx
}

/// Queues a charge and waits for its group's commit.
pub(super) async fn submit(
    tx: &mpsc::Sender<Job>,
    charge: ChargeRequest,
) -> LedgerResult<ChargeOutcome> {
    let (reply, answer) = oneshot::channel();
    tx.send(Job::Charge(charge, reply))
        .await
        .map_err(|_| LedgerError::Closed)?;
    answer.await.map_err(|_| LedgerError::Closed)?
}

/// Stops the writer after the groups already gathered are committed.
pub(super) async fn stop(tx: &mpsc::Sender<Job>) {
    let (ack, done) = oneshot::channel();
    if tx.send(Job::Stop(ack)).await.is_ok() {
        let _ = done.await;
    }
}

async fn writer_loop(pool: Pool, mut rx: mpsc::Receiver<Job>, max_group: usize) {
    let slots = Arc::new(Semaphore::new(GROUPS_IN_FLIGHT));
    while let Some(first) = rx.recv().await {
        // Wait for a free slot first: the charges arriving meanwhile join this group.
        let Ok(slot) = slots.clone().acquire_owned().await else {
            return;
        };
        let mut group = Vec::new();
        let mut stop = None;
        let mut next = Some(first);
        while let Some(job) = next.take() {
            match job {
                Job::Charge(c, reply) => group.push((c, reply)),
                Job::Stop(ack) => {
                    stop = Some(ack);
                    break;
                }
            }
            if group.len() < max_group {
                next = rx.try_recv().ok();
            }
        }
        if group.is_empty() {
            drop(slot);
        } else {
            let pool = pool.clone();
            tokio::spawn(async move {
                let _slot = slot;
                commit_group(&pool, group).await;
            });
        }
        if let Some(ack) = stop {
            // Every group in flight holds a slot until its waiters are answered.
            let _ = slots.acquire_many(GROUPS_IN_FLIGHT as u32).await;
            let _ = ack.send(());
            return;
        }
    }
}

type Waiter = (ChargeRequest, oneshot::Sender<LedgerResult<ChargeOutcome>>);

/// Applies one group and answers its waiters.
async fn commit_group(pool: &Pool, mut group: Vec<Waiter>) {
    group.sort_by(|a, b| {
        (a.0.account_id.as_str(), a.0.run_id.as_str())
            .cmp(&(b.0.account_id.as_str(), b.0.run_id.as_str()))
    });
    let charges: Vec<&ChargeRequest> = group.iter().map(|(c, _)| c).collect();
    let outcome = match tokio::time::timeout(OP_TIMEOUT, apply(pool, &charges)).await {
        Ok(r) => r,
        Err(_) => Err(LedgerError::Unavailable(format!(
            "the database did not commit the charge within {OP_TIMEOUT:?}; its outcome is \
             unknown until a retry with the same idempotency key settles it"
        ))),
    };
    match outcome {
        Ok(results) => {
            for ((_, reply), r) in group.into_iter().zip(results) {
                let _ = reply.send(r);
            }
        }
        Err(e) => {
            if !matches!(e, LedgerError::Unavailable(_)) {
                tracing::error!(error = %e, "ledger group failed");
            }
            for (_, reply) in group {
                let _ = reply.send(Err(e.clone()));
            }
        }
    }
}

/// One `stagger_charge` call for the sorted group; one result per charge, in order.
async fn apply(
    pool: &Pool,
    charges: &[&ChargeRequest],
) -> LedgerResult<Vec<LedgerResult<ChargeOutcome>>> {
    let n = charges.len();
    let mut run = Vec::with_capacity(n);
    let mut account = Vec::with_capacity(n);
    let mut kind = Vec::with_capacity(n);
    let mut count = Vec::with_capacity(n);
    let mut price = Vec::with_capacity(n);
    let mut amount = Vec::with_capacity(n);
    let mut key = Vec::with_capacity(n);
    let mut hash = Vec::with_capacity(n);
    let mut at = Vec::with_capacity(n);
    let mut response = Vec::with_capacity(n);
    // A value the database cannot hold refuses that charge only.
    let mut refused: Vec<Option<LedgerError>> = vec![None; n];
    for (i, c) in charges.iter().enumerate() {
        let total = c.amount();
        let (Ok(count_i), Ok(price_i)) = (i64::try_from(c.count), i64::try_from(c.unit_price))
        else {
            refused[i] = Some(LedgerError::Invalid(format!(
                "count {} or unit price {} exceeds i64::MAX",
                c.count, c.unit_price
            )));
            continue;
        };
        run.push(c.run_id.as_str());
        account.push(c.account_id.as_str());
        kind.push(c.kind.as_str());
        count.push(count_i);
        price.push(price_i);
        // Above i64::MAX: more than any budget can leave (the function refuses it).
        amount.push(i64::try_from(total).unwrap_or(-1));
        key.push(c.idempotency_key.as_str());
        hash.push(c.payload_hash.as_str());
        at.push(c.at_ms);
        response.push(c.response.as_slice());
    }
    let sent: Vec<usize> = (0..n).filter(|&i| refused[i].is_none()).collect();
    let mut out: Vec<LedgerResult<ChargeOutcome>> = refused
        .into_iter()
        .map(|r| Err(r.unwrap_or(LedgerError::Storage("no result for the charge".into()))))
        .collect();
    if sent.is_empty() {
        return Ok(out);
    }
    let conn = pool.get().await.map_err(pool_error)?;
    let stmt = conn
        .prepare_cached(
            "SELECT i, outcome, entry_id, amount, remaining, payload_hash, response FROM \
             stagger_charge($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
        )
        .await
        .map_err(pg_error)?;
    let rows = conn
        .query(
            &stmt,
            &[
                &run, &account, &kind, &count, &price, &amount, &key, &hash, &at, &response,
            ],
        )
        .await
        .map_err(pg_error)?;
    if rows.len() != sent.len() {
        return Err(LedgerError::Storage(format!(
            "stagger_charge answered {} of {} charges",
            rows.len(),
            sent.len()
        )));
    }
    for row in &rows {
        let j: i32 = row.get(0);
        let i = *usize::try_from(j)
            .ok()
            .and_then(|j| sent.get(j))
            .ok_or_else(|| LedgerError::Storage(format!("stagger_charge answered charge {j}")))?;
        let c = charges[i];
        let remaining = || row.get::<_, Option<i64>>(4).unwrap_or(0).max(0) as u64;
        out[i] = match row.get::<_, &str>(1) {
            "charged" => Ok(ChargeOutcome::Charged {
                entry_id: row.get::<_, i64>(2) as u64,
                amount: row.get::<_, i64>(3) as u64,
            }),
            "replayed" => Ok(ChargeOutcome::Replayed(IdempotencyRecord {
                payload_hash: row.get(5),
                response: row.get(6),
                amount: row.get::<_, i64>(3) as u64,
            })),
            "mismatch" => Err(LedgerError::IdempotencyMismatch {
                key: c.idempotency_key.clone(),
            }),
            "no_run" => Err(LedgerError::NotFound(format!("run {}", c.run_id))),
            "closed" => Err(LedgerError::RunClosed {
                run_id: c.run_id.clone(),
            }),
            "account_budget" => Err(LedgerError::BudgetExhausted {
                scope: "account",
                remaining: remaining(),
                requested: c.count.saturating_mul(c.unit_price),
            }),
            "run_budget" => Err(LedgerError::BudgetExhausted {
                scope: "run",
                remaining: remaining(),
                requested: c.count.saturating_mul(c.unit_price),
            }),
            other => Err(LedgerError::Storage(format!(
                "stagger_charge gave the unknown outcome {other:?}"
            ))),
        };
    }
    Ok(out)
}
