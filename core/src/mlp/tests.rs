use super::*;
use crate::dataset::{AnnotationKind, Dataset, LabeledState};
use crate::policy::{LossKind, Model};
use crate::sb2::MlpExpert;
use crate::space::{Action, Space};

fn item(state: Vec<f32>, action: Action) -> LabeledState {
    LabeledState {
        state,
        action,
        kind: AnnotationKind::Offline,
        t: 0,
        episode: 0,
    }
}

fn small() -> MlpConfig {
    MlpConfig {
        hidden: vec![16],
        min_fit_steps: 50,
        fit_epochs: 1,
        ..MlpConfig::default()
    }
}

/// Forty box states with discrete labels.
fn box_data() -> Dataset {
    Dataset {
        items: (0..40)
            .map(|i| {
                let x = i as f32 / 10.0 - 2.0;
                item(vec![x, -x, x * x / 4.0], Action::Discrete(i % 4))
            })
            .collect(),
    }
}

/// The reference the training code replaced: the same network, losses and AdamW in candle, with
/// automatic differentiation, on a copy of a model's parameters.
mod candle_reference {
    use candle_core::{D, Device, Tensor, Var};
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    use super::super::head::{HALF_LN_2PI, Head};
    use super::super::model::MlpModel;
    use crate::dataset::Dataset;
    use crate::policy::LossKind;

    pub struct Reference {
        weights: Vec<Var>,
        biases: Vec<Var>,
        log_std: Option<Var>,
        opt: AdamW,
    }

    impl Reference {
        pub fn of(m: &MlpModel) -> Self {
            let p = &m.params;
            let mut weights = Vec::new();
            let mut biases = Vec::new();
            for l in 0..p.depth() {
                let out = p.bias(l).len();
                let input = p.weight(l).len() / out;
                weights
                    .push(Var::from_vec(p.weight(l).to_vec(), (out, input), &Device::Cpu).unwrap());
                biases.push(Var::from_vec(p.bias(l).to_vec(), out, &Device::Cpu).unwrap());
            }
            let ls = p.log_std();
            let log_std = (!ls.is_empty())
                .then(|| Var::from_vec(ls.to_vec(), ls.len(), &Device::Cpu).unwrap());
            let mut vars: Vec<Var> = weights.iter().chain(&biases).cloned().collect();
            vars.extend(log_std.iter().cloned());
            let opt = AdamW::new(
                vars,
                ParamsAdamW {
                    lr: m.config.lr,
                    weight_decay: m.config.weight_decay,
                    ..ParamsAdamW::default()
                },
            )
            .unwrap();
            Self {
                weights,
                biases,
                log_std,
                opt,
            }
        }

        fn forward(&self, x: &Tensor) -> Tensor {
            let mut h = x.clone();
            let last = self.weights.len() - 1;
            for (i, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
                h = h
                    .matmul(&w.as_tensor().t().unwrap())
                    .unwrap()
                    .broadcast_add(b.as_tensor())
                    .unwrap();
                if i < last {
                    h = h.tanh().unwrap();
                }
            }
            h
        }

        fn loss(&self, m: &MlpModel, data: &Dataset, indices: &[usize]) -> Tensor {
            let b = indices.len();
            let width = m.encoding.width();
            let x: Vec<f32> = indices
                .iter()
                .flat_map(|&i| m.encode(&data.items[i].state))
                .collect();
            let out = self.forward(&Tensor::from_vec(x, (b, width), &Device::Cpu).unwrap());
            match (&m.head, m.config.loss) {
                (Head::Categorical(_), LossKind::Log) => {
                    let t: Vec<u32> = indices
                        .iter()
                        .map(|&i| data.items[i].action.index() as u32)
                        .collect();
                    candle_nn::loss::cross_entropy(
                        &out,
                        &Tensor::from_vec(t, b, &Device::Cpu).unwrap(),
                    )
                    .unwrap()
                }
                (Head::Categorical(n), LossKind::Squared) => {
                    let mut onehot = vec![0f32; b * n];
                    for (r, &i) in indices.iter().enumerate() {
                        onehot[r * n + data.items[i].action.index()] = 1.0;
                    }
                    let onehot = Tensor::from_vec(onehot, (b, *n), &Device::Cpu).unwrap();
                    let p = candle_nn::ops::softmax(&out, D::Minus1).unwrap();
                    (p - onehot)
                        .unwrap()
                        .sqr()
                        .unwrap()
                        .sum(1)
                        .unwrap()
                        .mean_all()
                        .unwrap()
                }
                (Head::Gaussian { low, .. }, kind) => {
                    let y: Vec<f32> = indices
                        .iter()
                        .flat_map(|&i| data.items[i].action.values().to_vec())
                        .collect();
                    let y = Tensor::from_vec(y, (b, low.len()), &Device::Cpu).unwrap();
                    let diff = (y - out).unwrap();
                    match (kind, &self.log_std) {
                        (LossKind::Log, Some(ls)) => {
                            let ls = ls.as_tensor();
                            let z = diff.broadcast_div(&ls.exp().unwrap()).unwrap();
                            let nll =
                                ((z.sqr().unwrap() * 0.5).unwrap().broadcast_add(ls).unwrap()
                                    + HALF_LN_2PI)
                                    .unwrap();
                            nll.sum(1).unwrap().mean_all().unwrap()
                        }
                        _ => diff.sqr().unwrap().sum(1).unwrap().mean_all().unwrap(),
                    }
                }
            }
        }

        /// The minibatch loss and the gradient of every parameter, in the model's flat order.
        pub fn gradient(&self, m: &MlpModel, data: &Dataset, indices: &[usize]) -> (f32, Vec<f32>) {
            let loss = self.loss(m, data, indices);
            let grads = loss.backward().unwrap();
            // The model's flat order: per layer the weights, then the biases; then the log-std.
            let mut vars: Vec<&Var> = Vec::new();
            for (w, b) in self.weights.iter().zip(&self.biases) {
                vars.extend([w, b]);
            }
            vars.extend(&self.log_std);
            let mut flat = Vec::new();
            for v in vars {
                match grads.get(v.as_tensor()) {
                    Some(g) => flat.extend(g.flatten_all().unwrap().to_vec1::<f32>().unwrap()),
                    None => flat.extend(vec![0.0; v.as_tensor().elem_count()]),
                }
            }
            (loss.to_scalar::<f32>().unwrap(), flat)
        }

        /// One AdamW step; returns the minibatch loss before it.
        pub fn step(&mut self, m: &MlpModel, data: &Dataset, indices: &[usize]) -> f32 {
            let loss = self.loss(m, data, indices);
            let value = loss.to_scalar::<f32>().unwrap();
            self.opt.backward_step(&loss).unwrap();
            value
        }
    }
}

/// Forty box states with continuous two-dimensional labels.
fn box_data_continuous() -> Dataset {
    Dataset {
        items: (0..40)
            .map(|i| {
                let x = i as f32 / 10.0 - 2.0;
                item(
                    vec![x, -x, x * x / 4.0],
                    Action::Continuous(vec![(x * 0.7).sin(), (x * 0.3).cos() - 0.5]),
                )
            })
            .collect(),
    }
}

/// The four (head, loss) pairs on small models, fitted a little so that the gradients are not
/// those of the initialisation only.
fn models_and_data() -> Vec<(MlpModel, Dataset)> {
    let space = Space::uniform_box(3, -5.0, 5.0);
    let mut out = Vec::new();
    for loss in [LossKind::Log, LossKind::Squared] {
        for continuous in [false, true] {
            let config = MlpConfig {
                hidden: vec![16, 8],
                loss,
                ..small()
            };
            let (act, data) = if continuous {
                (Space::uniform_box(2, -1.0, 1.0), box_data_continuous())
            } else {
                (Space::Discrete { n: 4 }, box_data())
            };
            let mut m = MlpModel::new(config, &space, &act, 5).unwrap();
            m.fit(&data).unwrap();
            out.push((m, data));
        }
    }
    out
}

#[test]
fn the_training_forward_pass_matches_the_inference_network() {
    for (m, data) in models_and_data() {
        let states: Vec<f32> = data
            .items
            .iter()
            .flat_map(|it| m.encode(&it.state))
            .collect();
        let acts = m.params.forward(states, data.len());
        let y = acts.last().unwrap();
        for (it, row) in data.items.iter().zip(y.chunks_exact(m.head.width())) {
            let plain = m.output(&it.state);
            for (a, b) in plain.iter().zip(row) {
                assert!((a - b).abs() < 1e-5, "{a} vs {b}");
            }
        }
    }
}

#[test]
fn gradients_match_candles_automatic_differentiation() {
    for (m, data) in models_and_data() {
        let reference = candle_reference::Reference::of(&m);
        let indices: Vec<usize> = (0..data.len()).step_by(3).collect();
        let (want_loss, want) = reference.gradient(&m, &data, &indices);
        let x: Vec<f32> = indices
            .iter()
            .flat_map(|&i| m.encode(&data.items[i].state))
            .collect();
        let acts = m.params.forward(x, indices.len());
        let labels: Vec<&Action> = indices.iter().map(|&i| &data.items[i].action).collect();
        let (loss, d_out, d_ls) = super::train::loss_and_gradient(
            &m.head,
            m.config.loss,
            acts.last().unwrap(),
            m.params.log_std(),
            &labels,
        );
        let got = m.params.backward(&acts, indices.len(), d_out, &d_ls);
        assert!(
            (loss - want_loss as f64).abs() < 1e-4 * (1.0 + want_loss.abs() as f64),
            "{:?} {:?}: loss {loss} vs {want_loss}",
            m.head.name(),
            m.config.loss
        );
        assert_eq!(got.len(), want.len());
        let scale = want.iter().fold(0.0f32, |a, g| a.max(g.abs())).max(1e-6);
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(
                (g - w).abs() <= 1e-4 * scale,
                "{} {:?}: parameter {k}: {g} vs {w} (scale {scale})",
                m.head.name(),
                m.config.loss
            );
        }
    }
}

#[test]
fn three_hundred_adam_steps_follow_candles_adamw() {
    use rand::{Rng, SeedableRng};
    for (m, data) in models_and_data() {
        let mut mine = MlpModel::new(
            m.config.clone(),
            &m.obs_space,
            &match &m.head {
                super::head::Head::Categorical(n) => Space::Discrete { n: *n },
                super::head::Head::Gaussian { low, high } => Space::Box {
                    low: low.clone(),
                    high: high.clone(),
                },
            },
            9,
        )
        .unwrap();
        mine.norm = m.norm.clone();
        let mut reference = candle_reference::Reference::of(&mine);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut worst = 0.0f64;
        let (mut first, mut last) = (0.0, 0.0);
        for step in 0..300 {
            let indices: Vec<usize> = (0..16).map(|_| rng.random_range(0..data.len())).collect();
            let a = mine.step(&data, &indices).unwrap();
            let b = reference.step(&mine, &data, &indices) as f64;
            worst = worst.max((a - b).abs() / (1.0 + b.abs()));
            if step == 0 {
                first = b;
            }
            last = b;
        }
        assert!(last < first, "training lowers the loss: {first} -> {last}");
        assert!(
            worst < 2e-3,
            "{} {:?}: worst relative loss difference {worst}",
            m.head.name(),
            m.config.loss
        );
    }
}

#[test]
fn a_saved_policy_loads_as_an_expert_with_the_same_outputs() {
    let space = Space::uniform_box(3, -5.0, 5.0);
    for (act, seed) in [
        (Space::Discrete { n: 4 }, 7),
        (Space::uniform_box(2, -1.0, 1.0), 8),
    ] {
        let mut m = MlpModel::new(small(), &space, &act, seed).unwrap();
        let mut data = box_data();
        if let Space::Box { .. } = act {
            for it in &mut data.items {
                it.action = Action::Continuous(vec![it.state[0] / 3.0, it.state[2] / 5.0]);
            }
        }
        m.fit(&data).unwrap();
        let expert = MlpExpert::from_bytes(&m.to_safetensors().unwrap()).unwrap();
        for it in &data.items {
            let ours: Vec<u32> = m.output(&it.state).iter().map(|v| v.to_bits()).collect();
            let theirs: Vec<u32> = expert
                .forward(&it.state)
                .iter()
                .map(|v| v.to_bits())
                .collect();
            assert_eq!(ours, theirs, "{:?}", it.state);
        }
    }
}

#[test]
fn bad_configs_and_items_are_refused() {
    let bad = MlpConfig {
        lr: -1.0,
        ..MlpConfig::default()
    };
    let space = Space::uniform_box(2, -1.0, 1.0);
    assert!(MlpModel::new(bad, &space, &Space::Discrete { n: 2 }, 0).is_err());
    let mut m = MlpModel::new(small(), &space, &Space::Discrete { n: 2 }, 0).unwrap();
    assert!(m.fit(&Dataset::new()).is_err());
    let data = Dataset {
        items: vec![
            item(vec![0.0, 0.0], Action::Discrete(1)),
            item(vec![0.0, f32::NAN], Action::Discrete(1)),
        ],
    };
    let err = m.fit(&data).unwrap_err().to_string();
    assert!(err.contains("item 1"), "{err}");
    let data = Dataset {
        items: vec![item(vec![0.0, 0.0], Action::Continuous(vec![0.1]))],
    };
    let err = m.fit(&data).unwrap_err().to_string();
    assert!(err.contains("categorical"), "{err}");
}

#[test]
fn safetensors_follow_the_expert_layout() {
    let space = Space::Box {
        low: vec![-1.0, f32::NEG_INFINITY],
        high: vec![1.0, f32::INFINITY],
    };
    let act = Space::uniform_box(1, -2.0, 2.0);
    let m = MlpModel::new(small(), &space, &act, 3).unwrap();
    let bytes = m.to_safetensors().unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert_eq!(meta["format"], "sb2-mlp-actor/v1");
    assert_eq!(meta["num_layers"], "2");
    assert_eq!(meta["obs_high"], "[1.0,null]");
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("layers.0.weight").unwrap().shape(), &[16, 2]);
    assert_eq!(st.tensor("layers.1.weight").unwrap().shape(), &[1, 16]);
    assert_eq!(st.tensor("logstd").unwrap().shape(), &[1]);
    assert_eq!(m.log_std(), &[-1.0]);
}
