//! Hostile input against a real server: property tests of request decoding and validation over
//! both transports (arbitrary JSON and bytes as HTTP bodies, arbitrary bytes as gRPC messages,
//! arbitrary `f32` vectors as states), and one table of bad requests with their exact statuses.
//! Nothing refused may be charged; nothing may answer with a 5xx or a panic.
//!
//! Case counts are small by default (64 per property); `PROPTEST_CASES=N` runs N.

use std::future::Future;
use std::pin::Pin;

use bytes::{Buf, BufMut};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use prost::Message;
use serde_json::{Value, json};
use stagger_core::Action;
use stagger_proto::v1 as pb;
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::transport::Channel;

use crate::harness::{TestServer, cartpole_states};

/// Cases per property: `PROPTEST_CASES`, or 64.
fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

/// A runner with a fixed seed (a failure reproduces) that writes no regression files.
fn runner() -> TestRunner {
    let config = Config {
        cases: cases(),
        failure_persistence: None,
        ..Config::default()
    };
    TestRunner::new_with_rng(config, TestRng::deterministic_rng(RngAlgorithm::ChaCha))
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
}

/// A raw HTTP client of one server.
#[derive(Clone)]
struct Raw {
    base: String,
    client: reqwest::Client,
}

impl Raw {
    fn new(ts: &TestServer) -> Self {
        Self {
            base: ts.server().http_url(),
            client: reqwest::Client::builder()
                .timeout(std::time::Duration::from_secs(30))
                .build()
                .expect("client"),
        }
    }

    /// Sends a request; returns the status and the body parsed as JSON (`Value::Null` when the
    /// body is not JSON).
    async fn send(
        &self,
        method: &str,
        path: &str,
        auth: Option<&str>,
        content_type: Option<&str>,
        body: Vec<u8>,
    ) -> (u16, Value) {
        let method = reqwest::Method::from_bytes(method.as_bytes()).expect("method");
        let mut req = self.client.request(method, format!("{}{path}", self.base));
        if let Some(a) = auth {
            let v = reqwest::header::HeaderValue::from_bytes(a.as_bytes()).expect("header value");
            req = req.header("authorization", v);
        }
        if let Some(ct) = content_type {
            req = req.header("content-type", ct);
        }
        let resp = req
            .body(body)
            .send()
            .await
            .expect("the request is answered");
        let status = resp.status().as_u16();
        let bytes = resp.bytes().await.expect("the body is read");
        (
            status,
            serde_json::from_slice(&bytes).unwrap_or(Value::Null),
        )
    }

    async fn json(&self, method: &str, path: &str, key: &str, body: &Value) -> (u16, Value) {
        self.send(
            method,
            path,
            Some(&format!("Bearer {key}")),
            Some("application/json"),
            serde_json::to_vec(body).expect("json"),
        )
        .await
    }

    async fn get(&self, path: &str, key: &str) -> Value {
        let (s, v) = self
            .send("GET", path, Some(&format!("Bearer {key}")), None, vec![])
            .await;
        assert_eq!(s, 200, "GET {path}: {v}");
        v
    }

    /// Credits the account of `key` has spent.
    async fn spent(&self, key: &str) -> u64 {
        self.get("/v1/usage", key).await["spent"]
            .as_u64()
            .expect("spent")
    }

    /// Number of ledger entries of a run.
    async fn entries(&self, key: &str, run: &str) -> usize {
        let page = self
            .get(&format!("/v1/dashboard/runs/{run}/entries?limit=1000"), key)
            .await;
        page["entries"].as_array().expect("entries").len()
    }

    async fn open(&self, key: &str) -> String {
        let (s, v) = self
            .json("POST", "/v1/runs", key, &json!({"expert": "cartpole"}))
            .await;
        assert_eq!(s, 200, "{v}");
        v["run_id"].as_str().expect("run id").to_owned()
    }
}

// ---------------------------------------------------------------------------------------------
// Arbitrary JSON and bytes as HTTP bodies.

/// Field names of the request bodies, and a few others.
fn field_name() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => prop::sample::select(vec![
            "idempotency_key", "states", "episodes", "seed", "mode", "expert", "environment",
            "budget_cap", "label", "amount", "name", "budget",
        ])
        .prop_map(str::to_owned),
        1 => "[a-z_]{1,10}",
    ]
}

fn json_number() -> impl Strategy<Value = Value> {
    prop_oneof![
        any::<i64>().prop_map(|i| json!(i)),
        any::<u64>().prop_map(|i| json!(i)),
        any::<f64>()
            .prop_filter("JSON numbers are finite", |f| f.is_finite())
            .prop_map(|f| json!(f)),
        (-1.0f32..1.0).prop_map(|f| json!(f)),
        prop::sample::select(vec![
            0u64,
            1,
            4,
            1000,
            1001,
            u32::MAX as u64,
            u32::MAX as u64 + 1
        ])
        .prop_map(|i| json!(i)),
    ]
}

fn json_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        json_number(),
        prop_oneof![
            Just("cartpole".to_owned()),
            Just("full".to_owned()),
            Just("one_state_per_episode".to_owned()),
            ".{0,12}",
        ]
        .prop_map(Value::String),
    ];
    leaf.prop_recursive(3, 32, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            prop::collection::btree_map(field_name(), inner, 0..6)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Bodies close to valid ones: the right fields with arbitrary values.
fn near_valid_body() -> impl Strategy<Value = Value> {
    let key = prop_oneof![Just(String::new()), "[a-z0-9]{1,8}", ".{0,300}"];
    let state = prop::collection::vec(json_number(), 0..6).prop_map(Value::Array);
    let annotate = (key.clone(), prop::collection::vec(state, 0..10))
        .prop_map(|(k, s)| json!({"idempotency_key": k, "states": s}));
    let demonstrate = (key, json_number(), json_number(), json_value()).prop_map(
        |(k, e, s, m)| json!({"idempotency_key": k, "episodes": e, "seed": s, "mode": m}),
    );
    let open = (json_value(), json_value(), json_number(), json_value()).prop_map(
        |(e, v, c, l)| json!({"expert": e, "environment": v, "budget_cap": c, "label": l}),
    );
    prop_oneof![annotate, demonstrate, open]
}

/// A body: raw bytes, arbitrary JSON, or a near-valid request.
fn http_body() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        prop::collection::vec(any::<u8>(), 0..256),
        json_value().prop_map(|v| serde_json::to_vec(&v).expect("json")),
        near_valid_body().prop_map(|v| serde_json::to_vec(&v).expect("json")),
    ]
}

#[test]
fn arbitrary_http_bodies_never_give_a_5xx_and_never_charge_when_refused() {
    let rt = runtime();
    let ts = rt.block_on(TestServer::start_with(|c| {
        c.limits.max_message_bytes = 64 * 1024;
        c.limits.max_demo_episodes = 20;
    }));
    let raw = Raw::new(&ts);
    let (_, key) = rt.block_on(ts.account("fuzz-http", 200));
    let run = rt.block_on(raw.open(&key));
    let routes = [
        format!("/v1/runs/{run}/annotate"),
        format!("/v1/runs/{run}/demonstrate"),
        "/v1/runs".to_owned(),
        format!("/v1/runs/{run}/close-not-a-route"),
    ];
    let by_status = std::cell::RefCell::new(std::collections::BTreeMap::<u16, u64>::new());
    let mut runner = runner();
    let strategy = (0..routes.len(), http_body());
    let result = runner.run(&strategy, |(route, body)| {
        rt.block_on(async {
            let before = raw.spent(&key).await;
            let (status, v) = raw
                .send(
                    "POST",
                    &routes[route],
                    Some(&format!("Bearer {key}")),
                    Some("application/json"),
                    body.clone(),
                )
                .await;
            let after = raw.spent(&key).await;
            *by_status.borrow_mut().entry(status).or_default() += 1;
            let shown = String::from_utf8_lossy(&body).into_owned();
            prop_assert!(status < 500, "{status} for {shown}: {v}");
            if status == 200 {
                let charged = if route < 2 && v["replayed"] == false {
                    v["charged"].as_u64().unwrap_or(0)
                } else {
                    0
                };
                prop_assert_eq!(after - before, charged, "{}: {}", shown, v);
            } else {
                prop_assert_eq!(after, before, "refused yet charged: {}: {}", shown, v);
                let code = v["error"]["code"].as_str().unwrap_or_default();
                prop_assert!(!code.is_empty(), "{status} without an error code: {v}");
            }
            Ok(())
        })
    });
    println!(
        "hostile: http bodies: {} cases, statuses {:?}",
        cases(),
        by_status.borrow()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
}

// ---------------------------------------------------------------------------------------------
// Arbitrary bytes as gRPC messages.

/// A codec that sends its bytes as the message and reads the answer as bytes.
#[derive(Debug, Clone, Default)]
struct RawCodec;

/// See [`RawCodec`].
#[derive(Debug, Clone, Default)]
struct RawEncoder;

/// See [`RawCodec`].
#[derive(Debug, Clone, Default)]
struct RawDecoder;

impl Encoder for RawEncoder {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), Self::Error> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawDecoder {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, Self::Error> {
        let n = src.remaining();
        Ok(Some(src.copy_to_bytes(n).to_vec()))
    }
}

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawEncoder;
    type Decoder = RawDecoder;
    fn encoder(&mut self) -> RawEncoder {
        RawEncoder
    }
    fn decoder(&mut self) -> RawDecoder {
        RawDecoder
    }
}

/// Sends `body` as the one message of `method`; returns the first answer message or the status.
async fn raw_grpc(
    channel: Channel,
    method: &'static str,
    key: &str,
    body: Vec<u8>,
) -> Result<Vec<u8>, tonic::Status> {
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready()
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let mut req = tonic::Request::new(body);
    req.metadata_mut().insert(
        "authorization",
        format!("Bearer {key}").parse().expect("ascii"),
    );
    let path = http::uri::PathAndQuery::from_static(method);
    if method.ends_with("/Demonstrate") {
        let mut stream = grpc
            .server_streaming(req, path, RawCodec)
            .await?
            .into_inner();
        let mut first = Vec::new();
        while let Some(m) = stream.message().await? {
            first = m;
        }
        Ok(first)
    } else {
        Ok(grpc.unary(req, path, RawCodec).await?.into_inner())
    }
}

/// A message that does not decode: refused as the client's malformed input (the server rewrites
/// tonic's INTERNAL), with its category.
fn is_decode_failure(s: &tonic::Status) -> bool {
    s.code() == Code::InvalidArgument
        && s.message().contains("failed to decode Protobuf message")
        && s.metadata().get("x-stagger-error").map(|v| v.as_bytes()) == Some(b"invalid_argument")
}

#[test]
fn arbitrary_bytes_as_grpc_messages_are_refused_without_a_charge() {
    let rt = runtime();
    let ts = rt.block_on(TestServer::start());
    let raw = Raw::new(&ts);
    let (_, key) = rt.block_on(ts.account("fuzz-grpc", 1_000));
    let run = rt.block_on(raw.open(&key));
    let channel = rt.block_on(async {
        Channel::from_shared(ts.server().grpc_url())
            .expect("url")
            .connect()
            .await
            .expect("connects")
    });
    let methods = [
        "/annotation.v1.Annotation/Annotate",
        "/annotation.v1.Annotation/Demonstrate",
        "/annotation.v1.Annotation/OpenRun",
        "/annotation.v1.Annotation/GetRun",
        "/annotation.v1.Annotation/GetUsage",
    ];
    // Valid messages, to be mutated: their fields point at the real run.
    let valid: Vec<Vec<u8>> = vec![
        pb::AnnotateRequest {
            run_id: run.clone(),
            idempotency_key: "k".into(),
            states: vec![pb::State {
                values: vec![0.01, 0.0, -0.02, 0.0],
            }],
        }
        .encode_to_vec(),
        pb::DemonstrateRequest {
            every: 0,
            run_id: run.clone(),
            idempotency_key: "d".into(),
            episodes: 1,
            seed: 3,
            mode: 1,
        }
        .encode_to_vec(),
        pb::GetRunRequest {
            run_id: run.clone(),
        }
        .encode_to_vec(),
    ];
    let mutated = (
        prop::sample::select(valid),
        prop::collection::vec((any::<prop::sample::Index>(), any::<u8>(), 0u8..3), 1..6),
    )
        .prop_map(|(mut m, edits)| {
            for (at, byte, op) in edits {
                match op {
                    0 if !m.is_empty() => {
                        let i = at.index(m.len());
                        m[i] = byte;
                    }
                    1 => {
                        let i = at.index(m.len() + 1);
                        m.insert(i, byte);
                    }
                    _ if !m.is_empty() => {
                        let i = at.index(m.len());
                        m.truncate(i);
                    }
                    _ => {}
                }
            }
            m
        });
    let body = prop_oneof![prop::collection::vec(any::<u8>(), 0..200), mutated];
    let codes = std::cell::RefCell::new(std::collections::BTreeMap::<String, u64>::new());
    let decode_internal = std::cell::RefCell::new(Vec::new());
    let mut runner = runner();
    let result = runner.run(&(0..methods.len(), body), |(m, body)| {
        rt.block_on(async {
            let before = raw.spent(&key).await;
            let r = raw_grpc(channel.clone(), methods[m], &key, body.clone()).await;
            let after = raw.spent(&key).await;
            match &r {
                Ok(answer) => {
                    *codes.borrow_mut().entry("ok".into()).or_default() += 1;
                    if m == 0 {
                        let a = pb::AnnotateResponse::decode(answer.as_slice())
                            .map_err(|e| TestCaseError::fail(e.to_string()))?;
                        let fresh = if a.replayed { 0 } else { a.charged };
                        prop_assert_eq!(after - before, fresh);
                    } else if m == 1 {
                        prop_assert!(after >= before);
                    } else {
                        prop_assert_eq!(after, before);
                    }
                }
                Err(s) => {
                    let meta = s
                        .metadata()
                        .get("x-stagger-error")
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("-");
                    *codes
                        .borrow_mut()
                        .entry(format!("{:?}/{meta}", s.code()))
                        .or_default() += 1;
                    prop_assert_eq!(after, before, "refused yet charged: {:?}", s);
                    if is_decode_failure(s) {
                        let mut d = decode_internal.borrow_mut();
                        if d.len() < 3 {
                            d.push(format!("{} {:02x?}: {}", methods[m], body, s.message()));
                        }
                    } else {
                        prop_assert!(
                            !matches!(s.code(), Code::Internal | Code::Unknown | Code::Unavailable),
                            "{} {:02x?}: {:?}",
                            methods[m],
                            body,
                            s
                        );
                    }
                }
            }
            Ok(())
        })
    });
    println!(
        "hostile: grpc bytes: {} cases, outcomes {:?}",
        cases(),
        codes.borrow()
    );
    for d in decode_internal.borrow().iter() {
        println!("hostile: grpc bytes: decode failure refused: {d}");
    }
    if let Err(e) = result {
        panic!("{e}");
    }
    // The server still serves after all that.
    let states = cartpole_states(1, 1);
    let ok = rt.block_on(async {
        ts.client(Some(&key))
            .await
            .annotate(pb::AnnotateRequest {
                run_id: run.clone(),
                idempotency_key: "after-the-fuzz".into(),
                states: states.into_iter().map(pb::State::from).collect(),
            })
            .await
    });
    assert!(ok.is_ok(), "{ok:?}");
}

// ---------------------------------------------------------------------------------------------
// Arbitrary f32 vectors as states.

fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        3 => -0.3f32..0.3,
        1 => -10.0f32..10.0,
        1 => any::<f32>(),
        1 => prop::sample::select(vec![
            f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, f32::MIN, f32::MIN_POSITIVE,
            -0.0, 1e30, -1e30, 9.6, 0.8378,
        ]),
    ]
}

fn state() -> impl Strategy<Value = Vec<f32>> {
    prop_oneof![
        4 => prop::collection::vec(any_f32(), 4),
        1 => prop::collection::vec(any_f32(), 0..9),
    ]
}

#[test]
fn arbitrary_f32_states_are_labelled_and_charged_or_refused_for_free() {
    let rt = runtime();
    let ts = rt.block_on(TestServer::start_with(|c| c.prices.interactive = 3));
    let raw = Raw::new(&ts);
    let (_, key) = rt.block_on(ts.account("fuzz-states", 1_000_000_000));
    let run = rt.block_on(raw.open(&key));
    let client = rt.block_on(ts.client(Some(&key)));
    let space = stagger_core::registry::make_expert("cartpole")
        .expect("expert")
        .observation_space()
        .clone();
    let outcomes = std::cell::RefCell::new(std::collections::BTreeMap::<String, u64>::new());
    let counter = std::cell::Cell::new(0u64);
    let mut runner = runner();
    let result = runner.run(&prop::collection::vec(state(), 0..4), |batch| {
        let n = counter.get() + 1;
        counter.set(n);
        let mut client = client.clone();
        rt.block_on(async {
            let in_space = !batch.is_empty() && batch.iter().all(|s| space.check(s).is_ok());
            let before = raw.spent(&key).await;
            let r = client
                .annotate(pb::AnnotateRequest {
                    run_id: run.clone(),
                    idempotency_key: format!("f32-{n}"),
                    states: stagger_proto::convert::states(&batch),
                })
                .await;
            let after = raw.spent(&key).await;
            let grpc_actions = match r {
                Ok(a) => {
                    let a = a.into_inner();
                    *outcomes.borrow_mut().entry("labelled".into()).or_default() += 1;
                    prop_assert!(
                        in_space,
                        "a state outside the space was labelled: {:?}",
                        batch
                    );
                    prop_assert_eq!(a.actions.len(), batch.len());
                    let actions: Vec<Action> = a
                        .actions
                        .into_iter()
                        .map(|x| Action::try_from(x).expect("an action"))
                        .collect();
                    for x in &actions {
                        prop_assert!(matches!(x, Action::Discrete(0 | 1)), "{:?}", x);
                    }
                    prop_assert_eq!(a.charged, 3 * batch.len() as u64);
                    prop_assert_eq!(after - before, a.charged);
                    Some(actions)
                }
                Err(s) => {
                    *outcomes
                        .borrow_mut()
                        .entry(format!("refused: {:?}", s.code()))
                        .or_default() += 1;
                    prop_assert_eq!(s.code(), Code::InvalidArgument, "{:?}", s);
                    prop_assert_eq!(
                        s.metadata()
                            .get("x-stagger-error")
                            .map(|v| v.to_str().unwrap_or("")),
                        Some("invalid_argument")
                    );
                    prop_assert_eq!(after, before, "refused yet charged");
                    if in_space {
                        // Only the expert's own failure may refuse a state inside the space.
                        prop_assert!(s.message().contains("cannot label"), "{}", s.message());
                    }
                    None
                }
            };
            // The same finite batch over HTTP gives the same outcome and labels.
            if batch.iter().flatten().all(|v| v.is_finite()) {
                let (status, v) = raw
                    .json(
                        "POST",
                        &format!("/v1/runs/{run}/annotate"),
                        &key,
                        &json!({"idempotency_key": format!("f32-http-{n}"), "states": batch}),
                    )
                    .await;
                match &grpc_actions {
                    Some(actions) => {
                        prop_assert_eq!(status, 200, "{}", v);
                        let h: Vec<Action> =
                            serde_json::from_value(v["actions"].clone()).expect("actions");
                        prop_assert_eq!(&h, actions);
                    }
                    None => {
                        prop_assert!(status == 400 || status == 413, "{status}: {v}");
                    }
                }
            }
            Ok(())
        })
    });
    println!(
        "hostile: f32 states: {} cases, outcomes {:?}",
        cases(),
        outcomes.borrow()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
}

// ---------------------------------------------------------------------------------------------
// One table of bad requests, with their exact statuses.

/// One bad HTTP request and the status and error code it must get.
struct HttpRow {
    name: &'static str,
    method: &'static str,
    path: String,
    auth: Option<String>,
    content_type: Option<&'static str>,
    body: Vec<u8>,
    status: u16,
    code: &'static str,
}

/// A JSON row with a bearer key.
fn row(
    name: &'static str,
    method: &'static str,
    path: impl Into<String>,
    key: &str,
    body: impl Into<Vec<u8>>,
    status: u16,
    code: &'static str,
) -> HttpRow {
    HttpRow {
        name,
        method,
        path: path.into(),
        auth: Some(format!("Bearer {key}")),
        content_type: Some("application/json"),
        body: body.into(),
        status,
        code,
    }
}

type GrpcFuture = Pin<Box<dyn Future<Output = Result<(), tonic::Status>> + Send>>;

/// One bad gRPC call and the code and `x-stagger-error` entry it must get.
struct GrpcRow {
    name: &'static str,
    call: GrpcFuture,
    code: Code,
    meta: Option<&'static str>,
}

fn grow(name: &'static str, code: Code, meta: Option<&'static str>, call: GrpcFuture) -> GrpcRow {
    GrpcRow {
        name,
        call,
        code,
        meta,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_request_of_the_table_gets_its_exact_status_and_charges_nothing() {
    use crate::harness::{Admin, Bearer, Client};
    use stagger_proto::v1::admin_client::AdminClient;
    use stagger_proto::v1::annotation_client::AnnotationClient;

    let ts = TestServer::start_with(|c| {
        c.limits.max_batch = 8;
        c.limits.max_message_bytes = 4096;
        c.limits.max_demo_episodes = 5;
        c.prices.interactive = 3;
    })
    .await;
    let raw = Raw::new(&ts);
    let admin = ts.server().admin_key().to_owned();
    let (alice_id, alice) = ts.account("alice", 20).await;
    let (_, mallory) = ts.account("mallory", 20).await;
    let run = raw.open(&alice).await;
    let closed = raw.open(&alice).await;
    let (st, v) = raw
        .json(
            "POST",
            &format!("/v1/runs/{closed}/close"),
            &alice,
            &json!({}),
        )
        .await;
    assert_eq!(st, 200, "{v}");
    let theirs = raw.open(&mallory).await;
    let good = cartpole_states(1, 3).remove(0);
    let (st, v) = raw
        .json(
            "POST",
            &format!("/v1/runs/{run}/annotate"),
            &alice,
            &json!({"idempotency_key": "used", "states": [good]}),
        )
        .await;
    assert_eq!((st, v["charged"].as_u64()), (200, Some(3)), "{v}");
    // The baseline: 3 of 20 credits spent in one entry; 17 left.
    let spent = raw.spent(&alice).await;
    let entries = (
        raw.entries(&alice, &run).await,
        raw.entries(&alice, &closed).await,
    );
    let accounts = raw.get("/v1/admin/accounts", &admin).await["accounts"]
        .as_array()
        .expect("accounts")
        .len();

    let channel = Channel::from_shared(ts.server().grpc_url())
        .expect("url")
        .connect()
        .await
        .expect("connects");
    let with = |key: Option<&str>| -> Client {
        let bearer = key.map_or_else(Bearer::none, |k| Bearer::key(k).expect("ascii key"));
        AnnotationClient::with_interceptor(channel.clone(), bearer)
    };
    let admin_with = |key: &str| -> Admin {
        let bearer = Bearer::key(key).expect("ascii key");
        AdminClient::with_interceptor(channel.clone(), bearer)
    };
    let ann = |c: Client, run: &str, key: &str, states: Vec<Vec<f32>>| -> GrpcFuture {
        let req = pb::AnnotateRequest {
            run_id: run.to_owned(),
            idempotency_key: key.to_owned(),
            states: crate::harness::pb_states(&states),
        };
        let mut c = c;
        Box::pin(async move { c.annotate(req).await.map(|_| ()) })
    };
    let demo = |c: Client, run: &str, episodes: u32, mode: i32| -> GrpcFuture {
        let req = pb::DemonstrateRequest {
            every: 0,
            run_id: run.to_owned(),
            idempotency_key: format!("demo-{episodes}-{mode}"),
            episodes,
            seed: 1,
            mode,
        };
        let mut c = c;
        Box::pin(async move {
            let mut s = c.demonstrate(req).await?.into_inner();
            while s.message().await?.is_some() {}
            Ok(())
        })
    };
    let open = |c: Client, expert: &str, cap: Option<u64>| -> GrpcFuture {
        let req = pb::OpenRunRequest {
            expert: expert.to_owned(),
            environment: String::new(),
            budget_cap: cap,
            label: String::new(),
        };
        let mut c = c;
        Box::pin(async move { c.open_run(req).await.map(|_| ()) })
    };
    let a = || with(Some(&alice));
    let g = good.clone();
    let mut changed = good.clone();
    changed[0] += 0.01;
    let nine = vec![good.clone(); 9];
    let eight = vec![good.clone(); 8];
    let long_key = "k".repeat(257);
    let (ia, na, fp, pd, ua, ra, nf) = (
        Code::InvalidArgument,
        Some("invalid_argument"),
        Code::FailedPrecondition,
        Code::PermissionDenied,
        Code::Unauthenticated,
        Code::ResourceExhausted,
        Code::NotFound,
    );
    let grpc_rows = vec![
        grow(
            "grpc: no key",
            ua,
            Some("unauthenticated"),
            ann(with(None), &run, "g1", vec![g.clone()]),
        ),
        grow(
            "grpc: unknown key",
            ua,
            Some("unauthenticated"),
            ann(with(Some("stg_nope")), &run, "g2", vec![g.clone()]),
        ),
        grow("grpc: bearer without a key", ua, Some("unauthenticated"), {
            let bearer = Bearer(Some("Bearer ".parse().expect("ascii")));
            ann(
                AnnotationClient::with_interceptor(channel.clone(), bearer),
                &run,
                "g3",
                vec![g.clone()],
            )
        }),
        grow(
            "grpc: admin key annotates",
            pd,
            Some("permission_denied"),
            ann(with(Some(&admin)), &run, "g4", vec![g.clone()]),
        ),
        grow("grpc: empty batch", ia, na, ann(a(), &run, "g5", vec![])),
        grow(
            "grpc: wrong state length",
            ia,
            na,
            ann(a(), &run, "g6", vec![vec![0.1, 0.2]]),
        ),
        grow(
            "grpc: NaN state",
            ia,
            na,
            ann(a(), &run, "g7", vec![vec![0.0, f32::NAN, 0.0, 0.0]]),
        ),
        grow(
            "grpc: +inf state",
            ia,
            na,
            ann(a(), &run, "g8", vec![vec![f32::INFINITY, 0.0, 0.0, 0.0]]),
        ),
        grow(
            "grpc: -inf state",
            ia,
            na,
            ann(
                a(),
                &run,
                "g9",
                vec![vec![0.0, 0.0, f32::NEG_INFINITY, 0.0]],
            ),
        ),
        grow(
            "grpc: state outside the space",
            ia,
            na,
            ann(a(), &run, "g10", vec![vec![100.0, 0.0, 0.0, 0.0]]),
        ),
        grow(
            "grpc: batch over max_batch",
            ia,
            na,
            ann(a(), &run, "g11", nine.clone()),
        ),
        grow(
            "grpc: empty idempotency key",
            ia,
            na,
            ann(a(), &run, "", vec![g.clone()]),
        ),
        grow(
            "grpc: idempotency key over 256 characters",
            ia,
            na,
            ann(a(), &run, &long_key, vec![g.clone()]),
        ),
        grow(
            "grpc: unknown run",
            nf,
            Some("not_found"),
            ann(a(), "run_missing", "g14", vec![g.clone()]),
        ),
        grow(
            "grpc: empty run id",
            ia,
            na,
            ann(a(), "", "g15", vec![g.clone()]),
        ),
        grow(
            "grpc: another account's run",
            pd,
            Some("permission_denied"),
            ann(a(), &theirs, "g16", vec![g.clone()]),
        ),
        grow(
            "grpc: closed run",
            fp,
            Some("run_closed"),
            ann(a(), &closed, "g17", vec![g.clone()]),
        ),
        grow(
            "grpc: key reused with another payload",
            fp,
            Some("idempotency_mismatch"),
            ann(a(), &run, "used", vec![changed.clone()]),
        ),
        grow(
            "grpc: over the budget",
            ra,
            Some("budget_exhausted"),
            ann(a(), &run, "g19", eight.clone()),
        ),
        // tonic's own limit, checked before the service sees the message: no x-stagger-error.
        grow(
            "grpc: message over max_message_bytes",
            Code::OutOfRange,
            None,
            ann(a(), &run, "g20", vec![vec![0.0; 2000]]),
        ),
        grow("grpc: zero demo episodes", ia, na, demo(a(), &run, 0, 0)),
        grow(
            "grpc: too many demo episodes",
            ia,
            na,
            demo(a(), &run, 6, 0),
        ),
        grow(
            "grpc: unknown demo mode",
            ia,
            Some("invalid_argument"),
            demo(a(), &run, 1, 7),
        ),
        grow(
            "grpc: demonstration over the budget",
            ra,
            Some("budget_exhausted"),
            demo(a(), &run, 5, 0),
        ),
        grow(
            "grpc: demonstration on a closed run",
            fp,
            Some("run_closed"),
            demo(a(), &closed, 1, 1),
        ),
        grow(
            "grpc: demonstration on another account's run",
            pd,
            Some("permission_denied"),
            demo(a(), &theirs, 1, 1),
        ),
        grow(
            "grpc: demonstration on an unknown run",
            nf,
            Some("not_found"),
            demo(a(), "run_missing", 1, 1),
        ),
        grow(
            "grpc: open a run of an unknown expert",
            nf,
            Some("not_found"),
            open(a(), "no-such-expert", None),
        ),
        grow(
            "grpc: budget cap over i64",
            ia,
            na,
            open(a(), "cartpole", Some(1 << 63)),
        ),
        grow(
            "grpc: admin key opens a run",
            pd,
            Some("permission_denied"),
            open(with(Some(&admin)), "cartpole", None),
        ),
        grow("grpc: get an unknown run", nf, Some("not_found"), {
            let mut c = a();
            Box::pin(async move {
                c.get_run(pb::GetRunRequest {
                    run_id: "run_missing".into(),
                })
                .await
                .map(|_| ())
            })
        }),
        grow(
            "grpc: get another account's run",
            pd,
            Some("permission_denied"),
            {
                let (mut c, id) = (a(), theirs.clone());
                Box::pin(async move {
                    c.get_run(pb::GetRunRequest { run_id: id })
                        .await
                        .map(|_| ())
                })
            },
        ),
        grow(
            "grpc: close another account's run",
            pd,
            Some("permission_denied"),
            {
                let (mut c, id) = (a(), theirs.clone());
                Box::pin(async move {
                    c.close_run(pb::CloseRunRequest { run_id: id })
                        .await
                        .map(|_| ())
                })
            },
        ),
        grow(
            "grpc: usage of another account's run",
            pd,
            Some("permission_denied"),
            {
                let (mut c, id) = (a(), theirs.clone());
                Box::pin(async move {
                    c.get_usage(pb::GetUsageRequest { run_id: id })
                        .await
                        .map(|_| ())
                })
            },
        ),
        grow(
            "grpc: account key creates an account",
            pd,
            Some("permission_denied"),
            {
                let mut c = admin_with(&alice);
                Box::pin(async move {
                    c.create_account(pb::CreateAccountRequest {
                        name: "eve".into(),
                        budget: 1_000_000,
                        offline_price: None,
                        interactive_price: None,
                    })
                    .await
                    .map(|_| ())
                })
            },
        ),
        grow(
            "grpc: account key tops itself up",
            pd,
            Some("permission_denied"),
            {
                let (mut c, id) = (admin_with(&alice), alice_id.clone());
                Box::pin(async move {
                    c.top_up(pb::TopUpRequest {
                        account_id: id,
                        amount: 1_000,
                        idempotency_key: "self".into(),
                    })
                    .await
                    .map(|_| ())
                })
            },
        ),
        grow(
            "grpc: account key lists accounts",
            pd,
            Some("permission_denied"),
            {
                let mut c = admin_with(&alice);
                Box::pin(async move {
                    c.list_accounts(pb::ListAccountsRequest {})
                        .await
                        .map(|_| ())
                })
            },
        ),
        grow("grpc: top-up of zero", ia, na, {
            let (mut c, id) = (admin_with(&admin), alice_id.clone());
            Box::pin(async move {
                c.top_up(pb::TopUpRequest {
                    account_id: id,
                    amount: 0,
                    idempotency_key: String::new(),
                })
                .await
                .map(|_| ())
            })
        }),
        grow(
            "grpc: top-up of an unknown account",
            nf,
            Some("not_found"),
            {
                let mut c = admin_with(&admin);
                Box::pin(async move {
                    c.top_up(pb::TopUpRequest {
                        account_id: "acc_missing".into(),
                        amount: 5,
                        idempotency_key: String::new(),
                    })
                    .await
                    .map(|_| ())
                })
            },
        ),
        grow("grpc: account with an empty name", ia, na, {
            let mut c = admin_with(&admin);
            Box::pin(async move {
                c.create_account(pb::CreateAccountRequest {
                    name: " ".into(),
                    budget: 5,
                    offline_price: None,
                    interactive_price: None,
                })
                .await
                .map(|_| ())
            })
        }),
        grow("grpc: account with a budget over i64", ia, na, {
            let mut c = admin_with(&admin);
            Box::pin(async move {
                c.create_account(pb::CreateAccountRequest {
                    name: "big".into(),
                    budget: u64::MAX,
                    offline_price: None,
                    interactive_price: None,
                })
                .await
                .map(|_| ())
            })
        }),
        grow("grpc: stream with a bad first state", ia, na, {
            let mut c = a();
            let req = pb::AnnotateRequest {
                run_id: run.clone(),
                idempotency_key: "s1".into(),
                states: crate::harness::pb_states(&[vec![f32::NAN; 4]]),
            };
            Box::pin(async move {
                let mut s = c
                    .annotate_stream(tokio_stream::iter(vec![req]))
                    .await?
                    .into_inner();
                while s.message().await?.is_some() {}
                Ok(())
            })
        }),
        grow("grpc: stream without a key", ua, Some("unauthenticated"), {
            let mut c = with(None);
            let req = pb::AnnotateRequest {
                run_id: run.clone(),
                idempotency_key: "s2".into(),
                states: crate::harness::pb_states(std::slice::from_ref(&good)),
            };
            Box::pin(async move {
                let mut s = c
                    .annotate_stream(tokio_stream::iter(vec![req]))
                    .await?
                    .into_inner();
                while s.message().await?.is_some() {}
                Ok(())
            })
        }),
    ];

    let annotate = format!("/v1/runs/{run}/annotate");
    let demonstrate = format!("/v1/runs/{run}/demonstrate");
    let body = |v: Value| serde_json::to_vec(&v).expect("json");
    let ok_body = body(json!({"idempotency_key": "h", "states": [good]}));
    let demo_body = |episodes: Value, seed: Value, mode: &str| {
        body(json!({"idempotency_key": "hd", "episodes": episodes, "seed": seed, "mode": mode}))
    };
    let huge = format!(
        r#"{{"idempotency_key":"k","states":[[{}]]}}"#,
        vec!["0.0"; 2000].join(",")
    );
    let (bad, malformed, inv) = (400, "malformed_request", "invalid_argument");
    let mut http_rows = vec![
        HttpRow {
            auth: None,
            ..row(
                "http: no authorization",
                "POST",
                &annotate,
                "",
                ok_body.clone(),
                401,
                "unauthenticated",
            )
        },
        row(
            "http: unknown key",
            "POST",
            &annotate,
            "stg_nope",
            ok_body.clone(),
            401,
            "unauthenticated",
        ),
        HttpRow {
            auth: Some("Basic YWxpY2U6cHc=".into()),
            ..row(
                "http: basic scheme",
                "POST",
                &annotate,
                "",
                ok_body.clone(),
                401,
                "unauthenticated",
            )
        },
        HttpRow {
            auth: Some("Bearer ".into()),
            ..row(
                "http: bearer without a key",
                "POST",
                &annotate,
                "",
                ok_body.clone(),
                401,
                "unauthenticated",
            )
        },
        HttpRow {
            auth: Some("Bearer \u{ff}\u{fe}".into()),
            ..row(
                "http: non-ASCII authorization",
                "POST",
                &annotate,
                "",
                ok_body.clone(),
                401,
                "unauthenticated",
            )
        },
        row(
            "http: admin key annotates",
            "POST",
            &annotate,
            &admin,
            ok_body.clone(),
            403,
            "permission_denied",
        ),
        row(
            "http: malformed JSON",
            "POST",
            &annotate,
            &alice,
            r#"{"idempotency_key": "k", "states": [["#,
            bad,
            malformed,
        ),
        row(
            "http: missing states",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "k"})),
            bad,
            malformed,
        ),
        row(
            "http: unknown field",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "k", "states": [good], "price": 0})),
            bad,
            malformed,
        ),
        row(
            "http: states of the wrong type",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "k", "states": "many"})),
            bad,
            malformed,
        ),
        row(
            "http: key of the wrong type",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": 7, "states": [good]})),
            bad,
            malformed,
        ),
        row(
            "http: body is an array",
            "POST",
            &annotate,
            &alice,
            "[1, 2]",
            bad,
            malformed,
        ),
        row(
            "http: empty body",
            "POST",
            &annotate,
            &alice,
            "",
            bad,
            malformed,
        ),
        row(
            "http: wrong state length",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "k", "states": [[0.1, 0.2]]})),
            bad,
            inv,
        ),
        row(
            "http: NaN as a string",
            "POST",
            &annotate,
            &alice,
            r#"{"idempotency_key":"k","states":[[0.0,"NaN",0.0,0.0]]}"#,
            bad,
            malformed,
        ),
        row(
            "http: number beyond f64",
            "POST",
            &annotate,
            &alice,
            r#"{"idempotency_key":"k","states":[[0.0,1e400,0.0,0.0]]}"#,
            bad,
            malformed,
        ),
        row(
            "http: state outside the space",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "k", "states": [[100.0, 0.0, 0.0, 0.0]]})),
            bad,
            inv,
        ),
        row(
            "http: empty batch",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "k", "states": []})),
            bad,
            inv,
        ),
        row(
            "http: batch over max_batch",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "k", "states": nine})),
            413,
            "payload_too_large",
        ),
        row(
            "http: body over max_message_bytes",
            "POST",
            &annotate,
            &alice,
            huge,
            413,
            "payload_too_large",
        ),
        row(
            "http: empty idempotency key",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "", "states": [good]})),
            bad,
            inv,
        ),
        row(
            "http: idempotency key over 256 characters",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": long_key, "states": [good]})),
            bad,
            inv,
        ),
        row(
            "http: unknown run",
            "POST",
            "/v1/runs/run_missing/annotate",
            &alice,
            ok_body.clone(),
            404,
            "not_found",
        ),
        row(
            "http: another account's run",
            "POST",
            format!("/v1/runs/{theirs}/annotate"),
            &alice,
            ok_body.clone(),
            403,
            "permission_denied",
        ),
        row(
            "http: closed run",
            "POST",
            format!("/v1/runs/{closed}/annotate"),
            &alice,
            ok_body.clone(),
            409,
            "run_closed",
        ),
        row(
            "http: key reused with another payload",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "used", "states": [changed]})),
            422,
            "idempotency_mismatch",
        ),
        HttpRow {
            content_type: Some("text/plain"),
            ..row(
                "http: text/plain body",
                "POST",
                &annotate,
                &alice,
                ok_body.clone(),
                415,
                "unsupported_media_type",
            )
        },
        HttpRow {
            content_type: None,
            ..row(
                "http: no content type",
                "POST",
                &annotate,
                &alice,
                ok_body.clone(),
                415,
                "unsupported_media_type",
            )
        },
        row(
            "http: over the budget",
            "POST",
            &annotate,
            &alice,
            body(json!({"idempotency_key": "h8", "states": eight})),
            402,
            "budget_exhausted",
        ),
        row(
            "http: zero demo episodes",
            "POST",
            &demonstrate,
            &alice,
            demo_body(json!(0), json!(1), "full"),
            bad,
            inv,
        ),
        row(
            "http: negative demo episodes",
            "POST",
            &demonstrate,
            &alice,
            demo_body(json!(-1), json!(1), "full"),
            bad,
            malformed,
        ),
        row(
            "http: demo episodes over u32",
            "POST",
            &demonstrate,
            &alice,
            demo_body(json!(1u64 << 32), json!(1), "full"),
            bad,
            malformed,
        ),
        row(
            "http: too many demo episodes",
            "POST",
            &demonstrate,
            &alice,
            demo_body(json!(6), json!(1), "full"),
            bad,
            inv,
        ),
        row(
            "http: negative seed",
            "POST",
            &demonstrate,
            &alice,
            demo_body(json!(1), json!(-1), "full"),
            bad,
            malformed,
        ),
        row(
            "http: unknown demo mode",
            "POST",
            &demonstrate,
            &alice,
            demo_body(json!(1), json!(1), "sideways"),
            bad,
            malformed,
        ),
        row(
            "http: missing seed",
            "POST",
            &demonstrate,
            &alice,
            body(json!({"idempotency_key": "hd", "episodes": 1})),
            bad,
            malformed,
        ),
        row(
            "http: demonstration over the budget",
            "POST",
            &demonstrate,
            &alice,
            demo_body(json!(5), json!(1), "full"),
            402,
            "budget_exhausted",
        ),
        row(
            "http: demonstration on a closed run",
            "POST",
            format!("/v1/runs/{closed}/demonstrate"),
            &alice,
            demo_body(json!(1), json!(1), "full"),
            409,
            "run_closed",
        ),
        row(
            "http: demonstration on another account's run",
            "POST",
            format!("/v1/runs/{theirs}/demonstrate"),
            &alice,
            demo_body(json!(1), json!(1), "full"),
            403,
            "permission_denied",
        ),
        row(
            "http: open a run of an unknown expert",
            "POST",
            "/v1/runs",
            &alice,
            body(json!({"expert": "no-such-expert"})),
            404,
            "not_found",
        ),
        row(
            "http: budget cap over i64",
            "POST",
            "/v1/runs",
            &alice,
            body(json!({"expert": "cartpole", "budget_cap": 1u64 << 63})),
            bad,
            inv,
        ),
        row(
            "http: negative budget cap",
            "POST",
            "/v1/runs",
            &alice,
            body(json!({"expert": "cartpole", "budget_cap": -5})),
            bad,
            malformed,
        ),
        row(
            "http: label over 256 characters",
            "POST",
            "/v1/runs",
            &alice,
            body(json!({"expert": "cartpole", "label": "l".repeat(300)})),
            bad,
            inv,
        ),
        row(
            "http: expert in a foreign environment",
            "POST",
            "/v1/runs",
            &alice,
            body(json!({"expert": "cartpole", "environment": "acrobot"})),
            bad,
            inv,
        ),
        row(
            "http: unknown environment",
            "POST",
            "/v1/runs",
            &alice,
            body(json!({"expert": "cartpole", "environment": "nowhere"})),
            404,
            "not_found",
        ),
        row(
            "http: admin key opens a run",
            "POST",
            "/v1/runs",
            &admin,
            body(json!({"expert": "cartpole"})),
            403,
            "permission_denied",
        ),
        row(
            "http: get an unknown run",
            "GET",
            "/v1/runs/run_missing",
            &alice,
            "",
            404,
            "not_found",
        ),
        row(
            "http: get another account's run",
            "GET",
            format!("/v1/runs/{theirs}"),
            &alice,
            "",
            403,
            "permission_denied",
        ),
        row(
            "http: close another account's run",
            "POST",
            format!("/v1/runs/{theirs}/close"),
            &alice,
            "{}",
            403,
            "permission_denied",
        ),
        row(
            "http: usage of another account's run",
            "GET",
            format!("/v1/runs/{theirs}/usage"),
            &alice,
            "",
            403,
            "permission_denied",
        ),
        row(
            "http: account key lists accounts",
            "GET",
            "/v1/admin/accounts",
            &alice,
            "",
            403,
            "permission_denied",
        ),
        row(
            "http: account key creates an account",
            "POST",
            "/v1/admin/accounts",
            &alice,
            body(json!({"name": "eve", "budget": 1_000_000})),
            403,
            "permission_denied",
        ),
        row(
            "http: account key tops itself up",
            "POST",
            format!("/v1/admin/accounts/{alice_id}/top-up"),
            &alice,
            body(json!({"amount": 1000})),
            403,
            "permission_denied",
        ),
        row(
            "http: top-up of zero",
            "POST",
            format!("/v1/admin/accounts/{alice_id}/top-up"),
            &admin,
            body(json!({"amount": 0})),
            bad,
            inv,
        ),
        row(
            "http: negative top-up",
            "POST",
            format!("/v1/admin/accounts/{alice_id}/top-up"),
            &admin,
            body(json!({"amount": -10})),
            bad,
            malformed,
        ),
        row(
            "http: top-up over i64",
            "POST",
            format!("/v1/admin/accounts/{alice_id}/top-up"),
            &admin,
            body(json!({"amount": 1u64 << 63})),
            bad,
            inv,
        ),
        row(
            "http: top-up of an unknown account",
            "POST",
            "/v1/admin/accounts/acc_missing/top-up",
            &admin,
            body(json!({"amount": 5})),
            404,
            "not_found",
        ),
        row(
            "http: account with a budget over i64",
            "POST",
            "/v1/admin/accounts",
            &admin,
            body(json!({"name": "big", "budget": u64::MAX})),
            bad,
            inv,
        ),
        row(
            "http: account with an empty name",
            "POST",
            "/v1/admin/accounts",
            &admin,
            body(json!({"name": "", "budget": 5})),
            bad,
            inv,
        ),
        row(
            "http: entries page of zero",
            "GET",
            format!("/v1/dashboard/runs/{run}/entries?limit=0"),
            &alice,
            "",
            bad,
            inv,
        ),
        row(
            "http: entries page over the limit",
            "GET",
            format!("/v1/dashboard/runs/{run}/entries?limit=1001"),
            &alice,
            "",
            bad,
            inv,
        ),
        row(
            "http: entries page not a number",
            "GET",
            format!("/v1/dashboard/runs/{run}/entries?limit=abc"),
            &alice,
            "",
            bad,
            malformed,
        ),
        row(
            "http: entries of another account's run",
            "GET",
            format!("/v1/dashboard/runs/{theirs}/entries"),
            &alice,
            "",
            403,
            "permission_denied",
        ),
        row(
            "http: unknown bucket width",
            "GET",
            "/v1/dashboard/series?bucket=5parsecs",
            &alice,
            "",
            bad,
            malformed,
        ),
        row(
            "http: unknown route",
            "GET",
            "/v1/nothing-here",
            &alice,
            "",
            404,
            "no_route",
        ),
        row(
            "http: wrong method",
            "GET",
            &annotate,
            &alice,
            "",
            405,
            "method_not_allowed",
        ),
        row(
            "http: a body that is an array of the fields",
            "POST",
            &annotate,
            &alice,
            body(json!(["h", [good]])),
            bad,
            malformed,
        ),
        row(
            "http: demo episodes with a fraction",
            "POST",
            &demonstrate,
            &alice,
            demo_body(json!(2.5), json!(1), "full"),
            bad,
            malformed,
        ),
        row(
            "http: account name holding a NUL",
            "POST",
            "/v1/admin/accounts",
            &admin,
            body(json!({"name": "a\u{0}b", "budget": 5})),
            bad,
            inv,
        ),
        row(
            "http: run id holding a NUL",
            "GET",
            "/v1/runs/run%00x",
            &alice,
            "",
            404,
            "not_found",
        ),
        row(
            "http: runs cursor that is no run of the account",
            "GET",
            format!("/v1/dashboard/accounts/{alice_id}/runs?after={theirs}"),
            &alice,
            "",
            404,
            "not_found",
        ),
        row(
            "http: bucket width of 11 digits",
            "GET",
            "/v1/dashboard/series?bucket=10000000000ms",
            &alice,
            "",
            bad,
            malformed,
        ),
    ];
    // Last, as it may change the budget if it were accepted: a top-up the budget cannot hold.
    http_rows.push(row(
        "http: top-up overflowing the budget",
        "POST",
        format!("/v1/admin/accounts/{alice_id}/top-up"),
        &admin,
        body(json!({"amount": i64::MAX})),
        bad,
        inv,
    ));

    let (n_grpc, n_http) = (grpc_rows.len(), http_rows.len());
    let mut wrong = Vec::new();
    for r in grpc_rows {
        let got = tokio::time::timeout(std::time::Duration::from_secs(30), r.call)
            .await
            .unwrap_or_else(|_| panic!("{}: no answer", r.name));
        let got = match got {
            Ok(()) => "OK".to_owned(),
            Err(s) => format!(
                "{:?} {}",
                s.code(),
                s.metadata()
                    .get("x-stagger-error")
                    .and_then(|v| v.to_str().ok())
                    .unwrap_or("-")
            ),
        };
        let want = format!("{:?} {}", r.code, r.meta.unwrap_or("-"));
        if got != want {
            wrong.push(format!("{}: want {want}, got {got}", r.name));
        }
    }
    for r in http_rows {
        let (status, v) = tokio::time::timeout(
            std::time::Duration::from_secs(30),
            raw.send(r.method, &r.path, r.auth.as_deref(), r.content_type, r.body),
        )
        .await
        .unwrap_or_else(|_| panic!("{}: no answer", r.name));
        let code = v["error"]["code"].as_str().unwrap_or("-");
        let has_message = v["error"]["message"]
            .as_str()
            .is_some_and(|m| !m.is_empty());
        if (status, code) != (r.status, r.code) || !has_message {
            wrong.push(format!(
                "{}: want {} {}, got {status} {v}",
                r.name, r.status, r.code
            ));
        }
    }

    // Nothing of the table was charged, and no account was created.
    let after = (
        raw.entries(&alice, &run).await,
        raw.entries(&alice, &closed).await,
    );
    let accounts_after = raw.get("/v1/admin/accounts", &admin).await["accounts"]
        .as_array()
        .expect("accounts")
        .len();
    println!(
        "hostile: table: {} bad requests ({n_grpc} gRPC, {n_http} HTTP), {} with another status; \
         spent {} -> {}, ledger entries {entries:?} -> {after:?}",
        n_grpc + n_http,
        wrong.len(),
        spent,
        raw.spent(&alice).await
    );
    assert!(
        wrong.is_empty(),
        "{} rows got another status:\n{}",
        wrong.len(),
        wrong.join("\n")
    );
    assert_eq!(raw.spent(&alice).await, spent);
    assert_eq!(raw.spent(&mallory).await, 0);
    assert_eq!(after, entries);
    assert_eq!(raw.entries(&mallory, &theirs).await, 0);
    assert_eq!(accounts_after, accounts);
}
