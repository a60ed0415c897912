//! The domain of the project, with no I/O besides loading files and the environment bridge's worker
//! processes.
//!
//! - [`space`]: discrete and box spaces, actions, and the membership checks that reject bad states.
//! - [`env`]: the Gymnasium-shaped [`Env`] trait and [`Step`].
//! - [`expert`]: the [`Expert`] trait.
//! - [`dataset`]: labelled states, annotation kinds, datasets.
//! - [`market`]: what the seller of labels and its buyers share: [`Prices`], [`Usage`] and [`Totals`],
//!   demonstrations ([`DemoMode`], [`DemoStep`], [`DemoTrajectory`]).
//! - [`policy`]: the [`Policy`] and [`Model`] (fitting oracle) traits.
//! - [`policy_class`]: the policy classes by name, building a [`Model`] for a pair of spaces.
//! - [`tabular`], [`linear`], [`mlp`], [`tree`]: the four classes (linear and MLP share one training
//!   path; decision trees are `smartcore`'s CART trees).
//! - [`tensor_file`]: canonical safetensors files (the same values give the same bytes).
//! - [`trajectory`]: seeded episodes with JSON-lines save/load.
//! - [`rollout`](mod@rollout): running a policy in an environment; an expert as a policy.
//! - [`evaluate`](mod@evaluate): returns with mean, std and bootstrap interval; plain losses on datasets.
//! - [`envs`]: the built-in environments (classic control ports, XOR buttons, hybrid toy MDP).
//! - [`bridge`]: environments of the Python ecosystem (PyBullet, Gymnasium) in worker processes,
//!   behind the same [`Env`] trait; the one module that starts processes.
//! - [`time_limit`]: the [`TimeLimit`] wrapper; [`time_feature`]: the [`TimeFeature`] wrapper some
//!   experts were trained with; [`determinism`]: the shared determinism check.
//! - [`sb2`]: trained MLP experts in the `sb2-mlp-actor/v1` safetensors format ([`MlpExpert`]).
//! - `onnx` (feature `onnx`): experts in ONNX files run by tract (`OnnxExpert`).
//! - [`recoverability`]: the expert's recoverability `mu` estimated by Monte Carlo on its own states.
//! - [`registry`]: the built-in environments and experts by name.
//! - [`seed`]: SplitMix64 seed derivation (evaluation episodes, demonstrations, learner streams).

pub mod bridge;
pub mod dataset;
pub mod determinism;
pub mod env;
pub mod envs;
pub mod evaluate;
pub mod expert;
pub mod linear;
pub mod market;
pub mod mlp;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod policy;
pub mod policy_class;
pub mod recoverability;
pub mod registry;
pub mod rollout;
pub mod sb2;
pub mod seed;
pub mod space;
pub mod tabular;
pub mod tensor_file;
pub mod time_feature;
pub mod time_limit;
pub mod trajectory;
pub mod tree;

pub use dataset::{AnnotationKind, Dataset, DatasetError, LabeledState};
pub use env::{Env, EnvFault, FaultKind, Step};
pub use envs::{EnvError, PhysicalState};
pub use evaluate::{
    EvalError, EvalStats, EvalSummary, bootstrap_interval, evaluate, evaluate_parallel,
    expert_reference, squared_error, zero_one_loss,
};
pub use expert::{Expert, SampledExpert};
pub use linear::LinearConfig;
pub use market::{
    DemoError, DemoMode, DemoSpec, DemoStep, DemoTrajectory, Prices, Totals, Usage,
    roll_out_demonstration,
};
pub use mlp::{MlpConfig, MlpModel, Normalization};
#[cfg(feature = "onnx")]
pub use onnx::{OnnxError, OnnxExpert};
pub use policy::{FitError, FitReport, LossKind, Model, Policy};
pub use policy_class::{PolicyClass, UnknownPolicyClass};
pub use registry::{EnvEntry, ExpertEntry, RegistryError, make_env, make_expert};
pub use rollout::{ExpertPolicy, RolloutOptions, rollout, rollout_with};
pub use sb2::{MlpExpert, Sb2Error};
pub use seed::{demo_episode_seed, derive_seed, eval_episode_seed};
pub use space::{Action, Space, SpaceError};
pub use tabular::{TabularConfig, TabularModel};
pub use time_feature::TimeFeature;
pub use time_limit::TimeLimit;
pub use trajectory::{Trajectory, TrajectoryStep};
pub use tree::{TreeConfig, TreeModel};
