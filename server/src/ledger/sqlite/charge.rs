//! The atomic charge, run by the writer inside a group transaction: idempotency, run state,
//! budgets, append.

use rusqlite::{OptionalExtension, params};

use super::holds::Left;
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
    let amount = c.amount();
    {
        let mut holds = w.holds.lock();
        holds.remove(&c.account_id, &c.idempotency_key, None);
        Left::of(&mut w.balances, &w.conn, &holds, &c.account_id, &c.run_id)?.check(amount)?;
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
