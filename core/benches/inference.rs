//! Expert inference beside numpy: labels per second of the cartpole (4-64-64-2) and ant-sized
//! (29-64-64-8) experts, one state at a time and in batches of 64, 256 and 4096, against numpy with
//! OpenBLAS computing the same network (same file, tanh, input standardisation) on one core, in one
//! run. Both sides are single-threaded; numpy's process is pinned to CPU `INFERENCE_BENCH_CPU`
//! (default 0).
//!
//! `cargo bench -p stagger-core --bench inference` (the numpy side needs `scripts/python-env`).

use std::hint::black_box;
use std::path::Path;
use std::process::Command;

use stagger_core::registry;

mod common;

const BATCHES: [usize; 4] = [1, 64, 256, 4096];

fn numpy(python: &Path, file: &Path) -> Vec<f64> {
    let batches: Vec<String> = BATCHES.iter().map(|b| b.to_string()).collect();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/inference_numpy.py");
    let out = Command::new(python)
        .arg(script)
        .arg(file)
        .arg(batches.join(","))
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "numpy side failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    BATCHES
        .iter()
        .map(|b| v[b.to_string()].as_f64().expect("a rate"))
        .collect()
}

fn main() {
    let python = stagger_core::bridge::python().unwrap_or_else(|e| panic!("{e}"));
    let experts = Path::new(env!("CARGO_MANIFEST_DIR")).join("experts");
    println!(
        "{:<12} {:>6} {:>14} {:>14} {:>8} {:>12}",
        "expert", "batch", "rust states/s", "numpy states/s", "ratio", "rust ns/state"
    );
    for (name, file) in [
        ("cartpole", "CartPole-v1.safetensors"),
        ("ant-bullet", "AntBulletEnv-v0.safetensors"),
    ] {
        let expert = registry::mlp_expert(name).expect("built-in");
        let dim = expert.obs_dim();
        let peer = numpy(&python, &experts.join(file));
        for (k, &batch) in BATCHES.iter().enumerate() {
            let inputs: Vec<f32> = (0..batch * dim)
                .map(|i| ((i as f32) * 0.618).sin())
                .collect();
            let mut out = vec![0.0f32; batch * expert.act_dim()];
            let rust = batch as f64
                / common::seconds_per_call(0.3, || {
                    expert.forward_batch_into(black_box(&inputs), batch, &mut out);
                    black_box(&out);
                });
            println!(
                "{name:<12} {batch:>6} {rust:>14.0} {:>14.0} {:>8.2} {:>12.1}",
                peer[k],
                rust / peer[k],
                1e9 / rust
            );
        }
    }
}
