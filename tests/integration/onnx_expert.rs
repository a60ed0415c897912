//! ONNX experts: the repository's CartPole and Pendulum experts exported to ONNX
//! (`scripts/export-onnx.py`, files in `core/experts/onnx/`) run by tract give the safetensors
//! experts' outputs on the published test vectors and on states of their own rollouts, reach the
//! same returns (also a variant that outputs the action index, as Stable-Baselines3 exports), and serve through a real server declared in `[[expert]]` (annotate and
//! demonstrate, charged like a built-in expert). Bad files (truncated, not ONNX, an unknown
//! operator, an input of the wrong width, spaces the model does not fit) are refused with clear
//! errors when they load, and a server declaring one does not start.

use std::path::PathBuf;
use std::sync::Arc;

use rand::SeedableRng;
use rand::rngs::StdRng;
use serde_json::Value;
use stagger_core::{
    Action, Expert, ExpertPolicy, OnnxError, OnnxExpert, Space, evaluate, registry, rollout,
};
use stagger_server::ServerConfig;
use stagger_server::config::{DeclaredExpert, ExpertSource};

use crate::harness::{
    TestServer, annotate, cartpole_states, catalog_entry, open_run_of, repo_root, usage,
};

fn onnx_file(name: &str) -> PathBuf {
    repo_root().join("core/experts/onnx").join(name)
}

/// The safetensors expert `builtin` and its ONNX export `file`, on the same spaces.
fn pair(builtin: &str, file: &str) -> (Arc<dyn Expert>, OnnxExpert) {
    let original = registry::make_expert(builtin).unwrap();
    let onnx = OnnxExpert::from_path(
        onnx_file(file),
        original.observation_space().clone(),
        original.action_space().clone(),
    )
    .unwrap_or_else(|e| panic!("{file} loads: {e}"));
    (original, onnx)
}

fn close(a: &Action, b: &Action, tolerance: f32) -> bool {
    match (a, b) {
        (Action::Discrete(x), Action::Discrete(y)) => x == y,
        (Action::Continuous(x), Action::Continuous(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| (p - q).abs() <= tolerance)
        }
        _ => false,
    }
}

#[test]
fn onnx_exports_act_like_the_safetensors_experts_and_reach_the_same_returns() {
    let text = std::fs::read_to_string(repo_root().join("core/experts/test_vectors.json")).unwrap();
    let vectors: Value = serde_json::from_str(&text).unwrap();
    for (builtin, file, key) in [
        ("cartpole", "CartPole-v1.onnx", "CartPole-v1"),
        ("pendulum", "Pendulum-v0.onnx", "Pendulum-v0"),
    ] {
        let (original, onnx) = pair(builtin, file);
        // The published vectors: the network outputs and the actions.
        let records = vectors["experts"][key]["records"].as_array().unwrap();
        let xs: Vec<Vec<f32>> = records
            .iter()
            .map(|r| serde_json::from_value::<Vec<f32>>(r["x"].clone()).unwrap())
            .collect();
        let ys = onnx.outputs(&xs).unwrap();
        for (r, y) in records.iter().zip(&ys) {
            let want: Vec<f32> = serde_json::from_value(r["y"].clone()).unwrap();
            for (a, b) in y.iter().zip(&want) {
                assert!(
                    (a - b).abs() <= 1e-4,
                    "{key} step {}: {y:?} vs {want:?}",
                    r["step"]
                );
            }
        }
        let actions = onnx.act_batch(&xs);
        for (a, x) in actions.iter().zip(&xs) {
            assert!(close(a, &original.act(x), 1e-4), "{key}: {a:?} on {x:?}");
        }
        // States of the expert's own rollouts, in one batch and one at a time.
        let mut env = registry::make_env(builtin).unwrap();
        let mut rng = StdRng::seed_from_u64(0);
        let states: Vec<Vec<f32>> = (0..3)
            .flat_map(|s| {
                rollout(env.as_mut(), &ExpertPolicy(original.clone()), s, &mut rng)
                    .unwrap()
                    .steps
            })
            .map(|s| s.obs)
            .collect();
        let batched = onnx.act_batch(&states);
        let wanted = original.act_batch(&states);
        let agree = batched
            .iter()
            .zip(&wanted)
            .filter(|(a, b)| close(a, b, 1e-4))
            .count();
        assert_eq!(
            agree,
            states.len(),
            "{key}: {agree} of {} agree",
            states.len()
        );
        assert!(close(&onnx.act(&states[7]), &batched[7], 0.0));
        // Returns over the same seeded episodes.
        let episodes = 5;
        let a = evaluate(env.as_mut(), &ExpertPolicy(original.clone()), episodes, 11).unwrap();
        let onnx: Arc<dyn Expert> = Arc::new(onnx);
        let b = evaluate(env.as_mut(), &ExpertPolicy(onnx), episodes, 11).unwrap();
        assert!(
            (a.mean - b.mean).abs() <= 1e-3 * a.mean.abs().max(1.0),
            "{key}: safetensors {} vs onnx {}",
            a.mean,
            b.mean
        );
        if builtin == "cartpole" {
            assert_eq!(b.mean, 500.0);
        }
    }
}

#[test]
fn an_onnx_model_that_outputs_the_action_index_acts_like_the_expert() {
    // CartPole-v1-index.onnx ends in ArgMax: int64 [batch], as Stable-Baselines3 exports a
    // discrete policy.
    let (original, onnx) = pair("cartpole", "CartPole-v1-index.onnx");
    let states = cartpole_states(300, 9);
    assert_eq!(onnx.act_batch(&states), original.act_batch(&states));
    assert!(
        onnx.outputs(&states[..3])
            .unwrap()
            .iter()
            .all(|y| y.len() == 1)
    );
    let mut env = registry::make_env("cartpole").unwrap();
    let onnx: Arc<dyn Expert> = Arc::new(onnx);
    assert_eq!(
        evaluate(env.as_mut(), &ExpertPolicy(onnx), 3, 5)
            .unwrap()
            .mean,
        500.0
    );
    // An index output does not fit a box action space.
    let e = OnnxExpert::from_path(
        onnx_file("CartPole-v1-index.onnx"),
        original.observation_space().clone(),
        Space::Box {
            low: vec![-1.0],
            high: vec![1.0],
        },
    )
    .unwrap_err();
    assert!(matches!(e, OnnxError::Interface(_)), "{e}");
}

#[test]
fn bad_onnx_files_are_refused_when_they_load() {
    let cartpole_obs = registry::make_expert("cartpole")
        .unwrap()
        .observation_space()
        .clone();
    let two = Space::Discrete { n: 2 };
    let bytes = std::fs::read(onnx_file("CartPole-v1.onnx")).unwrap();
    let load = |b: &[u8], o: &Space, a: &Space| OnnxExpert::from_bytes(b, o.clone(), a.clone());

    let e = load(&bytes[..bytes.len() / 2], &cartpole_obs, &two).unwrap_err();
    assert!(matches!(e, OnnxError::Model(_)), "truncated: {e}");
    let e = load(b"this is not a model", &cartpole_obs, &two).unwrap_err();
    assert!(matches!(e, OnnxError::Model(_)), "garbage: {e}");

    let unknown = std::fs::read(onnx_file("fixtures/unknown-op.onnx")).unwrap();
    let e = load(&unknown, &cartpole_obs, &two).unwrap_err().to_string();
    assert!(e.contains("NoSuchOp"), "unknown operator: {e}");

    let narrow = std::fs::read(onnx_file("fixtures/wrong-obs-dim.onnx")).unwrap();
    let e = load(&narrow, &cartpole_obs, &two).unwrap_err();
    assert!(matches!(e, OnnxError::Interface(_)), "{e}");
    assert!(e.to_string().contains("4 values"), "{e}");

    // The right file for the wrong spaces: three observations, or three actions.
    let pendulum_obs = registry::make_expert("pendulum")
        .unwrap()
        .observation_space()
        .clone();
    let e = load(&bytes, &pendulum_obs, &two).unwrap_err();
    assert!(matches!(e, OnnxError::Interface(_)), "{e}");
    let e = load(&bytes, &cartpole_obs, &Space::Discrete { n: 3 }).unwrap_err();
    assert!(
        matches!(e, OnnxError::Interface(_)) && e.to_string().contains("3 actions"),
        "{e}"
    );
}

fn declared(name: &str, file: PathBuf) -> DeclaredExpert {
    DeclaredExpert {
        name: name.into(),
        environment: Some("cartpole".into()),
        description: None,
        observation_space: None,
        action_space: None,
        source: ExpertSource::Onnx { file },
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_declared_onnx_expert_serves_and_charges_like_a_built_in_one() {
    let ts = TestServer::start_with(|c| {
        c.declared_experts = vec![declared("cartpole-onnx", onnx_file("CartPole-v1.onnx"))];
        c.prices.offline = 1;
        c.prices.interactive = 2;
    })
    .await;
    let (_, key) = ts.account("onnx", 10_000).await;
    let mut c = ts.client(Some(&key)).await;
    let run = open_run_of(&mut c, "cartpole-onnx").await;
    let states = cartpole_states(50, 4);
    let got = annotate(&mut c, &run, "o-1", &states).await.unwrap();
    let builtin = open_run_of(&mut c, "cartpole").await;
    let want = annotate(&mut c, &builtin, "b-1", &states).await.unwrap();
    assert_eq!(got.actions, want.actions);
    assert_eq!(got.charged, 100);
    // It runs in the server, so it demonstrates too: one full episode of 500 states.
    let mut stream = c
        .demonstrate(crate::harness::demo_request(&run, "o-d", 1, 3))
        .await
        .unwrap()
        .into_inner();
    let mut steps = 0;
    while let Some(t) = stream.message().await.unwrap() {
        steps += t.steps.len();
    }
    assert_eq!(steps, 500);
    let u = usage(&mut c, &run).await;
    assert_eq!(
        (u.spent, u.interactive_count, u.offline_count),
        (600, 50, 500)
    );
    // The catalogue publishes its reference return like a built-in expert's.
    let listed = catalog_entry(&mut c, "cartpole-onnx").await;
    assert_eq!(listed.reference_return, Some(500.0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_declaring_a_bad_onnx_file_does_not_start() {
    let dir = tempfile::tempdir().unwrap();
    let truncated = dir.path().join("truncated.onnx");
    let bytes = std::fs::read(onnx_file("CartPole-v1.onnx")).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    for (file, says) in [
        (truncated, "not a model"),
        (onnx_file("fixtures/unknown-op.onnx"), "NoSuchOp"),
        (onnx_file("fixtures/wrong-obs-dim.onnx"), "4 values"),
        (dir.path().join("missing.onnx"), "cannot read"),
    ] {
        let mut config = ServerConfig::with_data_dir(dir.path().join("data"));
        config.declared_experts = vec![declared("bad-onnx", file.clone())];
        let e = stagger_server::LocalServer::start(config)
            .await
            .expect_err("refused at start")
            .to_string();
        assert!(
            e.contains("\"bad-onnx\"") && e.contains(says),
            "{}: {e}",
            file.display()
        );
    }
}
