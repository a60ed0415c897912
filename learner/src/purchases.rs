//! The record of every state a run bought: what it is (state, expert action), how it was bought
//! (kind, unit cost, request and its idempotency key) and where it came from (time step, episode,
//! policy update), in purchase order. The lab crate's export writes it as the run's dataset.

use serde::{Deserialize, Serialize};
use stagger_core::{Action, AnnotationKind};

/// What the run did with a bought label.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Added to the aggregate the policy is trained on (`labels.jsonl`).
    Train,
    /// Held out for model selection (`--select best`).
    HeldOut,
    /// MFTPL-P's perturbation pool (`--pool demos:N`), bought but not aggregated.
    Pool,
}

impl Split {
    /// The name in the dataset files.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::HeldOut => "held_out",
            Split::Pool => "pool",
        }
    }
}

/// One bought state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Purchase {
    /// The server's run the state was charged to.
    pub run_id: String,
    /// The paid request that bought it, counted from 1 in the run.
    pub request: u64,
    /// The idempotency key of that request (the reference of its ledger entry), when the seller
    /// takes one.
    pub idempotency_key: Option<String>,
    /// Position of the state in its request.
    pub index: u32,
    /// Offline (a demonstration) or interactive (an annotation).
    pub kind: AnnotationKind,
    /// Credits the state cost (the run's price of its kind).
    pub unit_cost: u64,
    /// Time step within its episode (0 for the reset state).
    pub t: u32,
    /// The learner's episode index the state came from (demonstrations count as episodes too).
    pub episode: u64,
    /// Policy updates made before the state was bought: DAgger's round, Stagger's iteration (0
    /// before the first fit).
    pub round: u64,
    /// What the run did with the label.
    pub split: Split,
    /// The state (policy input).
    pub state: Vec<f32>,
    /// The expert's action on it: an index (discrete spaces) or a vector (box spaces).
    pub action: Action,
}
