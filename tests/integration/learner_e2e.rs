//! The learner against a real annotation server over gRPC on loopback (real SQLite ledger, real
//! experts): learning, prices by kind, totals against the ledger, budget exhaustion, determinism,
//! and every algorithm on the hybrid toy MDP.
//!
//! The learner is blocking (its gRPC client drives its own runtime), so each run happens on a
//! blocking thread while the server runs on the test's runtime.

use stagger_learner::{
    Algo, AnnotatorError, GrpcAnnotator, GrpcConfig, LearnerError, PoolSource, RunConfig,
    StopReason, WarmStart, outputs,
};
use stagger_proto::v1 as pb;

use crate::harness::{TestServer, learn};

/// The run's usage as the server reports it to a separate client.
async fn server_usage(ts: &TestServer, key: &str, run_id: &str) -> pb::Usage {
    ts.client(Some(key))
        .await
        .get_usage(pb::GetUsageRequest {
            run_id: run_id.into(),
        })
        .await
        .expect("usage")
        .into_inner()
}

fn cartpole(algo: Algo, budget: u64, seed: u64) -> RunConfig {
    let mut c = RunConfig::new(algo, "cartpole", "mlp", budget, seed);
    c.eval.every = 50;
    c.eval.episodes = 5;
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stagger_reaches_the_expert_return_on_cartpole_within_a_small_budget() {
    let ts = TestServer::start().await;
    let (_, key) = ts.account("stagger", 1_000).await;
    let r = learn(
        ts.server().grpc_url(),
        key.clone(),
        cartpole(Algo::Stagger, 150, 1),
    )
    .await
    .unwrap();
    r.check_usage().unwrap();
    assert_eq!(r.final_eval.mean, 500.0, "{:?}", r.curve);
    assert_eq!(r.tally.interactive, 150);
    assert_eq!(r.tally.offline, 0);
    assert_eq!(r.stop, StopReason::BudgetSpent);
    // No demonstrations bought, yet the expert's return is known: the catalogue publishes it,
    // and the "to expert" summary uses it.
    assert_eq!(r.expert_return, Some(500.0));
    let u = server_usage(&ts, &key, &r.run_id).await;
    assert_eq!(
        (u.spent, u.interactive_count, u.offline_count),
        (150, 150, 0)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn warm_stagger_pays_the_offline_price_per_demo_state_and_the_interactive_price_per_query() {
    let ts = TestServer::start_with(|c| {
        c.prices.offline = 1;
        c.prices.interactive = 2;
    })
    .await;
    let (_, key) = ts.account("warm", 10_000).await;
    let url = ts.server().grpc_url();

    // One full expert trajectory (cartpole's expert always lasts 500 steps), then 30 queries.
    let mut c = cartpole(Algo::WarmStagger, 560, 2);
    c.warm_start = WarmStart::Episodes { episodes: 1 };
    let r = learn(url.clone(), key.clone(), c).await.unwrap();
    r.check_usage().unwrap();
    let u = server_usage(&ts, &key, &r.run_id).await;
    assert_eq!((u.offline_count, u.offline_cost), (500, 500));
    assert_eq!((u.interactive_count, u.interactive_cost), (30, 60));
    assert_eq!(u.spent, 560);
    assert_eq!(r.prices.interactive, 2 * r.prices.offline);

    // "WSD (1/4)": 50 credits of one-state-per-trajectory demonstrations, then 75 queries at 2.
    let mut c = cartpole(Algo::WarmStagger, 200, 3);
    c.warm_start = WarmStart::Fraction { k: 4 };
    let r = learn(url, key.clone(), c).await.unwrap();
    r.check_usage().unwrap();
    let u = server_usage(&ts, &key, &r.run_id).await;
    assert_eq!((u.offline_count, u.offline_cost), (50, 50));
    assert_eq!((u.interactive_count, u.interactive_cost), (75, 150));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn budget_exhaustion_ends_the_run_cleanly_with_its_results_written() {
    let ts = TestServer::start().await;
    // The account holds fewer credits than the run plans to spend.
    let (_, key) = ts.account("poor", 70).await;
    let mut c = cartpole(Algo::Stagger, 300, 4);
    c.eval.every = 25;
    let r = learn(ts.server().grpc_url(), key.clone(), c).await.unwrap();
    assert!(
        matches!(r.stop, StopReason::BudgetExhausted { .. }),
        "{:?}",
        r.stop
    );
    assert_eq!(r.tally.interactive, 70);
    r.check_usage().unwrap();
    let out = tempfile::tempdir().unwrap();
    outputs::write_run(out.path(), &r, "test").unwrap();
    for f in [
        "config.json",
        "curve.csv",
        "curve.jsonl",
        "summary.json",
        "model.safetensors",
        "plot.png",
    ] {
        let len = std::fs::metadata(out.path().join(f))
            .map(|m| m.len())
            .unwrap_or(0);
        assert!(len > 0, "{f} missing or empty");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.path().join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["stop"]["reason"], "budget_exhausted");
    assert_eq!(summary["usage_matches"], true);
    assert_eq!(summary["server_usage"]["spent"], 70);
    // Curve points at 25 and 50 and the final one at 70.
    let costs: Vec<u64> = r.curve.iter().map(|p| p.cost).collect();
    assert_eq!(costs, vec![25, 50, 70]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_seed_gives_the_same_curve_and_policy() {
    let ts = TestServer::start().await;
    let (_, key) = ts.account("twice", 1_000).await;
    let url = ts.server().grpc_url();
    let mut c = cartpole(Algo::Stagger, 40, 9);
    c.eval.every = 10;
    c.eval.episodes = 3;
    let a = learn(url.clone(), key.clone(), c.clone()).await.unwrap();
    let b = learn(url.clone(), key.clone(), c.clone()).await.unwrap();
    assert_ne!(a.run_id, b.run_id);
    assert_eq!(a.curve, b.curve);
    assert_eq!(
        a.model.to_safetensors().unwrap(),
        b.model.to_safetensors().unwrap()
    );
    c.seed = 10;
    let d = learn(url, key, c).await.unwrap();
    assert_ne!(
        a.model.to_safetensors().unwrap(),
        d.model.to_safetensors().unwrap()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_algorithm_runs_end_to_end_on_hybrid_toy_with_the_tabular_learner() {
    let ts = TestServer::start_with(|c| c.prices.interactive = 2).await;
    let (_, key) = ts.account("toy", 100_000).await;
    let url = ts.server().grpc_url();
    for algo in Algo::ALL {
        let mut c = RunConfig::new(algo, "hybrid-toy", "tabular", 400, 5);
        c.eval.every = 100;
        c.eval.episodes = 5;
        c.ensemble.pool = Some(PoolSource::Demos { episodes: 1 });
        let r = learn(url.clone(), key.clone(), c).await.unwrap();
        r.check_usage().unwrap();
        let u = server_usage(&ts, &key, &r.run_id).await;
        assert_eq!(u.spent, r.tally.cost(), "{algo}");
        assert!(u.spent > 0 && u.spent <= 400, "{algo}: {}", u.spent);
        assert!(!r.curve.is_empty(), "{algo}");
        let (off, int) = (u.offline_count, u.interactive_count);
        match algo {
            Algo::Bc | Algo::LoglossBc => assert_eq!((off % 100, int), (0, 0), "{algo}"),
            Algo::BcSampled => assert_eq!((off, int), (400, 0)),
            Algo::Stagger => assert_eq!((off, int), (0, 200)),
            // A quarter of the annotations offline at C = 2: 400 / (1 + 3 * 2) = 57 offline.
            Algo::WarmStagger => assert_eq!((off, int), (57, 171)),
            Algo::Dagger | Algo::LoglossDagger => assert!(off == 100 && int > 0, "{off} {int}"),
            // One label every H / 50 = 2 steps of each rollout until the budget is spent.
            Algo::BootstrapDagger => assert_eq!((off, int), (0, 200)),
            // The pool (one expert trajectory) is bought offline first.
            Algo::Mftpl => assert_eq!((off, int), (100, 150)),
            // One label per step, H = 100 iterations (the toy never ends an episode early).
            Algo::Forward => assert_eq!((off, int), (0, 100)),
            // Every visited state, the first iteration's as the expert acts.
            Algo::Smile => assert_eq!((off, int), (0, 200)),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_setups_fail_fast_and_charge_nothing() {
    let ts = TestServer::start().await;
    let (_, key) = ts.account("careful", 1_000).await;
    let url = ts.server().grpc_url();

    // Too small a budget for the requested demonstrations: refused before any charge.
    let mut c = cartpole(Algo::WarmStagger, 600, 1);
    c.warm_start = WarmStart::Episodes { episodes: 2 };
    let err = learn(url.clone(), key.clone(), c).await.err().unwrap();
    assert!(matches!(err, LearnerError::BudgetTooSmall { .. }), "{err}");
    let account = server_usage(&ts, &key, "").await;
    assert_eq!(account.spent, 0);

    // A wrong key and an unreachable server fail at connect with a clear error.
    let u = url.clone();
    let wrong = tokio::task::spawn_blocking(move || {
        GrpcAnnotator::connect(GrpcConfig::new(u, "nope")).err()
    })
    .await
    .unwrap()
    .unwrap();
    assert!(
        matches!(wrong, AnnotatorError::Unauthenticated(_)),
        "{wrong}"
    );
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let gone = tokio::task::spawn_blocking(move || {
        GrpcAnnotator::connect(GrpcConfig::new(format!("http://127.0.0.1:{port}"), "k")).err()
    })
    .await
    .unwrap();
    let msg = gone.unwrap().to_string();
    assert!(
        msg.contains("unreachable") && msg.contains(&port.to_string()),
        "{msg}"
    );

    // Unknown names are refused with the valid ones before anything is opened.
    let bad = RunConfig::new(Algo::Stagger, "cartpol", "mlp", 10, 0);
    let err = learn(url, key.clone(), bad)
        .await
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("cartpole") && err.contains("hybrid-toy"),
        "{err}"
    );

    assert_eq!(server_usage(&ts, &key, "").await.spent, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retry_after_a_lost_response_replays_and_never_pays_twice() {
    let ts = TestServer::start_with(|c| c.prices.interactive = 2).await;
    let (_, key) = ts.account("flaky", 10_000).await;
    let (url, k) = (ts.server().grpc_url(), key.clone());
    let (run_id, retries, labels, demo_states) = tokio::task::spawn_blocking(move || {
        use stagger_learner::{Annotator, DemoMode, RunSpec};
        let mut ann = GrpcAnnotator::connect(GrpcConfig::new(url, k)).unwrap();
        let run = ann
            .open_run(&RunSpec {
                expert: "cartpole".into(),
                environment: "cartpole".into(),
                budget_cap: None,
                label: "flaky".into(),
            })
            .unwrap();
        let states = vec![vec![0.01, 0.0, -0.02, 0.0], vec![0.0, 0.1, 0.0, -0.1]];
        // The first two answers are lost after the server charged; the third attempt replays.
        ann.lose_next_responses(2);
        let labels = ann.annotate(&states).unwrap();
        ann.lose_next_responses(1);
        let demo = ann.demonstrate(2, 7, DemoMode::OneStatePerEpisode).unwrap();
        (run.run_id, ann.retries(), labels, demo.states())
    })
    .await
    .unwrap();
    assert_eq!(retries, 3);
    assert_eq!(labels.actions.len(), 2);
    assert_eq!(labels.charged, 4);
    assert_eq!(demo_states, 2);
    // Each state was charged exactly once although its request reached the server several times.
    let u = server_usage(&ts, &key, &run_id).await;
    assert_eq!((u.interactive_count, u.interactive_cost), (2, 4));
    assert_eq!((u.offline_count, u.offline_cost), (2, 2));
    assert_eq!(u.spent, 6);
}
