//! Trained MLP experts in the `sb2-mlp-actor/v1` safetensors format (actor networks exported from
//! rl-baselines-zoo), with their observation normalisation and deterministic heads.
//!
//! The file is read straight into the plain-Rust network the trained policies also run on
//! ([`crate::mlp`]'s inference network, in the file's `[out, in]` layout).

use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::expert::Expert;
use crate::mlp::network::{Dense, Network, ObsNorm};
use crate::space::{Action, Space};

pub use crate::mlp::network::fast_tanh;

/// The format string this loader accepts.
pub const FORMAT: &str = "sb2-mlp-actor/v1";

/// Why an expert file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum Sb2Error {
    /// The file could not be read.
    #[error("cannot read expert file {path}: {source}")]
    Io {
        /// Path of the file.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The bytes are not a valid safetensors file.
    #[error("not a safetensors file: {0}")]
    SafeTensors(String),
    /// A metadata key is missing.
    #[error("metadata key `{0}` is missing")]
    MissingMetadata(&'static str),
    /// A metadata value does not parse or has an unsupported value.
    #[error("metadata key `{key}` has a bad value `{value}`: {reason}")]
    BadMetadata {
        /// The key.
        key: &'static str,
        /// Its value.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A tensor is missing.
    #[error("tensor `{0}` is missing")]
    MissingTensor(String),
    /// A tensor has the wrong dtype or shape.
    #[error("tensor `{name}`: {reason}")]
    BadTensor {
        /// Tensor name.
        name: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// How the network output is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Head {
    /// Logits of a discrete action: the deterministic action is the argmax.
    Categorical,
    /// Mean of a Gaussian: the deterministic action is the mean clipped to the action bounds.
    Gaussian,
}

/// A trained MLP actor loaded from an `sb2-mlp-actor/v1` file.
#[derive(Debug, Clone)]
pub struct MlpExpert {
    net: Network,
    head: Head,
    log_std: Option<Vec<f32>>,
    time_feature_max_steps: Option<usize>,
    observation_space: Space,
    action_space: Space,
    metadata: HashMap<String, String>,
}

fn meta<'a>(m: &'a HashMap<String, String>, key: &'static str) -> Result<&'a str, Sb2Error> {
    m.get(key)
        .map(String::as_str)
        .ok_or(Sb2Error::MissingMetadata(key))
}

fn parse_json<T: serde::de::DeserializeOwned>(
    m: &HashMap<String, String>,
    key: &'static str,
) -> Result<T, Sb2Error> {
    let v = meta(m, key)?;
    serde_json::from_str(v).map_err(|e| Sb2Error::BadMetadata {
        key,
        value: v.to_string(),
        reason: e.to_string(),
    })
}

fn parse_num<T: std::str::FromStr>(
    m: &HashMap<String, String>,
    key: &'static str,
) -> Result<T, Sb2Error>
where
    T::Err: std::fmt::Display,
{
    let v = meta(m, key)?;
    v.trim().parse().map_err(|e: T::Err| Sb2Error::BadMetadata {
        key,
        value: v.to_string(),
        reason: e.to_string(),
    })
}

fn parse_bool(m: &HashMap<String, String>, key: &'static str) -> Result<bool, Sb2Error> {
    match meta(m, key)? {
        "true" => Ok(true),
        "false" => Ok(false),
        v => Err(Sb2Error::BadMetadata {
            key,
            value: v.to_string(),
            reason: "expected `true` or `false`".into(),
        }),
    }
}

fn bad(key: &'static str, value: impl ToString, reason: impl ToString) -> Sb2Error {
    Sb2Error::BadMetadata {
        key,
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

/// Reads an F32 tensor and checks its shape.
fn tensor(st: &SafeTensors<'_>, name: &str, shape: &[usize]) -> Result<Vec<f32>, Sb2Error> {
    let t = st
        .tensor(name)
        .map_err(|_| Sb2Error::MissingTensor(name.to_string()))?;
    if t.dtype() != Dtype::F32 {
        return Err(Sb2Error::BadTensor {
            name: name.into(),
            reason: format!("dtype {:?}, expected F32", t.dtype()),
        });
    }
    if t.shape() != shape {
        return Err(Sb2Error::BadTensor {
            name: name.into(),
            reason: format!("shape {:?}, expected {:?}", t.shape(), shape),
        });
    }
    // The data need not be 4-byte aligned: decode bytewise.
    Ok(t.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// Bounds lists where `null` means unbounded.
fn bounds(m: &HashMap<String, String>, key: &'static str, inf: f32) -> Result<Vec<f32>, Sb2Error> {
    let v: Vec<Option<f64>> = parse_json(m, key)?;
    Ok(v.into_iter().map(|x| x.map_or(inf, |x| x as f32)).collect())
}

impl MlpExpert {
    /// Loads an expert from a file.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self, Sb2Error> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Sb2Error::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }

    /// Loads an expert from the bytes of a safetensors file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, Sb2Error> {
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| Sb2Error::SafeTensors(e.to_string()))?;
        let m: HashMap<String, String> = header.metadata().clone().unwrap_or_default();
        let st =
            SafeTensors::deserialize(bytes).map_err(|e| Sb2Error::SafeTensors(e.to_string()))?;

        let format = meta(&m, "format")?;
        if format != FORMAT {
            return Err(bad("format", format, format!("expected `{FORMAT}`")));
        }
        for (key, want) in [("activation", "tanh"), ("output_activation", "identity")] {
            let v = meta(&m, key)?;
            if v != want {
                return Err(bad(key, v, format!("only `{want}` is supported")));
            }
        }
        let num_layers: usize = parse_num(&m, "num_layers")?;
        let hidden: Vec<usize> = parse_json(&m, "hidden_sizes")?;
        if num_layers == 0 || hidden.len() + 1 != num_layers {
            return Err(bad(
                "num_layers",
                num_layers,
                format!("does not match hidden_sizes {hidden:?}"),
            ));
        }
        let obs_dim: usize = parse_num(&m, "obs_dim")?;
        let act_dim: usize = parse_num(&m, "act_dim")?;
        if obs_dim == 0 || act_dim == 0 {
            return Err(bad("obs_dim", obs_dim, "dimensions must be positive"));
        }
        let head = match meta(&m, "head")? {
            "categorical" => Head::Categorical,
            "gaussian" => Head::Gaussian,
            v => return Err(bad("head", v, "expected `categorical` or `gaussian`")),
        };

        let mut sizes = vec![obs_dim];
        sizes.extend(&hidden);
        sizes.push(act_dim);
        let mut layers = Vec::with_capacity(num_layers);
        for i in 0..num_layers {
            let (input, output) = (sizes[i], sizes[i + 1]);
            let weight = tensor(&st, &format!("layers.{i}.weight"), &[output, input])?;
            let bias = tensor(&st, &format!("layers.{i}.bias"), &[output])?;
            layers.push(Dense::new(weight, bias, input));
        }

        let norm = if parse_bool(&m, "obs_norm")? {
            let mean = tensor(&st, "obs_norm.mean", &[obs_dim])?;
            let var = tensor(&st, "obs_norm.var", &[obs_dim])?;
            let eps: f32 = parse_num(&m, "obs_norm_epsilon")?;
            let clip: f32 = parse_num(&m, "clip_obs")?;
            if var.iter().any(|v| (v + eps).is_nan() || v + eps <= 0.0) {
                return Err(Sb2Error::BadTensor {
                    name: "obs_norm.var".into(),
                    reason: "var + epsilon must be positive".into(),
                });
            }
            Some(ObsNorm::new(mean, var, eps, clip))
        } else {
            None
        };

        let time_feature_max_steps = if parse_bool(&m, "time_feature")? {
            Some(parse_num(&m, "time_feature_max_steps")?)
        } else {
            None
        };

        let obs_low = bounds(&m, "obs_low", f32::NEG_INFINITY)?;
        let obs_high = bounds(&m, "obs_high", f32::INFINITY)?;
        if obs_low.len() != obs_dim || obs_high.len() != obs_dim {
            return Err(bad(
                "obs_low",
                obs_low.len(),
                format!("bounds must have obs_dim = {obs_dim} entries"),
            ));
        }
        let observation_space = Space::Box {
            low: obs_low,
            high: obs_high,
        };

        let (action_space, log_std) = match head {
            Head::Categorical => {
                if meta(&m, "action_space")? != "discrete" {
                    return Err(bad(
                        "action_space",
                        meta(&m, "action_space")?,
                        "categorical heads need `discrete`",
                    ));
                }
                let n: usize = parse_num(&m, "num_actions")?;
                if n != act_dim {
                    return Err(bad(
                        "num_actions",
                        n,
                        format!("must equal act_dim = {act_dim}"),
                    ));
                }
                (Space::Discrete { n }, None)
            }
            Head::Gaussian => {
                if meta(&m, "action_space")? != "box" {
                    return Err(bad(
                        "action_space",
                        meta(&m, "action_space")?,
                        "gaussian heads need `box`",
                    ));
                }
                let low: Vec<f32> = parse_json(&m, "action_low")?;
                let high: Vec<f32> = parse_json(&m, "action_high")?;
                if low.len() != act_dim || high.len() != act_dim {
                    return Err(bad(
                        "action_low",
                        low.len(),
                        format!("must have act_dim = {act_dim} entries"),
                    ));
                }
                if low
                    .iter()
                    .zip(&high)
                    .any(|(l, h)| l.is_nan() || h.is_nan() || l > h)
                {
                    return Err(bad(
                        "action_low",
                        format!("{low:?}"),
                        "low must not exceed high",
                    ));
                }
                let log_std = tensor(&st, "logstd", &[act_dim])?;
                (Space::Box { low, high }, Some(log_std))
            }
        };

        Ok(Self {
            net: Network::new(layers, norm),
            head,
            log_std,
            time_feature_max_steps,
            observation_space,
            action_space,
            metadata: m,
        })
    }

    /// The head kind.
    pub fn head(&self) -> Head {
        self.head
    }

    /// Input size (time feature included).
    pub fn obs_dim(&self) -> usize {
        self.net.input()
    }

    /// Output size (number of logits or action dimension).
    pub fn act_dim(&self) -> usize {
        self.net.output()
    }

    /// The Gaussian head's state-independent log standard deviation (`None` for categorical heads).
    pub fn log_std(&self) -> Option<&[f32]> {
        self.log_std.as_deref()
    }

    /// `Some(max_steps)` when the input must end with the time feature `1 - t / max_steps`.
    pub fn time_feature_max_steps(&self) -> Option<usize> {
        self.time_feature_max_steps
    }

    /// The file's metadata (every value a string, as stored).
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// Network output (logits or Gaussian mean) on one input.
    pub fn forward(&self, obs: &[f32]) -> Vec<f32> {
        self.net.forward(obs)
    }

    /// Network outputs on a batch of `batch` inputs stored row-major in `inputs`
    /// (`batch * obs_dim` values); writes `batch * act_dim` values into `out`.
    ///
    /// Panics if the slice lengths do not match (a programming error: states are checked first).
    pub fn forward_batch_into(&self, inputs: &[f32], batch: usize, out: &mut [f32]) {
        self.net.forward_batch_into(inputs, batch, out);
    }

    /// The deterministic action for one network output.
    fn action_of(&self, y: &[f32]) -> Action {
        // The head decided the action space: categorical scores, or a Gaussian mean in a box.
        Action::from_output(&self.action_space, y)
    }

    /// Deterministic actions of a batch stored row-major in `inputs`.
    pub fn act_flat(&self, inputs: &[f32], batch: usize) -> Vec<Action> {
        let mut out = vec![0.0; batch * self.act_dim()];
        self.forward_batch_into(inputs, batch, &mut out);
        out.chunks_exact(self.act_dim())
            .map(|y| self.action_of(y))
            .collect()
    }
}

impl Expert for MlpExpert {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn act(&self, obs: &[f32]) -> Action {
        let mut y = [0.0f32; 16];
        let k = self.act_dim();
        if k <= y.len() {
            self.forward_batch_into(obs, 1, &mut y[..k]);
            self.action_of(&y[..k])
        } else {
            self.action_of(&self.forward(obs))
        }
    }
    fn act_batch(&self, states: &[Vec<f32>]) -> Vec<Action> {
        let mut flat = Vec::with_capacity(states.len() * self.obs_dim());
        for s in states {
            flat.extend_from_slice(s);
        }
        self.act_flat(&flat, states.len())
    }
    /// A softmax sample of the logits, or the Gaussian mean plus `exp(logstd)` times a normal draw,
    /// clipped to the action bounds (how the zoo's policies act when not deterministic).
    fn sample(&self, obs: &[f32], rng: &mut dyn rand::RngCore) -> Option<Action> {
        let out = self.forward(obs);
        let log_std = self.log_std.as_deref().unwrap_or(&[]);
        crate::mlp::sample_output(&self.action_space, &out, log_std, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zoo_experts_sample_around_their_deterministic_action() {
        use rand::SeedableRng;
        let e = crate::registry::make_expert("pendulum").unwrap();
        // A state where the mean torque is well inside the bounds (so clipping does not move the
        // draws' average).
        let (obs, mean) = (0..200)
            .map(|i| {
                let theta = 0.01 * i as f32 - 1.0;
                [theta.cos(), theta.sin(), 0.0]
            })
            .find_map(|obs| match e.act(&obs) {
                Action::Continuous(m) if m[0].abs() < 0.5 => Some((obs, m)),
                _ => None,
            })
            .expect("an unsaturated state");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let draws: Vec<f32> = (0..2_000)
            .map(|_| match e.sample(&obs, &mut rng) {
                Some(Action::Continuous(v)) => v[0],
                a => panic!("{a:?}"),
            })
            .collect();
        let avg = draws.iter().sum::<f32>() / draws.len() as f32;
        let bytes = include_bytes!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/experts/Pendulum-v0.safetensors"
        ));
        let std = MlpExpert::from_bytes(bytes).unwrap().log_std().unwrap()[0].exp();
        assert!(draws.iter().any(|&d| d != mean[0]), "draws vary");
        assert!(
            (avg - mean[0]).abs() < 4.0 * std / (draws.len() as f32).sqrt() + 0.05,
            "{avg} vs {}",
            mean[0]
        );
        assert!(
            draws.iter().all(|d| (-2.0..=2.0).contains(d)),
            "clipped to the bounds"
        );
    }

    #[test]
    fn garbage_is_a_clear_error() {
        let err = MlpExpert::from_bytes(b"not a file").unwrap_err();
        assert!(matches!(err, Sb2Error::SafeTensors(_)), "{err}");
    }
}
