//! Experts in ONNX, the format `torch.onnx.export` and Stable-Baselines3's export guide produce, run
//! in process by `tract` (behind the `onnx` cargo feature: tract is a large build).
//!
//! The model's interface, checked when it loads:
//! - one input, `float32 [batch, obs_dim]` (a symbolic batch dimension, so a batch of states runs as
//!   one call) or `float32 [1, obs_dim]` (run one state at a time); `obs_dim` is the length of the
//!   declared observation space (1 for a discrete one, holding the index);
//! - its first output `float32 [batch, k]`: for a discrete action space of `n` actions, `k = n`
//!   scores (logits or probabilities) whose argmax is the action (the first on ties); for a box of
//!   `d` dimensions, `k = d` values clipped to the box (a Gaussian policy's mean). For a discrete
//!   space the output may instead be the action index, `int64 [batch]` (or `[batch, 1]`), as
//!   Stable-Baselines3 exports discrete policies; an index outside `0..n` fails the request.
//!
//! Loading also runs the model once on a probe state, so an operator tract cannot run, a shape that
//! only fails at run time or a wrong output width is an error at start, never at the first paid
//! request.

use std::path::Path;
use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::Factoid;
use tract_onnx::tract_hir::internal::DimLike;

use crate::expert::Expert;
use crate::space::{Action, Space};

/// Why an ONNX expert could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// tract could not parse, type or optimise the model (a truncated file, an unknown operator).
    #[error("not a model tract can run: {0}")]
    Model(String),
    /// The model's input or output does not fit the declared spaces.
    #[error("the model does not fit its spaces: {0}")]
    Interface(String),
}

/// How the model takes a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Batching {
    /// A symbolic batch dimension: the whole batch in one run.
    Symbolic,
    /// A fixed batch of one: one run per state.
    One,
}

/// An expert whose policy is an ONNX model.
pub struct OnnxExpert {
    plan: Arc<TypedRunnableModel>,
    batching: Batching,
    /// The output is the action index (int64), not one score per action.
    indices: bool,
    obs_dim: usize,
    /// Values per state in the output.
    out_dim: usize,
    observation_space: Space,
    action_space: Space,
}

impl std::fmt::Debug for OnnxExpert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxExpert")
            .field("obs_dim", &self.obs_dim)
            .field("out_dim", &self.out_dim)
            .field("batching", &self.batching)
            .finish_non_exhaustive()
    }
}

fn model_error(e: impl std::fmt::Display) -> OnnxError {
    OnnxError::Model(format!("{e:#}"))
}

/// The length of a state of `space`, and the output width a model needs for actions of `space`.
fn widths(observation: &Space, action: &Space) -> (usize, usize) {
    let obs = match observation {
        Space::Discrete { .. } => 1,
        Space::Box { low, .. } => low.len(),
    };
    let act = match action {
        Space::Discrete { n } => *n,
        Space::Box { low, .. } => low.len(),
    };
    (obs, act)
}

/// A state inside `space` to probe the model with: zero clamped into the bounds.
fn probe_state(space: &Space) -> Vec<f32> {
    match space {
        Space::Discrete { .. } => vec![0.0],
        Space::Box { low, high } => low
            .iter()
            .zip(high)
            .map(|(lo, hi)| 0.0f32.clamp(*lo, *hi))
            .collect(),
    }
}

impl OnnxExpert {
    /// Loads an ONNX file for the given spaces.
    pub fn from_path(
        path: impl AsRef<Path>,
        observation_space: Space,
        action_space: Space,
    ) -> Result<Self, OnnxError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| OnnxError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes, observation_space, action_space)
    }

    /// Loads an ONNX model from its bytes for the given spaces.
    pub fn from_bytes(
        bytes: &[u8],
        observation_space: Space,
        action_space: Space,
    ) -> Result<Self, OnnxError> {
        let (obs_dim, out_dim) = widths(&observation_space, &action_space);
        if obs_dim == 0 || out_dim == 0 {
            return Err(OnnxError::Interface(
                "the observation and action spaces need at least one dimension".into(),
            ));
        }
        let mut model = tract_onnx::onnx()
            .model_for_read(&mut std::io::Cursor::new(bytes))
            .map_err(model_error)?;
        let inputs = model.input_outlets().map_err(model_error)?.len();
        if inputs != 1 {
            return Err(OnnxError::Interface(format!(
                "the model has {inputs} inputs; an expert takes one, the batch of states"
            )));
        }
        if model.output_outlets().map_err(model_error)?.is_empty() {
            return Err(OnnxError::Interface("the model has no output".into()));
        }
        // What the file declares about its input decides how batches run; the type must be f32
        // and the width the observation's.
        let declared = model.input_fact(0).map_err(model_error)?.clone();
        let batching = Self::check_input(&declared, obs_dim)?;
        let batch: TDim = match batching {
            Batching::Symbolic => model.symbols.sym("batch").into(),
            Batching::One => 1.into(),
        };
        model
            .set_input_fact(0, f32::fact(&[batch, obs_dim.into()]).into())
            .map_err(model_error)?;
        let typed = model.into_typed().map_err(model_error)?;
        let output = typed.output_fact(0).map_err(model_error)?.clone();
        let dims = output.shape.dims();
        let width = |i: usize| dims.get(i).and_then(|d| d.to_usize().ok());
        let indices = match &action_space {
            // The action itself, as Stable-Baselines3 exports a discrete policy.
            Space::Discrete { .. }
                if output.datum_type == i64::datum_type()
                    && (dims.len() == 1 || (dims.len() == 2 && width(1) == Some(1))) =>
            {
                true
            }
            _ if output.datum_type == f32::datum_type()
                && dims.len() == 2
                && width(1) == Some(out_dim) =>
            {
                false
            }
            _ => {
                return Err(OnnxError::Interface(format!(
                    "its output is {:?} {:?}; the action space needs float32 [batch, {out_dim}] \
                     ({}){}",
                    output.datum_type,
                    output.shape,
                    match &action_space {
                        Space::Discrete { n } => format!("a score for each of the {n} actions"),
                        Space::Box { low, .. } => format!("{} action values", low.len()),
                    },
                    if matches!(action_space, Space::Discrete { .. }) {
                        " or int64 [batch] action indices"
                    } else {
                        ""
                    }
                )));
            }
        };
        let out_dim = if indices { 1 } else { out_dim };
        let plan = typed
            .into_optimized()
            .map_err(model_error)?
            .into_runnable()
            .map_err(model_error)?;
        let expert = Self {
            plan,
            batching,
            indices,
            obs_dim,
            out_dim,
            observation_space,
            action_space,
        };
        // Run it once: an operator that only fails when it runs, or an output of another
        // width at run time, is found now.
        let probe = probe_state(&expert.observation_space);
        let out = expert.forward(&probe, 1)?;
        if out.iter().any(|v| !v.is_finite()) {
            return Err(OnnxError::Interface(format!(
                "its output on the probe state {probe:?} is not finite: {out:?}"
            )));
        }
        Ok(expert)
    }

    fn check_input(fact: &InferenceFact, obs_dim: usize) -> Result<Batching, OnnxError> {
        if let Some(t) = fact.datum_type.concretize()
            && t != f32::datum_type()
        {
            return Err(OnnxError::Interface(format!(
                "its input is {t:?}; an expert's input is float32 [batch, {obs_dim}]"
            )));
        }
        let Some(shape) = fact.shape.concretize() else {
            // Nothing declared: the batch is ours to choose.
            return Ok(Batching::Symbolic);
        };
        if shape.len() != 2 {
            return Err(OnnxError::Interface(format!(
                "its input has shape {shape:?}; an expert's input is [batch, {obs_dim}]"
            )));
        }
        if shape[1].to_usize().ok() != Some(obs_dim) {
            return Err(OnnxError::Interface(format!(
                "its input has shape {shape:?}; the observation space has {obs_dim} values"
            )));
        }
        match shape[0].to_usize() {
            Ok(1) => Ok(Batching::One),
            Ok(n) => Err(OnnxError::Interface(format!(
                "its input has a fixed batch of {n}; use a symbolic batch dimension or 1"
            ))),
            Err(_) => Ok(Batching::Symbolic),
        }
    }

    /// The raw outputs of `batch` states stored row-major in `flat`, `batch * out_dim` values.
    fn forward(&self, flat: &[f32], batch: usize) -> Result<Vec<f32>, OnnxError> {
        let run = |rows: &[f32], n: usize| -> Result<Vec<f32>, OnnxError> {
            let input = Tensor::from_shape(&[n, self.obs_dim], rows).map_err(model_error)?;
            let outputs = self.plan.run(tvec!(input.into())).map_err(model_error)?;
            let view = outputs[0].try_as_plain_ram().map_err(model_error)?;
            let out: Vec<f32> = if self.indices {
                // Action indices are small integers: exact as f32.
                let ints = view.as_slice::<i64>().map_err(model_error)?;
                ints.iter().map(|&i| i as f32).collect()
            } else {
                view.as_slice::<f32>().map_err(model_error)?.to_vec()
            };
            if out.len() != n * self.out_dim {
                return Err(OnnxError::Interface(format!(
                    "it returned {} values for {n} states of {} actions values each",
                    out.len(),
                    self.out_dim
                )));
            }
            Ok(out)
        };
        match self.batching {
            Batching::Symbolic => run(flat, batch),
            Batching::One => {
                let mut out = Vec::with_capacity(batch * self.out_dim);
                for row in flat.chunks_exact(self.obs_dim) {
                    out.extend(run(row, 1)?);
                }
                Ok(out)
            }
        }
    }

    /// The model's raw outputs (scores, means, or action indices) on a batch of states, for
    /// tests and tools.
    pub fn outputs(&self, states: &[Vec<f32>]) -> Result<Vec<Vec<f32>>, OnnxError> {
        let flat: Vec<f32> = states.iter().flatten().copied().collect();
        Ok(self
            .forward(&flat, states.len())?
            .chunks_exact(self.out_dim)
            .map(<[f32]>::to_vec)
            .collect())
    }
}

impl Expert for OnnxExpert {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn act(&self, obs: &[f32]) -> Action {
        self.act_batch(&[obs.to_vec()]).remove(0)
    }

    fn act_batch(&self, states: &[Vec<f32>]) -> Vec<Action> {
        // The probe run at load proved the model runs on states of this shape; should a run fail
        // anyway, the actions are ones no space accepts, which the server's action check refuses
        // without charging (the server calls `try_act_batch` and reports the failure itself).
        self.try_act_batch(states)
            .unwrap_or_else(|_| states.iter().map(|_| self.failed_action()).collect())
    }

    fn try_act_batch(&self, states: &[Vec<f32>]) -> Result<Vec<Action>, String> {
        let rows = self.outputs(states).map_err(|e| e.to_string())?;
        if self.indices {
            let n = match self.action_space {
                Space::Discrete { n } => n,
                Space::Box { .. } => unreachable!("index outputs are for discrete spaces"),
            };
            return rows
                .iter()
                .map(|y| match y[0] {
                    i if i >= 0.0 && i < n as f32 && i.fract() == 0.0 => {
                        Ok(Action::Discrete(i as usize))
                    }
                    i => Err(format!("the model's action index {i} is not in 0..{n}")),
                })
                .collect();
        }
        Ok(rows
            .iter()
            .map(|y| Action::from_output(&self.action_space, y))
            .collect())
    }
}

impl OnnxExpert {
    /// An action no space accepts, for a run that failed.
    fn failed_action(&self) -> Action {
        match &self.action_space {
            Space::Discrete { n } => Action::Discrete(*n),
            Space::Box { low, .. } => Action::Continuous(vec![f32::NAN; low.len()]),
        }
    }
}
