//! One Adam step of the MLP class beside the candle implementation it replaced, in one run: the
//! 4-64-64-2 network (cartpole-shaped) on minibatches of 64 and 100, and the 29-64-64-8 network
//! (ant-shaped, Gaussian head), each with the log loss. Ours is `MlpModel::refit` with one step (it
//! includes drawing and encoding the minibatch); candle's is the same forward pass, loss, automatic
//! differentiation and `AdamW::backward_step` on tensors (the encoded minibatch given).
//!
//! `cargo bench -p stagger-core --bench train`.

use std::hint::black_box;

use candle_core::{D, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use stagger_core::{
    Action, AnnotationKind, Dataset, LabeledState, MlpConfig, MlpModel, Model, Space,
};

fn data(n: usize, input: usize, actions: &Space) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    Dataset {
        items: (0..n)
            .map(|i| {
                let s: Vec<f32> = (0..input).map(|_| rng.random_range(-1.0..1.0)).collect();
                let action = match actions {
                    Space::Discrete { n } => Action::Discrete(i % n),
                    Space::Box { low, .. } => Action::Continuous(
                        low.iter().map(|_| rng.random_range(-1.0..1.0)).collect(),
                    ),
                };
                LabeledState {
                    state: s,
                    action,
                    kind: AnnotationKind::Offline,
                    t: 0,
                    episode: i as u64,
                }
            })
            .collect(),
    }
}

/// candle's step: `input -> 64 -> 64 -> out` with tanh, log loss, AdamW.
struct Candle {
    vars: Vec<Var>,
    log_std: Option<Var>,
    opt: AdamW,
}

impl Candle {
    fn new(input: usize, out: usize, gaussian: bool) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut vars = Vec::new();
        for (i, o) in [(input, 64), (64, 64), (64, out)] {
            let w: Vec<f32> = (0..i * o).map(|_| rng.random_range(-0.2..0.2)).collect();
            vars.push(Var::from_vec(w, (o, i), &Device::Cpu).unwrap());
            vars.push(Var::zeros(o, candle_core::DType::F32, &Device::Cpu).unwrap());
        }
        let log_std =
            gaussian.then(|| Var::from_vec(vec![-1.0f32; out], out, &Device::Cpu).unwrap());
        let mut all = vars.clone();
        all.extend(log_std.iter().cloned());
        let opt = AdamW::new(
            all,
            ParamsAdamW {
                lr: 1e-3,
                weight_decay: 0.0,
                ..ParamsAdamW::default()
            },
        )
        .unwrap();
        Self { vars, log_std, opt }
    }

    fn step(&mut self, x: &Tensor, target: &Tensor) {
        let mut h = x.clone();
        for (k, pair) in self.vars.chunks(2).enumerate() {
            h = h
                .matmul(&pair[0].as_tensor().t().unwrap())
                .unwrap()
                .broadcast_add(pair[1].as_tensor())
                .unwrap();
            if k < 2 {
                h = h.tanh().unwrap();
            }
        }
        let loss = match &self.log_std {
            None => candle_nn::loss::cross_entropy(&h, target).unwrap(),
            Some(ls) => {
                let ls = ls.as_tensor();
                let z = (target - &h)
                    .unwrap()
                    .broadcast_div(&ls.exp().unwrap())
                    .unwrap();
                (z.sqr().unwrap() * 0.5)
                    .unwrap()
                    .broadcast_add(ls)
                    .unwrap()
                    .sum(D::Minus1)
                    .unwrap()
                    .mean_all()
                    .unwrap()
            }
        };
        self.opt.backward_step(&loss).unwrap();
    }
}

fn main() {
    println!(
        "{:<26} {:>12} {:>12} {:>8}",
        "Adam step", "ours us", "candle us", "speed-up"
    );
    for (name, input, actions, batch) in [
        ("mlp 4-64-64-2, batch 64", 4, Space::Discrete { n: 2 }, 64),
        ("mlp 4-64-64-2, batch 100", 4, Space::Discrete { n: 2 }, 100),
        (
            "mlp 29-64-64-8, batch 64",
            29,
            Space::uniform_box(8, -1.0, 1.0),
            64,
        ),
    ] {
        let d = data(5000, input, &actions);
        let config = MlpConfig {
            hidden: vec![64, 64],
            batch_size: batch,
            refit_steps: 1,
            min_fit_steps: 10,
            fit_epochs: 0,
            ..MlpConfig::default()
        };
        let mut m = MlpModel::new(config, &Space::uniform_box(input, -10.0, 10.0), &actions, 0)
            .expect("model");
        m.fit(&d).expect("fit");
        let ours = common::seconds_per_call(0.5, || {
            m.refit(black_box(&d)).expect("refit");
        });
        let gaussian = matches!(actions, Space::Box { .. });
        let out = match &actions {
            Space::Discrete { n } => *n,
            Space::Box { low, .. } => low.len(),
        };
        let mut c = Candle::new(input, out, gaussian);
        let x: Vec<f32> = d.items[..batch]
            .iter()
            .flat_map(|i| i.state.clone())
            .collect();
        let x = Tensor::from_vec(x, (batch, input), &Device::Cpu).unwrap();
        let target = if gaussian {
            let y: Vec<f32> = d.items[..batch]
                .iter()
                .flat_map(|i| i.action.values().to_vec())
                .collect();
            Tensor::from_vec(y, (batch, out), &Device::Cpu).unwrap()
        } else {
            let t: Vec<u32> = d.items[..batch]
                .iter()
                .map(|i| i.action.index() as u32)
                .collect();
            Tensor::from_vec(t, batch, &Device::Cpu).unwrap()
        };
        let theirs = common::seconds_per_call(0.5, || c.step(black_box(&x), &target));
        println!(
            "{name:<26} {:>12.1} {:>12.1} {:>8.2}",
            ours * 1e6,
            theirs * 1e6,
            theirs / ours
        );
    }
}
