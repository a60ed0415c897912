//! The annotation server over real HTTP/JSON on loopback (reqwest), with the real built-in experts
//! and a real SQLite ledger: the same operations and charges as gRPC, every error status with its
//! JSON body and no charge, dashboard numbers equal to the ledger, `/metrics`, `/openapi.json`.

use std::collections::HashSet;

use futures::StreamExt;
use reqwest::StatusCode;
use serde_json::{Value, json};
use stagger_core::Action;
use stagger_core::registry;
use stagger_proto::v1 as pb;

use crate::harness::{Http, TestServer, cartpole_states, s};

fn u(v: &Value) -> u64 {
    v.as_u64()
        .unwrap_or_else(|| panic!("not an unsigned integer: {v}"))
}

fn json_action(v: &Value) -> Action {
    serde_json::from_value(v.clone()).expect("an action")
}

fn pb_action(a: &pb::Action) -> Action {
    match a.kind.as_ref().expect("action kind") {
        pb::action::Kind::Discrete(i) => Action::Discrete(*i as usize),
        pb::action::Kind::Continuous(c) => Action::Continuous(c.values.clone()),
    }
}

/// Asserts an error response: status, JSON shape and code.
fn assert_error(got: &(StatusCode, Value), status: u16, code: &str) {
    let (s, v) = got;
    assert_eq!(s.as_u16(), status, "{v}");
    assert_eq!(v["error"]["code"], code, "{v}");
    assert!(
        !v["error"]["message"]
            .as_str()
            .unwrap_or_default()
            .is_empty(),
        "{v}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_serves_the_same_operations_and_charges_as_grpc() {
    let t = TestServer::start_with(|c| c.prices.interactive = 2).await;
    let h = Http::new(&t);
    let admin = t.server().admin_key().to_owned();
    let (_, hkey) = h.account(&admin, "over-http", 100_000).await;
    let (_, gkey) = t.account("over-grpc", 100_000).await;

    let catalog = h.ok_get("/v1/catalog", &hkey).await;
    let cp = catalog["experts"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["name"] == "cartpole")
        .expect("cartpole expert");
    assert_eq!(
        cp["default_prices"],
        json!({"offline": 1, "interactive": 2})
    );
    assert_eq!(cp["reference_return"], json!(500.0));
    assert_eq!(cp["observation_space"]["type"], "box");
    // JSON has no infinity; cartpole's bounds are finite (f32::MAX), so all are numbers.
    assert_eq!(cp["observation_space"]["low"].as_array().unwrap().len(), 4);

    let hrun = h.open(&hkey, "cartpole", None).await;
    let mut g = t.client(Some(&gkey)).await;
    let grun = g
        .open_run(pb::OpenRunRequest {
            expert: "cartpole".into(),
            environment: String::new(),
            budget_cap: None,
            label: "grpc twin".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .run_id;

    // Interactive: the same states give the same labels and the same charge on both transports.
    let states = cartpole_states(9, 5);
    let ha = h
        .ok_post(
            &format!("/v1/runs/{hrun}/annotate"),
            &hkey,
            &json!({"idempotency_key": "a1", "states": states}),
        )
        .await;
    let ga = g
        .annotate(pb::AnnotateRequest {
            run_id: grun.clone(),
            idempotency_key: "a1".into(),
            states: stagger_proto::convert::states(&states),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(u(&ha["charged"]), 18);
    assert_eq!(ha["charged"].as_u64(), Some(ga.charged));
    let h_actions: Vec<Action> = ha["actions"]
        .as_array()
        .unwrap()
        .iter()
        .map(json_action)
        .collect();
    let g_actions: Vec<Action> = ga.actions.iter().map(pb_action).collect();
    assert_eq!(h_actions, g_actions);
    let expert = registry::make_expert("cartpole").unwrap();
    let want: Vec<Action> = states.iter().map(|s| expert.act(s)).collect();
    assert_eq!(h_actions, want);

    // A replay over HTTP returns the same labels and charges nothing more.
    let again = h
        .ok_post(
            &format!("/v1/runs/{hrun}/annotate"),
            &hkey,
            &json!({"idempotency_key": "a1", "states": states}),
        )
        .await;
    assert_eq!(again["replayed"], true);
    assert_eq!(again["actions"], ha["actions"]);

    // Offline: the same seed gives the same trajectories and the same charge.
    let hd = h
        .ok_post(
            &format!("/v1/runs/{hrun}/demonstrate"),
            &hkey,
            &json!({"idempotency_key": "d1", "episodes": 2, "seed": 42}),
        )
        .await;
    let mut stream = g
        .demonstrate(pb::DemonstrateRequest {
            every: 0,
            run_id: grun.clone(),
            idempotency_key: "d1".into(),
            episodes: 2,
            seed: 42,
            mode: pb::DemonstrationMode::Full as i32,
        })
        .await
        .unwrap()
        .into_inner();
    let mut gd = Vec::new();
    while let Some(tr) = stream.next().await {
        gd.push(tr.unwrap());
    }
    let htr = hd["trajectories"].as_array().unwrap();
    assert_eq!(htr.len(), 2);
    assert_eq!(gd.len(), 2);
    let mut delivered = 0;
    for (ht, gt) in htr.iter().zip(&gd) {
        let steps = ht["steps"].as_array().unwrap();
        assert_eq!(steps.len(), gt.steps.len());
        assert_eq!(u(&ht["env_seed"]), gt.env_seed);
        for (hs, gs) in steps.iter().zip(&gt.steps) {
            let state: Vec<f32> = serde_json::from_value(hs["state"].clone()).unwrap();
            assert_eq!(&state, &gs.state.as_ref().unwrap().values);
            assert_eq!(json_action(&hs["action"]), expert.act(&state));
        }
        delivered += steps.len() as u64;
    }
    assert_eq!(u(&hd["charged"]), delivered);

    // Usage agrees across transports and with what was delivered.
    let hu = h.usage(&hkey, &hrun).await;
    let gu = g
        .get_usage(pb::GetUsageRequest {
            run_id: grun.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(u(&hu["spent"]), 18 + delivered);
    assert_eq!(u(&hu["spent"]), gu.spent);
    assert_eq!(u(&hu["interactive_count"]), 9);
    assert_eq!(u(&hu["offline_count"]), delivered);
    assert_eq!(u(&hu["offline_cost"]), gu.offline_cost);
    let account = h.ok_get("/v1/usage", &hkey).await;
    assert_eq!(u(&account["remaining"]), 100_000 - 18 - delivered);

    // get and close; a closed run refuses charges with 409 and charges nothing.
    let got = h.ok_get(&format!("/v1/runs/{hrun}"), &hkey).await;
    assert_eq!(got["prices"], json!({"offline": 1, "interactive": 2}));
    assert_eq!(got["environment"], "cartpole");
    let closed = h
        .ok_post(&format!("/v1/runs/{hrun}/close"), &hkey, &json!({}))
        .await;
    assert_eq!(closed["closed"], true);
    let refused = h
        .post(
            &format!("/v1/runs/{hrun}/annotate"),
            Some(&hkey),
            &json!({"idempotency_key": "after-close", "states": [states[0]]}),
        )
        .await;
    assert_error(&refused, 409, "run_closed");
    assert_eq!(h.usage(&hkey, &hrun).await["spent"], hu["spent"]);

    // Admin over HTTP: top up once per key, list accounts.
    let accounts = h.ok_get("/v1/admin/accounts", &admin).await;
    let mine = accounts["accounts"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["name"] == "over-http")
        .unwrap()
        .clone();
    let id = s(&mine["account_id"]);
    for _ in 0..2 {
        let a = h
            .ok_post(
                &format!("/v1/admin/accounts/{id}/top-up"),
                &admin,
                &json!({"amount": 500, "idempotency_key": "topup-1"}),
            )
            .await;
        assert_eq!(u(&a["budget"]), 100_500);
    }
    assert_eq!(accounts["accounts"].as_array().unwrap().len(), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_error_has_its_status_and_json_body_and_charges_nothing() {
    let t = TestServer::start_with(|c| {
        c.limits.max_batch = 8;
        c.limits.max_message_bytes = 4096;
    })
    .await;
    let h = Http::new(&t);
    let admin = t.server().admin_key().to_owned();
    let (_, key) = h.account(&admin, "alice", 20).await;
    let (_, other) = h.account(&admin, "mallory", 20).await;
    let run = h.open(&key, "cartpole", None).await;
    let path = format!("/v1/runs/{run}/annotate");
    let good = cartpole_states(1, 3).remove(0);

    // Malformed JSON, a missing field, a wrong type: 400 in the error shape.
    assert_error(
        &h.post_raw(
            &path,
            Some(&key),
            "{\"idempotency_key\": \"k\", \"states\": [[".into(),
        )
        .await,
        400,
        "malformed_request",
    );
    assert_error(
        &h.post(&path, Some(&key), &json!({"states": [good]})).await,
        400,
        "malformed_request",
    );
    // NaN cannot be a JSON number; as a string it is refused.
    assert_error(
        &h.post_raw(
            &path,
            Some(&key),
            r#"{"idempotency_key":"k","states":[[0.0,"NaN",0.0,0.0]]}"#.into(),
        )
        .await,
        400,
        "malformed_request",
    );
    // Beyond f64: the JSON parser refuses it.
    assert_error(
        &h.post_raw(
            &path,
            Some(&key),
            r#"{"idempotency_key":"k","states":[[0.0,1e400,0.0,0.0]]}"#.into(),
        )
        .await,
        400,
        "malformed_request",
    );
    // Beyond f32 but within f64: serde_json either refuses it while parsing ("number out of range",
    // with its `float_roundtrip` feature, which `cargo test --workspace` unifies in) or rounds it to
    // infinity, which the space check refuses. Both are a 400 naming the problem, and neither charges.
    let inf = h
        .post_raw(
            &path,
            Some(&key),
            r#"{"idempotency_key":"k","states":[[0.0,1e39,0.0,0.0]]}"#.into(),
        )
        .await;
    let message = inf.1["error"]["message"].as_str().unwrap_or_default();
    match inf.1["error"]["code"].as_str() {
        Some("malformed_request") => {
            assert_error(&inf, 400, "malformed_request");
            assert!(message.contains("out of range"), "{}", inf.1);
        }
        _ => {
            assert_error(&inf, 400, "invalid_argument");
            assert!(message.contains("not finite"), "{}", inf.1);
        }
    }
    // Wrong length and out of bounds: the space check.
    let short = h
        .post(
            &path,
            Some(&key),
            &json!({"idempotency_key": "k", "states": [[0.1, 0.2]]}),
        )
        .await;
    assert_error(&short, 400, "invalid_argument");
    assert!(
        short.1["error"]["message"]
            .as_str()
            .unwrap()
            .contains("wrong length")
    );
    let outside = h
        .post(
            &path,
            Some(&key),
            &json!({"idempotency_key": "k", "states": [[100.0, 0.0, 0.0, 0.0]]}),
        )
        .await;
    assert_error(&outside, 400, "invalid_argument");
    assert!(
        outside.1["error"]["message"]
            .as_str()
            .unwrap()
            .contains("outside")
    );
    // Unsupported media type.
    let (st, v) = h
        .send(
            h.client
                .post(format!("{}{path}", h.base))
                .header("content-type", "text/plain")
                .body("{}"),
            Some(&key),
        )
        .await;
    assert_eq!(st.as_u16(), 415, "{v}");
    assert_eq!(v["error"]["code"], "unsupported_media_type");

    // 401 without a key and with a wrong key; 403 for another account's run and for admin routes.
    let body = json!({"idempotency_key": "k", "states": [good]});
    assert_error(&h.post(&path, None, &body).await, 401, "unauthenticated");
    assert_error(
        &h.post(&path, Some("stg_not-a-key"), &body).await,
        401,
        "unauthenticated",
    );
    assert_error(
        &h.post(&path, Some(&other), &body).await,
        403,
        "permission_denied",
    );
    assert_error(
        &h.get(&format!("/v1/runs/{run}"), Some(&other)).await,
        403,
        "permission_denied",
    );
    assert_error(
        &h.get("/v1/admin/accounts", Some(&key)).await,
        403,
        "permission_denied",
    );
    // 404 for an unknown run and an unknown expert; unknown routes keep the error shape.
    assert_error(
        &h.post("/v1/runs/run_missing/annotate", Some(&key), &body)
            .await,
        404,
        "not_found",
    );
    assert_error(
        &h.post("/v1/runs", Some(&key), &json!({"expert": "no-such-expert"}))
            .await,
        404,
        "not_found",
    );
    assert_error(
        &h.get("/v1/nothing-here", Some(&key)).await,
        404,
        "no_route",
    );
    assert_error(&h.get(&path, Some(&key)).await, 405, "method_not_allowed");

    // 413: a batch over max_batch, and a body over max_message_bytes.
    assert_error(
        &h.post(
            &path,
            Some(&key),
            &json!({"idempotency_key": "k", "states": vec![good.clone(); 9]}),
        )
        .await,
        413,
        "payload_too_large",
    );
    let huge = format!(
        r#"{{"idempotency_key":"k","states":[[{}]]}}"#,
        vec!["0.0"; 2000].join(",")
    );
    assert_error(
        &h.post_raw(&path, Some(&key), huge).await,
        413,
        "payload_too_large",
    );

    // Nothing so far was charged.
    assert_eq!(u(&h.usage(&key, &run).await["spent"]), 0);

    // 402: over the budget (20 credits at price 1), nothing charged.
    assert_error(
        &h.post(
            &format!("/v1/runs/{run}/demonstrate"),
            Some(&key),
            &json!({"idempotency_key": "big-demo", "episodes": 5, "seed": 1}),
        )
        .await,
        402,
        "budget_exhausted",
    );
    assert_eq!(u(&h.usage(&key, &run).await["spent"]), 0);

    // 422: a key reused with another payload; only the first request is charged.
    let first = h
        .ok_post(
            &path,
            &key,
            &json!({"idempotency_key": "once", "states": [good]}),
        )
        .await;
    assert_eq!(u(&first["charged"]), 1);
    let mut changed = good.clone();
    changed[0] += 0.01;
    assert_error(
        &h.post(
            &path,
            Some(&key),
            &json!({"idempotency_key": "once", "states": [changed]}),
        )
        .await,
        422,
        "idempotency_mismatch",
    );
    assert_eq!(u(&h.usage(&key, &run).await["spent"]), 1);

    // 400 for bad demonstrate parameters and a bad dashboard query.
    assert_error(
        &h.post(
            &format!("/v1/runs/{run}/demonstrate"),
            Some(&key),
            &json!({"idempotency_key": "zero", "episodes": 0, "seed": 1}),
        )
        .await,
        400,
        "invalid_argument",
    );
    assert_error(
        &h.get("/v1/dashboard/series?bucket=5parsecs", Some(&key))
            .await,
        400,
        "malformed_request",
    );
    assert_error(
        &h.get(
            &format!("/v1/dashboard/runs/{run}/entries?limit=0"),
            Some(&key),
        )
        .await,
        400,
        "invalid_argument",
    );
    // Either order takes both bounds: the other order's cursor is where the pages end.
    let all = h
        .ok_get(&format!("/v1/dashboard/runs/{run}/entries"), &key)
        .await;
    let first = all["entries"][0]["entry_id"].as_u64().expect("an entry");
    for (bounds, kept) in [
        (format!("before={first}"), 0),
        (format!("before={}", first + 1), 1),
        (format!("order=newest&after={first}"), 0),
        (format!("order=newest&after={}", first - 1), 1),
    ] {
        let page = h
            .ok_get(&format!("/v1/dashboard/runs/{run}/entries?{bounds}"), &key)
            .await;
        assert_eq!(
            page["entries"].as_array().unwrap().len(),
            kept,
            "{bounds}: {page}"
        );
    }
    assert_error(
        &h.get(
            &format!("/v1/dashboard/runs/{run}/entries?order=sideways"),
            Some(&key),
        )
        .await,
        400,
        "malformed_request",
    );
    assert_eq!(u(&h.usage(&key, &run).await["spent"]), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_key_in_flight_is_refused_with_409_and_charged_once() {
    let t = TestServer::start().await;
    let h = Http::new(&t);
    let admin = t.server().admin_key().to_owned();
    let (_, key) = h.account(&admin, "racer", 10_000_000).await;
    let run = h.open(&key, "cartpole", None).await;
    let path = format!("/v1/runs/{run}/demonstrate");
    // A long demonstration holds its key while it rolls out; the same request sent meanwhile is
    // refused as in flight (409); once the first has committed, it replays (200) without charge.
    let body = json!({"idempotency_key": "slow", "episodes": 200, "seed": 9});
    let first_done = std::sync::atomic::AtomicBool::new(false);
    let (first, second) = tokio::join!(
        async {
            let r = h.post(&path, Some(&key), &body).await;
            first_done.store(true, std::sync::atomic::Ordering::SeqCst);
            r
        },
        async {
            assert!(
                t.caught_in_flight(|| first_done.load(std::sync::atomic::Ordering::SeqCst))
                    .await,
                "the demonstration ended too soon"
            );
            h.post(&path, Some(&key), &body).await
        }
    );
    assert_error(&second, 409, "in_flight");
    assert_eq!(first.0.as_u16(), 200, "{}", first.1);
    assert_eq!(first.1["replayed"], false);
    let charged = u(&first.1["charged"]);
    assert!(charged > 0);
    let (status, replay) = h.post(&path, Some(&key), &body).await;
    assert_eq!(status.as_u16(), 200, "{replay}");
    assert_eq!(replay["replayed"], true);
    assert_eq!(
        u(&h.usage(&key, &run).await["spent"]),
        charged,
        "charged exactly once"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_integer_written_with_a_zero_fraction_is_that_integer() {
    let t = TestServer::start().await;
    let h = Http::new(&t);
    let admin = t.server().admin_key().to_owned();
    let (acc, key) = h.account(&admin, "floats", 10_000).await;
    let run = h.open(&key, "cartpole", None).await;
    let path = format!("/v1/runs/{run}/demonstrate");
    let first = h
        .ok_post(
            &path,
            &key,
            &json!({"idempotency_key": "d", "episodes": 1, "seed": 7}),
        )
        .await;
    // The same payload (a replay, not a mismatch), whichever way its integers are written.
    let again = h
        .ok_post(
            &path,
            &key,
            &json!({"idempotency_key": "d", "episodes": 1.0, "seed": 7e0}),
        )
        .await;
    assert_eq!(again["replayed"], true, "{again}");
    assert_eq!(
        again["trajectories"][0]["steps"],
        first["trajectories"][0]["steps"]
    );
    let topped = h
        .ok_post(
            &format!("/v1/admin/accounts/{acc}/top-up"),
            &admin,
            &json!({"amount": 2.5e1}),
        )
        .await;
    assert_eq!(u(&topped["budget"]), 10_025);
    // A fraction is no integer, nor is a float past 2^53 (it no longer says which integer).
    for amount in [json!(2.5), json!(9007199254740994.0)] {
        assert_error(
            &h.post(
                &format!("/v1/admin/accounts/{acc}/top-up"),
                Some(&admin),
                &json!({"amount": amount}),
            )
            .await,
            400,
            "malformed_request",
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_numbers_equal_the_ledger() {
    let t = TestServer::start_with(|c| c.prices.interactive = 2).await;
    let h = Http::new(&t);
    let admin = t.server().admin_key().to_owned();
    let (acc, key) = h.account(&admin, "dash", 1_000_000).await;
    let (other_acc, other) = h.account(&admin, "someone-else", 1_000).await;
    let run = h.open(&key, "cartpole", None).await;

    // A mixed run: two demonstrations and 23 interactive batches of varying sizes.
    let mut offline = 0u64;
    let mut interactive = 0u64;
    let mut charges = 0u64;
    for (i, mode) in ["full", "one_state_per_episode"].iter().enumerate() {
        let d = h
            .ok_post(
                &format!("/v1/runs/{run}/demonstrate"),
                &key,
                &json!({"idempotency_key": format!("demo-{i}"), "episodes": 3, "seed": i, "mode": mode}),
            )
            .await;
        offline += u(&d["charged"]);
        charges += 1;
    }
    let states = cartpole_states(200, 17);
    let mut at = 0;
    for i in 0..23 {
        let n = 1 + (i * 7) % 11;
        let batch = &states[at..at + n];
        at += n;
        let a = h
            .ok_post(
                &format!("/v1/runs/{run}/annotate"),
                &key,
                &json!({"idempotency_key": format!("int-{i}"), "states": batch}),
            )
            .await;
        assert_eq!(u(&a["charged"]), 2 * n as u64);
        interactive += u(&a["charged"]);
        charges += 1;
    }
    let spent = offline + interactive;

    // Per run and per account: sums by kind equal the charges.
    let r = h.ok_get(&format!("/v1/dashboard/runs/{run}"), &key).await;
    assert_eq!(r["expert"], "cartpole");
    assert_eq!(r["environment"], "cartpole");
    assert_eq!(u(&r["usage"]["offline_cost"]), offline);
    assert_eq!(u(&r["usage"]["interactive_cost"]), interactive);
    assert_eq!(u(&r["usage"]["interactive_count"]), interactive / 2);
    assert_eq!(u(&r["usage"]["spent"]), spent);
    let a = h
        .ok_get(&format!("/v1/dashboard/accounts/{acc}"), &key)
        .await;
    assert_eq!(u(&a["usage"]["spent"]), spent);
    assert_eq!(u(&a["usage"]["remaining"]), 1_000_000 - spent);
    assert_eq!(u(&a["usage"]["budget"]), 1_000_000);
    assert_eq!(u(&a["run_count"]), 1);
    assert_eq!(u(&a["account"]["spent"]), spent);

    // Ledger entries, paginated by 4: every entry exactly once, sums equal the usage.
    let mut seen = HashSet::new();
    let mut after: Option<u64> = None;
    let (mut off_sum, mut int_sum, mut int_count, mut pages) = (0, 0, 0, 0);
    loop {
        let q = match after {
            Some(a) => format!("/v1/dashboard/runs/{run}/entries?limit=4&after={a}"),
            None => format!("/v1/dashboard/runs/{run}/entries?limit=4"),
        };
        let page = h.ok_get(&q, &key).await;
        pages += 1;
        let entries = page["entries"].as_array().unwrap();
        assert!(entries.len() <= 4);
        for e in entries {
            assert!(seen.insert(u(&e["entry_id"])), "entry seen twice: {e}");
            assert_eq!(e["run_id"], run.as_str());
            assert_eq!(u(&e["amount"]), u(&e["count"]) * u(&e["unit_price"]));
            match e["kind"].as_str().unwrap() {
                "offline" => off_sum += u(&e["amount"]),
                "interactive" => {
                    int_sum += u(&e["amount"]);
                    int_count += u(&e["count"]);
                }
                k => panic!("unknown kind {k}"),
            }
        }
        match page["next_after"].as_u64() {
            Some(n) => after = Some(n),
            None => break,
        }
    }
    assert_eq!(seen.len() as u64, charges);
    assert_eq!(pages, charges.div_ceil(4));
    // Newest first (a dashboard's latest entries), paged back with `before`: every entry once,
    // ids falling.
    let mut newest = Vec::new();
    let mut before: Option<u64> = None;
    loop {
        let q = match before {
            Some(b) => format!("/v1/dashboard/runs/{run}/entries?order=newest&limit=3&before={b}"),
            None => format!("/v1/dashboard/runs/{run}/entries?order=newest&limit=3"),
        };
        let page = h.ok_get(&q, &key).await;
        assert!(page["next_after"].is_null());
        newest.extend(
            page["entries"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| u(&e["entry_id"])),
        );
        match page["next_before"].as_u64() {
            Some(b) => before = Some(b),
            None => break,
        }
    }
    assert_eq!(newest.len() as u64, charges);
    assert!(newest.windows(2).all(|w| w[0] > w[1]), "{newest:?}");
    assert_eq!(newest.iter().copied().collect::<HashSet<_>>(), seen);
    assert_eq!((off_sum, int_sum), (offline, interactive));
    assert_eq!(int_count, u(&r["usage"]["interactive_count"]));

    // The time series sums to what was spent, for any bucket width.
    for bucket in ["1ms", "250ms", "60s", "1d"] {
        let series = h
            .ok_get(
                &format!("/v1/dashboard/series?run_id={run}&bucket={bucket}"),
                &key,
            )
            .await;
        let buckets = series["buckets"].as_array().unwrap();
        assert!(!buckets.is_empty());
        let total: u64 = buckets.iter().map(|b| u(&b["spent"])).sum();
        let off: u64 = buckets.iter().map(|b| u(&b["offline_cost"])).sum();
        assert_eq!(total, spent, "bucket {bucket}");
        assert_eq!(off, offline, "bucket {bucket}");
        assert_eq!(u(&buckets.last().unwrap()["cumulative"]), spent);
        let starts: Vec<i64> = buckets
            .iter()
            .map(|b| b["start_ms"].as_i64().unwrap())
            .collect();
        assert!(starts.windows(2).all(|w| w[0] < w[1]), "oldest first");
    }
    let own = h.ok_get("/v1/dashboard/series?bucket=60s", &key).await;
    let total: u64 = own["buckets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| u(&b["spent"]))
        .sum();
    assert_eq!(total, spent);
    // Empty ids are absent ones, as in the gRPC messages; an empty range has no buckets.
    let empty_ids = h
        .ok_get("/v1/dashboard/series?bucket=60s&run_id=&account_id=", &key)
        .await;
    assert_eq!(empty_ids["buckets"], own["buckets"]);
    for range in ["from_ms=5&to_ms=5", "from_ms=9&to_ms=-9"] {
        let none = h
            .ok_get(&format!("/v1/dashboard/series?run_id={run}&{range}"), &key)
            .await;
        assert_eq!(none["buckets"], json!([]), "{range}");
    }

    // The runs list, and who sees what: an account only itself, the admin everything.
    let runs = h
        .ok_get(&format!("/v1/dashboard/accounts/{acc}/runs"), &key)
        .await;
    assert_eq!(runs["runs"].as_array().unwrap().len(), 1);
    assert_eq!(u(&runs["runs"][0]["usage"]["spent"]), spent);
    let mine = h.ok_get("/v1/dashboard/accounts", &key).await;
    assert_eq!(mine["accounts"].as_array().unwrap().len(), 1);
    assert_eq!(mine["accounts"][0]["account"]["account_id"], acc.as_str());
    let all = h.ok_get("/v1/dashboard/accounts", &admin).await;
    let ids: HashSet<String> = all["accounts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| s(&a["account"]["account_id"]))
        .collect();
    assert_eq!(ids, HashSet::from([acc.clone(), other_acc.clone()]));
    assert_eq!(
        u(&h.ok_get(&format!("/v1/dashboard/runs/{run}"), &admin).await["usage"]["spent"]),
        spent
    );
    for path in [
        format!("/v1/dashboard/accounts/{acc}"),
        format!("/v1/dashboard/accounts/{acc}/runs"),
        format!("/v1/dashboard/runs/{run}"),
        format!("/v1/dashboard/runs/{run}/entries"),
        format!("/v1/dashboard/series?run_id={run}"),
        format!("/v1/dashboard/series?account_id={acc}"),
    ] {
        assert_error(&h.get(&path, Some(&other)).await, 403, "permission_denied");
    }
}

/// The value of one sample line `name{labels} value` whose labels include every `want` pair.
fn sample(text: &str, name: &str, want: &[(&str, &str)]) -> f64 {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let (head, value) = l.rsplit_once(' ')?;
            let (n, labels) = match head.split_once('{') {
                Some((n, rest)) => (n, rest.trim_end_matches('}')),
                None => (head, ""),
            };
            (n == name
                && want
                    .iter()
                    .all(|(k, v)| labels.contains(&format!("{k}=\"{v}\""))))
            .then(|| value.parse::<f64>().ok())
            .flatten()
        })
        .sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_requests_annotations_credits_and_errors() {
    let t = TestServer::start_with(|c| c.prices.interactive = 3).await;
    let h = Http::new(&t);
    let admin = t.server().admin_key().to_owned();
    let (_, key) = h.account(&admin, "metered", 10_000).await;
    let run = h.open(&key, "cartpole", None).await;
    // Other tests of this process share the recorder: compare before and after, at least.
    let before = h.text("/metrics").await;
    let states = cartpole_states(6, 23);
    h.ok_post(
        &format!("/v1/runs/{run}/annotate"),
        &key,
        &json!({"idempotency_key": "m1", "states": states}),
    )
    .await;
    let (st, _) = h.get("/v1/usage", None).await;
    assert_eq!(st.as_u16(), 401);
    let after = h.text("/metrics").await;

    let moved = |name: &str, labels: &[(&str, &str)]| {
        sample(&after, name, labels) - sample(&before, name, labels)
    };
    assert!(moved("stagger_annotations_total", &[("kind", "interactive")]) >= 6.0);
    assert!(moved("stagger_credits_total", &[("kind", "interactive")]) >= 18.0);
    let annotate = [
        ("transport", "http"),
        ("method", "POST /v1/runs/{run_id}/annotate"),
        ("code", "ok"),
    ];
    assert!(moved("stagger_requests_total", &annotate) >= 1.0);
    assert!(
        moved(
            "stagger_errors_total",
            &[("transport", "http"), ("code", "unauthenticated")]
        ) >= 1.0
    );
    // The latency is a histogram with the explicit buckets.
    assert!(after.contains("# TYPE stagger_request_duration_seconds histogram"));
    let count = moved(
        "stagger_request_duration_seconds_count",
        &[
            ("transport", "http"),
            ("method", "POST /v1/runs/{run_id}/annotate"),
        ],
    );
    assert!(count >= 1.0);
    assert!(after.contains("stagger_request_duration_seconds_bucket{"));
    assert!(after.contains("le=\"0.001\""));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_document_parses_and_lists_the_routes() {
    let t = TestServer::start_with(|c| {
        c.limits.max_batch = 123;
        c.limits.max_demo_episodes = 9;
    })
    .await;
    let h = Http::new(&t);
    let text = h.text("/openapi.json").await;
    let doc: Value = serde_json::from_str(&text).expect("the document is JSON");
    assert!(s(&doc["openapi"]).starts_with("3."));
    let paths = doc["paths"].as_object().unwrap();
    for (path, method) in [
        ("/v1/catalog", "get"),
        ("/v1/runs", "post"),
        ("/v1/runs/{run_id}", "get"),
        ("/v1/runs/{run_id}/close", "post"),
        ("/v1/runs/{run_id}/demonstrate", "post"),
        ("/v1/runs/{run_id}/annotate", "post"),
        ("/v1/runs/{run_id}/usage", "get"),
        ("/v1/usage", "get"),
        ("/v1/admin/accounts", "post"),
        ("/v1/admin/accounts", "get"),
        ("/v1/admin/accounts/{account_id}/top-up", "post"),
        ("/v1/dashboard/accounts", "get"),
        ("/v1/dashboard/accounts/{account_id}", "get"),
        ("/v1/dashboard/accounts/{account_id}/runs", "get"),
        ("/v1/dashboard/runs/{run_id}", "get"),
        ("/v1/dashboard/runs/{run_id}/entries", "get"),
        ("/v1/dashboard/series", "get"),
        ("/metrics", "get"),
        ("/healthz", "get"),
        ("/readyz", "get"),
    ] {
        let op = &paths.get(path).unwrap_or_else(|| panic!("{path} missing"))[method];
        assert!(op.is_object(), "{method} {path} missing");
    }
    // Request and response schemas, error bodies and the bearer scheme are in the document.
    let annotate = &paths["/v1/runs/{run_id}/annotate"]["post"];
    assert!(
        annotate["requestBody"]["content"]["application/json"]["schema"]["$ref"]
            .as_str()
            .unwrap()
            .ends_with("AnnotateBody")
    );
    for status in [
        "200", "400", "401", "402", "403", "404", "409", "413", "422",
    ] {
        assert!(annotate["responses"][status].is_object(), "{status}");
    }
    assert_eq!(annotate["security"][0]["bearer"], json!([]));
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    let body = &doc["components"]["schemas"]["AnnotateBody"];
    assert!(
        body["required"]
            .as_array()
            .unwrap()
            .contains(&json!("states"))
    );
    // The bounds this server enforces are its own configuration's.
    assert_eq!(body["properties"]["states"]["maxItems"], 123);
    let demo = &doc["components"]["schemas"]["DemonstrateBody"];
    assert_eq!(demo["properties"]["episodes"]["maximum"], 9);
    for status in ["413", "415", "429", "503"] {
        assert!(annotate["responses"][status].is_object(), "{status}");
    }
    // Health endpoints answer as documented.
    assert_eq!(h.text("/healthz").await, "ok");
    assert_eq!(h.text("/readyz").await, "ready");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_page_and_its_files_are_served_without_a_key_under_a_strict_policy() {
    let t = TestServer::start().await;
    let base = t.server().http_url();
    let http = reqwest::Client::new();
    let page = http.get(format!("{base}/dashboard")).send().await.unwrap();
    assert_eq!(page.status(), 200);
    let headers = page.headers().clone();
    assert_eq!(headers["content-type"], "text/html; charset=utf-8");
    let csp = headers["content-security-policy"].to_str().unwrap();
    for directive in [
        "default-src 'none'",
        "script-src 'self'",
        "connect-src 'self'",
    ] {
        assert!(csp.contains(directive), "{csp}");
    }
    assert_eq!(headers["x-content-type-options"], "nosniff");
    assert_eq!(headers["referrer-policy"], "no-referrer");
    let html = page.text().await.unwrap();
    assert!(html.contains("id=\"sign-in-form\""));
    // Every file the page names is served, with its type.
    for (file, kind) in [
        ("app.js", "text/javascript"),
        ("app.css", "text/css"),
        ("uPlot.iife.min.js", "text/javascript"),
        ("uPlot.min.css", "text/css"),
        ("uPlot.LICENSE", "text/plain"),
    ] {
        let r = http
            .get(format!("{base}/dashboard/assets/{file}"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "{file}");
        let ct = r.headers()["content-type"].to_str().unwrap().to_owned();
        assert!(ct.starts_with(kind), "{file}: {ct}");
        assert!(!r.bytes().await.unwrap().is_empty(), "{file}");
    }
    let missing = http
        .get(format!("{base}/dashboard/assets/..%2Fserver.rs"))
        .send()
        .await
        .unwrap();
    assert_eq!(missing.status(), 404);
    let body: Value = missing.json().await.unwrap();
    assert_eq!(body["error"]["code"], "no_route");
    // The page holds no data: the API behind it still wants a key.
    let api = http
        .get(format!("{base}/v1/dashboard/accounts"))
        .send()
        .await
        .unwrap();
    assert_eq!(api.status(), 401);
}
