//! The annotation server over real gRPC on loopback, with the real built-in experts and a real
//! SQLite ledger: charges, budgets, idempotency, bad input, auth, restart, concurrency, streams,
//! authentication before decoding, request metrics.

use std::collections::{BTreeMap, HashSet};

use futures::StreamExt;
use stagger_core::Action;
use stagger_core::registry;
use stagger_proto::v1 as pb;
use tonic::Code;

use crate::harness::{
    Client, Sample, TestServer, annotate, cartpole_states, pb_states, samples, scrape, usage,
};

fn core_action(a: &pb::Action) -> Action {
    match a.kind.as_ref().expect("action kind") {
        pb::action::Kind::Discrete(i) => Action::Discrete(*i as usize),
        pb::action::Kind::Continuous(c) => Action::Continuous(c.values.clone()),
    }
}

async fn open(c: &mut Client, expert: &str, cap: Option<u64>) -> pb::Run {
    c.open_run(pb::OpenRunRequest {
        expert: expert.into(),
        environment: String::new(),
        budget_cap: cap,
        label: "test".into(),
    })
    .await
    .expect("open run")
    .into_inner()
}

async fn demonstrate(
    c: &mut Client,
    run: &str,
    key: &str,
    episodes: u32,
    seed: u64,
    mode: pb::DemonstrationMode,
) -> Result<Vec<pb::Trajectory>, tonic::Status> {
    demonstrate_with(
        c,
        pb::DemonstrateRequest {
            every: 0,
            run_id: run.into(),
            idempotency_key: key.into(),
            episodes,
            seed,
            mode: mode as i32,
        },
    )
    .await
}

/// Sends `req` and collects its stream of trajectories.
async fn demonstrate_with(
    c: &mut Client,
    req: pb::DemonstrateRequest,
) -> Result<Vec<pb::Trajectory>, tonic::Status> {
    let mut stream = c.demonstrate(req).await?.into_inner();
    let mut out = Vec::new();
    while let Some(t) = stream.next().await {
        out.push(t?);
    }
    Ok(out)
}

fn delivered(ts: &[pb::Trajectory]) -> u64 {
    ts.iter().map(|t| t.steps.len() as u64).sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn charges_equal_states_served_by_kind_and_price() {
    // interactive = 2 x offline, the hybrid experiments' setting.
    let t = TestServer::start_with(|c| c.prices.interactive = 2).await;
    let (_, key) = t.account("alice", 100_000).await;
    let mut c = t.client(Some(&key)).await;

    let catalog = c
        .list_catalog(pb::ListCatalogRequest {})
        .await
        .unwrap()
        .into_inner();
    let cp = catalog
        .experts
        .iter()
        .find(|e| e.name == "cartpole")
        .unwrap();
    let p = cp.default_prices.unwrap();
    assert_eq!((p.offline, p.interactive), (1, 2));
    assert!(catalog.environments.iter().any(|e| e.name == "cartpole"));
    // Each expert with a native environment comes with its reference return, computed as core
    // computes it (the real CartPole expert scores 500 on every episode); one in a bridged
    // environment (Python) publishes its verified return instead of rolling 20 episodes out.
    let verified: std::collections::HashMap<_, _> = registry::experts()
        .into_iter()
        .map(|e| (e.name, e.verified_return))
        .collect();
    for e in &catalog.experts {
        let expected = if registry::is_bridged(&e.environment) {
            verified[e.name.as_str()]
        } else {
            (!e.environment.is_empty()).then(|| {
                let mut env = registry::make_env(&e.environment).unwrap();
                let expert = registry::make_expert(&e.name).unwrap();
                stagger_core::expert_reference(env.as_mut(), expert.as_ref())
                    .unwrap()
                    .mean
            })
        };
        assert_eq!(e.reference_return, expected, "{}", e.name);
    }
    assert_eq!(cp.reference_return, Some(500.0));
    let ll = catalog.experts.iter().find(|e| e.name == "lunar-lander");
    assert_eq!(ll.map(|e| e.reference_return), Some(Some(149.44)));

    let run = open(&mut c, "cartpole", None).await;
    assert_eq!(run.environment, "cartpole");
    let states = cartpole_states(5, 11);
    let r = annotate(&mut c, &run.run_id, "k1", &states).await.unwrap();
    assert_eq!(r.charged, 10);
    assert!(!r.replayed);
    // The labels are the real expert's.
    let expert = registry::make_expert("cartpole").unwrap();
    let got: Vec<Action> = r.actions.iter().map(core_action).collect();
    let want: Vec<Action> = states.iter().map(|s| expert.act(s)).collect();
    assert_eq!(got, want);

    let demo = demonstrate(&mut c, &run.run_id, "d1", 2, 7, pb::DemonstrationMode::Full)
        .await
        .unwrap();
    assert_eq!(demo.len(), 2);
    let n = delivered(&demo);
    assert!(n >= 2);
    for tr in &demo {
        assert_eq!(tr.steps.len() as u32, tr.episode_length);
        assert_eq!(tr.charged, tr.steps.len() as u64);
        // The server's trajectories are real expert rollouts: actions match the expert.
        for s in &tr.steps {
            let st = &s.state.as_ref().unwrap().values;
            assert_eq!(core_action(s.action.as_ref().unwrap()), expert.act(st));
        }
    }

    let u = usage(&mut c, &run.run_id).await;
    assert_eq!((u.interactive_count, u.interactive_cost), (5, 10));
    assert_eq!((u.offline_count, u.offline_cost), (n, n));
    assert_eq!(u.spent, 10 + n);
    let a = usage(&mut c, "").await;
    assert_eq!(a.spent, 10 + n);
    assert_eq!(a.remaining, 100_000 - 10 - n);
    let got_run = c
        .get_run(pb::GetRunRequest {
            run_id: run.run_id.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(got_run.usage.unwrap().spent, 10 + n);
    let prices = got_run.prices.unwrap();
    assert_eq!((prices.offline, prices.interactive), (1, 2));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_state_per_episode_charges_one_per_episode_and_replays() {
    let t = TestServer::start().await;
    let (_, key) = t.account("bob", 10_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let mode = pb::DemonstrationMode::OneStatePerEpisode;
    let demo = demonstrate(&mut c, &run.run_id, "s1", 7, 3, mode)
        .await
        .unwrap();
    assert_eq!(demo.len(), 7);
    assert!(demo.iter().all(|t| t.steps.len() == 1 && t.charged == 1));
    assert!(demo.iter().all(|t| t.steps[0].t < t.episode_length));
    let u = usage(&mut c, &run.run_id).await;
    assert_eq!((u.offline_count, u.spent), (7, 7));

    // A replay regenerates the same trajectories and charges nothing.
    let again = demonstrate(&mut c, &run.run_id, "s1", 7, 3, mode)
        .await
        .unwrap();
    assert!(again.iter().all(|t| t.replayed));
    let strip = |ts: &[pb::Trajectory]| {
        ts.iter()
            .map(|t| (t.env_seed, t.steps.clone(), t.episode_length))
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(&again), strip(&demo));
    assert_eq!(usage(&mut c, &run.run_id).await.spent, 7);

    // Same key, other seed: refused.
    let e = demonstrate(&mut c, &run.run_id, "s1", 7, 4, mode)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert_eq!(usage(&mut c, &run.run_id).await.spent, 7);
}

/// A subsampled demonstration request (`every` K) over gRPC.
async fn demonstrate_every(
    c: &mut Client,
    run: &str,
    key: &str,
    seed: u64,
    every: u32,
) -> Result<Vec<pb::Trajectory>, tonic::Status> {
    demonstrate_with(
        c,
        pb::DemonstrateRequest {
            run_id: run.into(),
            idempotency_key: key.into(),
            episodes: 3,
            seed,
            mode: pb::DemonstrationMode::Subsampled as i32,
            every,
        },
    )
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subsampled_demonstrations_deliver_every_kth_state_and_replay_free_on_both_transports() {
    let t = TestServer::start().await;
    let (_, key) = t.account("sub", 10_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let full = demonstrate(
        &mut c,
        &run.run_id,
        "full",
        3,
        5,
        pb::DemonstrationMode::Full,
    )
    .await
    .unwrap();
    let spent_full = usage(&mut c, &run.run_id).await.spent;
    let sub = demonstrate_every(&mut c, &run.run_id, "sub", 5, 20)
        .await
        .unwrap();
    assert_eq!(sub.len(), 3);
    let mut phases = HashSet::new();
    for (f, s) in full.iter().zip(&sub) {
        assert_eq!(
            (s.env_seed, s.episode_length),
            (f.env_seed, f.episode_length)
        );
        let phase = s.steps[0].t % 20;
        phases.insert(phase);
        let want: Vec<&pb::DemoStep> = f.steps.iter().filter(|d| d.t % 20 == phase).collect();
        assert_eq!(
            s.steps.iter().collect::<Vec<_>>(),
            want,
            "every 20th from its phase"
        );
        assert_eq!(s.charged, s.steps.len() as u64);
    }
    assert!(
        phases.len() > 1,
        "the phase is drawn per episode: {phases:?}"
    );
    let bought = delivered(&sub);
    let u = usage(&mut c, &run.run_id).await;
    assert_eq!(u.spent, spent_full + bought);
    assert_eq!(u.offline_count, delivered(&full) + bought);
    // A replay charges nothing and gives the same states; another interval under the key is refused.
    let again = demonstrate_every(&mut c, &run.run_id, "sub", 5, 20)
        .await
        .unwrap();
    assert!(again.iter().all(|t| t.replayed));
    assert_eq!(
        again.iter().map(|t| t.steps.clone()).collect::<Vec<_>>(),
        sub.iter().map(|t| t.steps.clone()).collect::<Vec<_>>()
    );
    let e = demonstrate_every(&mut c, &run.run_id, "sub", 5, 10)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    // An interval of 0 is refused with nothing charged.
    let e = demonstrate_every(&mut c, &run.run_id, "zero", 5, 0)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(e.message().contains("every"), "{e:?}");
    assert_eq!(usage(&mut c, &run.run_id).await.spent, spent_full + bought);

    // Over HTTP/JSON: the mode as {"subsampled": {"every": K}}; the same seed gives the same
    // states, and the same refusal for 0.
    let h = crate::harness::Http::new(&t);
    let d = h
        .ok_post(
            &format!("/v1/runs/{}/demonstrate", run.run_id),
            &key,
            &serde_json::json!({"idempotency_key": "http-sub", "episodes": 3, "seed": 5,
                "mode": {"subsampled": {"every": 20}}}),
        )
        .await;
    let trajectories = d["trajectories"].as_array().expect("trajectories");
    for (j, s) in trajectories.iter().zip(&sub) {
        let ts: Vec<u64> = j["steps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|st| st["t"].as_u64().unwrap())
            .collect();
        assert_eq!(
            ts,
            s.steps.iter().map(|st| u64::from(st.t)).collect::<Vec<_>>()
        );
    }
    assert_eq!(d["charged"].as_u64(), Some(bought));
    let (status, body) = h
        .post(
            &format!("/v1/runs/{}/demonstrate", run.run_id),
            Some(&key),
            &serde_json::json!({"idempotency_key": "http-zero", "episodes": 1, "seed": 5,
                "mode": {"subsampled": {"every": 0}}}),
        )
        .await;
    assert_eq!(status.as_u16(), 400, "{body}");
    assert_eq!(
        usage(&mut c, &run.run_id).await.spent,
        spent_full + 2 * bought
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn budget_refusal_charges_nothing_for_account_and_run_cap() {
    let t = TestServer::start().await;
    let (_, key) = t.account("carol", 3).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let states = cartpole_states(4, 5);
    let e = annotate(&mut c, &run.run_id, "a", &states)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert_eq!(usage(&mut c, &run.run_id).await.spent, 0);
    annotate(&mut c, &run.run_id, "b", &states[..3])
        .await
        .unwrap();
    let e = annotate(&mut c, &run.run_id, "c", &states[..1])
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    let e = demonstrate(&mut c, &run.run_id, "d", 1, 0, pb::DemonstrationMode::Full)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    let u = usage(&mut c, "").await;
    assert_eq!((u.spent, u.remaining), (3, 0));

    // A run cap below the account budget.
    let (_, key) = t.account("dave", 1_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", Some(5)).await;
    let states = cartpole_states(6, 9);
    let e = annotate(&mut c, &run.run_id, "a", &states)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert!(e.message().contains("run"), "{}", e.message());
    annotate(&mut c, &run.run_id, "b", &states[..5])
        .await
        .unwrap();
    let e = demonstrate(&mut c, &run.run_id, "d", 1, 0, pb::DemonstrationMode::Full)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    let u = usage(&mut c, &run.run_id).await;
    assert_eq!((u.budget, u.spent, u.remaining), (5, 5, 0));
    assert_eq!(usage(&mut c, "").await.spent, 5);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idempotent_replay_does_not_charge_twice_and_mismatch_is_refused() {
    let t = TestServer::start().await;
    let (_, key) = t.account("erin", 1_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let states = cartpole_states(8, 1);
    let first = annotate(&mut c, &run.run_id, "same", &states)
        .await
        .unwrap();
    let second = annotate(&mut c, &run.run_id, "same", &states)
        .await
        .unwrap();
    assert!(!first.replayed && second.replayed);
    assert_eq!(first.actions, second.actions);
    assert_eq!(first.charged, second.charged);
    assert_eq!(usage(&mut c, &run.run_id).await.spent, 8);

    let e = annotate(&mut c, &run.run_id, "same", &states[1..])
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert_eq!(usage(&mut c, &run.run_id).await.spent, 8);

    // A closed run refuses new charges but still replays.
    c.close_run(pb::CloseRunRequest {
        run_id: run.run_id.clone(),
    })
    .await
    .unwrap();
    let e = annotate(&mut c, &run.run_id, "new", &states)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    let replay = annotate(&mut c, &run.run_id, "same", &states)
        .await
        .unwrap();
    assert!(replay.replayed);
    assert_eq!(usage(&mut c, &run.run_id).await.spent, 8);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_bad_input_gets_its_code_and_charges_nothing() {
    let t = TestServer::start_with(|c| c.limits.max_batch = 8).await;
    let (_, key) = t.account("frank", 1_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let good = cartpole_states(3, 2);
    let cases: Vec<(&str, Vec<Vec<f32>>, &str)> = vec![
        (
            "wrong length",
            vec![good[0].clone(), vec![0.0; 3]],
            "wrong length",
        ),
        (
            "NaN",
            vec![
                good[0].clone(),
                good[1].clone(),
                vec![0.0, f32::NAN, 0.0, 0.0],
            ],
            "not finite",
        ),
        (
            "inf",
            vec![vec![0.0, 0.0, f32::INFINITY, 0.0]],
            "not finite",
        ),
        ("out of bounds", vec![vec![10.0, 0.0, 0.0, 0.0]], "outside"),
        ("oversized", cartpole_states(9, 4), "exceeds"),
        ("empty batch", vec![], "no states"),
    ];
    for (name, states, text) in cases {
        let e = annotate(&mut c, &run.run_id, name, &states)
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{name}: {e:?}");
        assert!(e.message().contains(text), "{name}: {}", e.message());
    }
    // The bad state's index in the batch is named.
    let e = annotate(
        &mut c,
        &run.run_id,
        "idx",
        &[
            good[0].clone(),
            good[1].clone(),
            vec![0.0, f32::NAN, 0.0, 0.0],
        ],
    )
    .await
    .unwrap_err();
    assert!(e.message().contains("state 2"), "{}", e.message());

    let e = annotate(&mut c, &run.run_id, "", &good).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = annotate(&mut c, "run_nope", "k", &good).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let e = demonstrate(&mut c, &run.run_id, "z", 0, 0, pb::DemonstrationMode::Full)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    for (expert, env) in [("no-such-expert", ""), ("cartpole", "no-such-env")] {
        let e = c
            .open_run(pb::OpenRunRequest {
                expert: expert.into(),
                environment: env.into(),
                budget_cap: None,
                label: String::new(),
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::NotFound, "{expert}/{env}: {e:?}");
    }
    // (An expert without an environment cannot demonstrate: every built-in one has an environment
    // now, so that refusal is tested on a service of its own, in server/src/service/tests.rs.)

    let u = usage(&mut c, "").await;
    assert_eq!((u.spent, u.interactive_count, u.offline_count), (0, 0, 0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auth_is_required_and_runs_are_private() {
    let t = TestServer::start().await;
    let (_, key_a) = t.account("a", 100).await;
    let (_, key_b) = t.account("b", 100).await;
    let states = cartpole_states(1, 0);

    for key in [None, Some("stg_wrong")] {
        let mut c = t.client(key).await;
        let e = c.list_catalog(pb::ListCatalogRequest {}).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated, "{key:?}");
        let e = annotate(&mut c, "run_x", "k", &states).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated, "{key:?}");
    }

    let mut a = t.client(Some(&key_a)).await;
    let mut b = t.client(Some(&key_b)).await;
    let run = open(&mut a, "cartpole", None).await;
    let e = annotate(&mut b, &run.run_id, "k", &states)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied);
    let e = b
        .get_run(pb::GetRunRequest {
            run_id: run.run_id.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied);
    let e = b
        .get_usage(pb::GetUsageRequest {
            run_id: run.run_id.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied);
    let e = demonstrate(&mut b, &run.run_id, "d", 1, 0, pb::DemonstrationMode::Full)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied);
    assert_eq!(usage(&mut a, &run.run_id).await.spent, 0);

    // An account key cannot use the admin API; the admin key can.
    let mut fake_admin = stagger_proto::v1::admin_client::AdminClient::with_interceptor(
        tonic::transport::Channel::from_shared(t.server().grpc_url())
            .unwrap()
            .connect()
            .await
            .unwrap(),
        crate::harness::Bearer::key(&key_a).expect("ascii key"),
    );
    let e = fake_admin
        .list_accounts(pb::ListAccountsRequest {})
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied);
    let list = t
        .admin()
        .await
        .list_accounts(pb::ListAccountsRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(list.accounts.len(), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_keeps_accounts_runs_charges_and_idempotency() {
    let mut t = TestServer::start().await;
    let admin_key = t.server().admin_key().to_owned();
    let (account_id, key) = t.account("gina", 5_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let states = cartpole_states(4, 8);
    let first = annotate(&mut c, &run.run_id, "k", &states).await.unwrap();
    let demo = demonstrate(&mut c, &run.run_id, "d", 2, 1, pb::DemonstrationMode::Full)
        .await
        .unwrap();
    let spent = 4 + delivered(&demo);
    t.admin()
        .await
        .top_up(pb::TopUpRequest {
            account_id: account_id.clone(),
            amount: 100,
            idempotency_key: "t1".into(),
        })
        .await
        .unwrap();
    drop(c);

    t.restart().await;
    assert_eq!(t.server().admin_key(), admin_key, "admin key file reused");
    let mut c = t.client(Some(&key)).await;
    let u = usage(&mut c, &run.run_id).await;
    assert_eq!(u.spent, spent);
    assert_eq!(u.interactive_count, 4);
    let replay = annotate(&mut c, &run.run_id, "k", &states).await.unwrap();
    assert!(replay.replayed);
    assert_eq!(replay.actions, first.actions);
    let again = demonstrate(&mut c, &run.run_id, "d", 2, 1, pb::DemonstrationMode::Full)
        .await
        .unwrap();
    assert!(again.iter().all(|t| t.replayed));
    assert_eq!(delivered(&again), delivered(&demo));
    let u = usage(&mut c, "").await;
    assert_eq!((u.budget, u.spent), (5_100, spent));
    // The top-up key is remembered too.
    let acc = t
        .admin()
        .await
        .top_up(pb::TopUpRequest {
            account_id: account_id.clone(),
            amount: 100,
            idempotency_key: "t1".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(acc.budget, 5_100);
    let list = t
        .admin()
        .await
        .list_accounts(pb::ListAccountsRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(list.accounts.len(), 1);
    assert_eq!(list.accounts[0].spent, spent);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_clients_never_overspend() {
    const BUDGET: u64 = 1_000;
    const BATCH: usize = 7;
    let t = TestServer::start().await;
    let (account_id, key) = t.account("race", BUDGET).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let states = cartpole_states(BATCH * 4, 21);
    let mut tasks = Vec::new();
    for client in 0..32 {
        let mut c = t.client(Some(&key)).await;
        let run_id = run.run_id.clone();
        let states = states.clone();
        tasks.push(tokio::spawn(async move {
            let (mut received, mut charged) = (0u64, 0u64);
            for i in 0.. {
                let s = &states[(i % 4) * BATCH..(i % 4 + 1) * BATCH];
                match annotate(&mut c, &run_id, &format!("c{client}-{i}"), s).await {
                    Ok(r) => {
                        assert_eq!(r.actions.len(), BATCH);
                        received += r.actions.len() as u64;
                        charged += r.charged;
                    }
                    Err(e) => {
                        assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
                        break;
                    }
                }
            }
            (received, charged)
        }));
    }
    let (mut received, mut charged) = (0, 0);
    for task in tasks {
        let (r, ch) = task.await.unwrap();
        received += r;
        charged += ch;
    }
    let u = usage(&mut c, "").await;
    assert!(u.spent <= BUDGET);
    assert_eq!(u.spent, charged);
    assert_eq!(u.interactive_count, received);
    // Every client stopped only when fewer than one batch was left.
    assert!(BUDGET - u.spent < BATCH as u64, "spent {}", u.spent);

    // The ledger entries add up to the same total.
    let service = t.server().service();
    let caller = service
        .authenticate(Some(&format!("Bearer {key}")))
        .await
        .unwrap();
    let (mut sum, mut after, mut keys) = (0, None, HashSet::new());
    loop {
        let page = service
            .ledger_entries(
                &caller,
                &run.run_id,
                stagger_server::service::PageQuery {
                    after,
                    limit: Some(50),
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        for e in &page.entries {
            sum += e.amount;
            assert_eq!(e.account_id, account_id);
            assert!(keys.insert(e.idempotency_key.clone()), "one entry per key");
        }
        match page.next_after {
            Some(a) => after = Some(a),
            None => break,
        }
    }
    assert_eq!(sum, charged);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn annotate_stream_answers_in_order_and_ends_on_error() {
    let t = TestServer::start().await;
    let (_, key) = t.account("hal", 1_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let states = cartpole_states(12, 3);
    let mut requests: Vec<pb::AnnotateRequest> = (0..4)
        .map(|i| pb::AnnotateRequest {
            run_id: run.run_id.clone(),
            idempotency_key: format!("s{i}"),
            states: pb_states(&states[i * 3..(i + 1) * 3]),
        })
        .collect();
    // The fourth request is bad: the stream must end with its status and charge nothing of it.
    requests[3].states[1].values = vec![f32::NAN; 4];
    let mut out = c
        .annotate_stream(tokio_stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let expert = registry::make_expert("cartpole").unwrap();
    for i in 0..3 {
        let r = out.next().await.unwrap().unwrap();
        assert_eq!(r.idempotency_key, format!("s{i}"));
        let got: Vec<Action> = r.actions.iter().map(core_action).collect();
        let want: Vec<Action> = states[i * 3..(i + 1) * 3]
            .iter()
            .map(|s| expert.act(s))
            .collect();
        assert_eq!(got, want);
    }
    let e = out.next().await.unwrap().unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(out.next().await.is_none());
    let u = usage(&mut c, &run.run_id).await;
    assert_eq!((u.interactive_count, u.spent), (9, 9));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn graceful_shutdown_finishes_in_flight_requests_and_keeps_their_charges() {
    let mut t = TestServer::start().await;
    let (_, key) = t.account("ivy", 1_000_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let run_id = run.run_id.clone();
    // A long demonstration (many full cartpole episodes) is in flight when the stop comes.
    let request = tokio::spawn(async move {
        demonstrate(&mut c, &run_id, "long", 200, 9, pb::DemonstrationMode::Full).await
    });
    t.caught_in_flight(|| request.is_finished()).await;
    let server = t.server.take().unwrap();
    server.shutdown().await;
    let demo = request
        .await
        .unwrap()
        .expect("the in-flight request completes");
    assert_eq!(demo.len(), 200);
    let n = delivered(&demo);

    t.restart().await;
    let mut c = t.client(Some(&key)).await;
    assert_eq!(usage(&mut c, &run.run_id).await.offline_count, n);
}

/// 200 full cartpole episodes under key "k": long enough to be caught in flight.
async fn long_demo(c: &mut Client, run: &str) -> Result<Vec<pb::Trajectory>, tonic::Status> {
    demonstrate(c, run, "k", 200, 5, pb::DemonstrationMode::Full).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_key_in_flight_is_aborted_and_the_first_request_is_charged_once() {
    let t = TestServer::start().await;
    let (_, key) = t.account("jay", 1_000_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open(&mut c, "cartpole", None).await;
    let run_id = run.run_id.clone();
    // A long demonstration holds its key while the server rolls the expert out.
    let mut first_client = c.clone();
    let first = tokio::spawn(async move { long_demo(&mut first_client, &run_id).await });
    assert!(
        t.caught_in_flight(|| first.is_finished()).await,
        "the demonstration ended too soon"
    );
    // The same request again, and an annotation under the same key: both ABORTED, nothing charged.
    let again = long_demo(&mut c, &run.run_id).await.unwrap_err();
    assert_eq!(again.code(), Code::Aborted, "{again:?}");
    let states = cartpole_states(2, 1);
    let other = annotate(&mut c, &run.run_id, "k", &states)
        .await
        .unwrap_err();
    assert_eq!(other.code(), Code::Aborted, "{other:?}");
    let demo = first.await.unwrap().expect("the first request completes");
    let n = delivered(&demo);
    // Afterwards the key replays (same payload) or is refused (another payload), charging nothing.
    let replay = long_demo(&mut c, &run.run_id).await.expect("replay");
    assert_eq!(delivered(&replay), n);
    let mismatch = annotate(&mut c, &run.run_id, "k", &states)
        .await
        .unwrap_err();
    assert_eq!(mismatch.code(), Code::FailedPrecondition, "{mismatch:?}");
    let u = usage(&mut c, &run.run_id).await;
    assert_eq!((u.offline_count, u.interactive_count, u.spent), (n, 0, n));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unauthenticated_calls_are_refused_before_the_message_is_decoded() {
    let t = TestServer::start_with(|c| c.limits.max_message_bytes = 64 << 10).await;
    // Far larger than the limit: decoding it would answer OUT_OF_RANGE.
    let huge = pb::AnnotateRequest {
        run_id: "run_x".into(),
        idempotency_key: "k".into(),
        states: vec![pb::State {
            values: vec![0.5; 1 << 20],
        }],
    };
    for key in [None, Some("stg_wrong")] {
        let mut c = t.client(key).await;
        let started = std::time::Instant::now();
        let e = c.annotate(huge.clone()).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated, "{key:?}: {e:?}");
        assert!(
            started.elapsed() < std::time::Duration::from_secs(10),
            "{:?}",
            started.elapsed()
        );
    }
    // With a valid key the same message reaches the decoder, which refuses it for its size.
    let (_, key) = t.account("big", 100).await;
    let e = t.client(Some(&key)).await.annotate(huge).await.unwrap_err();
    assert!(
        matches!(e.code(), Code::OutOfRange | Code::ResourceExhausted),
        "{e:?}"
    );
}

/// The change of every gRPC request counter and latency count between two scrapes, keyed by
/// (metric, method, code); the latency count has an empty code.
fn grpc_moves(before: &str, after: &str) -> BTreeMap<(String, String, String), f64> {
    let key = |s: &Sample| {
        let label = |k: &str| s.labels.get(k).cloned().unwrap_or_default();
        (s.name.clone(), label("method"), label("code"))
    };
    let grpc = |text: &str| {
        samples(text)
            .into_iter()
            .filter(|s| s.labels.get("transport").map(String::as_str) == Some("grpc"))
            .filter(|s| {
                [
                    "stagger_requests_total",
                    "stagger_request_duration_seconds_count",
                    "stagger_errors_total",
                ]
                .contains(&s.name.as_str())
            })
            .map(|s| (key(&s), s.value))
            .collect::<BTreeMap<_, _>>()
    };
    let (before, mut moves) = (grpc(before), grpc(after));
    for (k, v) in &before {
        *moves.entry(k.clone()).or_default() -= v;
    }
    moves.retain(|_, v| *v != 0.0);
    moves
}

#[test]
fn every_grpc_call_counts_once_in_requests_and_latency() {
    // The recorder is process-wide and other tests call the same methods concurrently: exact
    // counts need a process where this test is alone.
    crate::harness::alone(
        concat!(
            module_path!(),
            "::every_grpc_call_counts_once_in_requests_and_latency"
        ),
        count_every_grpc_call,
    );
}

async fn count_every_grpc_call() {
    let t = TestServer::start().await;
    let mut admin = t.admin().await;
    let before = scrape(t.server()).await;

    let created = admin
        .create_account(pb::CreateAccountRequest {
            name: "metered".into(),
            budget: 1_000_000,
            offline_price: None,
            interactive_price: None,
        })
        .await
        .unwrap()
        .into_inner();
    let account_id = created.account.unwrap().account_id;
    admin
        .top_up(pb::TopUpRequest {
            account_id,
            amount: 10,
            idempotency_key: "t1".into(),
        })
        .await
        .unwrap();
    admin
        .list_accounts(pb::ListAccountsRequest {})
        .await
        .unwrap();

    let mut c = t.client(Some(&created.api_key)).await;
    c.list_catalog(pb::ListCatalogRequest {}).await.unwrap();
    let run = open(&mut c, "cartpole", None).await;
    c.get_run(pb::GetRunRequest {
        run_id: run.run_id.clone(),
    })
    .await
    .unwrap();
    let states = cartpole_states(9, 41);
    annotate(&mut c, &run.run_id, "a1", &states[..2])
        .await
        .unwrap();
    let mut bad = states[..2].to_vec();
    bad[1] = vec![f32::NAN; 4];
    let e = annotate(&mut c, &run.run_id, "a2", &bad).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    // A stream of several trajectories is one call.
    let demo = demonstrate(&mut c, &run.run_id, "d1", 3, 1, pb::DemonstrationMode::Full)
        .await
        .unwrap();
    assert_eq!(demo.len(), 3);
    // An unknown mode fails in the conversion, before the service is called.
    let bad_mode = pb::DemonstrateRequest {
        every: 0,
        run_id: run.run_id.clone(),
        idempotency_key: "d2".into(),
        episodes: 1,
        seed: 0,
        mode: 99,
    };
    let e = match c.demonstrate(bad_mode).await {
        Err(e) => e,
        Ok(r) => r.into_inner().next().await.expect("a status").unwrap_err(),
    };
    assert_eq!(e.code(), Code::InvalidArgument);
    let requests: Vec<pb::AnnotateRequest> = (0..3)
        .map(|i| pb::AnnotateRequest {
            run_id: run.run_id.clone(),
            idempotency_key: format!("s{i}"),
            states: pb_states(&states[2 + i * 2..4 + i * 2]),
        })
        .collect();
    let mut out = c
        .annotate_stream(tokio_stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let mut answers = 0;
    while let Some(r) = out.next().await {
        r.unwrap();
        answers += 1;
    }
    assert_eq!(answers, 3);
    usage(&mut c, &run.run_id).await;
    c.close_run(pb::CloseRunRequest {
        run_id: run.run_id.clone(),
    })
    .await
    .unwrap();
    let e = annotate(&mut c, &run.run_id, "a3", &states[8..])
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    let e = t
        .client(None)
        .await
        .list_catalog(pb::ListCatalogRequest {})
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);

    let after = scrape(t.server()).await;
    let mut want = BTreeMap::new();
    let calls = [
        ("CreateAccount", "ok"),
        ("TopUp", "ok"),
        ("ListAccounts", "ok"),
        ("ListCatalog", "ok"),
        ("OpenRun", "ok"),
        ("GetRun", "ok"),
        ("Annotate", "ok"),
        ("Annotate", "invalid_argument"),
        ("Demonstrate", "ok"),
        ("Demonstrate", "invalid_argument"),
        ("AnnotateStream", "ok"),
        ("GetUsage", "ok"),
        ("CloseRun", "ok"),
        ("Annotate", "run_closed"),
        ("ListCatalog", "unauthenticated"),
    ];
    for (method, code) in calls {
        let mut add = |name: &str, method: &str, code: &str| {
            *want
                .entry((name.to_owned(), method.to_owned(), code.to_owned()))
                .or_insert(0.0) += 1.0;
        };
        add("stagger_requests_total", method, code);
        add("stagger_request_duration_seconds_count", method, "");
        if code != "ok" {
            add("stagger_errors_total", "", code);
        }
    }
    assert_eq!(grpc_moves(&before, &after), want);
}
