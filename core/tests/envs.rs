//! The built-in environments against Gymnasium's reference trajectories, the branches those
//! trajectories do not reach, the determinism check and the registry.

use std::f64::consts::PI;
use std::path::PathBuf;

use serde_json::Value;
use stagger_core::determinism::check_determinism;
use stagger_core::envs::acrobot::{MAX_VEL_1, MAX_VEL_2, bound, wrap};
use stagger_core::envs::pendulum::angle_normalize;
use stagger_core::envs::{HybridToyConfig, PhysicalState, XorConfig};
use stagger_core::registry::{self, ENVIRONMENTS};
use stagger_core::{Action, Env, Step, make_env};

fn reference(env_id: &str) -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/gymnasium")
        .join(format!("{env_id}.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("reference file is JSON")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn action(v: &Value) -> Action {
    match v {
        Value::Number(n) => Action::Discrete(n.as_u64().expect("index") as usize),
        Value::Array(_) => Action::Continuous(floats(v).iter().map(|x| *x as f32).collect()),
        other => panic!("unexpected action {other}"),
    }
}

/// Largest `|a - b| / max(1, |b|)` over two vectors.
fn mixed_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "length");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0, f64::max)
}

/// Worst errors over all steps of all trajectories.
#[derive(Debug, Default)]
struct Errors {
    obs: f64,
    reward: f64,
    state: f64,
    steps: usize,
}

/// Replays every reference trajectory; `resync` sets the recorded state before each step.
fn replay<E: Env + PhysicalState>(make: impl Fn() -> E, env_id: &str, resync: bool) -> Errors {
    let data = reference(env_id);
    let mut errors = Errors::default();
    for traj in data["trajectories"].as_array().expect("trajectories") {
        let seed = traj["seed"].as_u64().expect("seed");
        let mut env = make();
        env.reset(seed).unwrap();
        let initial = floats(&traj["initial_state"]);
        env.set_state(&initial).expect("initial state");
        let mut previous = initial;
        for (t, step) in traj["steps"].as_array().expect("steps").iter().enumerate() {
            if resync {
                env.set_state(&previous).expect("recorded state");
            }
            let Step {
                obs,
                reward,
                terminated,
                truncated,
            } = env.step(&action(&step["action"])).unwrap();
            let obs: Vec<f64> = obs.iter().map(|v| *v as f64).collect();
            let state = floats(&step["state"]);
            errors.obs = errors.obs.max(mixed_err(&obs, &floats(&step["obs"])));
            errors.state = errors.state.max(mixed_err(&env.state(), &state));
            let want_reward = step["reward"].as_f64().expect("reward");
            errors.reward = errors.reward.max(mixed_err(&[reward], &[want_reward]));
            let flags = (
                step["terminated"].as_bool().expect("flag"),
                step["truncated"].as_bool().expect("flag"),
            );
            assert_eq!(
                (terminated, truncated),
                flags,
                "{env_id} seed {seed} step {t}: flags"
            );
            errors.steps += 1;
            previous = state;
        }
    }
    errors
}

/// The re-synced tolerance of the reference README.
const TIGHT: f64 = 1e-6;
/// Free-running tolerance. On this machine (glibc libm) every port is bit-exact (error 0); the margin
/// only absorbs a one-ulp `sin`/`cos`/`pow` difference of another libm, amplified over 200 steps.
const FREE: f64 = 1e-9;

fn assert_within(env_id: &str, mode: &str, e: &Errors, obs: f64, reward: f64, state: f64) {
    eprintln!("{env_id} {mode}: {e:?}");
    assert!(e.steps > 0, "{env_id}: no steps replayed");
    assert!(e.obs <= obs, "{env_id} {mode}: observation error {}", e.obs);
    assert!(
        e.reward <= reward,
        "{env_id} {mode}: reward error {}",
        e.reward
    );
    assert!(e.state <= state, "{env_id} {mode}: state error {}", e.state);
}

#[test]
fn cartpole_reproduces_gymnasium() {
    let e = replay(registry::cartpole, "CartPole-v1", true);
    assert_within("CartPole-v1", "re-synced", &e, TIGHT, TIGHT, TIGHT);
    // A plain f64 port with Gymnasium's operation order agrees to rounding.
    // Free-running, a port with Gymnasium's operation order (and `pow` for `**2`) is bit-exact.
    let e = replay(registry::cartpole, "CartPole-v1", false);
    assert_within("CartPole-v1", "free-running", &e, FREE, FREE, FREE);
}

#[test]
fn acrobot_reproduces_gymnasium() {
    let e = replay(registry::acrobot, "Acrobot-v1", true);
    assert_within("Acrobot-v1", "re-synced", &e, TIGHT, TIGHT, TIGHT);
    let e = replay(registry::acrobot, "Acrobot-v1", false);
    assert_within("Acrobot-v1", "free-running", &e, FREE, FREE, FREE);
}

#[test]
fn mountain_car_continuous_reproduces_gymnasium() {
    let e = replay(
        registry::mountain_car_continuous,
        "MountainCarContinuous-v0",
        true,
    );
    assert_within("MCC", "re-synced", &e, TIGHT, TIGHT, TIGHT);
    // With numpy's float32 steps emulated, the free-running trajectory is bit-exact here.
    let e = replay(
        registry::mountain_car_continuous,
        "MountainCarContinuous-v0",
        false,
    );
    assert_within("MCC", "free-running", &e, FREE, FREE, FREE);
}

#[test]
fn pendulum_reproduces_gymnasium() {
    let e = replay(registry::pendulum, "Pendulum-v1", true);
    assert_within("Pendulum-v1", "re-synced", &e, TIGHT, TIGHT, TIGHT);
    // With the float32 terms emulated (and `pow`/`powf` for the squares), also bit-exact.
    let e = replay(registry::pendulum, "Pendulum-v1", false);
    assert_within("Pendulum-v1", "free-running", &e, FREE, FREE, FREE);
}

fn step_from<E: Env + PhysicalState>(env: &mut E, state: &[f64], a: Action) -> Step {
    env.reset(0).unwrap();
    env.set_state(state).expect("state");
    env.step(&a).unwrap()
}

#[test]
fn cartpole_terminates_on_the_cart_position() {
    let mut env = registry::cartpole();
    // x = 2.39 + 0.02 * 1.0 = 2.41 > 2.4 (upright pole, so theta stays 0).
    let s = step_from(&mut env, &[2.39, 1.0, 0.0, 0.0], Action::Discrete(1));
    assert!(s.terminated && !s.truncated);
    assert_eq!(s.reward, 1.0, "the terminating step still pays 1");
    assert!((env.state()[0] - 2.41).abs() < 1e-15);
    // Stepping past the end pays nothing, as in Gymnasium.
    assert_eq!(env.step(&Action::Discrete(1)).unwrap().reward, 0.0);
    let s = step_from(&mut env, &[-2.39, -1.0, 0.0, 0.0], Action::Discrete(0));
    assert!(s.terminated);
    // Inside the bounds nothing ends: x = 2.38 + 0.02 * 0.5 = 2.39.
    let s = step_from(&mut env, &[2.38, 0.5, 0.0, 0.0], Action::Discrete(0));
    assert!(!s.terminated);
    assert_eq!(s.reward, 1.0);
}

#[test]
fn acrobot_wraps_clamps_and_terminates() {
    // Gymnasium's helpers on hand-computed values.
    assert!((wrap(3.5, -PI, PI) - (3.5 - 2.0 * PI)).abs() < 1e-15);
    assert!((wrap(-7.0, -PI, PI) - (-7.0 + 2.0 * PI)).abs() < 1e-15);
    assert!((wrap(10.0, -PI, PI) - (10.0 - 4.0 * PI)).abs() < 1e-15);
    assert_eq!(wrap(1.0, -PI, PI), 1.0);
    assert_eq!(bound(20.0, -MAX_VEL_1, MAX_VEL_1), MAX_VEL_1);
    assert_eq!(bound(-40.0, -MAX_VEL_2, MAX_VEL_2), -MAX_VEL_2);
    assert_eq!(bound(0.5, -1.0, 1.0), 0.5);

    let mut env = registry::acrobot();
    // Far beyond the velocity limits: both velocities come back clamped exactly to the bounds.
    let s = step_from(&mut env, &[0.0, 0.0, 100.0, -200.0], Action::Discrete(1));
    let st = env.state();
    assert_eq!(st[2], MAX_VEL_1);
    assert_eq!(st[3], -MAX_VEL_2);
    assert!(
        st[0].abs() <= PI && st[1].abs() <= PI,
        "angles wrapped: {st:?}"
    );
    assert_eq!(s.obs[4], MAX_VEL_1 as f32);
    // theta1 advances by roughly 0.2 * 100 = 20 rad, so it had to wrap several periods.
    assert!(st[0] != 0.0);

    // Link pointing up: -cos(t1) - cos(t1 + t2) is about 2 > 1, so the step terminates with reward 0.
    let s = step_from(&mut env, &[PI - 0.05, 0.0, 0.0, 0.0], Action::Discrete(1));
    let st = env.state();
    let height = -st[0].cos() - (st[1] + st[0]).cos();
    assert!(height > 1.0, "height {height}");
    assert!(s.terminated);
    assert_eq!(s.reward, 0.0);
    // Hanging down: not terminal, reward -1.
    let s = step_from(&mut env, &[0.0, 0.0, 0.0, 0.0], Action::Discrete(2));
    assert!(!s.terminated);
    assert_eq!(s.reward, -1.0);
}

/// MountainCarContinuous step on a float32 state, written out from Gymnasium's source.
fn mcc_by_hand(pos: f32, vel: f32, force: f32) -> (f32, f32) {
    let mut vel = vel + (force * 0.0015f32 - (0.0025 * ((3.0f32 * pos) as f64).cos()) as f32);
    vel = vel.clamp(-0.07, 0.07);
    let mut pos = pos + vel;
    pos = pos.clamp(-1.2, 0.6);
    if pos == -1.2f32 && vel < 0.0 {
        vel = 0.0;
    }
    (pos, vel)
}

#[test]
fn mountain_car_goal_and_clamps() {
    let mut env = registry::mountain_car_continuous();
    // Just below the goal, moving right at full throttle: reaches 0.45, reward 100 - 0.1 * 1^2.
    let (p, v) = (0.44921875f32, 0.0078125f32);
    let s = step_from(
        &mut env,
        &[p as f64, v as f64],
        Action::Continuous(vec![1.0]),
    );
    let want = mcc_by_hand(p, v, 1.0);
    assert!(want.0 >= 0.45);
    assert_eq!(env.state(), vec![want.0 as f64, want.1 as f64]);
    assert!(s.terminated);
    assert_eq!(s.reward, 100.0 - 0.1);
    // Beyond the right end: the position is clamped to 0.6 and the goal is reached.
    let s = step_from(&mut env, &[0.59375, 0.0625], Action::Continuous(vec![0.5]));
    assert_eq!(env.state()[0], 0.6f32 as f64);
    assert!(s.terminated);
    assert_eq!(s.reward, 100.0 - 0.1 * 0.25);
    // Hitting the left wall: position clamped to -1.2 and the velocity zeroed.
    let s = step_from(
        &mut env,
        &[-1.19921875, -0.0625],
        Action::Continuous(vec![-1.0]),
    );
    assert_eq!(env.state(), vec![-1.2f32 as f64, 0.0]);
    assert!(!s.terminated);
    assert_eq!(s.reward, -0.1);
    // Too fast: the velocity is clamped to 0.07 (as float32) before moving.
    let (p, v) = (-0.5f32, 0.0703125f32);
    step_from(
        &mut env,
        &[p as f64, v as f64],
        Action::Continuous(vec![1.0]),
    );
    let want = mcc_by_hand(p, v, 1.0);
    assert_eq!(want.1, 0.07f32);
    assert_eq!(env.state(), vec![want.0 as f64, want.1 as f64]);
    // The goal needs a non-negative velocity.
    let s = step_from(&mut env, &[0.5, -0.0078125], Action::Continuous(vec![-1.0]));
    assert!(env.state()[0] >= 0.45 && env.state()[1] < 0.0);
    assert!(!s.terminated);
}

#[test]
fn pendulum_normalises_angles_with_floor_mod() {
    assert!((angle_normalize(3.0 * PI / 2.0) - (-PI / 2.0)).abs() < 1e-12);
    assert!((angle_normalize(-3.0 * PI / 2.0) - (PI / 2.0)).abs() < 1e-12);
    assert!((angle_normalize(37.0) - (37.0 - 12.0 * PI)).abs() < 1e-12);
    let mut env = registry::pendulum();
    // Reward uses the state before the step and the clipped torque: u = 2 (from 5).
    let s = step_from(&mut env, &[PI, 0.0], Action::Continuous(vec![5.0]));
    let want = -(PI * PI + 0.001f32 as f64 * 4.0);
    assert!((s.reward - want).abs() < 1e-6, "{} vs {want}", s.reward);
    // thdot is clipped to 8 before integrating.
    step_from(&mut env, &[0.0, 7.99], Action::Continuous(vec![2.0]));
    assert_eq!(env.state()[1], 8.0);
    assert_eq!(env.state()[0], 8.0 * 0.05);
}

#[test]
fn pendulum_truncates_at_its_time_limit() {
    let mut env = make_env("pendulum").expect("pendulum");
    env.reset(3).unwrap();
    let mut steps = 0;
    loop {
        let s = env.step(&Action::Continuous(vec![0.0])).unwrap();
        steps += 1;
        if s.done() {
            assert!(s.truncated && !s.terminated);
            break;
        }
    }
    assert_eq!(steps, 200);
}

#[test]
fn bad_states_are_refused() {
    let mut env = registry::cartpole();
    assert!(env.set_state(&[0.0; 3]).is_err());
    assert!(env.set_state(&[0.0, f64::NAN, 0.0, 0.0]).is_err());
    let mut toy = registry::hybrid_toy(&HybridToyConfig::default()).expect("toy");
    assert!(toy.inner_mut().set_state_index(1202).is_err());
    assert!(toy.inner_mut().set_state_index(1201).is_ok());
    assert!(registry::xor(&XorConfig { horizon: 0 }).is_err());
    let bad = HybridToyConfig {
        gamma: 1.5,
        ..HybridToyConfig::default()
    };
    assert!(registry::hybrid_toy(&bad).is_err());
}

#[test]
fn every_environment_is_deterministic() {
    for name in ENVIRONMENTS {
        check_determinism(|| make_env(name).expect("known"), &[0, 1, 2, 3], 250, true)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    let custom = HybridToyConfig {
        num_good: 5,
        num_recovery: 7,
        num_actions: 3,
        horizon: 30,
        gamma: 0.3,
        expert_seed: 9,
    };
    check_determinism(
        || registry::hybrid_toy(&custom).expect("valid"),
        &[0, 1, 2],
        30,
        true,
    )
    .expect("custom toy");
}

#[test]
fn registry_lists_and_makes_every_environment() {
    let entries = registry::environments();
    let names: Vec<_> = entries.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, ENVIRONMENTS.to_vec());
    for e in &entries {
        let mut env = make_env(&e.name).expect("listed environments build");
        assert_eq!(env.observation_space(), &e.observation_space);
        assert_eq!(env.action_space(), &e.action_space);
        let obs = env.reset(1).unwrap();
        assert!(e.observation_space.contains(&obs), "{}: {obs:?}", e.name);
        // The time limit is the listed horizon when nothing terminates earlier.
        let mut steps = 0;
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(5);
        loop {
            let s = env.step(&e.action_space.sample(&mut rng)).unwrap();
            steps += 1;
            if s.done() {
                assert!(steps <= e.horizon);
                if s.truncated {
                    assert_eq!(steps, e.horizon, "{}", e.name);
                }
                break;
            }
        }
    }
    let horizons: Vec<_> = entries.iter().map(|e| e.horizon).collect();
    assert_eq!(horizons, vec![10, 10, 100, 500, 500, 999, 200]);
    let err = make_env("CartPole-v1").err().expect("unknown").to_string();
    assert!(
        err.contains("cartpole") && err.contains("hybrid-toy"),
        "{err}"
    );
}
