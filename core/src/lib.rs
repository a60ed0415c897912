//! The domain of the project, with no I/O besides loading files.
//!
//! - [`space`]: discrete and box spaces, actions, and the membership checks that reject bad states.
//! - [`env`]: the Gymnasium-shaped [`Env`] trait and [`Step`].
//! - [`expert`]: the [`Expert`] trait.
//! - [`dataset`]: labelled states, annotation kinds, datasets.
//! - [`policy`]: the [`Policy`] and [`Model`] (fitting oracle) traits.
//! - [`envs`]: the built-in environments (classic control ports, XOR buttons, hybrid toy MDP).
//! - [`time_limit`]: the [`TimeLimit`] wrapper; [`determinism`]: the shared determinism check.
//! - [`sb2`]: trained MLP experts in the `sb2-mlp-actor/v1` safetensors format ([`MlpExpert`]).
//! - [`registry`]: the built-in environments and experts by name.

pub mod dataset;
pub mod determinism;
pub mod env;
pub mod envs;
pub mod expert;
pub mod policy;
pub mod registry;
pub mod sb2;
pub mod space;
pub mod time_limit;

pub use dataset::{AnnotationKind, Dataset, LabeledState};
pub use env::{Env, Step};
pub use envs::{EnvError, PhysicalState};
pub use expert::Expert;
pub use registry::{EnvEntry, ExpertEntry, RegistryError, make_env, make_expert};
pub use sb2::{MlpExpert, Sb2Error};
pub use policy::{FitError, FitReport, Model, Policy};
pub use space::{Action, Space, SpaceError};
pub use time_limit::TimeLimit;
