//! Environment steps per second and expert labels per second (single state and a batch of 256).
//!
//! Run with `cargo bench -p stagger-core --bench core` (add `-- --quick` for a short run).

use std::hint::black_box;

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use stagger_core::registry::{self, ENVIRONMENTS};
use stagger_core::{Env, Expert, make_env};

/// Steps of random actions per iteration (resetting when an episode ends).
const STEPS: usize = 1000;
const BATCH: usize = 256;

fn env_steps(c: &mut Criterion) {
    println!(
        "available_parallelism = {}",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    let mut group = c.benchmark_group("env_step");
    group.throughput(Throughput::Elements(STEPS as u64));
    for name in ENVIRONMENTS {
        let mut env = make_env(name).expect("built-in");
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        // Actions are drawn beforehand so that only the environment is timed.
        let actions: Vec<_> = (0..STEPS)
            .map(|_| env.action_space().sample(&mut rng))
            .collect();
        let mut seed = 0;
        env.reset(seed).unwrap();
        group.bench_function(name, |b| {
            b.iter(|| {
                for a in &actions {
                    let s = env.step(a).unwrap();
                    if s.done() {
                        seed += 1;
                        env.reset(seed).unwrap();
                    }
                    black_box(&s);
                }
            })
        });
    }
    group.finish();
}

fn expert_labels(c: &mut Criterion) {
    for name in ["cartpole", "acrobot", "mountain-car-continuous", "pendulum"] {
        let expert = registry::mlp_expert(name).expect("built-in");
        let mut env = make_env(name).expect("built-in");
        // Real states from a rollout of the expert itself.
        let mut states = Vec::with_capacity(BATCH);
        let mut obs = env.reset(1).unwrap();
        let mut seed = 1;
        while states.len() < BATCH {
            states.push(obs.clone());
            let s = env.step(&expert.act(&obs)).unwrap();
            obs = if s.done() {
                seed += 1;
                env.reset(seed).unwrap()
            } else {
                s.obs
            };
        }
        let mut group = c.benchmark_group(format!("expert_{name}"));
        group.throughput(Throughput::Elements(1));
        group.bench_function("single", |b| {
            let mut i = 0;
            b.iter(|| {
                i = (i + 1) % BATCH;
                black_box(expert.act(black_box(&states[i])))
            })
        });
        group.throughput(Throughput::Elements(BATCH as u64));
        group.bench_function("batch_256", |b| {
            b.iter(|| black_box(expert.act_batch(black_box(&states))))
        });
        let flat: Vec<f32> = states.iter().flatten().copied().collect();
        group.bench_function("batch_256_flat", |b| {
            b.iter_batched_ref(
                || vec![0.0f32; BATCH * expert.act_dim()],
                |out| expert.forward_batch_into(black_box(&flat), BATCH, out),
                BatchSize::SmallInput,
            )
        });
        group.finish();
    }
}

criterion_group!(benches, env_steps, expert_labels);
criterion_main!(benches);
