//! Bridged environments against the real server: the papers' PyBullet Hopper with its expert,
//! learners end to end over gRPC with the ledger reconciled, determinism, demonstrations in the
//! server's bridged environments, and environment faults on both sides charging nothing they did not
//! deliver. They need the project's Python environment (`scripts/python-env`).
//!
//! A test binary of its own: these tests keep both cores busy with Python workers, and cargo runs
//! test binaries one after the other, so they never share the machine with the integration tests
//! whose assertions depend on timing (request timeouts, injected network faults).

use stagger_tests::harness;

use futures::StreamExt;
use stagger_lab::outputs;
use stagger_learner::experiment::RunResult;
use stagger_learner::{Algo, RunConfig, StopReason, WarmStart};
use stagger_proto::v1 as pb;

use harness::{Client, TestServer, learn, rerun_alone_with};

fn require_python() {
    if let Err(e) = stagger_core::bridge::python() {
        panic!("the bridged tests need the bridge's Python environment: {e}");
    }
}

/// The folder of the fault-injecting Gymnasium environments (`stagger_fault_envs`).
fn fault_envs_dir() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../core/tests/python").to_string()
}

fn hopper(algo: Algo, budget: u64, seed: u64) -> RunConfig {
    let mut c = RunConfig::new(algo, "hopper-bullet", "mlp", budget, seed);
    c.eval.every = 10;
    c.eval.episodes = 2;
    c
}

async fn usage(c: &mut Client, run: &str) -> pb::Usage {
    c.get_usage(pb::GetUsageRequest { run_id: run.into() })
        .await
        .expect("usage")
        .into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stagger_bc_and_warm_stagger_learn_on_hopper_bullet_and_reconcile_with_the_ledger() {
    require_python();
    let ts = TestServer::start_with(|c| {
        c.prices.offline = 1;
        c.prices.interactive = 2;
    })
    .await;
    let (_, key) = ts.account("hopper", 100_000).await;
    let url = ts.server().grpc_url();
    let mut client = ts.client(Some(&key)).await;

    // Stagger: one interactive state per rollout, 20 of them at 2 credits.
    let r = learn(url.clone(), key.clone(), hopper(Algo::Stagger, 40, 1))
        .await
        .unwrap();
    r.check_usage().unwrap();
    assert_eq!((r.tally.interactive, r.tally.offline), (20, 0));
    assert_eq!(r.stop, StopReason::BudgetSpent);
    let u = usage(&mut client, &r.run_id).await;
    assert_eq!(
        (u.interactive_count, u.interactive_cost, u.spent),
        (20, 40, 40)
    );
    // The catalogue publishes the expert's verified return for a bridged environment.
    assert_eq!(r.expert_return, Some(2510.94));
    assert!(r.curve.len() >= 2, "{:?}", r.curve);

    // The same seed gives the same curve, over the network and through the bridge.
    let again = learn(url.clone(), key.clone(), hopper(Algo::Stagger, 40, 1))
        .await
        .unwrap();
    let means = |r: &RunResult| r.curve.iter().map(|p| p.eval_mean).collect::<Vec<_>>();
    assert_eq!(means(&r), means(&again));
    assert_eq!(r.final_eval, again.final_eval);

    // BC: one full expert trajectory of Hopper (the expert lasts the 1000 steps) at 1 credit a state.
    let mut c = hopper(Algo::Bc, 1000, 2);
    c.eval.every = 500;
    let bc = learn(url.clone(), key.clone(), c).await.unwrap();
    bc.check_usage().unwrap();
    let u = usage(&mut client, &bc.run_id).await;
    assert_eq!(
        (u.offline_count, u.offline_cost, u.interactive_count),
        (1000, 1000, 0)
    );
    assert!(
        (bc.expert_return.unwrap() - 2510.94).abs() < 1.0,
        "{:?}",
        bc.expert_return
    );
    // A thousand expert states teach something: on them, BC's policy is far closer to the expert
    // than an untrained one. (Not its return: one trajectory's BC on Hopper falls early or not
    // depending on the last bits of a label, so a return comparison of single runs is a coin.)
    let entry = stagger_core::registry::env_entry("hopper-bullet").unwrap();
    let untrained = stagger_core::PolicyClass::parse("mlp")
        .unwrap()
        .build(&entry.observation_space, &entry.action_space, 0)
        .unwrap();
    let (fitted, before) = (
        stagger_core::squared_error(bc.model.as_ref(), &bc.data).unwrap(),
        stagger_core::squared_error(untrained.as_ref(), &bc.data).unwrap(),
    );
    assert!(fitted < before / 2.0, "bc {fitted} vs untrained {before}");

    // Warm-Stagger: the same trajectory offline, then 10 queries at 2.
    let mut c = hopper(Algo::WarmStagger, 1020, 3);
    c.warm_start = WarmStart::Episodes { episodes: 1 };
    c.eval.every = 1000;
    let w = learn(url, key.clone(), c).await.unwrap();
    w.check_usage().unwrap();
    let u = usage(&mut client, &w.run_id).await;
    assert_eq!((u.offline_count, u.offline_cost), (1000, 1000));
    assert_eq!((u.interactive_count, u.interactive_cost), (10, 20));
    assert_eq!(u.spent, 1020);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_demonstrates_each_bridged_task_with_its_expert() {
    require_python();
    let ts = TestServer::start().await;
    let (_, key) = ts.account("demos", 100_000).await;
    let mut c = ts.client(Some(&key)).await;
    for (expert, at_least) in [
        // One episode of the expert (verified 2511 ± 68; this seed's is about 1930): far above
        // what a falling hopper scores (an untrained policy: under 200).
        ("hopper-bullet", 1500.0),
        ("lunar-lander-continuous", 100.0),
    ] {
        let run = c
            .open_run(pb::OpenRunRequest {
                expert: expert.into(),
                environment: String::new(),
                budget_cap: None,
                label: "demo".into(),
            })
            .await
            .unwrap()
            .into_inner();
        let mut stream = c
            .demonstrate(pb::DemonstrateRequest {
                every: 0,
                run_id: run.run_id.clone(),
                idempotency_key: format!("demo-{expert}"),
                episodes: 1,
                seed: 5,
                mode: pb::DemonstrationMode::Full as i32,
            })
            .await
            .unwrap()
            .into_inner();
        let mut states = 0u64;
        let mut total = 0.0;
        while let Some(t) = stream.next().await {
            let t = t.unwrap();
            states += t.steps.len() as u64;
            total += t.episode_return;
        }
        assert!(total >= at_least, "{expert}: return {total}");
        let u = usage(&mut c, &run.run_id).await;
        assert_eq!((u.offline_count, u.spent), (states, states), "{expert}");
    }
}

/// Opens a run of `expert` in `environment` (empty: the expert's own) and asks for one
/// demonstration that must fail; returns the status, after checking that nothing was charged.
async fn failed_demo(c: &mut Client, expert: &str, environment: &str) -> tonic::Status {
    let run = c
        .open_run(pb::OpenRunRequest {
            expert: expert.into(),
            environment: environment.into(),
            budget_cap: None,
            label: "failing".into(),
        })
        .await
        .unwrap()
        .into_inner();
    let status = match c
        .demonstrate(pb::DemonstrateRequest {
            every: 0,
            run_id: run.run_id.clone(),
            idempotency_key: format!("d-{environment}"),
            episodes: 1,
            seed: 1,
            mode: pb::DemonstrationMode::Full as i32,
        })
        .await
    {
        Err(s) => s,
        Ok(r) => r
            .into_inner()
            .next()
            .await
            .expect("a status")
            .expect_err("the demonstration must fail"),
    };
    let u = usage(c, &run.run_id).await;
    assert_eq!(
        (u.spent, u.offline_count),
        (0, 0),
        "{environment}: {status:?}"
    );
    status
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn environment_faults_refuse_the_demonstration_and_charge_nothing() {
    let test = "environment_faults_refuse_the_demonstration_and_charge_nothing";
    let dir = fault_envs_dir();
    if rerun_alone_with(
        test,
        &[("PYTHONPATH", &dir), ("STAGGER_BRIDGE_TIMEOUT_MS", "1500")],
    ) {
        return;
    }
    require_python();
    let envs = ["Die", "Hang", "Nan", "Raise"]
        .map(|f| format!("gym:stagger_fault_envs:Fault{f}-v0"))
        .to_vec();
    let configured = envs.clone();
    let ts = TestServer::start_with(move |c| c.environments = configured).await;
    let (account, key) = ts.account("faulty", 1_000).await;
    for (env, code, words) in [
        (&envs[0], tonic::Code::Unavailable, "died"),
        (&envs[1], tonic::Code::Unavailable, "timed out"),
        (&envs[2], tonic::Code::Internal, "not finite"),
        (&envs[3], tonic::Code::Internal, "refusing step 3"),
    ] {
        let status = failed_demo(&mut ts.client(Some(&key)).await, "cartpole", env).await;
        assert_eq!(status.code(), code, "{env}: {status:?}");
        assert!(status.message().contains(words), "{env}: {status:?}");
    }
    // Nothing left the account.
    let accounts = ts
        .admin()
        .await
        .list_accounts(pb::ListAccountsRequest::default())
        .await
        .unwrap()
        .into_inner();
    let a = accounts
        .accounts
        .iter()
        .find(|a| a.account_id == account)
        .unwrap();
    assert_eq!(a.spent, 0);
    // An unknown configured id stops the server at start, with the id in the error.
    let dir2 = tempfile::tempdir().unwrap();
    let mut config = stagger_server::ServerConfig::with_data_dir(dir2.path());
    config.environments = vec!["gym:NoSuchEnvironment-v9".into()];
    let err = match stagger_server::LocalServer::start(config).await {
        Ok(_) => panic!("an unknown environment id must be refused at start"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("NoSuchEnvironment"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_learner_whose_environment_dies_ends_its_run_with_its_results_written() {
    let test = "a_learner_whose_environment_dies_ends_its_run_with_its_results_written";
    let dir = fault_envs_dir();
    if rerun_alone_with(test, &[("PYTHONPATH", &dir)]) {
        return;
    }
    require_python();
    let env = "gym:stagger_fault_envs:FaultDie-v0";
    let ts = TestServer::start_with(|c| c.environments = vec![env.into()]).await;
    let (_, key) = ts.account("learner", 1_000).await;
    let mut c = RunConfig::new(Algo::Stagger, env, "mlp", 100, 0);
    c.expert = Some("cartpole".into());
    c.eval.every = 1;
    c.eval.episodes = 1;
    let r = learn(ts.server().grpc_url(), key.clone(), c).await.unwrap();
    assert!(
        matches!(&r.stop, StopReason::EnvironmentFailed { message } if message.contains("died")),
        "{:?}",
        r.stop
    );
    // What it bought is exactly what the ledger holds, and it is written out.
    r.check_usage().unwrap();
    assert!(r.tally.interactive < 100);
    let out = tempfile::tempdir().unwrap();
    outputs::write_run(out.path(), &r, "test").unwrap();
    let summary = std::fs::read_to_string(out.path().join("summary.json")).unwrap();
    assert!(summary.contains("environment_failed"), "{summary}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_the_python_environment_a_bridged_demonstration_says_what_to_run() {
    let test = "without_the_python_environment_a_bridged_demonstration_says_what_to_run";
    if rerun_alone_with(test, &[("STAGGER_PYTHON", "/nonexistent/python3")]) {
        return;
    }
    let ts = TestServer::start().await;
    let (_, key) = ts.account("no-python", 10_000).await;
    let mut c = ts.client(Some(&key)).await;
    let status = failed_demo(&mut c, "hopper-bullet", "").await;
    assert_eq!(status.code(), tonic::Code::Unavailable, "{status:?}");
    assert!(
        status.message().contains("scripts/python-env"),
        "{status:?}"
    );
    let run = c
        .open_run(pb::OpenRunRequest {
            expert: "hopper-bullet".into(),
            environment: String::new(),
            budget_cap: None,
            label: "labels".into(),
        })
        .await
        .unwrap()
        .into_inner();
    // Interactive labels of the same expert need no environment and still work.
    let labels = c
        .annotate(pb::AnnotateRequest {
            run_id: run.run_id.clone(),
            idempotency_key: "a".into(),
            states: vec![pb::State {
                values: vec![0.0; 15],
            }],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(labels.actions.len(), 1);
}

#[test]
fn the_bridged_experts_reach_their_verified_returns() {
    // The experts' labels come from the project's own inference kernel; on these chaotic tasks a
    // change in the last bits of a label changes the episode, so only the distribution of returns
    // can be compared: the median of 10 seeded episodes lies within the verified mean (20 episodes
    // of the original agent) minus two verified standard deviations, or above.
    require_python();
    use stagger_core::{ExpertPolicy, evaluate_parallel, registry};
    let manifest: serde_json::Value = serde_json::from_slice(
        &std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../core/experts/manifest.json"
        ))
        .unwrap(),
    )
    .unwrap();
    for (name, key) in [
        ("hopper-bullet", "HopperBulletEnv-v0"),
        ("half-cheetah-bullet", "HalfCheetahBulletEnv-v0"),
        ("walker2d-bullet", "Walker2DBulletEnv-v0"),
        ("ant-bullet", "AntBulletEnv-v0"),
        ("lunar-lander-continuous", "LunarLanderContinuous-v2"),
    ] {
        let verified = &manifest["experts"][key]["verified_deterministic"];
        let (want, std) = (
            verified["mean"].as_f64().unwrap(),
            verified["std"].as_f64().unwrap(),
        );
        let expert = registry::make_expert(name).unwrap();
        let mut envs: Vec<_> = (0..2).map(|_| registry::make_env(name).unwrap()).collect();
        let stats = evaluate_parallel(&mut envs, &ExpertPolicy(expert), 10, 11).unwrap();
        let mut r = stats.returns.clone();
        r.sort_by(f64::total_cmp);
        let median = (r[4] + r[5]) / 2.0;
        eprintln!(
            "{name}: median {median:.1} mean {:.1} of {r:?} (verified {want:.1} ± {std:.1})",
            stats.mean
        );
        assert!(
            median >= want - 2.0 * std,
            "{name}: median return {median} vs verified {want} ± {std}: {r:?}"
        );
    }
}
