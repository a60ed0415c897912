//! The expert loader against the published test vectors, the four classic-control experts in our
//! environments against their verified returns, the toy experts, and the expert registry.

use std::collections::HashMap;
use std::path::PathBuf;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::SafeTensors;
use serde_json::Value;
use stagger_core::envs::HybridToyConfig;
use stagger_core::registry::{self, expert_names};
use stagger_core::{Action, Env, Expert, MlpExpert, Sb2Error, make_env, make_expert};

fn experts_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("experts")
}

fn json(path: PathBuf) -> Value {
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("valid JSON")
}

fn f32s(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

#[test]
fn loader_reproduces_the_test_vectors() {
    let vectors = json(experts_dir().join("test_vectors.json"));
    let experts = vectors["experts"].as_object().expect("experts");
    assert_eq!(experts.len(), 11, "every expert file has vectors");
    let mut worst = 0.0f32;
    for (key, entry) in experts {
        let file = entry["file"].as_str().expect("file");
        let expert = MlpExpert::from_path(experts_dir().join(file)).expect("loads");
        let records = entry["records"].as_array().expect("records");
        assert!(!records.is_empty());
        let mut batch = Vec::new();
        for r in records {
            let x = f32s(&r["x"]);
            let y = expert.forward(&x);
            let want = f32s(&r["y"]);
            assert_eq!(y.len(), want.len(), "{key}");
            for (a, b) in y.iter().zip(&want) {
                worst = worst.max((a - b).abs());
                assert!(
                    (a - b).abs() <= 1e-4,
                    "{key} step {}: y {y:?} vs {want:?}",
                    r["step"]
                );
            }
            let action = match &r["action"] {
                Value::Number(n) => Action::Discrete(n.as_u64().expect("index") as usize),
                v => Action::Continuous(f32s(v)),
            };
            let got = expert.act(&x);
            match (&got, &action) {
                (Action::Discrete(a), Action::Discrete(b)) => assert_eq!(a, b, "{key}"),
                (Action::Continuous(a), Action::Continuous(b)) => {
                    for (p, q) in a.iter().zip(b) {
                        assert!((p - q).abs() <= 1e-4, "{key}: {a:?} vs {b:?}");
                    }
                }
                _ => panic!("{key}: action kind {got:?} vs {action:?}"),
            }
            batch.push((x, got));
        }
        // The batched pass gives the single-state actions.
        let states: Vec<Vec<f32>> = batch.iter().map(|(x, _)| x.clone()).collect();
        let actions = expert.act_batch(&states);
        for ((_, single), batched) in batch.iter().zip(&actions) {
            assert_eq!(single, batched, "{key}: batch differs from single");
        }
    }
    eprintln!("max |dy| = {worst:e}");
}

#[test]
fn embedded_experts_match_the_files() {
    let files = [
        ("cartpole", "CartPole-v1.safetensors"),
        ("acrobot", "Acrobot-v1.safetensors"),
        (
            "mountain-car-continuous",
            "MountainCarContinuous-v0.safetensors",
        ),
        ("pendulum", "Pendulum-v0.safetensors"),
        ("lunar-lander", "alt/trpo/LunarLander-v2.safetensors"),
        (
            "lunar-lander-continuous",
            "LunarLanderContinuous-v2.safetensors",
        ),
        ("hopper-bullet", "HopperBulletEnv-v0.safetensors"),
        ("half-cheetah-bullet", "HalfCheetahBulletEnv-v0.safetensors"),
        ("walker2d-bullet", "Walker2DBulletEnv-v0.safetensors"),
        ("ant-bullet", "AntBulletEnv-v0.safetensors"),
    ];
    for (name, file) in files {
        let on_disk = std::fs::read(experts_dir().join(file)).expect("file");
        assert_eq!(
            registry::expert_file(name),
            Some(on_disk.as_slice()),
            "{name}"
        );
    }
    assert_eq!(registry::expert_file("xor"), None);
    let ant = registry::mlp_expert("ant-bullet").expect("ant");
    assert_eq!(ant.time_feature_max_steps(), Some(1000));
    assert_eq!(ant.obs_dim(), 29);
    let lander = registry::mlp_expert("lunar-lander").expect("lander");
    assert_eq!(lander.metadata()["algo"], "trpo");
}

/// Rebuilds the CartPole file with one metadata entry changed (or removed) and one tensor dropped.
fn tampered(change: &str, value: Option<&str>, drop_tensor: Option<&str>) -> Vec<u8> {
    let bytes = registry::expert_file("cartpole").expect("embedded");
    let (_, header) = SafeTensors::read_metadata(bytes).expect("header");
    let mut meta: HashMap<String, String> = header.metadata().clone().expect("metadata");
    match value {
        Some(v) => meta.insert(change.to_string(), v.to_string()),
        None => meta.remove(change),
    };
    let st = SafeTensors::deserialize(bytes).expect("file");
    let tensors: Vec<_> = st
        .tensors()
        .into_iter()
        .filter(|(name, _)| Some(name.as_str()) != drop_tensor)
        .collect();
    safetensors::serialize(tensors, Some(meta)).expect("serialise")
}

#[test]
fn malformed_files_give_clear_errors() {
    let bytes = registry::expert_file("cartpole").expect("embedded");
    assert!(matches!(
        MlpExpert::from_bytes(&bytes[..bytes.len() / 2]),
        Err(Sb2Error::SafeTensors(_))
    ));
    // The untouched rebuild still loads, so the failures below come from the change alone.
    assert!(MlpExpert::from_bytes(&tampered("algo", Some("ppo2"), None)).is_ok());
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (tampered("format", Some("sb3/v9"), None), "format"),
        (tampered("head", None, None), "head"),
        (tampered("head", Some("beta"), None), "head"),
        (tampered("activation", Some("relu"), None), "activation"),
        (tampered("num_layers", Some("three"), None), "num_layers"),
        (tampered("num_layers", Some("4"), None), "num_layers"),
        (tampered("obs_dim", Some("5"), None), "layers.0.weight"),
        (
            tampered("hidden_sizes", Some("[64, 32]"), None),
            "layers.1.weight",
        ),
        (
            tampered("algo", Some("ppo2"), Some("layers.2.bias")),
            "layers.2.bias",
        ),
        (tampered("obs_norm", Some("true"), None), "obs_norm"),
    ];
    for (file, mentions) in cases {
        let err = MlpExpert::from_bytes(&file)
            .expect_err(mentions)
            .to_string();
        assert!(
            err.contains(mentions),
            "error `{err}` should mention {mentions}"
        );
    }
    let missing = experts_dir().join("no-such-expert.safetensors");
    let err = MlpExpert::from_path(&missing).expect_err("missing file");
    assert!(err.to_string().contains("no-such-expert"), "{err}");
    assert!(registry::load_expert(&missing).is_err());
    assert!(registry::load_expert(experts_dir().join("Pendulum-v0.safetensors")).is_ok());
}

/// Deterministic returns of a registered expert in its registered environment over `seeds`.
fn returns(name: &str, seeds: std::ops::Range<u64>) -> Vec<f64> {
    let expert = make_expert(name).expect("expert");
    let mut env = make_env(name).expect("env");
    seeds
        .map(|seed| {
            let mut obs = env.reset(seed).unwrap();
            let mut total = 0.0;
            loop {
                let s = env.step(&expert.act(&obs)).unwrap();
                total += s.reward;
                if s.done() {
                    break total;
                }
                obs = s.obs;
            }
        })
        .collect()
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    let v = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64;
    (m, v.sqrt())
}

/// Checks our returns against the verified ones (manifest: mean and population std of 20 Gymnasium
/// episodes). Our reset draws differ from numpy's, so only the distributions are comparable:
/// - the median of 20 seeded episodes lies within the verified mean ± one verified std (the median,
///   because returns are heavy-tailed: Acrobot's seed 0 is the worst of 300 seeds, -421, while the
///   verified episodes happen to contain no such outlier);
/// - the mean of 100 seeded episodes lies within 4 standard errors, `4 * std / sqrt(100)`.
fn check_returns(name: &str, key: &str) {
    let manifest = json(experts_dir().join("manifest.json"));
    let verified = &manifest["experts"][key]["verified_deterministic"];
    let (want, std) = (
        verified["mean"].as_f64().expect("mean"),
        verified["std"].as_f64().expect("std"),
    );
    let r = returns(name, 0..20);
    let mut sorted = r.clone();
    sorted.sort_by(f64::total_cmp);
    let median = (sorted[9] + sorted[10]) / 2.0;
    let (mean20, spread) = mean_std(&r);
    let (mean100, _) = mean_std(&returns(name, 0..100));
    let tolerance = 4.0 * std / 10.0 + 1e-9;
    eprintln!(
        "{name}: 20 episodes median {median:.2} mean {mean20:.2} std {spread:.2}; 100 episodes mean \
         {mean100:.2} (verified {want:.2} ± {std:.2}) {r:?}"
    );
    assert!(
        (median - want).abs() <= std + 1e-9,
        "{name}: median return {median} vs verified {want} ± {std}"
    );
    assert!(
        (mean100 - want).abs() <= tolerance,
        "{name}: mean return over 100 episodes {mean100} vs verified {want} ± {tolerance}"
    );
}

#[test]
fn cartpole_expert_balances_every_episode() {
    let r = returns("cartpole", 0..20);
    assert!(r.iter().all(|&x| x == 500.0), "{r:?}");
    check_returns("cartpole", "CartPole-v1");
}

#[test]
fn acrobot_expert_reaches_its_verified_return() {
    check_returns("acrobot", "Acrobot-v1");
}

#[test]
fn mountain_car_expert_reaches_its_verified_return() {
    check_returns("mountain-car-continuous", "MountainCarContinuous-v0");
    // Every episode reaches the goal (the +100 is in every return).
    assert!(
        returns("mountain-car-continuous", 0..20)
            .iter()
            .all(|&r| r > 80.0)
    );
}

#[test]
fn pendulum_expert_reaches_its_verified_return() {
    check_returns("pendulum", "Pendulum-v0");
}

#[test]
fn xor_expert_is_never_wrong() {
    let expert = make_expert("xor").expect("xor expert");
    for horizon in [1, 10, 37] {
        let mut env = registry::xor(&stagger_core::envs::XorConfig { horizon }).expect("xor");
        for seed in 0..20 {
            let mut obs = env.reset(seed).unwrap();
            let (mut total, mut steps) = (0.0, 0);
            loop {
                let s = env.step(&expert.act(&obs)).unwrap();
                total += s.reward;
                steps += 1;
                if s.done() {
                    break;
                }
                obs = s.obs;
            }
            assert_eq!(steps, horizon);
            assert_eq!(total, horizon as f64, "seed {seed}");
        }
    }
    // One wrong press derails the XOR rule: following the expert's rule afterwards is always wrong.
    let mut env = registry::xor(&Default::default()).expect("xor");
    for seed in 0..10 {
        let obs = env.reset(seed).unwrap();
        let mut s = env
            .step(&Action::Discrete(1 - expert.act(&obs).index()))
            .unwrap();
        assert_eq!(s.reward, 0.0);
        let mut total = 0.0;
        while !s.done() {
            s = env.step(&expert.act(&s.obs)).unwrap();
            total += s.reward;
        }
        assert_eq!(total, 0.0, "seed {seed}");
    }
}

#[test]
fn hybrid_toy_expert_scores_about_92_and_random_far_below() {
    let r = returns("hybrid-toy", 0..400);
    let (mean, std) = mean_std(&r);
    eprintln!("hybrid-toy expert: mean {mean:.2} std {std:.2}");
    // Stationary share of E under the expert is 1/(1+gamma): about 92.6 per 100 steps; 400 episodes
    // put the standard error near 0.15.
    assert!((91.0..=94.0).contains(&mean), "expert mean {mean}");
    let mut env = make_env("hybrid-toy").expect("toy");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let random: Vec<f64> = (0..200)
        .map(|seed| {
            env.reset(seed).unwrap();
            let mut total = 0.0;
            loop {
                let s = env.step(&env.action_space().sample(&mut rng)).unwrap();
                total += s.reward;
                if s.done() {
                    break total;
                }
            }
        })
        .collect();
    let (random_mean, _) = mean_std(&random);
    eprintln!("hybrid-toy random: mean {random_mean:.2}");
    assert!(random_mean < 5.0, "random mean {random_mean}");
}

#[test]
fn hybrid_toy_transitions_follow_the_construction() {
    let config = HybridToyConfig::default();
    let mut env = registry::hybrid_toy(&config).expect("toy");
    let table = env.inner().expert().table().to_vec();
    assert_eq!(table, config.expert_table(), "table drawn from expert_seed");
    let other_seed = HybridToyConfig {
        expert_seed: 1,
        ..config.clone()
    };
    assert_ne!(table, other_seed.expert_table());
    let (good, bad_rec, bad_abs) = (
        config.num_good,
        config.recoverable_bad(),
        config.absorbing_bad(),
    );
    env.reset(0).unwrap();
    let wrong = |s: usize| Action::Discrete((table[s] + 1) % config.num_actions);
    let step_at = |env: &mut stagger_core::TimeLimit<stagger_core::envs::HybridToy>,
                   seed: u64,
                   s: usize,
                   a: Action| {
        env.reset(seed).unwrap();
        env.inner_mut().set_state_index(s).expect("state");
        env.step(&a).unwrap()
    };
    // E, wrong action: absorbing bad state; reward 1 for the step taken in E.
    let s = step_at(&mut env, 0, 7, wrong(7));
    assert_eq!((s.obs[0] as usize, s.reward), (bad_abs, 1.0));
    // E', expert action: back to E; wrong action: b'.
    let s = step_at(&mut env, 0, good + 3, Action::Discrete(table[good + 3]));
    assert!((s.obs[0] as usize) < good);
    assert_eq!(s.reward, 0.0);
    let s = step_at(&mut env, 0, good + 3, wrong(good + 3));
    assert_eq!(s.obs[0] as usize, bad_rec);
    // b': expert action to E', otherwise stay; b is absorbing whatever the action.
    let s = step_at(&mut env, 0, bad_rec, Action::Discrete(table[bad_rec]));
    assert!((good..bad_rec).contains(&(s.obs[0] as usize)));
    let s = step_at(&mut env, 0, bad_rec, wrong(bad_rec));
    assert_eq!(s.obs[0] as usize, bad_rec);
    let s = step_at(&mut env, 0, bad_abs, Action::Discrete(table[bad_abs]));
    assert_eq!((s.obs[0] as usize, s.reward), (bad_abs, 0.0));
    // From E under the expert, the slip rate to E' is gamma.
    let mut slips = 0;
    let n = 20000;
    for i in 0..n {
        let s = step_at(
            &mut env,
            i as u64,
            i % good,
            Action::Discrete(table[i % good]),
        );
        if s.obs[0] as usize >= good {
            slips += 1;
        }
    }
    let rate = slips as f64 / n as f64;
    // Standard error sqrt(0.08 * 0.92 / 20000) is about 0.002.
    assert!((rate - config.gamma).abs() < 0.008, "slip rate {rate}");
}

#[test]
fn registry_lists_and_makes_every_expert() {
    let entries = registry::experts();
    let names: Vec<_> = entries.iter().map(|e| e.name).collect();
    assert_eq!(names, expert_names());
    assert_eq!(names.len(), 13);
    for e in &entries {
        let expert = make_expert(e.name).expect("listed experts build");
        assert_eq!(
            expert.observation_space(),
            &e.observation_space,
            "{}",
            e.name
        );
        assert_eq!(expert.action_space(), &e.action_space, "{}", e.name);
        match e.environment {
            Some(env_name) => {
                assert_eq!(env_name, e.name);
                let mut env = make_env(env_name).expect("its environment");
                assert_eq!(env.action_space(), expert.action_space(), "{}", e.name);
                let obs = env.reset(0).unwrap();
                assert!(expert.observation_space().contains(&obs), "{}", e.name);
                assert!(
                    expert
                        .action_space()
                        .check_action(&expert.act(&obs))
                        .is_ok()
                );
            }
            None => {
                // Label a zero state of the right size: the action is in the action space.
                let x = vec![0.0; expert.observation_space().dim()];
                assert!(expert.action_space().check_action(&expert.act(&x)).is_ok());
            }
        }
    }
    // Every expert has an environment now: the PyBullet and Box2D ones through the bridge (this
    // test starts them too, so it needs scripts/python-env like the bridge's own tests).
    assert!(entries.iter().all(|e| e.environment.is_some()));
    let bridged: Vec<_> = entries
        .iter()
        .filter(|e| {
            e.environment
                .is_some_and(stagger_core::registry::is_bridged)
        })
        .map(|e| e.name)
        .collect();
    assert_eq!(
        bridged,
        [
            "lunar-lander",
            "lunar-lander-continuous",
            "hopper-bullet",
            "half-cheetah-bullet",
            "walker2d-bullet",
            "ant-bullet"
        ]
    );
    let err = make_expert("CartPole-v1")
        .err()
        .expect("unknown")
        .to_string();
    assert!(
        err.contains("cartpole") && err.contains("ant-bullet"),
        "{err}"
    );
}
