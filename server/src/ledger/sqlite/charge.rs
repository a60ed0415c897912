//! The atomic charge, run by the writer inside a group transaction: idempotency, run state,
//! budgets, append.

use rusqlite::{OptionalExtension, params};

use super::writer::Writer;
use super::{storage, to_i64};
use crate::ledger::{ChargeOutcome, ChargeRequest, IdempotencyRecord, LedgerError, LedgerResult};

/// The record of `(account, key)` (whose fingerprint is `fp`), if a charge used it (including
/// charges of the open group).
pub(super) fn find_key(
    w: &Writer,
    fp: u64,
    account: &str,
    key: &str,
) -> LedgerResult<Option<IdempotencyRecord>> {
    for id in w.keys.candidates(fp) {
        let row = w
            .conn
            .prepare_cached(
                "SELECT account_id = ?2 AND idempotency_key = ?3, payload_hash, response, amount \
                 FROM charges WHERE entry_id = ?1",
            )
            .and_then(|mut s| {
                s.query_row(params![id, account, key], |r| {
                    Ok((
                        r.get::<_, bool>(0)?,
                        IdempotencyRecord {
                            payload_hash: r.get(1)?,
                            response: r.get(2)?,
                            amount: r.get::<_, i64>(3)? as u64,
                        },
                    ))
                })
                .optional()
            })
            .map_err(storage)?;
        match row {
            Some((true, rec)) => return Ok(Some(rec)),
            // A fingerprint collision with another key.
            Some((false, _)) => {}
            None => {
                return Err(LedgerError::Storage(format!(
                    "the key index names entry {id}, which is not in the ledger"
                )));
            }
        }
    }
    Ok(None)
}

/// Applies one charge. Every refusal comes before the only write (the insert), so the charge needs
/// no savepoint; a storage error after it fails the whole group.
pub(super) fn apply(w: &mut Writer, c: &ChargeRequest) -> LedgerResult<ChargeOutcome> {
    let fp = w.keys.fingerprint(&c.account_id, &c.idempotency_key);
    if let Some(rec) = find_key(w, fp, &c.account_id, &c.idempotency_key)? {
        return if rec.payload_hash == c.payload_hash {
            Ok(ChargeOutcome::Replayed(rec))
        } else {
            Err(LedgerError::IdempotencyMismatch {
                key: c.idempotency_key.clone(),
            })
        };
    }
    // The key's own hold becomes this charge; every other hold still counts against it.
    let mut holds = w.holds.lock();
    holds.remove(&c.account_id, &c.idempotency_key, None);
    let run = w
        .balances
        .load_run(&w.conn, &c.run_id)
        .map_err(storage)?
        .filter(|r| r.account_id == c.account_id)
        .ok_or_else(|| LedgerError::NotFound(format!("run {}", c.run_id)))?;
    if run.closed {
        return Err(LedgerError::RunClosed {
            run_id: c.run_id.clone(),
        });
    }
    let run_left = run.cap.map(|cap| {
        cap.saturating_sub(run.spent)
            .saturating_sub(holds.of_run(&c.run_id))
    });
    let account = w
        .balances
        .load_account(&w.conn, &c.account_id)
        .map_err(storage)?
        .ok_or_else(|| LedgerError::NotFound(format!("account {}", c.account_id)))?;
    let amount = c.amount();
    let account_left = account
        .budget
        .saturating_sub(account.spent)
        .saturating_sub(holds.of_account(&c.account_id));
    drop(holds);
    if amount > account_left {
        return Err(LedgerError::BudgetExhausted {
            scope: "account",
            remaining: account_left,
            requested: amount,
        });
    }
    if let Some(run_left) = run_left
        && amount > run_left
    {
        return Err(LedgerError::BudgetExhausted {
            scope: "run",
            remaining: run_left,
            requested: amount,
        });
    }
    let amount_i = to_i64(amount, "amount")?;
    let count_i = to_i64(c.count, "count")?;
    let price_i = to_i64(c.unit_price, "unit price")?;
    w.conn
        .prepare_cached(
            "INSERT INTO charges (run_id, account_id, kind, count, unit_price, amount, \
             idempotency_key, payload_hash, created_at_ms, response) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
        )
        .and_then(|mut s| {
            s.execute(params![
                c.run_id,
                c.account_id,
                c.kind.as_str(),
                count_i,
                price_i,
                amount_i,
                c.idempotency_key,
                c.payload_hash,
                c.at_ms,
                c.response
            ])
        })
        .map_err(storage)?;
    let entry_id = w.conn.last_insert_rowid();
    w.balances.spend(&c.run_id, &c.account_id, amount);
    w.keys.insert(fp, entry_id);
    w.added.push((fp, entry_id));
    Ok(ChargeOutcome::Charged {
        entry_id: entry_id as u64,
        amount,
    })
}
