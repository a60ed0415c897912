//! What one account may make the server do, over both transports: its request rate (429 with
//! `Retry-After` over HTTP, RESOURCE_EXHAUSTED with the delay in metadata over gRPC, nothing
//! charged), demonstrations bounded by what it can pay for, its runs paged, and `/metrics` closed
//! when the server is configured so.

use reqwest::StatusCode;
use serde_json::{Value, json};
use stagger_proto::v1 as pb;

use crate::harness::{TestServer, cartpole_states};

async fn get(
    t: &TestServer,
    path: &str,
    key: Option<&str>,
) -> (StatusCode, reqwest::header::HeaderMap, String) {
    let mut req = reqwest::Client::new().get(format!("{}{path}", t.server().http_url()));
    if let Some(k) = key {
        req = req.bearer_auth(k);
    }
    let resp = req.send().await.expect("request is sent");
    let (status, headers) = (resp.status(), resp.headers().clone());
    (status, headers, resp.text().await.expect("body"))
}

async fn post(t: &TestServer, path: &str, key: &str, body: &Value) -> (StatusCode, Value) {
    let resp = reqwest::Client::new()
        .post(format!("{}{path}", t.server().http_url()))
        .bearer_auth(key)
        .json(body)
        .send()
        .await
        .expect("request is sent");
    let status = resp.status();
    (status, resp.json().await.expect("JSON body"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_account_over_its_rate_is_told_when_to_retry_on_both_transports_and_not_charged() {
    // One request per second after a burst of four: the test's requests come far faster.
    let t = TestServer::start_with(|c| {
        c.limits.rate_per_sec = 1;
        c.limits.rate_burst = 4;
    })
    .await;
    let (_, key) = t.account("a", 1_000).await;
    let (_, other) = t.account("b", 1_000).await;
    let (status, run) = post(&t, "/v1/runs", &key, &json!({"expert": "cartpole"})).await;
    assert_eq!(status, StatusCode::OK, "{run}");
    let run_id = run["run_id"].as_str().unwrap().to_owned();

    // HTTP: annotate until refused; the refusal is a 429 with a Retry-After in whole seconds.
    let mut charged = 0u64;
    let mut refused = None;
    for i in 0..10 {
        let body = json!({"idempotency_key": format!("h{i}"), "states": cartpole_states(1, i)});
        let (status, v) = post(&t, &format!("/v1/runs/{run_id}/annotate"), &key, &body).await;
        if status == StatusCode::OK {
            charged += v["charged"].as_u64().unwrap();
            continue;
        }
        refused = Some((status, v));
        break;
    }
    let (status, v) = refused.expect("the rate limit refused a request");
    assert_eq!(status, StatusCode::TOO_MANY_REQUESTS, "{v}");
    assert_eq!(v["error"]["code"], "rate_limited", "{v}");
    // (A slow machine may see a token come back between two requests: ask until refused.)
    let mut retry_after = None;
    for _ in 0..10 {
        let (status, headers, _) = get(&t, "/v1/usage", Some(&key)).await;
        if status == StatusCode::TOO_MANY_REQUESTS {
            retry_after = Some(
                headers["retry-after"]
                    .to_str()
                    .unwrap()
                    .parse::<u64>()
                    .unwrap(),
            );
            break;
        }
    }
    let retry = retry_after.expect("a read is refused too");
    assert!((1..=2).contains(&retry), "{retry}");

    // gRPC: the same account is refused, with the delay in milliseconds.
    let mut client = t.client(Some(&key)).await;
    let mut refused = None;
    for i in 0..10 {
        let r = client
            .annotate(pb::AnnotateRequest {
                run_id: run_id.clone(),
                idempotency_key: format!("g{i}"),
                states: cartpole_states(1, 99 + i)
                    .into_iter()
                    .map(pb::State::from)
                    .collect(),
            })
            .await;
        match r {
            Ok(a) => charged += a.into_inner().charged,
            Err(e) => {
                refused = Some(e);
                break;
            }
        }
    }
    let e = refused.expect("the rate limit refused a gRPC call");
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
    assert_eq!(e.metadata().get("x-stagger-error").unwrap(), "rate_limited");
    let ms: u64 = e
        .metadata()
        .get("x-stagger-retry-after-ms")
        .expect("a retry delay")
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((1..=1000).contains(&ms), "{ms}");

    // Another account has its own rate; the admin has none.
    let (status, _, body) = get(&t, "/v1/usage", Some(&other)).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let admin = t.server().admin_key().to_owned();
    for _ in 0..20 {
        let (status, _, body) = get(&t, "/v1/admin/accounts", Some(&admin)).await;
        assert_eq!(status, StatusCode::OK, "{body}");
    }
    // Only the answered requests were charged.
    let (_, _, accounts) = get(&t, "/v1/admin/accounts", Some(&admin)).await;
    let accounts: Value = serde_json::from_str(&accounts).unwrap();
    let spent: u64 = accounts["accounts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["spent"].as_u64().unwrap())
        .sum();
    assert!(charged > 0);
    assert_eq!(spent, charged);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_demonstration_is_rolled_out_no_further_than_the_budget_pays_for() {
    let t = TestServer::start().await;
    let (_, key) = t.account("a", 50).await;
    let (_, run) = post(&t, "/v1/runs", &key, &json!({"expert": "cartpole"})).await;
    let run_id = run["run_id"].as_str().unwrap().to_owned();
    // Ten cartpole episodes deliver 5,000 states; 50 credits pass the least-cost check (one state
    // per episode) but pay for 50 states.
    let body = json!({"idempotency_key": "d", "episodes": 10, "seed": 1});
    let (status, v) = post(&t, &format!("/v1/runs/{run_id}/demonstrate"), &key, &body).await;
    assert_eq!(status, StatusCode::PAYMENT_REQUIRED, "{v}");
    assert_eq!(v["error"]["code"], "budget_exhausted");
    assert!(
        v["error"]["message"].as_str().unwrap().contains("costs 51"),
        "{v}"
    );
    // The refusal names the 51st state: the rollout stopped there, not after 5,000.
    let (_, _, usage) = get(&t, "/v1/usage", Some(&key)).await;
    let usage: Value = serde_json::from_str(&usage).unwrap();
    assert_eq!(usage["spent"], 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_runs_of_an_account_are_paged_over_http() {
    let t = TestServer::start().await;
    let (account, key) = t.account("a", 10).await;
    let mut opened = Vec::new();
    for i in 0..5 {
        let (_, run) = post(
            &t,
            "/v1/runs",
            &key,
            &json!({"expert": "cartpole", "label": format!("r{i}")}),
        )
        .await;
        opened.push(run["run_id"].as_str().unwrap().to_owned());
    }
    let mut seen = Vec::new();
    let mut path = format!("/v1/dashboard/accounts/{account}/runs?limit=2");
    loop {
        let (status, _, body) = get(&t, &path, Some(&key)).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        let page: Value = serde_json::from_str(&body).unwrap();
        let runs = page["runs"].as_array().unwrap();
        assert!(runs.len() <= 2);
        seen.extend(
            runs.iter()
                .map(|r| r["run_id"].as_str().unwrap().to_owned()),
        );
        match page["next_after"].as_str() {
            Some(next) => {
                path = format!("/v1/dashboard/accounts/{account}/runs?limit=2&after={next}")
            }
            None => break,
        }
    }
    // Each run once (runs opened in the same millisecond are ordered by id, not by opening).
    let (mut seen, mut opened) = (seen, opened);
    seen.sort();
    opened.sort();
    assert_eq!(seen, opened);
    for (bad, want) in [
        ("limit=0", StatusCode::BAD_REQUEST),
        ("limit=5000", StatusCode::BAD_REQUEST),
        ("colour=red", StatusCode::BAD_REQUEST),
        // A cursor that is no run of the account names nothing.
        ("after=run_unknown", StatusCode::NOT_FOUND),
    ] {
        let (status, _, body) = get(
            &t,
            &format!("/v1/dashboard/accounts/{account}/runs?{bad}"),
            Some(&key),
        )
        .await;
        assert_eq!(status, want, "{bad}: {body}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_can_be_restricted_to_the_admin() {
    let open = TestServer::start().await;
    open.account("a", 1).await;
    let (status, _, body) = get(&open, "/metrics", None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(body.contains("stagger_"), "{body}");

    let closed = TestServer::start_with(|c| c.public_metrics = false).await;
    let (_, key) = closed.account("a", 1).await;
    assert_eq!(
        get(&closed, "/metrics", None).await.0,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        get(&closed, "/metrics", Some(&key)).await.0,
        StatusCode::FORBIDDEN
    );
    let admin = closed.server().admin_key().to_owned();
    let (status, _, body) = get(&closed, "/metrics", Some(&admin)).await;
    assert_eq!(status, StatusCode::OK);
    assert!(body.contains("stagger_"), "{body}");
}
