//! A bounded soak of the real binary: many learner-like clients mixing unary and streamed
//! annotation, demonstrations, usage and dashboard reads over gRPC and HTTP, a poor account that
//! runs into its budget and deliberate bad requests. The server's memory must stay flat, every error
//! must be an intended refusal, and the ledger must reconcile with what the clients were charged.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use parking_lot::Mutex;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::json;
use stagger_proto::v1 as pb;

use crate::common::*;

/// What the clients of one account saw.
#[derive(Debug, Default)]
struct Tally {
    requests: u64,
    /// Credits of the fresh (non-replayed) charges.
    charged: u64,
    /// Fresh charges.
    charges: u64,
    /// Replays checked identical.
    replays: u64,
    /// Refusals the test provoked, by code.
    intended: BTreeMap<String, u64>,
    /// Anything else, by code (must stay empty).
    unexpected: BTreeMap<String, u64>,
}

impl Tally {
    fn charge(&mut self, amount: u64) {
        self.requests += 1;
        self.charged += amount;
        self.charges += 1;
    }
    fn other(&mut self) {
        self.requests += 1;
    }
    fn refused(&mut self, code: String, intended: bool) {
        self.requests += 1;
        let map = if intended {
            &mut self.intended
        } else {
            &mut self.unexpected
        };
        *map.entry(code).or_default() += 1;
    }
}

/// Between 1 and `max` valid states.
fn some_states(rng: &mut StdRng, max: usize) -> Vec<Vec<f32>> {
    let n = rng.random_range(1..=max);
    cartpole_states(rng, n)
}

/// The kinds of client, by task index.
const KINDS: usize = 8;

struct Shared {
    grpc_url: String,
    http_url: String,
    rich_key: String,
    poor_key: String,
    rich_runs: Vec<String>,
    poor_run: String,
    rich: Mutex<Tally>,
    poor: Mutex<Tally>,
}

fn code_of(r: &Result<(u16, serde_json::Value), String>) -> String {
    match r {
        Ok((s, v)) => format!("{s} {}", v["error"]["code"].as_str().unwrap_or("?")),
        Err(e) => format!("transport: {e}"),
    }
}

/// One client: runs requests of its kind until `until`.
async fn client(s: Arc<Shared>, task: usize, until: Instant) {
    let mut rng = StdRng::seed_from_u64(0x50a4 + task as u64);
    let http = Http::new(&s.http_url);
    let kind = task % KINDS;
    let key = if kind == 6 { &s.poor_key } else { &s.rich_key };
    let mut g = grpc(&s.grpc_url, key).await;
    let run = if kind == 6 {
        s.poor_run.clone()
    } else {
        s.rich_runs[task % s.rich_runs.len()].clone()
    };
    let mut n = 0u64;
    // Earlier fresh annotate requests of this client (key, states, charged), for replays.
    let mut done: Vec<(String, Vec<Vec<f32>>, u64)> = Vec::new();
    while Instant::now() < until {
        n += 1;
        let idem = format!("t{task}-{n}");
        match kind {
            // Unary annotate over gRPC; the poor account's client too (it runs into its budget).
            0 | 6 => {
                let states = some_states(&mut rng, 16);
                let r = g.annotate(annotate_request(&run, &idem, &states)).await;
                let tally = if kind == 6 { &s.poor } else { &s.rich };
                match r {
                    Ok(a) => tally.lock().charge(a.into_inner().charged),
                    Err(e) => {
                        let code = grpc_error_code(&e);
                        let intended = kind == 6 && code == "budget_exhausted";
                        tally.lock().refused(code, intended);
                        if intended {
                            tokio::time::sleep(Duration::from_millis(5)).await;
                        }
                    }
                }
            }
            // A bidirectional stream of 20 requests in lock step.
            1 => {
                let (tx, rx) = tokio::sync::mpsc::channel(4);
                let call = g.annotate_stream(tokio_stream::wrappers::ReceiverStream::new(rx));
                let first =
                    annotate_request(&run, &format!("{idem}-0"), &cartpole_states(&mut rng, 3));
                tx.send(first).await.expect("stream open");
                let mut inbound = match call.await {
                    Ok(r) => r.into_inner(),
                    Err(e) => {
                        s.rich.lock().refused(grpc_error_code(&e), false);
                        continue;
                    }
                };
                for i in 0..20 {
                    match inbound.next().await {
                        Some(Ok(a)) => s.rich.lock().charge(a.charged),
                        Some(Err(e)) => {
                            s.rich.lock().refused(grpc_error_code(&e), false);
                            break;
                        }
                        None => {
                            s.rich.lock().refused("stream ended early".into(), false);
                            break;
                        }
                    }
                    if i < 19 {
                        let next = annotate_request(
                            &run,
                            &format!("{idem}-{}", i + 1),
                            &some_states(&mut rng, 8),
                        );
                        if tx.send(next).await.is_err() {
                            s.rich.lock().refused("stream closed".into(), false);
                            break;
                        }
                    }
                }
            }
            // Annotate over HTTP, remembering the answer for replays.
            2 => {
                let states = some_states(&mut rng, 16);
                let body = json!({"idempotency_key": idem, "states": states});
                let r = http
                    .send(
                        reqwest::Method::POST,
                        &format!("/v1/runs/{run}/annotate"),
                        key,
                        Some(&body),
                    )
                    .await;
                match &r {
                    Ok((200, v)) => {
                        let c = u64_of(&v["charged"]);
                        s.rich.lock().charge(c);
                        done.push((idem, states, c));
                    }
                    _ => s.rich.lock().refused(code_of(&r), false),
                }
            }
            // Demonstrations over gRPC: mostly one state per episode, sometimes a full episode.
            3 => {
                let full = n.is_multiple_of(10);
                let req = pb::DemonstrateRequest {
                    every: 0,
                    run_id: run.clone(),
                    idempotency_key: idem,
                    episodes: rng.random_range(1..=3),
                    seed: rng.random(),
                    mode: if full {
                        pb::DemonstrationMode::Full
                    } else {
                        pb::DemonstrationMode::OneStatePerEpisode
                    } as i32,
                };
                match g.demonstrate(req).await {
                    Ok(stream) => {
                        let mut stream = stream.into_inner();
                        let mut charged = 0;
                        let mut failed = None;
                        while let Some(t) = stream.next().await {
                            match t {
                                Ok(t) => charged += t.charged,
                                Err(e) => failed = Some(grpc_error_code(&e)),
                            }
                        }
                        match failed {
                            None => s.rich.lock().charge(charged),
                            Some(code) => demo_refused(&s, code).await,
                        }
                    }
                    Err(e) => demo_refused(&s, grpc_error_code(&e)).await,
                }
            }
            // Demonstrations over HTTP.
            4 => {
                let body = json!({
                    "idempotency_key": idem,
                    "episodes": rng.random_range(1..=3),
                    "seed": rng.random::<u32>(),
                    "mode": if n.is_multiple_of(10) { "full" } else { "one_state_per_episode" },
                });
                let r = http
                    .send(
                        reqwest::Method::POST,
                        &format!("/v1/runs/{run}/demonstrate"),
                        key,
                        Some(&body),
                    )
                    .await;
                match &r {
                    Ok((200, v)) => s.rich.lock().charge(u64_of(&v["charged"])),
                    _ => demo_refused(&s, code_of(&r)).await,
                }
            }
            // Reads: usage over both transports and a dashboard page.
            5 => {
                let ok = match n % 3 {
                    0 => g
                        .get_usage(pb::GetUsageRequest {
                            run_id: run.clone(),
                        })
                        .await
                        .map(|_| ())
                        .map_err(|e| grpc_error_code(&e)),
                    1 => http
                        .send(
                            reqwest::Method::GET,
                            &format!("/v1/runs/{run}/usage"),
                            key,
                            None,
                        )
                        .await
                        .and_then(|(st, v)| {
                            if st == 200 {
                                Ok(())
                            } else {
                                Err(format!("{st} {v}"))
                            }
                        }),
                    _ => http
                        .send(reqwest::Method::GET, "/v1/dashboard/accounts", key, None)
                        .await
                        .and_then(|(st, v)| {
                            if st == 200 {
                                Ok(())
                            } else {
                                Err(format!("{st} {v}"))
                            }
                        }),
                };
                match ok {
                    Ok(()) => s.rich.lock().other(),
                    Err(code) => s.rich.lock().refused(code, false),
                }
            }
            // Replays of earlier keys (must be identical, uncharged) and deliberate bad input.
            _ => {
                if n.is_multiple_of(2) {
                    let bad = vec![vec![0.0f32; 3]];
                    match g.annotate(annotate_request(&run, &idem, &bad)).await {
                        Ok(_) => s.rich.lock().refused("bad state answered".into(), false),
                        Err(e) => {
                            let code = grpc_error_code(&e);
                            let intended = code == "invalid_argument";
                            s.rich.lock().refused(code, intended);
                        }
                    }
                } else if let Some((k, states, c)) =
                    done.get(rng.random_range(0..done.len().max(1))).cloned()
                {
                    match g.annotate(annotate_request(&run, &k, &states)).await {
                        Ok(a) => {
                            let a = a.into_inner();
                            let mut t = s.rich.lock();
                            t.other();
                            if a.replayed && a.charged == c {
                                t.replays += 1;
                            } else {
                                t.unexpected.insert(format!("replay of {k} differs"), 1);
                            }
                        }
                        Err(e) => s.rich.lock().refused(grpc_error_code(&e), false),
                    }
                } else {
                    // Nothing to replay yet: a fresh single-state request to replay later.
                    let states = cartpole_states(&mut rng, 1);
                    match g.annotate(annotate_request(&run, &idem, &states)).await {
                        Ok(a) => {
                            let c = a.into_inner().charged;
                            s.rich.lock().charge(c);
                            done.push((idem, states, c));
                        }
                        Err(e) => s.rich.lock().refused(grpc_error_code(&e), false),
                    }
                }
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bounded_soak_keeps_memory_flat_refuses_only_on_purpose_and_reconciles() {
    tokio::time::timeout(Duration::from_secs(900), soak())
        .await
        .expect("the soak finishes within its time bound");
}

async fn soak() {
    let full = full_mode();
    let secs: u64 = std::env::var("STAGGER_SOAK_SECS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(if full { 120 } else { 5 });
    let tasks = 32;
    let warm_up = Duration::from_secs(1);
    let dir = tempfile::tempdir().expect("temp dir");
    let server = ServerProcess::start(dir.path(), &[]);
    let http = Http::new(&server.http_url);
    let (_, rich_key) = http.account("soak-rich", u64::MAX >> 2).await;
    let poor_budget = 500;
    let (_, poor_key) = http.account("soak-poor", poor_budget).await;
    let mut rich_runs = Vec::new();
    for i in 0..4 {
        rich_runs.push(http.open_run(&rich_key, &format!("soak-{i}")).await);
    }
    let poor_run = http.open_run(&poor_key, "soak-poor").await;
    let shared = Arc::new(Shared {
        grpc_url: server.grpc_url.clone(),
        http_url: server.http_url.clone(),
        rich_key: rich_key.clone(),
        poor_key: poor_key.clone(),
        rich_runs: rich_runs.clone(),
        poor_run: poor_run.clone(),
        rich: Mutex::new(Tally::default()),
        poor: Mutex::new(Tally::default()),
    });
    let rss_idle = server.rss_kib();
    let started = Instant::now();
    let until = started + warm_up + Duration::from_secs(secs);
    let handles: Vec<_> = (0..tasks)
        .map(|t| tokio::spawn(client(shared.clone(), t, until)))
        .collect();
    tokio::time::sleep(warm_up).await;
    let rss_start = server.rss_kib();
    let mut rss_peak = rss_start;
    while Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(250)).await;
        rss_peak = rss_peak.max(server.rss_kib());
    }
    for h in handles {
        tokio::time::timeout(Duration::from_secs(60), h)
            .await
            .expect("a client stops at the deadline")
            .expect("client task");
    }
    let rss_end = server.rss_kib();
    let wall = started.elapsed().as_secs_f64();

    // Ledger reconciliation, per account.
    let rich_usage = http.ok_get("/v1/usage", &rich_key).await;
    let poor_usage = http.ok_get("/v1/usage", &poor_key).await;
    let mut rich_entries = Vec::new();
    for run in &rich_runs {
        rich_entries.extend(http.entries(&rich_key, run).await);
    }
    let poor_entries = http.entries(&poor_key, &poor_run).await;
    let sum = |es: &[serde_json::Value]| es.iter().map(|e| u64_of(&e["amount"])).sum::<u64>();
    let rich = shared.rich.lock();
    let poor = shared.poor.lock();

    println!(
        "soak: {tasks} clients for {secs} s (+{} s warm-up), wall {wall:.1} s; rich: {} requests, \
         {} charges, {} credits, {} replays checked, intended refusals {:?}; poor: {} requests, \
         {} charges, {} credits of {poor_budget}, intended refusals {:?}; unexpected {:?} / {:?}; \
         RSS idle {} KiB, after warm-up {} KiB, peak {} KiB, end {} KiB; ledger entries {} + {}",
        warm_up.as_secs(),
        rich.requests,
        rich.charges,
        rich.charged,
        rich.replays,
        rich.intended,
        poor.requests,
        poor.charges,
        poor.charged,
        poor.intended,
        rich.unexpected,
        poor.unexpected,
        rss_idle,
        rss_start,
        rss_peak,
        rss_end,
        rich_entries.len(),
        poor_entries.len(),
    );
    assert!(rich.unexpected.is_empty(), "{:?}", rich.unexpected);
    assert!(poor.unexpected.is_empty(), "{:?}", poor.unexpected);
    assert!(rich.charges > 100, "too little load to prove anything");
    assert!(rich.replays > 0 && rich.intended.contains_key("invalid_argument"));
    assert!(poor.intended.get("budget_exhausted").copied().unwrap_or(0) > 0);
    assert_eq!(u64_of(&rich_usage["spent"]), rich.charged);
    assert_eq!(sum(&rich_entries), rich.charged);
    assert_eq!(rich_entries.len() as u64, rich.charges);
    assert_eq!(u64_of(&poor_usage["spent"]), poor.charged);
    assert_eq!(sum(&poor_entries), poor.charged);
    assert_eq!(poor_entries.len() as u64, poor.charges);
    assert!(poor.charged <= poor_budget);
    assert!(
        rss_end < rss_start + 64 * 1024,
        "RSS grew from {rss_start} KiB to {rss_end} KiB"
    );
}

/// A refused demonstration of the rich account: its clients share one account, which may have only
/// `max_demos_per_account` demonstrations in progress, so a `rate_limited` refusal is intended (and
/// the client waits a little); anything else is not.
async fn demo_refused(s: &Shared, code: String) {
    let intended = code == "rate_limited" || code == "429 rate_limited";
    s.rich.lock().refused(code, intended);
    if intended {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
