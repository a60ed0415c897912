//! The `api_keys` table: an account's keys (only their hashes), live or revoked.
//!
//! Keys are written with plain SQL in the writer's jobs (their own savepoint), so a rotation's
//! insert and revocation commit together or not at all; reads use the reader pool.

use rusqlite::{Connection, OptionalExtension, params};

use super::{get_account, storage};
use crate::ledger::{ApiKeyRecord, KeyRotation, LedgerError, LedgerResult, NewApiKey};

const COLS: &str = "key_id, account_id, key_hash, label, created_at_ms, revoked_at_ms";

fn row(r: &rusqlite::Row<'_>) -> rusqlite::Result<ApiKeyRecord> {
    Ok(ApiKeyRecord {
        key_id: r.get(0)?,
        account_id: r.get(1)?,
        key_hash: r.get(2)?,
        label: r.get(3)?,
        created_at_ms: r.get(4)?,
        revoked_at_ms: r.get(5)?,
    })
}

/// Inserts a key (the caller checked that its account exists).
pub(super) fn insert(conn: &Connection, k: &NewApiKey) -> rusqlite::Result<()> {
    conn.prepare_cached(
        "INSERT INTO api_keys (key_id, account_id, key_hash, label, created_at_ms) \
         VALUES (?1, ?2, ?3, ?4, ?5)",
    )?
    .execute(params![
        k.key_id,
        k.account_id,
        k.key_hash,
        k.label,
        k.created_at_ms
    ])
    .map(|_| ())
}

/// One key by id.
fn by_id(conn: &Connection, key_id: &str) -> rusqlite::Result<Option<ApiKeyRecord>> {
    conn.prepare_cached(&format!("SELECT {COLS} FROM api_keys WHERE key_id = ?1"))?
        .query_row([key_id], row)
        .optional()
}

/// One key by hash, live or revoked.
pub(super) fn by_hash(conn: &Connection, key_hash: &str) -> rusqlite::Result<Option<ApiKeyRecord>> {
    conn.prepare_cached(&format!("SELECT {COLS} FROM api_keys WHERE key_hash = ?1"))?
        .query_row([key_hash], row)
        .optional()
}

/// The keys of an account, oldest first.
pub(super) fn of_account(
    conn: &Connection,
    account_id: &str,
) -> rusqlite::Result<Vec<ApiKeyRecord>> {
    conn.prepare_cached(&format!(
        "SELECT {COLS} FROM api_keys WHERE account_id = ?1 ORDER BY created_at_ms, key_id"
    ))?
    .query_map([account_id], row)?
    .collect()
}

/// `NotFound` unless the account exists.
pub(super) fn require_account(conn: &Connection, account_id: &str) -> LedgerResult<()> {
    match get_account(conn, account_id).map_err(storage)? {
        Some(_) => Ok(()),
        None => Err(LedgerError::NotFound(format!("account {account_id:?}"))),
    }
}

/// Key `key_id` of `account_id`; `NotFound` for an unknown account, and for a key of another
/// account as for one that does not exist (key ids are not secrets, but an admin addressing the
/// wrong account should learn that, not act on another account's key).
fn owned(conn: &Connection, account_id: &str, key_id: &str) -> LedgerResult<ApiKeyRecord> {
    require_account(conn, account_id)?;
    match by_id(conn, key_id).map_err(storage)? {
        Some(k) if k.account_id == account_id => Ok(k),
        _ => Err(LedgerError::NotFound(format!(
            "API key {key_id:?} of account {account_id:?}"
        ))),
    }
}

/// Creates a key of an existing account.
pub(super) fn create(conn: &Connection, k: &NewApiKey) -> LedgerResult<ApiKeyRecord> {
    require_account(conn, &k.account_id)?;
    insert(conn, k).map_err(storage)?;
    by_id(conn, &k.key_id)
        .map_err(storage)?
        .ok_or_else(|| LedgerError::Storage("inserted API key vanished".into()))
}

/// Revokes a key (a revoked key keeps its first revocation time).
pub(super) fn revoke(
    conn: &Connection,
    account_id: &str,
    key_id: &str,
    at_ms: i64,
) -> LedgerResult<ApiKeyRecord> {
    let mut key = owned(conn, account_id, key_id)?;
    if key.revoked_at_ms.is_none() {
        conn.prepare_cached(
            "UPDATE api_keys SET revoked_at_ms = ?1 WHERE key_id = ?2 AND revoked_at_ms IS NULL",
        )
        .and_then(|mut s| s.execute(params![at_ms, key_id]))
        .map_err(storage)?;
        key.revoked_at_ms = Some(at_ms);
    }
    Ok(key)
}

/// Revokes the live key of `r` and inserts its replacement, with the same label.
pub(super) fn rotate(
    conn: &Connection,
    r: &KeyRotation,
) -> LedgerResult<(ApiKeyRecord, ApiKeyRecord)> {
    let old = owned(conn, &r.account_id, &r.key_id)?;
    if old.revoked_at_ms.is_some() {
        return Err(LedgerError::Invalid(format!(
            "API key {:?} is already revoked; create a new key instead of rotating it",
            r.key_id
        )));
    }
    let new = NewApiKey {
        key_id: r.new_key_id.clone(),
        account_id: r.account_id.clone(),
        key_hash: r.new_key_hash.clone(),
        label: old.label,
        created_at_ms: r.at_ms,
    };
    let created = create(conn, &new)?;
    let revoked = revoke(conn, &r.account_id, &r.key_id, r.at_ms)?;
    Ok((revoked, created))
}

#[cfg(test)]
mod tests {
    use super::super::SqliteLedger;
    use super::super::schema::{self, open_connection};
    use super::super::tests::live_key;
    use super::*;
    use crate::ledger::{Ledger, NewAccount};

    fn account(id: &str) -> NewAccount {
        NewAccount {
            account_id: id.into(),
            name: id.into(),
            key_id: format!("key-{id}"),
            key_hash: format!("hash-{id}"),
            budget: 10,
            offline_price: None,
            interactive_price: None,
            created_at_ms: 1,
        }
    }

    fn rotation(account: &str, key: &str, new: &str, at_ms: i64) -> KeyRotation {
        KeyRotation {
            account_id: account.into(),
            key_id: key.into(),
            new_key_id: new.into(),
            new_key_hash: format!("hash-{new}"),
            at_ms,
        }
    }

    #[tokio::test]
    async fn keys_are_created_revoked_and_rotated_and_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.sqlite");
        {
            let l = SqliteLedger::open(&path, 8).unwrap();
            l.create_account(account("a")).await.unwrap();
            l.create_account(account("b")).await.unwrap();
            let first = l.key_by_hash("hash-a").await.unwrap().unwrap();
            assert_eq!(
                (
                    first.key_id.as_str(),
                    first.label.as_str(),
                    first.created_at_ms
                ),
                ("key-a", "initial", 1)
            );
            let ci = l
                .create_key(NewApiKey {
                    key_id: "k2".into(),
                    account_id: "a".into(),
                    key_hash: "hash-k2".into(),
                    label: "ci".into(),
                    created_at_ms: 5,
                })
                .await
                .unwrap();
            assert_eq!((ci.revoked_at_ms, ci.label.as_str()), (None, "ci"));
            assert!(matches!(
                l.create_key(NewApiKey {
                    account_id: "nobody".into(),
                    key_id: "k9".into(),
                    ..ci_key()
                })
                .await,
                Err(LedgerError::NotFound(_))
            ));

            // Revoke: only live keys find their account; the first revocation time stays.
            let r = l.revoke_key("a", "key-a", 7).await.unwrap();
            assert_eq!((r.revoked_at_ms, r.key_hash.as_str()), (Some(7), "hash-a"));
            assert!(live_key(&l, "hash-a").await.is_none());
            assert_eq!(
                l.key_by_hash("hash-a")
                    .await
                    .unwrap()
                    .unwrap()
                    .revoked_at_ms,
                Some(7)
            );
            assert_eq!(
                l.revoke_key("a", "key-a", 9).await.unwrap().revoked_at_ms,
                Some(7)
            );
            assert_eq!(live_key(&l, "hash-k2").await.unwrap().account_id, "a");
            for e in [
                l.revoke_key("a", "key-b", 9).await.unwrap_err(),
                l.revoke_key("nobody", "key-a", 9).await.unwrap_err(),
                l.revoke_key("a", "nothing", 9).await.unwrap_err(),
            ] {
                assert!(matches!(e, LedgerError::NotFound(_)), "{e:?}");
            }
            assert!(
                l.key_by_hash("hash-b")
                    .await
                    .unwrap()
                    .unwrap()
                    .revoked_at_ms
                    .is_none()
            );

            // Rotate: one transaction; a revoked key is refused and nothing is written.
            let (old, new) = l.rotate_key(rotation("a", "k2", "k3", 11)).await.unwrap();
            assert_eq!((old.key_id.as_str(), old.revoked_at_ms), ("k2", Some(11)));
            assert_eq!(
                (new.key_id.as_str(), new.label.as_str(), new.created_at_ms),
                ("k3", "ci", 11)
            );
            assert!(matches!(
                l.rotate_key(rotation("a", "k2", "k4", 12)).await,
                Err(LedgerError::Invalid(_))
            ));
            assert!(matches!(
                l.rotate_key(rotation("a", "key-b", "k4", 12)).await,
                Err(LedgerError::NotFound(_))
            ));
            assert!(l.key_by_hash("hash-k4").await.unwrap().is_none());
            assert!(matches!(
                l.list_keys("nobody").await,
                Err(LedgerError::NotFound(_))
            ));
            l.shutdown().await;
        }
        let l = SqliteLedger::open(&path, 8).unwrap();
        let keys = l.list_keys("a").await.unwrap();
        let got: Vec<(&str, Option<i64>)> = keys
            .iter()
            .map(|k| (k.key_id.as_str(), k.revoked_at_ms))
            .collect();
        assert_eq!(
            got,
            vec![("key-a", Some(7)), ("k2", Some(11)), ("k3", None)]
        );
        assert_eq!(live_key(&l, "hash-k3").await.unwrap().account_id, "a");
        assert_eq!(l.list_keys("b").await.unwrap().len(), 1);
    }

    fn ci_key() -> NewApiKey {
        NewApiKey {
            key_id: "k2".into(),
            account_id: "a".into(),
            key_hash: "hash-other".into(),
            label: "ci".into(),
            created_at_ms: 5,
        }
    }

    #[tokio::test]
    async fn a_version_2_ledger_opens_migrated_and_its_keys_still_work() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v2.sqlite");
        open_connection(&path)
            .unwrap()
            .execute_batch(schema::tests::V2)
            .unwrap();
        let l = SqliteLedger::open(&path, 8).unwrap();
        for (hash, id) in [("ha", "a"), ("hb", "b")] {
            let acc = live_key(&l, hash).await.unwrap();
            assert_eq!(acc.account_id, id);
            let keys = l.list_keys(id).await.unwrap();
            assert_eq!(keys.len(), 1);
            assert_eq!(keys[0].key_hash, hash);
            assert_eq!(keys[0].label, "initial");
        }
        assert_eq!(l.account("a").await.unwrap().unwrap().spent, 3);
        // The migrated key can be rotated like any other, and new accounts get their key too.
        let old = l.list_keys("a").await.unwrap().remove(0);
        l.rotate_key(rotation("a", &old.key_id, "new", 20))
            .await
            .unwrap();
        assert!(live_key(&l, "ha").await.is_none());
        assert!(live_key(&l, "hash-new").await.is_some());
        l.create_account(account("c")).await.unwrap();
        assert!(live_key(&l, "hash-c").await.is_some());
    }
}
