//! API key rotation and revocation against a real server, over gRPC and over HTTP: the new key
//! works, the old one is refused at once (also on an annotation stream opened before), listings
//! show revocations, account keys cannot manage keys, and all of it survives a restart.

use reqwest::StatusCode;
use serde_json::{Value, json};
use stagger_proto::v1 as pb;
use stagger_proto::v1::admin_client::AdminClient;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic::transport::Channel;

use crate::harness::{Admin, Bearer, Client, Http, TestServer, cartpole_states, s};

fn annotate_request(run: &str, key: &str, states: &[Vec<f32>]) -> pb::AnnotateRequest {
    pb::AnnotateRequest {
        run_id: run.into(),
        idempotency_key: key.into(),
        states: stagger_proto::convert::states(states),
    }
}

async fn open(c: &mut Client) -> String {
    c.open_run(pb::OpenRunRequest {
        expert: "cartpole".into(),
        environment: String::new(),
        budget_cap: None,
        label: "keys".into(),
    })
    .await
    .expect("open run")
    .into_inner()
    .run_id
}

async fn spent(c: &mut Client) -> u64 {
    c.get_usage(pb::GetUsageRequest {
        run_id: String::new(),
    })
    .await
    .expect("usage")
    .into_inner()
    .spent
}

/// The status of a unary call made with `key`, as a usage read.
async fn usage_code(t: &TestServer, key: &str) -> Result<(), tonic::Status> {
    t.client(Some(key))
        .await
        .get_usage(pb::GetUsageRequest {
            run_id: String::new(),
        })
        .await
        .map(|_| ())
}

fn assert_revoked(r: Result<(), tonic::Status>) {
    let e = r.expect_err("a revoked key was accepted");
    assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");
    assert!(e.message().contains("revoked"), "{e:?}");
}

/// An admin client that sends `key` (an account key here, to check it is refused).
async fn admin_with(t: &TestServer, key: &str) -> Admin {
    let channel = Channel::from_shared(t.server().grpc_url())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let bearer = Bearer::key(key).expect("ascii key");
    AdminClient::with_interceptor(channel, bearer)
}

async fn list(admin: &mut Admin, account: &str) -> Vec<pb::ApiKey> {
    admin
        .list_api_keys(pb::ListApiKeysRequest {
            account_id: account.into(),
        })
        .await
        .expect("list keys")
        .into_inner()
        .keys
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_rotation_and_revocation_take_effect_at_once_and_survive_a_restart() {
    let mut t = TestServer::start().await;
    let mut admin = t.admin().await;
    let created = admin
        .create_account(pb::CreateAccountRequest {
            name: "alice".into(),
            budget: 1_000,
            offline_price: None,
            interactive_price: None,
        })
        .await
        .unwrap()
        .into_inner();
    let account = created.account.unwrap().account_id;
    let (old_key, old_id) = (created.api_key, created.key_id);
    assert!(old_id.starts_with("key_"), "{old_id}");
    let mut old = t.client(Some(&old_key)).await;
    let run = open(&mut old).await;
    let states = cartpole_states(4, 9);

    // A stream opened with the old key, served before the rotation.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut stream = old
        .annotate_stream(ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    tx.send(annotate_request(&run, "s1", &states[..1]))
        .await
        .unwrap();
    assert_eq!(stream.next().await.unwrap().unwrap().charged, 1);

    let rotated = admin
        .rotate_api_key(pb::RotateApiKeyRequest {
            account_id: account.clone(),
            key_id: old_id.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    let (new_key, new_id) = (rotated.api_key, rotated.key.unwrap().key_id);
    let revoked = rotated.revoked.unwrap();
    assert_eq!(revoked.key_id, old_id);
    assert!(revoked.revoked_at_ms.is_some());
    assert_ne!(new_key, old_key);

    // The old key is refused at once, the new one works on the same account's run.
    assert_revoked(usage_code(&t, &old_key).await);
    let mut new = t.client(Some(&new_key)).await;
    let a = new
        .annotate(annotate_request(&run, "n1", &states[1..2]))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(a.charged, 1);
    // The stream opened before: its next message is refused, charged nothing, and the stream ends.
    tx.send(annotate_request(&run, "s2", &states[2..3]))
        .await
        .unwrap();
    let e = stream.next().await.unwrap().unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");
    assert!(stream.next().await.is_none());
    assert_eq!(spent(&mut new).await, 2);

    // A second key next to the new one, then revoked (twice: the same answer).
    let ci = admin
        .create_api_key(pb::CreateApiKeyRequest {
            account_id: account.clone(),
            label: "ci".into(),
        })
        .await
        .unwrap()
        .into_inner();
    let ci_id = ci.key.as_ref().unwrap().key_id.clone();
    assert_eq!(ci.key.unwrap().label, "ci");
    assert!(usage_code(&t, &ci.api_key).await.is_ok());
    assert!(usage_code(&t, &new_key).await.is_ok());
    let revoke = pb::RevokeApiKeyRequest {
        account_id: account.clone(),
        key_id: ci_id.clone(),
    };
    let first = admin
        .revoke_api_key(revoke.clone())
        .await
        .unwrap()
        .into_inner();
    let again = admin.revoke_api_key(revoke).await.unwrap().into_inner();
    assert!(first.revoked_at_ms.is_some());
    assert_eq!(again.revoked_at_ms, first.revoked_at_ms);
    assert_revoked(usage_code(&t, &ci.api_key).await);
    assert!(usage_code(&t, &new_key).await.is_ok());

    let keys = list(&mut admin, &account).await;
    let view: Vec<(String, String, bool)> = keys
        .iter()
        .map(|k| (k.key_id.clone(), k.label.clone(), k.revoked_at_ms.is_some()))
        .collect();
    assert_eq!(
        view,
        vec![
            (old_id.clone(), "initial".into(), true),
            (new_id.clone(), "initial".into(), false),
            (ci_id.clone(), "ci".into(), true),
        ]
    );

    // Errors: a revoked key cannot be rotated; unknown accounts and keys are not found.
    let e = admin
        .rotate_api_key(pb::RotateApiKeyRequest {
            account_id: account.clone(),
            key_id: old_id.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    let e = admin
        .list_api_keys(pb::ListApiKeysRequest {
            account_id: "acc_nobody".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound, "{e:?}");
    let e = admin
        .revoke_api_key(pb::RevokeApiKeyRequest {
            account_id: account.clone(),
            key_id: "key_nothing".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound, "{e:?}");

    // An account key may not manage keys, not even its own account's.
    let mut as_account = admin_with(&t, &new_key).await;
    let denied = [
        as_account
            .create_api_key(pb::CreateApiKeyRequest {
                account_id: account.clone(),
                label: String::new(),
            })
            .await
            .map(|_| ()),
        as_account
            .list_api_keys(pb::ListApiKeysRequest {
                account_id: account.clone(),
            })
            .await
            .map(|_| ()),
        as_account
            .revoke_api_key(pb::RevokeApiKeyRequest {
                account_id: account.clone(),
                key_id: new_id.clone(),
            })
            .await
            .map(|_| ()),
        as_account
            .rotate_api_key(pb::RotateApiKeyRequest {
                account_id: account.clone(),
                key_id: new_id.clone(),
            })
            .await
            .map(|_| ()),
    ];
    for r in denied {
        assert_eq!(r.unwrap_err().code(), Code::PermissionDenied);
    }
    assert!(usage_code(&t, &new_key).await.is_ok());

    // After a restart: the new key works, the revoked ones stay revoked, the listing is the same.
    t.restart().await;
    assert!(usage_code(&t, &new_key).await.is_ok());
    assert_revoked(usage_code(&t, &old_key).await);
    assert_revoked(usage_code(&t, &ci.api_key).await);
    let mut admin = t.admin().await;
    assert_eq!(list(&mut admin, &account).await, keys);
}

/// Asserts success and returns the body.
fn ok(got: (StatusCode, Value)) -> Value {
    assert_eq!(got.0, StatusCode::OK, "{}", got.1);
    got.1
}

fn assert_error(got: &(StatusCode, Value), status: u16, code: &str) {
    assert_eq!(got.0.as_u16(), status, "{}", got.1);
    assert_eq!(got.1["error"]["code"], code, "{}", got.1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_rotation_and_revocation_take_effect_at_once_and_survive_a_restart() {
    let mut t = TestServer::start().await;
    let h = Http::new(&t);
    let admin = t.server().admin_key().to_owned();
    let created = ok(h
        .post(
            "/v1/admin/accounts",
            Some(&admin),
            &json!({"name": "bob", "budget": 100}),
        )
        .await);
    let account = s(&created["account"]["account_id"]);
    let (old_key, old_id) = (s(&created["api_key"]), s(&created["key_id"]));
    let keys_path = format!("/v1/admin/accounts/{account}/keys");
    assert!(h.get("/v1/usage", Some(&old_key)).await.0.is_success());

    let rotated = ok(h
        .post_empty(&format!("{keys_path}/{old_id}/rotate"), Some(&admin))
        .await);
    let new_key = s(&rotated["api_key"]);
    let new_id = s(&rotated["key"]["key_id"]);
    assert_eq!(s(&rotated["revoked"]["key_id"]), old_id);
    assert!(rotated["revoked"]["revoked_at_ms"].is_i64());
    assert!(rotated["key"]["revoked_at_ms"].is_null());

    let refused = h.get("/v1/usage", Some(&old_key)).await;
    assert_error(&refused, 401, "unauthenticated");
    assert!(s(&refused.1["error"]["message"]).contains("revoked"));
    assert!(h.get("/v1/usage", Some(&new_key)).await.0.is_success());

    // Create, then revoke (idempotent), a labelled key.
    let ci = ok(h
        .post(&keys_path, Some(&admin), &json!({"label": "ci"}))
        .await);
    let (ci_key, ci_id) = (s(&ci["api_key"]), s(&ci["key"]["key_id"]));
    assert_eq!(ci["key"]["label"], "ci");
    assert!(h.get("/v1/usage", Some(&ci_key)).await.0.is_success());
    let revoke = format!("{keys_path}/{ci_id}/revoke");
    let first = ok(h.post_empty(&revoke, Some(&admin)).await);
    let again = ok(h.post_empty(&revoke, Some(&admin)).await);
    assert!(first["revoked_at_ms"].is_i64());
    assert_eq!(first, again);
    assert_error(
        &h.get("/v1/usage", Some(&ci_key)).await,
        401,
        "unauthenticated",
    );

    let listed = ok(h.get(&keys_path, Some(&admin)).await);
    let keys = listed["keys"].as_array().unwrap().clone();
    let view: Vec<(String, bool)> = keys
        .iter()
        .map(|k| (s(&k["key_id"]), k["revoked_at_ms"].is_i64()))
        .collect();
    assert_eq!(
        view,
        vec![
            (old_id.clone(), true),
            (new_id.clone(), false),
            (ci_id.clone(), true)
        ]
    );
    // Listings never carry a key or its hash.
    for k in &keys {
        let fields: Vec<&str> = k.as_object().unwrap().keys().map(String::as_str).collect();
        assert!(
            !fields.iter().any(|f| f.contains("hash") || *f == "api_key"),
            "{k}"
        );
    }

    // Errors: an account key is refused (403), unknown accounts and keys are 404, a revoked
    // key cannot be rotated (400), a malformed body is 400.
    for got in [
        h.get(&keys_path, Some(&new_key)).await,
        h.post(&keys_path, Some(&new_key), &json!({})).await,
        h.post_empty(&format!("{keys_path}/{new_id}/revoke"), Some(&new_key))
            .await,
        h.post_empty(&format!("{keys_path}/{new_id}/rotate"), Some(&new_key))
            .await,
    ] {
        assert_error(&got, 403, "permission_denied");
    }
    assert_error(
        &h.get("/v1/admin/accounts/acc_nobody/keys", Some(&admin))
            .await,
        404,
        "not_found",
    );
    assert_error(
        &h.post_empty(&format!("{keys_path}/key_nothing/revoke"), Some(&admin))
            .await,
        404,
        "not_found",
    );
    assert_error(
        &h.post_empty(&format!("{keys_path}/{old_id}/rotate"), Some(&admin))
            .await,
        400,
        "invalid_argument",
    );
    let bad = h
        .post(&keys_path, Some(&admin), &json!({"name": "typo"}))
        .await;
    assert_eq!(bad.0, StatusCode::BAD_REQUEST, "{}", bad.1);
    assert!(h.get("/v1/usage", Some(&new_key)).await.0.is_success());

    t.restart().await;
    let h = Http::new(&t);
    assert!(h.get("/v1/usage", Some(&new_key)).await.0.is_success());
    assert_error(
        &h.get("/v1/usage", Some(&old_key)).await,
        401,
        "unauthenticated",
    );
    assert_error(
        &h.get("/v1/usage", Some(&ci_key)).await,
        401,
        "unauthenticated",
    );
    let listed_again = ok(h.get(&keys_path, Some(&admin)).await);
    assert_eq!(listed_again["keys"], json!(keys));
}

#[test]
fn repeated_unknown_and_revoked_keys_are_refused_without_reading_the_ledger_again() {
    // The lookup counter is process-wide and other tests authenticate concurrently: exact counts
    // need a process where this test is alone.
    crate::harness::alone(
        concat!(
            module_path!(),
            "::repeated_unknown_and_revoked_keys_are_refused_without_reading_the_ledger_again"
        ),
        spray_keys,
    );
}

/// Ledger reads of authentication with `result` in a scrape.
fn key_lookups(scrape: &str, result: &str) -> f64 {
    crate::harness::samples(scrape)
        .iter()
        .filter(|s| {
            s.name == stagger_server::metrics::KEY_LOOKUPS
                && s.labels.get("result").map(String::as_str) == Some(result)
        })
        .map(|s| s.value)
        .sum()
}

async fn spray_keys() {
    use std::time::Instant;

    use crate::harness::scrape;

    let t = TestServer::start().await;
    let (account, key) = t.account("sprayed", 10).await;
    let mut admin = t.admin().await;
    let doomed = admin
        .create_api_key(pb::CreateApiKeyRequest {
            account_id: account.clone(),
            label: "doomed".into(),
        })
        .await
        .unwrap()
        .into_inner();
    admin
        .revoke_api_key(pb::RevokeApiKeyRequest {
            account_id: account.clone(),
            key_id: doomed.key.unwrap().key_id,
        })
        .await
        .unwrap();
    let before = scrape(t.server()).await;
    let started = Instant::now();

    // 20 keys nobody issued, each sent 25 times over HTTP and 5 times over gRPC, and the revoked
    // key 50 times: every request refused, each with its reason.
    let http = reqwest::Client::new();
    let base = t.server().http_url();
    let unknown: Vec<String> = (0..20)
        .map(|i| format!("stg_never_issued_{i:02}"))
        .collect();
    let mut requests = 0;
    for _ in 0..25 {
        for k in unknown.iter().chain([&doomed.api_key, &doomed.api_key]) {
            let r = http
                .get(format!("{base}/v1/usage"))
                .bearer_auth(k)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
            let body: Value = r.json().await.unwrap();
            let says = if k == &doomed.api_key {
                "revoked"
            } else {
                "unknown"
            };
            let message = body["error"]["message"].as_str().unwrap();
            assert!(message.contains(says), "{body}");
            requests += 1;
        }
    }
    for k in &unknown {
        for _ in 0..5 {
            let e = usage_code(&t, k).await.unwrap_err();
            assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");
            requests += 1;
        }
    }
    // The account's own key still works, read once from the ledger and then from the key cache.
    for _ in 0..10 {
        usage_code(&t, &key).await.unwrap();
    }
    let elapsed = started.elapsed();
    let after = scrape(t.server()).await;
    let read = |result: &str| key_lookups(&after, result) - key_lookups(&before, result);

    // One ledger read per key and per TTL window the spray lasted (one window on any machine that
    // is not stalled for seconds).
    let windows = 1.0
        + (elapsed.as_secs_f64() / stagger_server::service::NEGATIVE_KEY_CACHE_TTL.as_secs_f64())
            .floor();
    let (unknown_reads, revoked_reads, live_reads) =
        (read("unknown"), read("revoked"), read("live"));
    assert!(
        (20.0..=20.0 * windows).contains(&unknown_reads),
        "{unknown_reads} ledger reads for 20 unknown keys in {elapsed:?}"
    );
    assert!(
        (1.0..=windows).contains(&revoked_reads),
        "{revoked_reads} ledger reads for one revoked key in {elapsed:?}"
    );
    assert!(
        (1.0..=windows).contains(&live_reads),
        "{live_reads} ledger reads for one live key in {elapsed:?}"
    );
    eprintln!(
        "{requests} refused requests in {elapsed:?}: {unknown_reads} ledger reads for 20 unknown \
         keys, {revoked_reads} for the revoked one; {live_reads} for the live key's 10 requests"
    );
}
