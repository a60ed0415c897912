//! The domain of the project, with no I/O besides loading files.
//!
//! - [`space`]: discrete and box spaces, actions, and the membership checks that reject bad states.
//! - [`env`]: the Gymnasium-shaped [`Env`] trait and [`Step`].
//! - [`expert`]: the [`Expert`] trait.
//! - [`dataset`]: labelled states, annotation kinds, datasets.
//! - [`policy`]: the [`Policy`] and [`Model`] (fitting oracle) traits.

pub mod dataset;
pub mod env;
pub mod expert;
pub mod policy;
pub mod space;

pub use dataset::{AnnotationKind, Dataset, LabeledState};
pub use env::{Env, Step};
pub use expert::Expert;
pub use policy::{FitError, FitReport, Model, Policy};
pub use space::{Action, Space, SpaceError};
