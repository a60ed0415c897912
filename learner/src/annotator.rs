//! The one interface through which a learner buys expert labels: offline demonstrations and
//! interactive annotations, each paid for, plus the usage the seller reports.

use serde::{Deserialize, Serialize};
use stagger_core::Action;

/// How the seller samples states from each demonstration episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DemoMode {
    /// Every state of every episode (one offline annotation per state).
    Full,
    /// One uniformly drawn state per episode (state-sampled behaviour cloning).
    OneStatePerEpisode,
}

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

/// Prices in integer credits per annotated state, fixed when the run opens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Prices {
    /// Price of one state inside an expert demonstration.
    pub offline: u64,
    /// Price of one state the learner asks about.
    pub interactive: u64,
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

/// One step of an expert demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoStep {
    /// Time step within the episode (0 for the reset state).
    pub t: u32,
    /// The state.
    pub state: Vec<f32>,
    /// The expert's action on it.
    pub action: Action,
    /// Reward of the step.
    pub reward: f64,
    /// The episode ended inside the MDP after this step.
    pub terminated: bool,
    /// The episode was cut by the time limit after this step.
    pub truncated: bool,
}

/// One expert trajectory, or in [`DemoMode::OneStatePerEpisode`] the one sampled step of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoTrajectory {
    /// Episode index within the request.
    pub episode: u32,
    /// Environment seed of the episode.
    pub env_seed: u64,
    /// The delivered (and paid) steps.
    pub steps: Vec<DemoStep>,
    /// Return of the whole episode.
    pub episode_return: f64,
    /// Length of the whole episode.
    pub episode_length: u32,
}

/// Demonstrations bought in one request.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// The trajectories, in episode order.
    pub trajectories: Vec<DemoTrajectory>,
    /// Credits the request cost.
    pub charged: u64,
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
}

/// Spending of a run as the seller's ledger reports it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Usage {
    /// Budget the spending counts against.
    pub budget: u64,
    /// Credits spent.
    pub spent: u64,
    /// Credits left.
    pub remaining: u64,
    /// Offline states bought.
    pub offline_count: u64,
    /// Interactive states bought.
    pub interactive_count: u64,
    /// Credits spent on offline states.
    pub offline_cost: u64,
    /// Credits spent on interactive states.
    pub interactive_cost: u64,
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

/// The seller of expert labels: a metered annotation server, or the in-process stand-in for tests.
///
/// Every request is charged whole or not at all; [`AnnotatorError::BudgetExhausted`] means nothing was
/// charged and the run should stop with what it has.
pub trait Annotator: Send {
    /// Opens the run every later request is charged to.
    fn open_run(&mut self, spec: &RunSpec) -> Result<RunInfo, AnnotatorError>;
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
