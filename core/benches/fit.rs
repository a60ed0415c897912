//! Cost of the fitting oracle: one Adam step of the MLP and linear classes (batch 64 and 100), a warm
//! refit at 1k, 5k and 20k labelled states (it must not grow with the dataset), and `act`.
//!
//! Run with `cargo bench -p stagger-core --bench fit` (add `-- --quick` for a short run). Tiny matmuls
//! are measured beside candle by `--bench train`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use stagger_core::{
    Action, AnnotationKind, Dataset, LabeledState, MlpConfig, MlpModel, Model, Policy, Space,
};

/// CartPole-shaped data: 4 inputs, 2 actions.
fn data(n: usize) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    Dataset {
        items: (0..n)
            .map(|i| {
                let s: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
                let a = usize::from(s[2] + 0.3 * s[3] > 0.0);
                LabeledState {
                    state: s,
                    action: Action::Discrete(a),
                    kind: AnnotationKind::Offline,
                    t: 0,
                    episode: i as u64,
                }
            })
            .collect(),
    }
}

fn model(hidden: Vec<usize>, batch_size: usize, refit_steps: usize) -> MlpModel {
    let config = MlpConfig {
        hidden,
        batch_size,
        refit_steps,
        min_fit_steps: 10,
        fit_epochs: 0,
        ..MlpConfig::default()
    };
    MlpModel::new(
        config,
        &Space::uniform_box(4, -10.0, 10.0),
        &Space::Discrete { n: 2 },
        0,
    )
    .expect("valid config")
}

fn adam_step(c: &mut Criterion) {
    println!(
        "available_parallelism = {}, RAYON_NUM_THREADS = {:?}",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        std::env::var("RAYON_NUM_THREADS").ok()
    );
    let d = data(5000);
    let mut group = c.benchmark_group("adam_step");
    for (name, hidden, batch) in [
        ("mlp_4-64-64-2_b64", vec![64, 64], 64),
        ("mlp_4-64-64-2_b100", vec![64, 64], 100),
        ("linear_4-2_b64", vec![], 64),
    ] {
        // A refit of one step is one Adam step on one sampled minibatch.
        let mut m = model(hidden, batch, 1);
        m.fit(&d).expect("fit");
        group.bench_function(name, |b| b.iter(|| m.refit(black_box(&d)).expect("refit")));
    }
    group.finish();
}

fn refit_vs_size(c: &mut Criterion) {
    let mut group = c.benchmark_group("refit_20_steps");
    for n in [1000, 5000, 20000] {
        let d = data(n);
        let mut m = model(vec![64, 64], 64, 20);
        m.fit(&d).expect("fit");
        group.bench_function(format!("mlp_n{n}"), |b| {
            b.iter(|| m.refit(black_box(&d)).expect("refit"))
        });
    }
    group.finish();
}

fn act(c: &mut Criterion) {
    let d = data(1000);
    let mut m = model(vec![64, 64], 64, 1);
    m.fit(&d).expect("fit");
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    c.bench_function("act_mlp_4-64-64-2", |b| {
        b.iter(|| m.act(black_box(&d.items[7].state), &mut rng))
    });
}

criterion_group!(benches, adam_step, refit_vs_size, act);
criterion_main!(benches);
