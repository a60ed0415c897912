//! The one interface through which a learner buys expert labels: offline demonstrations and
//! interactive annotations, each paid for, plus the usage the seller reports.
//!
//! The values the seller defines (prices, usage, demonstrations) are `stagger_core::market`'s, the
//! same types the server serves, re-exported here.

use serde::{Deserialize, Serialize};
use stagger_core::Action;

pub use stagger_core::market::{DemoMode, DemoStep, DemoTrajectory, Prices, Usage};

/// What a run is bound to when it opens.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Expert to buy labels from.
    pub expert: String,
    /// Environment the expert demonstrates in (empty: the expert's own).
    pub environment: String,
    /// Spending cap of the run in credits.
    pub budget_cap: Option<u64>,
    /// Free text shown on dashboards.
    pub label: String,
}

/// An opened run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// Identifier the seller gave the run.
    pub run_id: String,
    /// Prices of the run.
    pub prices: Prices,
    /// Spending cap of the run, if any.
    pub budget_cap: Option<u64>,
    /// The expert's reference return as the seller publishes it (its mean return over 20 seeded
    /// episodes in the seller's environment), if known.
    pub reference_return: Option<f64>,
}

/// Demonstrations bought in one request.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// The trajectories, in episode order.
    pub trajectories: Vec<DemoTrajectory>,
    /// Credits the request cost.
    pub charged: u64,
    /// The idempotency key the request was sent with, when the seller takes one.
    pub key: Option<String>,
}

impl Demonstration {
    /// Number of delivered (paid) states.
    pub fn states(&self) -> u64 {
        self.trajectories.iter().map(|t| t.steps.len() as u64).sum()
    }
}

/// Interactive labels bought in one request.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    /// One expert action per state, in order.
    pub actions: Vec<Action>,
    /// Credits the request cost.
    pub charged: u64,
    /// The idempotency key the request was sent with, when the seller takes one.
    pub key: Option<String>,
}

/// Why buying labels failed.
#[derive(Debug, thiserror::Error)]
pub enum AnnotatorError {
    /// The budget cannot pay for the request; nothing was charged.
    #[error("budget exhausted: {0}")]
    BudgetExhausted(String),
    /// The server cannot be reached.
    #[error("annotation server unreachable at {url}: {message}")]
    Unreachable {
        /// Address tried.
        url: String,
        /// What went wrong.
        message: String,
    },
    /// The API key was missing or wrong.
    #[error("the annotation server refused the API key: {0}")]
    Unauthenticated(String),
    /// The seller refused the request for another reason (bad state, unknown expert, closed run...).
    #[error("the annotation server refused the request ({code}): {message}")]
    Refused {
        /// gRPC status code name.
        code: String,
        /// The server's message.
        message: String,
    },
    /// Transient errors kept happening after every retry.
    #[error("gave up after {attempts} attempts: {message}")]
    RetriesExhausted {
        /// Attempts made.
        attempts: u32,
        /// Last error.
        message: String,
    },
    /// The seller answered something that does not fit the request.
    #[error("malformed response: {0}")]
    Malformed(String),
    /// No run is open.
    #[error("no run is open: call open_run first")]
    NoRun,
}

impl From<stagger_proto::ConversionError> for AnnotatorError {
    fn from(e: stagger_proto::ConversionError) -> Self {
        AnnotatorError::Malformed(e.to_string())
    }
}

/// The seller of expert labels: a metered annotation server, or the in-process stand-in for tests.
///
/// Every request is charged whole or not at all; [`AnnotatorError::BudgetExhausted`] means nothing was
/// charged and the run should stop with what it has.
pub trait Annotator: Send {
    /// Opens the run every later request is charged to.
    fn open_run(&mut self, spec: &RunSpec) -> Result<RunInfo, AnnotatorError>;
    /// Takes up again run `run_id`, opened with `spec` by an earlier process, so that its requests
    /// repeat with the same idempotency keys from the first on: what the run bought before is
    /// replayed free, the rest charged as usual. A seller that keeps no ledger across processes
    /// refuses (the default).
    fn resume_run(&mut self, run_id: &str, spec: &RunSpec) -> Result<RunInfo, AnnotatorError> {
        let _ = spec;
        Err(AnnotatorError::Refused {
            code: "Unimplemented".into(),
            message: format!("this seller cannot take up run {run_id} again"),
        })
    }
    /// Buys `episodes` expert demonstrations rolled out by the seller from `seed`.
    fn demonstrate(
        &mut self,
        episodes: u32,
        seed: u64,
        mode: DemoMode,
    ) -> Result<Demonstration, AnnotatorError>;
    /// Buys the expert's action on each state.
    fn annotate(&mut self, states: &[Vec<f32>]) -> Result<Labels, AnnotatorError>;
    /// Spending of the open run.
    fn usage(&mut self) -> Result<Usage, AnnotatorError>;
    /// Closes the open run.
    fn close_run(&mut self) -> Result<(), AnnotatorError>;
}
