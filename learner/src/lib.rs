//! The learner: Stagger, Warm-Stagger and their baselines, buying expert labels from the annotation
//! server and reporting how well they imitate per unit of annotation cost.
//!
//! - [`annotator`]: the [`Annotator`] interface (open run, demonstrate, annotate, usage).
//! - [`grpc_annotator`]: [`GrpcAnnotator`], the gRPC client (auth, timeouts, retries that reuse the
//!   idempotency key, typed budget exhaustion); feature `fault-injection` adds a hook that loses
//!   answers, for tests.
//! - `in_process`: `InProcessAnnotator`, a core expert with the server's accounting, for tests;
//!   feature `in-process` (and the learner's own unit tests), not in production builds.
//! - `embedded`: the embedded annotation server (loopback, temporary ledger, an account); feature
//!   `embedded`, on by default, the only part that depends on the server crate.
//! - [`config`]: [`RunConfig`], algorithm names and per-algorithm settings, validated.
//! - [`run_loop`]: [`Session`], the loop every algorithm shares (budget, aggregate, refits, evaluation,
//!   the learner's tally).
//! - [`algos`]: one module per algorithm.
//! - [`policies`]: policies built from models of one class (ensembles, mixtures, one per step).
//! - [`purchases`]: the record of every bought state (kind, cost, request, time step, episode).
//! - [`experiment`]: one run from configuration to checked results.
//! - [`curve`]: [`CurvePoint`](curve::CurvePoint), one evaluation point of a run's learning curve.
//! - [`evaluation`]: return of a policy on fixed seeded episodes.
//! - [`seeds`]: seed derivation.
//! - [`progress`]: progress reporting (a terminal bar or nothing).
//! - [`error`]: the error type, [`LearnerError`].
//! - [`resources`]: wall time and peak memory of a run.

pub mod algos;
pub mod annotator;
pub mod config;
pub mod curve;
#[cfg(feature = "embedded")]
pub mod embedded;
pub mod error;
pub mod evaluation;
pub mod experiment;
pub mod grpc_annotator;
#[cfg(any(test, feature = "in-process"))]
pub mod in_process;
pub mod policies;
pub mod progress;
pub mod purchases;
pub mod resources;
pub mod run_loop;
pub mod seeds;

pub use annotator::{
    Annotator, AnnotatorError, DemoMode, DemoStep, DemoTrajectory, Demonstration, Labels, Prices,
    RunInfo, RunSpec, Usage,
};
pub use config::{
    Acting, Algo, BetaSchedule, DaggerConfig, EnsembleConfig, EvalConfig, FullFit, IterativeConfig,
    LearnerSettings, PerturbationDraw, PoolSource, RefitConfig, RunConfig, Selection,
    StaggerOutput, WarmStart,
};
pub use error::LearnerError;
pub use evaluation::evaluate_policy;
pub use grpc_annotator::{GrpcAnnotator, GrpcConfig};
#[cfg(any(test, feature = "in-process"))]
pub use in_process::InProcessAnnotator;
pub use progress::{BarProgress, NoProgress, Progress};
pub use run_loop::{EvalPoint, Session, SessionOutcome, SessionParts, StopReason, Tally};
