//! Saving: a model's parameters as an `sb2-mlp-actor/v1` safetensors file that the expert loader
//! ([`crate::sb2::MlpExpert`]) reads back, and the canonical safetensors writer the other policy
//! classes share.

use std::collections::HashMap;

use super::encoding::{Encoding, NORM_CLIP, NORM_EPS};
use super::head::Head;
use super::model::MlpModel;
use crate::policy::FitError;
use crate::space::Space;
use crate::tensor_file::{RawTensor, canonical_safetensors};

impl MlpModel {
    /// The bytes of [`crate::policy::Model::to_safetensors`]: the snapshot's layers as they are
    /// (`[out, in]`), the log-std, the input standardisation and the metadata an expert file has.
    pub(super) fn export(&self) -> Result<Vec<u8>, FitError> {
        let names: Vec<(String, String)> = (0..self.snapshot.net.layers().len())
            .map(|i| (format!("layers.{i}.weight"), format!("layers.{i}.bias")))
            .collect();
        let mut tensors: Vec<(&str, Vec<usize>, &[f32])> = Vec::new();
        for (layer, (w, b)) in self.snapshot.net.layers().iter().zip(&names) {
            let shape = vec![layer.output(), layer.input()];
            tensors.push((w, shape, layer.weight()));
            tensors.push((b, vec![layer.output()], layer.bias()));
        }
        let width = self.encoding.width();
        let obs_norm = matches!(self.encoding, Encoding::Dense(_));
        let log_std = &self.snapshot.log_std;
        if !log_std.is_empty() {
            tensors.push(("logstd", vec![log_std.len()], log_std));
        }
        if obs_norm {
            tensors.push(("obs_norm.mean", vec![width], self.norm.mean()));
            tensors.push(("obs_norm.var", vec![width], self.norm.var()));
        }
        let json = |v: &[f32]| {
            serde_json::to_string(
                &v.iter()
                    .map(|x| if x.is_finite() { Some(*x) } else { None })
                    .collect::<Vec<_>>(),
            )
            .unwrap_or_default()
        };
        let mut meta = HashMap::new();
        let mut put = |k: &str, v: String| {
            meta.insert(k.to_string(), v);
        };
        put("format", "sb2-mlp-actor/v1".into());
        put("algo", "stagger-learner".into());
        put("policy", "MlpPolicy".into());
        put("num_layers", self.snapshot.net.layers().len().to_string());
        put(
            "hidden_sizes",
            serde_json::to_string(&self.config.hidden).unwrap_or_default(),
        );
        put("activation", "tanh".into());
        put("output_activation", "identity".into());
        put("obs_dim", width.to_string());
        put("act_dim", self.head.width().to_string());
        put("obs_norm", obs_norm.to_string());
        put("time_feature", "false".into());
        put(
            "input_encoding",
            if obs_norm { "raw" } else { "one_hot" }.into(),
        );
        put("loss", self.config.loss.as_str().into());
        put("seed", self.seed.to_string());
        if obs_norm {
            put("clip_obs", NORM_CLIP.to_string());
            put("obs_norm_epsilon", NORM_EPS.to_string());
        }
        if let Space::Box { low, high } = &self.obs_space {
            put("obs_low", json(low));
            put("obs_high", json(high));
        }
        match &self.head {
            Head::Categorical(n) => {
                put("head", "categorical".into());
                put("action_space", "discrete".into());
                put("num_actions", n.to_string());
                put("deterministic_action", "argmax(logits)".into());
            }
            Head::Gaussian { low, high } => {
                put("head", "gaussian".into());
                put("action_space", "box".into());
                put("action_low", json(low));
                put("action_high", json(high));
                put(
                    "deterministic_action",
                    "clip(mean, action_low, action_high)".into(),
                );
            }
        }
        safetensors_bytes(&tensors, meta)
    }
}

/// F32 tensors (name, shape, values) and string metadata as canonical safetensors bytes.
pub(crate) fn safetensors_bytes(
    tensors: &[(&str, Vec<usize>, &[f32])],
    meta: HashMap<String, String>,
) -> Result<Vec<u8>, FitError> {
    let mut raw = Vec::with_capacity(tensors.len());
    for (name, shape, values) in tensors {
        if shape.iter().product::<usize>() != values.len() {
            return Err(FitError::Backend(format!(
                "tensor {name}: shape {shape:?} does not hold {} values",
                values.len()
            )));
        }
        raw.push(RawTensor {
            name: name.to_string(),
            dtype: "F32",
            shape: shape.clone(),
            data: values.iter().flat_map(|x| x.to_le_bytes()).collect(),
        });
    }
    canonical_safetensors(&raw, &meta.into_iter().collect())
}
