use candle_core::{Device, Tensor};

use super::*;
use crate::dataset::{AnnotationKind, Dataset, LabeledState};
use crate::policy::Model;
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

#[test]
fn snapshot_matches_the_candle_forward_pass() {
    let space = Space::uniform_box(3, -5.0, 5.0);
    let mut m = MlpModel::new(small(), &space, &Space::Discrete { n: 4 }, 7).unwrap();
    let data = box_data();
    m.fit(&data).unwrap();
    let states: Vec<f32> = data
        .items
        .iter()
        .flat_map(|it| m.encode(&it.state))
        .collect();
    let x = Tensor::from_vec(states, (40, 3), &Device::Cpu).unwrap();
    let y = m.params.forward(&x).unwrap().to_vec2::<f32>().unwrap();
    for (it, row) in data.items.iter().zip(y) {
        let plain = m.output(&it.state);
        for (a, b) in plain.iter().zip(&row) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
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
