//! The environment bridge against real Python worker processes: the papers' PyBullet tasks with their
//! experts, Gymnasium's own environments, determinism, and every fault the bridge must turn into a
//! clear error. These tests need the project's Python environment (`scripts/python-env`, which the
//! README's test command runs); without it they fail saying so, they are never skipped.
//!
//! `STAGGER_FULL=1` evaluates each PyBullet expert over the manifest's 20 seeds instead of 3.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use stagger_core::bridge::{self, BridgeKind, BridgeOptions, BridgeSpec, BridgedEnv};
use stagger_core::determinism::check_determinism;
use stagger_core::registry::{self, BRIDGED_ENVIRONMENTS, RegistryError, make_env, make_expert};
use stagger_core::{Action, Env, ExpertPolicy, FaultKind, Space, rollout};

/// The bridge's interpreter, or a failure that says how to get one.
fn require_python() {
    if let Err(e) = bridge::python() {
        panic!("the environment bridge's tests need its Python environment: {e}");
    }
}

fn manifest() -> serde_json::Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/experts/manifest.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Returns of `name`'s expert on env seeds `0..n`, two environments stepping in parallel.
fn expert_returns(name: &str, n: u64) -> Vec<f64> {
    let expert = make_expert(name).unwrap();
    let policy = ExpertPolicy(expert);
    let workers = 2u64;
    let per: Vec<Vec<(u64, f64)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let policy = &policy;
                scope.spawn(move || {
                    let mut env = make_env(name).unwrap();
                    let mut rng = ChaCha8Rng::seed_from_u64(0);
                    (0..n)
                        .filter(|s| s % workers == w)
                        .map(|s| {
                            let t = rollout(env.as_mut(), policy, s, &mut rng).unwrap();
                            (s, t.total_return())
                        })
                        .collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut all: Vec<(u64, f64)> = per.into_iter().flatten().collect();
    all.sort_by_key(|p| p.0);
    all.into_iter().map(|p| p.1).collect()
}

#[test]
fn each_pybullet_expert_reaches_its_manifest_return_through_the_bridge() {
    require_python();
    let full = std::env::var("STAGGER_FULL").is_ok_and(|v| v == "1");
    let n = if full { 20 } else { 3 };
    let m = manifest();
    for (name, key) in [
        ("hopper-bullet", "HopperBulletEnv-v0"),
        ("half-cheetah-bullet", "HalfCheetahBulletEnv-v0"),
        ("walker2d-bullet", "Walker2DBulletEnv-v0"),
        ("ant-bullet", "AntBulletEnv-v0"),
    ] {
        let verified = &m["experts"][key]["verified_deterministic"];
        let target = verified["mean"].as_f64().unwrap();
        let returns = expert_returns(name, n);
        let mean = returns.iter().sum::<f64>() / returns.len() as f64;
        let same_seeds: Vec<f64> = verified["returns"].as_array().unwrap()[..n as usize]
            .iter()
            .map(|r| r.as_f64().unwrap())
            .collect();
        println!(
            "{name}: returns {returns:.2?} (manifest, same seeds: {same_seeds:.2?}), mean {mean:.2} vs {target:.2}"
        );
        assert!(
            (mean - target).abs() <= 0.1 * target.abs(),
            "{name}: mean return {mean:.2} over seeds 0..{n} is not within 10% of the verified {target:.2}"
        );
    }
}

#[test]
fn bridged_environments_agree_with_their_catalogue_entries_and_experts() {
    require_python();
    let entries = registry::bridged_environments();
    assert_eq!(entries.len(), BRIDGED_ENVIRONMENTS.len());
    for e in &entries {
        let env = make_env(&e.name).unwrap();
        assert_eq!(
            env.observation_space().dim(),
            e.observation_space.dim(),
            "{}",
            e.name
        );
        assert_eq!(env.action_space(), &e.action_space, "{}", e.name);
        let expert = make_expert(&e.name).unwrap();
        assert_eq!(expert.observation_space(), &e.observation_space);
        assert_eq!(registry::horizon(&e.name).unwrap(), 1000);
    }
}

#[test]
fn bridged_environments_are_deterministic_fresh_and_reused() {
    require_python();
    for name in [
        "hopper-bullet",
        "ant-bullet",
        "lunar-lander",
        "gym:Pendulum-v1",
    ] {
        check_determinism(|| make_env(name).unwrap(), &[0, 1, 2], 120, true)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn a_gymnasium_environment_that_is_not_pybullet_works_with_a_native_expert() {
    require_python();
    // Gymnasium's own CartPole, solved by the CartPole expert, with Gymnasium's time limit.
    let entry = registry::env_entry("gym:CartPole-v1").unwrap();
    assert_eq!(entry.horizon, 500);
    let expert = make_expert("cartpole").unwrap();
    // Gymnasium 1.4 bounds the velocities with infinity where the expert (trained on gym 0.x)
    // recorded f32::MAX: the same states, so the shapes are what must agree.
    assert_eq!(
        entry.observation_space.dim(),
        expert.observation_space().dim()
    );
    assert_eq!(&entry.action_space, expert.action_space());
    let mut env = make_env("gym:CartPole-v1").unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for seed in [3, 4] {
        let t = rollout(env.as_mut(), &ExpertPolicy(expert.clone()), seed, &mut rng).unwrap();
        assert_eq!(t.total_return(), 500.0);
        assert!(t.steps.last().unwrap().truncated);
    }
    // Keyword arguments reach gymnasium.make.
    let env = make_env(r#"gym:LunarLander-v3{"continuous": true}"#).unwrap();
    assert_eq!(env.action_space().dim(), 2);
    assert!(matches!(env.action_space(), Space::Box { .. }));
}

#[test]
fn workers_are_pooled_and_reused() {
    require_python();
    let spec = BridgeSpec::parse_gym("gym:Acrobot-v1").unwrap().unwrap();
    let a = BridgedEnv::new(&spec).unwrap();
    let pid = a.worker_pid().unwrap();
    drop(a);
    let b = BridgedEnv::new(&spec).unwrap();
    assert_eq!(b.worker_pid(), Some(pid), "an idle worker is reused");
    let c = BridgedEnv::new(&spec).unwrap();
    assert_ne!(c.worker_pid(), Some(pid), "a busy worker is not shared");
}

fn fault_spec(id: &str) -> BridgeSpec {
    BridgeSpec {
        name: format!("fault {id}"),
        kind: BridgeKind::Gym,
        id: format!("stagger_fault_envs:{id}"),
        kwargs: serde_json::json!({}),
        python_path: vec![PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/python"
        ))],
    }
}

fn fault_env(id: &str, timeout: Duration) -> BridgedEnv {
    let options = BridgeOptions {
        python: Some(bridge::python().unwrap()),
        step_timeout: Some(timeout),
    };
    BridgedEnv::with_options(&fault_spec(id), &options).unwrap()
}

/// Two good steps, then the third one's result.
fn third_step(env: &mut BridgedEnv) -> Result<stagger_core::Step, stagger_core::EnvFault> {
    env.reset(1).unwrap();
    for _ in 0..2 {
        env.step(&Action::Discrete(0)).unwrap();
    }
    env.step(&Action::Discrete(0))
}

fn alive(pid: u32) -> bool {
    std::path::Path::new(&format!("/proc/{pid}")).exists()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .is_ok_and(|s| s.split_whitespace().nth(2) == Some("Z"))
}

#[test]
fn a_hung_environment_times_out_and_its_process_is_killed() {
    require_python();
    let mut env = fault_env("FaultHang-v0", Duration::from_millis(1500));
    let pid = env.worker_pid().unwrap();
    let started = Instant::now();
    let fault = third_step(&mut env).unwrap_err();
    let waited = started.elapsed();
    assert_eq!(fault.kind, FaultKind::Timeout, "{fault}");
    assert!(fault.to_string().contains("1500 ms"), "{fault}");
    assert!(waited < Duration::from_secs(5), "waited {waited:?}");
    assert!(!alive(pid), "the hung worker {pid} was killed");
    // The environment stays broken with the same error.
    assert_eq!(env.reset(1).unwrap_err(), fault);
}

#[test]
fn a_dying_environment_is_reported_with_its_last_words() {
    require_python();
    let mut env = fault_env("FaultDie-v0", Duration::from_secs(10));
    let fault = third_step(&mut env).unwrap_err();
    assert_eq!(fault.kind, FaultKind::Died, "{fault}");
    let text = fault.to_string();
    assert!(text.contains("dying on purpose"), "{text}");
    assert!(text.contains('7'), "exit status in {text}");
}

#[test]
fn malformed_observations_are_refused() {
    require_python();
    let mut env = fault_env("FaultNan-v0", Duration::from_secs(10));
    let fault = third_step(&mut env).unwrap_err();
    assert_eq!(fault.kind, FaultKind::Malformed, "{fault}");
    assert!(fault.to_string().contains("not finite"), "{fault}");
    let mut env = fault_env("FaultShort-v0", Duration::from_secs(10));
    let fault = third_step(&mut env).unwrap_err();
    assert_eq!(fault.kind, FaultKind::Malformed, "{fault}");
    assert!(fault.to_string().contains("expected 4"), "{fault}");
}

#[test]
fn an_exception_in_the_environment_is_an_error_that_leaves_it_usable() {
    require_python();
    let mut env = fault_env("FaultRaise-v0", Duration::from_secs(10));
    let fault = third_step(&mut env).unwrap_err();
    assert_eq!(fault.kind, FaultKind::Failed, "{fault}");
    assert!(fault.to_string().contains("refusing step 3"), "{fault}");
    // A new episode works.
    assert_eq!(env.reset(2).unwrap().len(), 4);
    assert!(env.step(&Action::Discrete(1)).is_ok());
}

#[test]
fn actions_of_the_wrong_shape_are_refused_before_they_are_sent() {
    require_python();
    let mut env = make_env("hopper-bullet").unwrap();
    env.reset(0).unwrap();
    for bad in [
        Action::Discrete(1),
        Action::Continuous(vec![0.0; 2]),
        Action::Continuous(vec![0.0, f32::NAN, 0.0]),
    ] {
        let fault = env.step(&bad).unwrap_err();
        assert_eq!(fault.kind, FaultKind::Failed, "{fault}");
        assert!(fault.to_string().contains("does not fit"), "{fault}");
    }
    // The environment is still fine.
    assert!(env.step(&Action::Continuous(vec![0.0; 3])).is_ok());
}

#[test]
fn unknown_ids_and_bad_names_are_clear_errors() {
    require_python();
    let Err(RegistryError::Bridge(fault)) = make_env("gym:NoSuchEnv-v0") else {
        panic!("an unknown Gymnasium id must be a bridge error");
    };
    assert_eq!(fault.kind, FaultKind::Unavailable);
    assert!(fault.to_string().contains("NoSuchEnv"), "{fault}");
    let spec = BridgeSpec {
        name: "nope".into(),
        kind: BridgeKind::Bullet,
        id: "NopeBulletEnv".into(),
        kwargs: serde_json::json!({}),
        python_path: vec![],
    };
    let fault = BridgedEnv::new(&spec).unwrap_err();
    assert_eq!(fault.kind, FaultKind::Unavailable);
    assert!(fault.to_string().contains("NopeBulletEnv"), "{fault}");
    for bad in ["gym:", "gym:Cart Pole", "gym:CartPole-v1{not json"] {
        assert!(
            matches!(make_env(bad), Err(RegistryError::BadName(_))),
            "{bad}"
        );
    }
    let err = make_env("hopper").err().unwrap().to_string();
    assert!(
        err.contains("hopper-bullet") && err.contains("gym:"),
        "{err}"
    );
}

#[test]
fn without_python_the_error_says_what_to_run() {
    let options = BridgeOptions {
        python: Some(PathBuf::from("/nonexistent/python3")),
        step_timeout: None,
    };
    let spec = BridgeSpec::parse_gym("gym:CartPole-v1").unwrap().unwrap();
    let fault = BridgedEnv::with_options(&spec, &options).unwrap_err();
    assert_eq!(fault.kind, FaultKind::Unavailable);
    assert!(fault.to_string().contains("scripts/python-env"), "{fault}");
}

#[test]
fn a_worker_killed_from_outside_is_a_clear_error() {
    require_python();
    let mut env = make_env("gym:MountainCarContinuous-v0").unwrap();
    env.reset(0).unwrap();
    // The box holds TimeLimit<BridgedEnv>; find the worker through a fresh spec instead.
    drop(env);
    let spec = BridgeSpec::parse_gym("gym:MountainCarContinuous-v0")
        .unwrap()
        .unwrap();
    let mut env = BridgedEnv::new(&spec).unwrap();
    env.reset(0).unwrap();
    let pid = env.worker_pid().unwrap();
    let status = std::process::Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let fault = env.step(&Action::Continuous(vec![0.5])).unwrap_err();
    assert_eq!(fault.kind, FaultKind::Died, "{fault}");
    // A broken worker does not go back to the pool.
    drop(env);
    let again = BridgedEnv::new(&spec).unwrap();
    assert_ne!(again.worker_pid(), Some(pid));
}
