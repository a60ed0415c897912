//! The learner against a real annotation server over gRPC on loopback (real SQLite ledger, real
//! experts): learning, prices by kind, totals against the ledger, budget exhaustion, determinism,
//! and every algorithm on the hybrid toy MDP.
//!
//! The learner is blocking (its gRPC client drives its own runtime), so each run happens on a
//! blocking thread while the server runs on the test's runtime.

use stagger_lab::outputs;
use stagger_learner::{
    Algo, AnnotatorError, GrpcAnnotator, GrpcConfig, LearnerError, PoolSource, RunConfig,
    StopReason, WarmStart,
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

    // "WSD (1/4)": a quarter of the annotations are one-state-per-trajectory demonstrations:
    // 200 / (1 + 3 * 2) = 28 offline, then 86 queries at 2.
    let mut c = cartpole(Algo::WarmStagger, 200, 3);
    c.warm_start = WarmStart::Fraction { k: 4 };
    let r = learn(url, key.clone(), c).await.unwrap();
    r.check_usage().unwrap();
    let u = server_usage(&ts, &key, &r.run_id).await;
    assert_eq!((u.offline_count, u.offline_cost), (28, 28));
    assert_eq!((u.interactive_count, u.interactive_cost), (86, 172));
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
async fn bc_with_label_every_k_buys_every_kth_state_of_each_trajectory_over_the_server() {
    let ts = TestServer::start().await;
    let (_, key) = ts.account("bd-bc", 1_000).await;
    let mut c = cartpole(Algo::Bc, 120, 2);
    c.bc_label_every = Some(20);
    let r = learn(ts.server().grpc_url(), key.clone(), c).await.unwrap();
    r.check_usage().unwrap();
    assert_eq!(r.tally.interactive, 0);
    assert!(
        r.tally.offline > 0 && r.tally.offline <= 120,
        "{:?}",
        r.tally
    );
    let u = server_usage(&ts, &key, &r.run_id).await;
    assert_eq!(u.offline_count, r.tally.offline);
    // The cartpole expert's episodes last 500 steps: 25 states each, 20 apart from a phase < 20.
    let mut by_episode = std::collections::BTreeMap::<u64, Vec<u32>>::new();
    for p in &r.purchases {
        by_episode.entry(p.episode).or_default().push(p.t);
    }
    assert!(by_episode.len() >= 4, "{by_episode:?}");
    for ts in by_episode.values() {
        assert!(ts[0] < 20, "{ts:?}");
        assert!(ts.windows(2).all(|w| w[1] - w[0] == 20), "{ts:?}");
    }
    let phases: std::collections::HashSet<u32> = by_episode.values().map(|ts| ts[0]).collect();
    assert!(phases.len() > 1, "a phase per trajectory: {phases:?}");
    // An interval of 0 is a configuration error, before anything is bought.
    let mut zero = cartpole(Algo::Bc, 120, 2);
    zero.bc_label_every = Some(0);
    let e = learn(ts.server().grpc_url(), key.clone(), zero)
        .await
        .err()
        .unwrap();
    assert!(e.to_string().contains("--label-every"), "{e}");
    assert_eq!(server_usage(&ts, &key, "").await.spent, u.spent);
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

/// Labelled time steps per episode of a run's aggregate.
fn steps_per_episode(data: &stagger_core::Dataset) -> std::collections::BTreeMap<u64, Vec<u32>> {
    let mut m: std::collections::BTreeMap<u64, Vec<u32>> = Default::default();
    for i in &data.items {
        m.entry(i.episode).or_default().push(i.t);
    }
    m
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bootstrap_dagger_and_mftpl_with_a_narrow_learner_charge_their_labels_per_rollout() {
    let ts = TestServer::start().await;
    let (_, key) = ts.account("ensembles", 10_000).await;
    let url = ts.server().grpc_url();
    // BD-3 with the non-realizable one-layer learner of width 8 learning from the 2x64 expert.
    let mut c = cartpole(Algo::BootstrapDagger, 120, 3);
    c.ensemble.members = 3;
    c.learner.hidden = Some(vec![8]);
    c.eval.every = 60;
    c.eval.episodes = 3;
    let r = learn(url.clone(), key.clone(), c.clone()).await.unwrap();
    r.check_usage().unwrap();
    assert_eq!((r.tally.offline, r.tally.interactive), (0, 120));
    let u = server_usage(&ts, &key, &r.run_id).await;
    assert_eq!((u.spent, u.interactive_count), (120, 120));
    // H = 500: one label every 500 / 50 = 10 steps of each rollout, from the rollout's offset.
    for ts in steps_per_episode(&r.data).values() {
        assert!(ts[0] < 10, "{ts:?}");
        assert!(ts.windows(2).all(|w| w[1] == w[0] + 10), "{ts:?}");
    }
    // The same seed gives the same run.
    let again = learn(url.clone(), key.clone(), c).await.unwrap();
    assert_eq!(again.curve, r.curve);
    assert!(again.model.to_safetensors().unwrap() == r.model.to_safetensors().unwrap());

    // MFTPL-P with the BD run's labels (its run directory's labels.jsonl) as the pool.
    let dir = tempfile::tempdir().unwrap();
    outputs::write_run(dir.path(), &r, "test").unwrap();
    let pool = dir.path().join(outputs::files::LABELS);
    let mut m = cartpole(Algo::Mftpl, 60, 4);
    m.ensemble.members = 2;
    m.ensemble.perturbation = 30.0;
    m.ensemble.pool = Some(PoolSource::File { path: pool });
    m.learner.hidden = Some(vec![8]);
    m.eval.every = 60;
    m.eval.episodes = 2;
    let r = learn(url.clone(), key.clone(), m).await.unwrap();
    r.check_usage().unwrap();
    assert_eq!((r.tally.offline, r.tally.interactive), (0, 60));

    // MFTPL-P buying its pool: two expert trajectories offline, used only as the pool.
    let mut m = cartpole(Algo::Mftpl, 1_040, 4);
    m.ensemble.members = 2;
    m.ensemble.pool = Some(PoolSource::Demos { episodes: 2 });
    m.learner.hidden = Some(vec![4]);
    m.eval.every = 1_000;
    m.eval.episodes = 2;
    let r = learn(url, key, m).await.unwrap();
    r.check_usage().unwrap();
    assert_eq!((r.tally.offline, r.tally.interactive), (1_000, 40));
    assert_eq!(r.data.len(), 40, "the pool is not in the aggregate");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_ensemble_and_learner_settings_are_refused_before_any_charge() {
    let ts = TestServer::start().await;
    let (_, key) = ts.account("refused", 1_000).await;
    let url = ts.server().grpc_url();
    let dir = tempfile::tempdir().unwrap();
    // A pool from another environment: three numbers per state, cartpole observes four.
    let wrong = dir.path().join("pendulum-labels.jsonl");
    let mut d = stagger_core::Dataset::new();
    d.push(stagger_core::LabeledState {
        state: vec![1.0, 0.0, 0.5],
        action: stagger_core::Action::Continuous(vec![0.3]),
        kind: stagger_core::AnnotationKind::Interactive,
        t: 0,
        episode: 0,
    });
    d.write_jsonl(std::fs::File::create(&wrong).unwrap())
        .unwrap();
    let cases: Vec<(RunConfig, &str)> = vec![
        {
            let mut c = cartpole(Algo::BootstrapDagger, 100, 0);
            c.ensemble.members = 0;
            (c, "at least 1 member")
        },
        {
            let mut c = cartpole(Algo::Stagger, 100, 0);
            c.learner.hidden = Some(vec![0]);
            (c, "positive")
        },
        {
            let mut c = cartpole(Algo::Mftpl, 100, 0);
            c.ensemble.pool = Some(PoolSource::File {
                path: dir.path().join("missing.jsonl"),
            });
            (c, "missing.jsonl")
        },
        {
            let mut c = cartpole(Algo::Mftpl, 100, 0);
            c.ensemble.pool = Some(PoolSource::File { path: wrong });
            (c, "observes 4")
        },
        {
            let mut c = cartpole(Algo::Mftpl, 100, 0);
            c.ensemble.pool = Some(PoolSource::Demos { episodes: 1 });
            (c, "pool of 1 expert trajectories")
        },
    ];
    for (c, needle) in cases {
        let e = learn(url.clone(), key.clone(), c)
            .await
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(needle), "{needle}: {e}");
    }
    assert_eq!(server_usage(&ts, &key, "").await.spent, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forward_smile_and_trees_run_over_the_network() {
    let ts = TestServer::start().await;
    let (_, key) = ts.account("iterative", 10_000).await;
    let url = ts.server().grpc_url();
    // DAgger with a decision tree, Algorithm 1: one expert trajectory, then the tree's rollouts.
    let mut c = RunConfig::new(Algo::Dagger, "cartpole", "tree", 1_500, 2);
    c.eval.every = 500;
    c.eval.episodes = 3;
    let r = learn(url.clone(), key.clone(), c).await.unwrap();
    r.check_usage().unwrap();
    assert_eq!(r.tally.offline, 500);
    assert_eq!(r.tally.cost(), 1_500);
    assert!(r.final_eval.mean > 100.0, "{:?}", r.curve);
    // Forward Training on the XOR buttons (H = 10): one policy per step, one label per step.
    let mut f = RunConfig::new(Algo::Forward, "xor", "tabular", 100, 1);
    f.iterative.rollouts = 4;
    f.eval.every = 20;
    f.eval.episodes = 10;
    let r = learn(url.clone(), key.clone(), f).await.unwrap();
    r.check_usage().unwrap();
    let ts_: Vec<u32> = r.data.items.iter().map(|i| i.t).collect();
    let h = ts_.iter().max().unwrap() + 1;
    assert_eq!(r.tally.interactive, 4 * u64::from(h));
    assert_eq!(
        ts_,
        (0..h).flat_map(|t| [t; 4]).collect::<Vec<_>>(),
        "iteration t labels step t"
    );
    assert_eq!(r.stop, StopReason::Finished);
    // SMILe on cartpole: the first iteration is the expert's rollout, every state labelled.
    let mut s = cartpole(Algo::Smile, 700, 1);
    s.iterative.alpha = 0.5;
    s.eval.every = 500;
    s.eval.episodes = 2;
    let r = learn(url, key, s).await.unwrap();
    r.check_usage().unwrap();
    assert_eq!((r.tally.offline, r.tally.interactive), (0, 700));
    let first: Vec<u32> = r.data.items[..500].iter().map(|i| i.t).collect();
    assert_eq!(first, (0..500).collect::<Vec<_>>());
}
