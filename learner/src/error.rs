//! The learner's error type.

use crate::annotator::{AnnotatorError, Usage};

/// Why a run could not be set up, carried out or recorded.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// An unknown algorithm, environment or policy class.
    #[error("unknown {what} {name:?}; valid: {}", valid.join(", "))]
    UnknownName {
        /// What kind of name it is.
        what: &'static str,
        /// The name given.
        name: String,
        /// The valid names.
        valid: Vec<String>,
    },
    /// An invalid setting.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// The budget cannot pay for the requested offline demonstrations; nothing was charged.
    #[error(
        "budget too small: {what} may cost up to {needed} credits, the budget is {budget} (nothing was charged)"
    )]
    BudgetTooSmall {
        /// What was requested.
        what: String,
        /// Credits it may cost.
        needed: u64,
        /// The budget.
        budget: u64,
    },
    /// Buying labels failed.
    #[error(transparent)]
    Annotator(#[from] AnnotatorError),
    /// Fitting the policy failed.
    #[error(transparent)]
    Fit(#[from] stagger_core::FitError),
    /// The environment or expert could not be made.
    #[error("{0}")]
    Setup(String),
    /// The learner's environment failed (a bridged environment's process died, hung or sent
    /// malformed data); the run stops with what it has.
    #[error(transparent)]
    Environment(#[from] stagger_core::EnvFault),
    /// The learner's own totals disagree with the server's ledger.
    #[error("usage mismatch: the learner counted {learner:?}, the server reports {server:?}")]
    UsageMismatch {
        /// What the learner counted.
        learner: Box<Usage>,
        /// What the server reports.
        server: Box<Usage>,
    },
    /// Writing results failed.
    #[error("cannot write {path}: {message}")]
    Output {
        /// File or directory.
        path: String,
        /// What went wrong.
        message: String,
    },
}

impl From<stagger_core::RegistryError> for LearnerError {
    /// An unknown environment lists the valid names, a bridged one that cannot start is an
    /// [`LearnerError::Environment`] fault, anything else a set-up error.
    fn from(e: stagger_core::RegistryError) -> Self {
        match e {
            stagger_core::RegistryError::UnknownEnvironment { name, known } => {
                LearnerError::UnknownName {
                    what: "environment",
                    name,
                    valid: known,
                }
            }
            stagger_core::RegistryError::Bridge(fault) => LearnerError::Environment(fault),
            e => LearnerError::Setup(e.to_string()),
        }
    }
}
