//! The load tool (`stagger-bench`) against a real server: over gRPC (unary and stream) and HTTP,
//! single states and batches, its usage check against the server's ledger, refusals counted by
//! status when the budget runs out (and nothing charged beyond it), a mismatch detected when
//! someone else charges the same run, a wrong key refused with a clear error, and the real
//! binary end to end.

use std::time::Duration;

use stagger_bench::{
    ConnectOptions, Kind, LoadSpec, Report, RunChoice, ToolConfig, ToolError, Transport,
};

use crate::harness::{TestServer, cartpole_states, usage};

fn config(
    url: String,
    transport: Transport,
    key: &str,
    clients: usize,
    batch: usize,
) -> ToolConfig {
    ToolConfig {
        url,
        transport,
        key: key.into(),
        run: RunChoice::Open {
            expert: "cartpole".into(),
            environment: None,
        },
        spec: LoadSpec {
            clients,
            batch,
            kind: Kind::Interactive,
            stream: false,
            duration: Some(Duration::from_millis(1000)),
            requests: None,
        },
        connect: ConnectOptions {
            connections: 2,
            ..ConnectOptions::default()
        },
        seed: 1,
        states: 512,
    }
}

fn url(t: &TestServer, transport: Transport) -> String {
    match transport {
        Transport::Http => t.server().http_url(),
        Transport::Grpc | Transport::GrpcStream => t.server().grpc_url(),
    }
}

/// Asserts a clean load: requests answered, none failed, the check passed, and the usage the tool
/// read after the load equal to the server's own usage of the run (read by another client).
async fn assert_clean(t: &TestServer, key: &str, r: &Report, batch: usize) {
    assert!(r.load.answered > 0, "{}", r.text());
    assert_eq!(r.load.failed(), 0, "{}", r.text());
    assert_eq!(r.load.replayed, 0);
    assert!(r.passed(), "{}", r.text());
    assert_eq!(r.load.received.interactive, r.load.answered * batch as u64);
    assert_eq!(r.usage.before.interactive_count, 0);
    let ledger = usage(&mut t.client(Some(key)).await, &r.run_id).await;
    assert_eq!(ledger.interactive_count, r.load.received.interactive);
    assert_eq!(ledger.spent, r.load.received.charged);
    assert_eq!(stagger_bench::Usage::from(ledger), r.usage.after);
    assert!(r.load.latency.count == r.load.answered && r.load.latency.p50_ms > 0.0);
    assert!(r.load.latency.p50_ms <= r.load.latency.p99_ms);
    assert!(r.load.latency.p99_ms <= r.load.latency.max_ms);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn loads_over_grpc_and_http_single_and_batched_match_the_ledger() {
    let t = TestServer::start().await;
    let (_, key) = t.account("load", 100_000_000).await;
    for (transport, clients, batch) in [
        (Transport::Grpc, 8, 1),
        (Transport::Grpc, 2, 64),
        (Transport::GrpcStream, 4, 1),
        (Transport::Http, 8, 1),
        (Transport::Http, 2, 64),
    ] {
        let mut cfg = config(url(&t, transport), transport, &key, clients, batch);
        cfg.spec.duration = Some(Duration::from_millis(600));
        let r = stagger_bench::tool::run(&cfg).await.expect("the load runs");
        assert_eq!(r.transport, transport);
        assert_clean(&t, &key, &r, batch).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_count_and_an_existing_run() {
    let t = TestServer::start().await;
    let (_, key) = t.account("count", 1_000_000).await;
    let mut cfg = config(url(&t, Transport::Http), Transport::Http, &key, 4, 3);
    cfg.spec.duration = None;
    cfg.spec.requests = Some(50);
    let first = stagger_bench::tool::run(&cfg).await.expect("the load runs");
    assert_eq!(first.load.requests, 50);
    assert_clean(&t, &key, &first, 3).await;
    // The same run again over gRPC: fresh keys (no replays), and the check counts from the usage
    // the run already had.
    let mut cfg = config(url(&t, Transport::Grpc), Transport::Grpc, &key, 4, 3);
    cfg.run = RunChoice::Existing(first.run_id.clone());
    cfg.spec.duration = None;
    cfg.spec.requests = Some(20);
    let second = stagger_bench::tool::run(&cfg).await.expect("the load runs");
    assert_eq!(second.run_id, first.run_id);
    assert_eq!(second.load.answered, 20);
    assert_eq!(second.load.replayed, 0);
    assert!(second.passed(), "{}", second.text());
    assert_eq!(second.usage.before.interactive_count, 150);
    assert_eq!(second.usage.after.interactive_count, 210);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn budget_refusals_are_counted_by_status_and_nothing_beyond_the_budget_is_charged() {
    let t = TestServer::start().await;
    for transport in [Transport::Grpc, Transport::Http] {
        // 50 credits, 4 states a request: 12 requests fit (48), every later one is refused whole.
        let (_, key) = t.account("tiny", 50).await;
        let mut cfg = config(url(&t, transport), transport, &key, 4, 4);
        cfg.spec.duration = Some(Duration::from_millis(500));
        let r = stagger_bench::tool::run(&cfg).await.expect("the load runs");
        assert!(r.passed(), "{}", r.text());
        assert_eq!(r.load.answered, 12, "{}", r.text());
        assert_eq!(r.load.received.interactive, 48);
        let status = match transport {
            Transport::Http => "HTTP 402 budget_exhausted",
            _ => "RESOURCE_EXHAUSTED budget_exhausted",
        };
        let refused = r.load.errors.get(status).map_or(0, |e| e.count);
        assert!(refused > 0, "{}", r.text());
        assert_eq!(
            r.load.failed(),
            refused,
            "only budget refusals: {}",
            r.text()
        );
        assert_eq!(r.load.requests, r.load.answered + refused);
        let ledger = usage(&mut t.client(Some(&key)).await, &r.run_id).await;
        assert_eq!(ledger.spent, 48);
        assert_eq!(ledger.interactive_count, 48);
        assert!(r.text().contains(status));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn another_client_charging_the_same_run_is_a_mismatch() {
    let t = TestServer::start().await;
    let (_, key) = t.account("shared", 1_000_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = c
        .open_run(stagger_proto::v1::OpenRunRequest {
            expert: "cartpole".into(),
            label: "shared".into(),
            ..Default::default()
        })
        .await
        .expect("open run")
        .into_inner()
        .run_id;
    let mut cfg = config(url(&t, Transport::Grpc), Transport::Grpc, &key, 2, 1);
    cfg.run = RunChoice::Existing(run.clone());
    cfg.spec.duration = Some(Duration::from_millis(800));
    let load = tokio::spawn(async move { stagger_bench::tool::run(&cfg).await });
    // Meanwhile single states charged on the same run, every 50 ms, by a client the tool does not
    // know about (those after the tool's first usage read and before its last one are seen).
    let states = cartpole_states(1, 3);
    let mut outsider = 0;
    while !load.is_finished() {
        crate::harness::annotate(&mut c, &run, &format!("outsider-{outsider}"), &states)
            .await
            .expect("annotate");
        outsider += 1;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let r = load.await.unwrap().expect("the load runs");
    assert!(!r.passed(), "{}", r.text());
    let grew = r.usage.after.interactive_count - r.usage.before.interactive_count;
    assert!(
        grew > r.load.received.interactive && grew <= r.load.received.interactive + outsider,
        "grew {grew}, received {}, outsider {outsider}",
        r.load.received.interactive
    );
    assert!(r.text().contains("MISMATCH"), "{}", r.text());
    assert!(
        r.usage.mismatches[0].contains("interactive states grew by"),
        "{:?}",
        r.usage.mismatches
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_key_is_a_clear_error() {
    let t = TestServer::start().await;
    for transport in [Transport::Grpc, Transport::Http] {
        let cfg = config(
            url(&t, transport),
            transport,
            "stg_not-a-key-0123456789",
            2,
            1,
        );
        let e = stagger_bench::tool::run(&cfg)
            .await
            .expect_err("a wrong key is refused");
        let ToolError::Setup { step, failure, .. } = &e else {
            panic!("expected a setup error, got {e}");
        };
        assert_eq!(*step, "opening a run");
        assert!(failure.is_unauthenticated(), "{failure}");
        let text = e.to_string();
        assert!(
            text.contains("the server refused the API key") && text.contains("STAGGER_API_KEY"),
            "{text}"
        );
    }
}

/// The `stagger-bench` binary that the suite's own build made: `cargo test --workspace` builds the
/// bench package's binary for that package's CLI tests, in the profile folder above this test's
/// `deps/`. (Building it here with `cargo build` would resolve other features and rebuild much of
/// the tree.)
fn bench_binary() -> std::path::PathBuf {
    let exe = std::env::current_exe().expect("the test's path");
    let profile = exe
        .parent()
        .and_then(std::path::Path::parent)
        .expect("the test runs from target/<profile>/deps");
    let bin = profile.join(format!("stagger-bench{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.is_file(),
        "{} is missing: run the suite as the README says (`cargo test --workspace` builds it)",
        bin.display()
    );
    bin
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_runs_a_load_and_reports_json() {
    let exe = bench_binary();
    let t = TestServer::start().await;
    let (_, key) = t.account("cli", 1_000_000).await;
    let grpc = t.server().grpc_url();
    let run = |args: Vec<String>, key: &str| {
        let exe = exe.clone();
        let key = key.to_owned();
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(exe)
                .args(args)
                .env("STAGGER_API_KEY", key)
                .output()
                .expect("the binary runs")
        })
    };
    let args: Vec<String> = [
        "--grpc",
        &grpc,
        "--expert",
        "cartpole",
        "--clients",
        "4",
        "--batch",
        "8",
        "--duration",
        "0.8",
        "--json",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let out = run(args.clone(), &key).await.unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(v["passed"], true);
    let answered = v["load"]["answered"].as_u64().unwrap();
    assert!(answered > 0);
    assert_eq!(v["load"]["received"]["interactive"], answered * 8);
    assert!(v["requests_per_sec"].as_f64().unwrap() > 0.0);
    assert!(v["load"]["latency"]["p99_ms"].as_f64().unwrap() > 0.0);
    let ledger = usage(
        &mut t.client(Some(&key)).await,
        v["run_id"].as_str().unwrap(),
    )
    .await;
    assert_eq!(ledger.interactive_count, answered * 8);
    // Over HTTP with the text report.
    let http = t.server().http_url();
    let out = run(
        ["--http", &http, "--expert", "cartpole", "--requests", "30"]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        &key,
    )
    .await
    .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains("30 sent, 30 answered, 0 failed"),
        "{stdout}"
    );
    assert!(stdout.contains("usage       OK"), "{stdout}");
    // A wrong key: exit status 2 and the reason on stderr.
    let out = run(args, "stg_wrong-key-0123456789").await.unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("the server refused the API key"),
        "{stderr}"
    );
}
