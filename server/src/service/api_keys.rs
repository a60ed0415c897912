//! Admin operations on an account's API keys: create, list, revoke, rotate.
//!
//! An account may hold several live keys, so a key is replaced without downtime: create (or
//! rotate to) a new key, move the clients to it, revoke the old one. Rotation does the create and
//! the revocation in one ledger transaction, for a key that leaked. A revoked key stops
//! authenticating in this process as soon as the revocation is committed (its cache entry is
//! evicted), including on annotation streams opened with it before.

use super::Service;
use super::types::*;
use super::validate::{check_id, check_text, new_id, now_ms};
use crate::auth;
use crate::error::ServiceError;
use crate::ledger::{KeyRotation, NewApiKey};

impl Service {
    /// Creates another API key of `account_id` (admin only); the key is returned once and stored
    /// hashed.
    pub async fn create_key(
        &self,
        caller: &Caller,
        account_id: &str,
        label: &str,
    ) -> Result<CreatedKey, ServiceError> {
        Self::require_admin(caller)?;
        check_id("account", account_id)?;
        check_text("label", label, false)?;
        let (new, api_key) = Self::new_key(account_id, label);
        let key = self.store_key(new).await?;
        Ok(CreatedKey {
            key: key.into(),
            api_key,
        })
    }

    /// Stores a new key in the ledger; once committed it authenticates in this process at once,
    /// even if someone tried it before (it leaves the negative cache).
    async fn store_key(&self, new: NewApiKey) -> Result<crate::ledger::ApiKeyRecord, ServiceError> {
        let hash = new.key_hash.clone();
        let key = self.ledger.create_key(new).await?;
        self.key_created(&hash);
        Ok(key)
    }

    /// The API keys of `account_id`, live and revoked, oldest first (admin only).
    pub async fn list_keys(
        &self,
        caller: &Caller,
        account_id: &str,
    ) -> Result<Vec<KeyView>, ServiceError> {
        Self::require_admin(caller)?;
        check_id("account", account_id)?;
        Ok(self
            .ledger
            .list_keys(account_id)
            .await?
            .into_iter()
            .map(Into::into)
            .collect())
    }

    /// Revokes key `key_id` of `account_id` (admin only); it stops authenticating at once.
    /// Revoking a revoked key changes nothing and returns it.
    pub async fn revoke_key(
        &self,
        caller: &Caller,
        account_id: &str,
        key_id: &str,
    ) -> Result<KeyView, ServiceError> {
        Self::require_admin(caller)?;
        check_id("account", account_id)?;
        check_id("key", key_id)?;
        let key = self.ledger.revoke_key(account_id, key_id, now_ms()).await?;
        self.forget_key(&key.key_hash);
        Ok(key.into())
    }

    /// Replaces live key `key_id` of `account_id` (admin only): a new key with the same label is
    /// created and the old one revoked in one ledger transaction. A revoked key cannot be rotated
    /// (so a retried rotation does not leave a second, unseen live key): create a new key instead.
    pub async fn rotate_key(
        &self,
        caller: &Caller,
        account_id: &str,
        key_id: &str,
    ) -> Result<RotatedKey, ServiceError> {
        Self::require_admin(caller)?;
        check_id("account", account_id)?;
        check_id("key", key_id)?;
        let api_key = auth::generate_key(auth::ACCOUNT_KEY_PREFIX);
        let rotation = KeyRotation {
            account_id: account_id.to_owned(),
            key_id: key_id.to_owned(),
            new_key_id: new_id("key_"),
            new_key_hash: auth::hash_key(&api_key),
            at_ms: now_ms(),
        };
        let new_hash = rotation.new_key_hash.clone();
        let (revoked, created) = self.ledger.rotate_key(rotation).await?;
        self.forget_key(&revoked.key_hash);
        self.key_created(&new_hash);
        Ok(RotatedKey {
            key: created.into(),
            api_key,
            revoked: revoked.into(),
        })
    }

    /// A fresh key of `account_id` and its plain text.
    fn new_key(account_id: &str, label: &str) -> (NewApiKey, String) {
        let api_key = auth::generate_key(auth::ACCOUNT_KEY_PREFIX);
        let new = NewApiKey {
            key_id: new_id("key_"),
            account_id: account_id.to_owned(),
            key_hash: auth::hash_key(&api_key),
            label: label.to_owned(),
            created_at_ms: now_ms(),
        };
        (new, api_key)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::time::Duration;

    use super::super::tests::{TestDir, account, cartpole_run, params, service};
    use super::*;
    use crate::catalog::Catalog;
    use crate::config::ServerConfig;
    use crate::ledger::{Ledger, SqliteLedger};

    fn bearer(key: &str) -> String {
        format!("Bearer {key}")
    }

    async fn created(s: &Service, name: &str) -> CreatedAccount {
        s.create_account(
            &Caller::Admin,
            NewAccountParams {
                name: name.into(),
                budget: 100,
                ..Default::default()
            },
        )
        .await
        .unwrap()
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn keys_are_created_listed_revoked_and_rotated() {
        let dir = TestDir::new().await;
        let s = service(&dir).await;
        let alice = created(&s, "alice").await;
        let id = alice.account.account_id.clone();
        let first = s.authenticate(Some(&bearer(&alice.api_key))).await.unwrap();
        assert_eq!(first, Caller::Account(id.clone()));

        // A second key works alongside the first.
        let ci = s.create_key(&Caller::Admin, &id, "ci").await.unwrap();
        assert!(ci.api_key.starts_with(auth::ACCOUNT_KEY_PREFIX));
        assert_ne!(ci.api_key, alice.api_key);
        assert_eq!((ci.key.label.as_str(), ci.key.revoked_at_ms), ("ci", None));
        assert_eq!(
            s.authenticate(Some(&bearer(&ci.api_key))).await.unwrap(),
            first
        );
        let keys = s.list_keys(&Caller::Admin, &id).await.unwrap();
        // Listed by creation time, then id: two keys made in one millisecond come in id order.
        let ids: Vec<&str> = keys.iter().map(|k| k.key_id.as_str()).collect();
        let mut expected = [
            (alice.account.created_at_ms, alice.key_id.as_str()),
            (ci.key.created_at_ms, ci.key.key_id.as_str()),
        ];
        expected.sort();
        assert_eq!(ids, expected.iter().map(|e| e.1).collect::<Vec<_>>());
        let initial = keys.iter().find(|k| k.key_id == alice.key_id).unwrap();
        assert_eq!(initial.label, "initial");
        assert_eq!(initial.created_at_ms, alice.account.created_at_ms);

        // Revoking: refused at once (the key was cached), with a message saying why; idempotent.
        let revoked = s
            .revoke_key(&Caller::Admin, &id, &alice.key_id)
            .await
            .unwrap();
        let at = revoked.revoked_at_ms.expect("revoked");
        let e = s
            .authenticate(Some(&bearer(&alice.api_key)))
            .await
            .unwrap_err();
        assert!(
            matches!(&e, ServiceError::Unauthenticated(m) if m.contains("revoked")),
            "{e:?}"
        );
        let again = s
            .revoke_key(&Caller::Admin, &id, &alice.key_id)
            .await
            .unwrap();
        assert_eq!(again.revoked_at_ms, Some(at));
        assert!(s.authenticate(Some(&bearer(&ci.api_key))).await.is_ok());

        // Rotating: the new key takes the label, the old one stops at once.
        let rotated = s
            .rotate_key(&Caller::Admin, &id, &ci.key.key_id)
            .await
            .unwrap();
        assert_eq!(rotated.key.label, "ci");
        assert_eq!(rotated.revoked.key_id, ci.key.key_id);
        assert_eq!(
            rotated.revoked.revoked_at_ms,
            Some(rotated.key.created_at_ms)
        );
        assert!(matches!(
            s.authenticate(Some(&bearer(&ci.api_key))).await,
            Err(ServiceError::Unauthenticated(_))
        ));
        assert_eq!(
            s.authenticate(Some(&bearer(&rotated.api_key)))
                .await
                .unwrap(),
            first
        );
        // A revoked key cannot be rotated, so a retried rotation leaves no second live key.
        assert!(matches!(
            s.rotate_key(&Caller::Admin, &id, &ci.key.key_id).await,
            Err(ServiceError::InvalidArgument(_))
        ));
        let keys = s.list_keys(&Caller::Admin, &id).await.unwrap();
        let live: Vec<&str> = keys
            .iter()
            .filter(|k| k.revoked_at_ms.is_none())
            .map(|k| k.key_id.as_str())
            .collect();
        assert_eq!(live, vec![rotated.key.key_id.as_str()]);
        assert_eq!(keys.len(), 3);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn only_the_admin_manages_keys_and_unknown_ones_are_not_found() {
        let dir = TestDir::new().await;
        let s = service(&dir).await;
        let (alice, alice_id) = account(&s, "alice", 10).await;
        let bob = created(&s, "bob").await;
        for e in [
            s.create_key(&alice, &alice_id, "x").await.err(),
            s.list_keys(&alice, &alice_id).await.err(),
            s.revoke_key(&alice, &alice_id, "key_x").await.err(),
            s.rotate_key(&alice, &alice_id, "key_x").await.err(),
        ] {
            assert!(
                matches!(e, Some(ServiceError::PermissionDenied(_))),
                "{e:?}"
            );
        }
        let admin = Caller::Admin;
        for e in [
            s.create_key(&admin, "acc_nobody", "x").await.err(),
            s.list_keys(&admin, "acc_nobody").await.err(),
            s.revoke_key(&admin, "acc_nobody", &bob.key_id).await.err(),
            s.revoke_key(&admin, &alice_id, "key_nothing").await.err(),
            s.rotate_key(&admin, &alice_id, "key_nothing").await.err(),
            // Bob's key is not Alice's to revoke or rotate.
            s.revoke_key(&admin, &alice_id, &bob.key_id).await.err(),
            s.rotate_key(&admin, &alice_id, &bob.key_id).await.err(),
        ] {
            assert!(matches!(e, Some(ServiceError::NotFound(_))), "{e:?}");
        }
        assert!(s.authenticate(Some(&bearer(&bob.api_key))).await.is_ok());
        let long = "x".repeat(257);
        assert!(matches!(
            s.create_key(&admin, &alice_id, &long).await,
            Err(ServiceError::InvalidArgument(_))
        ));
        assert_eq!(s.list_keys(&admin, &alice_id).await.unwrap().len(), 1);
        // Keys that never existed are refused as unknown, not as revoked.
        let e = s
            .authenticate(Some("Bearer stg_never_issued"))
            .await
            .unwrap_err();
        assert!(
            matches!(&e, ServiceError::Unauthenticated(m) if m.contains("unknown")),
            "{e:?}"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_stream_reauthenticates_and_stops_once_its_key_is_revoked() {
        let dir = TestDir::new().await;
        let s = service(&dir).await;
        let alice = created(&s, "alice").await;
        let header = bearer(&alice.api_key);
        let caller = s.authenticate(Some(&header)).await.unwrap();
        let run = cartpole_run(&s, &caller).await;
        s.reauthenticate(&caller, Some(&header)).await.unwrap();
        s.annotate(&caller, params(&run.run_id, "k", 1))
            .await
            .unwrap();
        s.revoke_key(&Caller::Admin, &alice.account.account_id, &alice.key_id)
            .await
            .unwrap();
        assert!(matches!(
            s.reauthenticate(&caller, Some(&header)).await,
            Err(ServiceError::Unauthenticated(_))
        ));
        // Another caller's credentials do not pass for this one.
        let admin = bearer("admin-key-for-tests");
        assert!(matches!(
            s.reauthenticate(&caller, Some(&admin)).await,
            Err(ServiceError::Unauthenticated(_))
        ));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_key_revoked_by_another_process_stops_within_the_cache_ttl() {
        let dir = tempfile::tempdir().unwrap();
        let config = ServerConfig::with_data_dir(dir.path());
        let catalog = Catalog::builtin(Some(&["cartpole".to_string()])).unwrap();
        let ledger = Arc::new(SqliteLedger::open(&config.ledger_path(), 64).unwrap());
        let ttl = Duration::from_millis(300);
        let s = Service::new(config, catalog, ledger.clone(), "admin-key-for-tests")
            .with_key_cache_ttl(ttl);
        let alice = created(&s, "alice").await;
        let header = bearer(&alice.api_key);
        s.authenticate(Some(&header)).await.unwrap();
        // Revoked behind the service's back, as another server on a shared ledger would.
        ledger
            .revoke_key(&alice.account.account_id, &alice.key_id, now_ms())
            .await
            .unwrap();
        assert!(s.authenticate(Some(&header)).await.is_ok(), "cached");
        tokio::time::sleep(ttl + Duration::from_millis(50)).await;
        assert!(matches!(
            s.authenticate(Some(&header)).await,
            Err(ServiceError::Unauthenticated(_))
        ));
    }

    fn unknown(r: Result<Caller, ServiceError>) -> bool {
        matches!(&r, Err(ServiceError::Unauthenticated(m)) if m.contains("unknown"))
    }

    fn new_key_of(account_id: &str, key: &str) -> NewApiKey {
        NewApiKey {
            key_id: new_id("key_"),
            account_id: account_id.to_owned(),
            key_hash: auth::hash_key(key),
            label: "chosen".into(),
            created_at_ms: now_ms(),
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_key_created_after_a_failed_attempt_works_at_once_here_and_within_the_ttl_elsewhere()
    {
        let dir = tempfile::tempdir().unwrap();
        let config = ServerConfig::with_data_dir(dir.path());
        let catalog = Catalog::builtin(Some(&["cartpole".to_string()])).unwrap();
        let ledger = Arc::new(SqliteLedger::open(&config.ledger_path(), 64).unwrap());
        let ttl = Duration::from_millis(300);
        let s = Service::new(config, catalog, ledger.clone(), "admin-key-for-tests")
            .with_key_cache_ttl(ttl);
        let alice = created(&s, "alice").await;
        let id = alice.account.account_id.clone();
        let owner = Caller::Account(id.clone());

        // Tried before it exists, then created through this process (the way `create_key`
        // stores its keys): it works at once.
        let here = bearer("stg_tried_before_it_was_created");
        assert!(unknown(s.authenticate(Some(&here)).await));
        assert!(unknown(s.authenticate(Some(&here)).await), "remembered");
        s.store_key(new_key_of(&id, "stg_tried_before_it_was_created"))
            .await
            .unwrap();
        assert_eq!(s.authenticate(Some(&here)).await.unwrap(), owner);

        // Created behind the service's back, as another server on a shared ledger would: the
        // remembered miss answers, so the ledger (which has the key now) is not read...
        let elsewhere = bearer("stg_created_by_another_process");
        assert!(unknown(s.authenticate(Some(&elsewhere)).await));
        ledger
            .create_key(new_key_of(&id, "stg_created_by_another_process"))
            .await
            .unwrap();
        assert!(
            unknown(s.authenticate(Some(&elsewhere)).await),
            "refused from the negative cache, without a ledger read"
        );
        // ... until the miss is older than the TTL.
        tokio::time::sleep(ttl + Duration::from_millis(50)).await;
        assert_eq!(s.authenticate(Some(&elsewhere)).await.unwrap(), owner);

        // A rotation's new key and a new account's first key leave the negative cache too.
        let rotated = s
            .rotate_key(&Caller::Admin, &id, &alice.key_id)
            .await
            .unwrap();
        assert_eq!(
            s.authenticate(Some(&bearer(&rotated.api_key)))
                .await
                .unwrap(),
            owner
        );
        let e = s
            .authenticate(Some(&bearer(&alice.api_key)))
            .await
            .unwrap_err();
        assert!(
            matches!(&e, ServiceError::Unauthenticated(m) if m.contains("revoked")),
            "remembered as revoked, refused as revoked: {e:?}"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_negative_cache_is_bounded() {
        let dir = TestDir::new().await;
        let s = service(&dir).await;
        let n = super::super::NEGATIVE_KEY_CACHE_CAPACITY + 1_000;
        for i in 0..n {
            let header = bearer(&format!("stg_sprayed_{i}"));
            assert!(unknown(s.authenticate(Some(&header)).await));
        }
        let kept = s.misses.len();
        assert!(
            kept > 0 && kept <= super::super::NEGATIVE_KEY_CACHE_CAPACITY,
            "{kept} of {n} sprayed keys remembered"
        );
        // A real key still authenticates.
        let bob = created(&s, "bob").await;
        assert!(s.authenticate(Some(&bearer(&bob.api_key))).await.is_ok());
    }
}
