//! The environment bridge's cost per step, side by side with the raw Python loop in one run: the same
//! environment class stepped in-process by `bridge_raw.py`, and through a worker process by
//! [`BridgedEnv`] from Rust (same actions: zeros, a reset at each episode end), in alternating rounds
//! (best of three each). Prints steps/s of each and the bridge's overhead, then the speed-up of
//! stepping two environments on two threads.
//!
//! `cargo bench -p stagger-core --bench bridge` (needs `scripts/python-env`); `BRIDGE_BENCH_STEPS`
//! sets the steps per measurement (default 20000).

use std::process::Command;
use std::time::Instant;

use stagger_core::bridge::{self, BridgeKind, BridgeSpec, BridgedEnv};
use stagger_core::{Action, Env, Space};

/// Alternating rounds of each measurement.
const ROUNDS: usize = 3;

fn zero_action(space: &Space) -> Action {
    match space {
        Space::Discrete { .. } => Action::Discrete(0),
        Space::Box { low, .. } => Action::Continuous(vec![0.0; low.len()]),
    }
}

fn bridged_seconds(spec: &BridgeSpec, steps: usize) -> f64 {
    let mut env = BridgedEnv::new(spec).expect("the bridged environment starts");
    let action = zero_action(env.action_space());
    env.reset(0).unwrap();
    let start = Instant::now();
    let mut episode = 0;
    for _ in 0..steps {
        let s = env.step(&action).unwrap();
        if s.done() {
            episode += 1;
            env.reset(episode).unwrap();
        }
    }
    start.elapsed().as_secs_f64()
}

fn raw_seconds(python: &std::path::Path, spec: &BridgeSpec, steps: usize) -> f64 {
    let dir = env!("CARGO_MANIFEST_DIR");
    let kind = match spec.kind {
        BridgeKind::Bullet => "bullet",
        BridgeKind::Gym => "gym",
    };
    let out = Command::new(python)
        .arg(format!("{dir}/benches/bridge_raw.py"))
        .arg(format!("{dir}/src/bridge/worker.py"))
        .args([kind, &spec.id, &steps.to_string()])
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .trim()
        .lines()
        .last()
        .and_then(|l| l.parse().ok())
        .expect("seconds")
}

fn main() {
    let python = bridge::python().unwrap_or_else(|e| panic!("{e}"));
    let steps: usize = std::env::var("BRIDGE_BENCH_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let spec = |kind, id: &str| BridgeSpec {
        name: id.to_owned(),
        kind,
        id: id.to_owned(),
        kwargs: serde_json::json!({}),
        python_path: vec![],
    };
    println!("steps per measurement: {steps} (zero actions, reset at each episode end)");
    println!(
        "{:<22} {:>14} {:>16} {:>10}",
        "environment", "raw Python/s", "through bridge/s", "overhead"
    );
    let specs = [
        spec(BridgeKind::Bullet, "HopperBulletEnv"),
        spec(BridgeKind::Bullet, "AntBulletEnv"),
        spec(BridgeKind::Gym, "CartPole-v1"),
    ];
    for s in &specs {
        // Warm up once (imports, first episode), then alternate raw and bridged rounds and keep the
        // best of each: the machine is shared, and the best round is the least disturbed one.
        let _ = bridged_seconds(s, steps / 10);
        let (mut raw, mut bridged) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..ROUNDS {
            raw = raw.min(raw_seconds(&python, s, steps));
            bridged = bridged.min(bridged_seconds(s, steps));
        }
        println!(
            "{:<22} {:>14.0} {:>16.0} {:>9.1}%   (+{:.1} us per step)",
            s.id,
            steps as f64 / raw,
            steps as f64 / bridged,
            100.0 * (bridged / raw - 1.0),
            1e6 * (bridged - raw) / steps as f64
        );
    }
    // Parallel stepping: two worker processes on two threads against one.
    let hopper = &specs[0];
    let one = bridged_seconds(hopper, steps);
    let start = Instant::now();
    std::thread::scope(|scope| {
        let a = scope.spawn(|| bridged_seconds(hopper, steps));
        let b = scope.spawn(|| bridged_seconds(hopper, steps));
        a.join().unwrap();
        b.join().unwrap();
    });
    let two = start.elapsed().as_secs_f64();
    println!(
        "HopperBulletEnv, 2 workers on 2 threads: {:.0} steps/s vs {:.0} with one ({:.2}x)",
        2.0 * steps as f64 / two,
        steps as f64 / one,
        (2.0 * steps as f64 / two) / (steps as f64 / one)
    );
}
