//! The learner: Stagger, Warm-Stagger and their baselines, buying expert labels from the annotation
//! server and reporting how well they imitate per unit of annotation cost.
//!
//! - [`annotator`]: the [`Annotator`] interface (open run, demonstrate, annotate, usage).
//! - [`grpc_annotator`]: [`GrpcAnnotator`], the gRPC client (auth, timeouts, retries that reuse the
//!   idempotency key, typed budget exhaustion); feature `fault-injection` adds a hook that loses
//!   answers, for tests.
//! - [`in_process`]: [`InProcessAnnotator`], a core expert with the server's accounting, for tests.
//! - `embedded`: the embedded annotation server (loopback, temporary ledger, an account); feature
//!   `embedded`, on by default, the only part that depends on the server crate.
//! - [`config`]: [`RunConfig`], algorithm names and per-algorithm settings, validated.
//! - [`run_loop`]: [`Session`], the loop every algorithm shares (budget, aggregate, refits, evaluation,
//!   the learner's tally).
//! - [`algos`]: one module per algorithm.
//! - [`policies`]: policies built from models of one class (ensembles, mixtures, one per step).
//! - [`compare`]: several algorithms over several seeds, pooled into one plot and table.
//! - [`outputs`]: the files of a run directory.
//! - [`purchases`]: the record of every bought state (kind, cost, request, time step, episode).
//! - [`export`]: that record as the run's dataset, JSON lines and Parquet.
//! - [`resume`]: what a run directory records at the start so that `--resume` continues the run.
//! - [`experiment`]: one run from configuration to checked results.
//! - [`evaluation`]: return of a policy on fixed seeded episodes.
//! - [`seeds`]: seed derivation.
//! - [`progress`]: progress reporting (a terminal bar or nothing).
//! - [`error`]: the error type, [`LearnerError`].
//! - [`report`]: curve files, plots and the end-of-run table.
//! - [`resources`]: wall time and peak memory of a run.
//! - [`studies`]: the reproduction studies of `stagger-learner experiments` (docs/results.md).

pub mod algos;
pub mod annotator;
pub mod compare;
pub mod config;
#[cfg(feature = "embedded")]
pub mod embedded;
pub mod error;
pub mod evaluation;
pub mod experiment;
pub mod export;
pub mod grpc_annotator;
pub mod in_process;
pub mod outputs;
pub mod policies;
pub mod progress;
pub mod purchases;
pub mod report;
pub mod resources;
pub mod resume;
pub mod run_loop;
pub mod seeds;
pub mod studies;

pub use annotator::{
    Annotator, AnnotatorError, DemoMode, DemoStep, DemoTrajectory, Demonstration, Labels, Prices,
    RunInfo, RunSpec, Usage,
};
pub use config::{
    Algo, BetaSchedule, DaggerConfig, EnsembleConfig, EvalConfig, FullFit, IterativeConfig,
    LearnerSettings, PoolSource, RefitConfig, RunConfig, Selection, StaggerOutput, WarmStart,
};
pub use error::LearnerError;
pub use evaluation::{EvalSummary, evaluate_policy};
pub use grpc_annotator::{GrpcAnnotator, GrpcConfig};
pub use in_process::InProcessAnnotator;
pub use progress::{BarProgress, NoProgress, Progress};
pub use run_loop::{EvalPoint, Session, SessionOutcome, SessionParts, StopReason, Tally};
