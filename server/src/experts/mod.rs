//! Where an expert's labels come from. The ledger, prices, budgets, idempotency and dashboards do
//! not care: every source answers a batch of states with actions through [`Labeller::label`], and
//! the service charges only what was delivered.
//!
//! - in process ([`Labeller::InProcess`]): the built-in experts and ONNX models; these also roll
//!   out demonstrations;
//! - [`worker`]: an expert worker process behind the `expert.v1` gRPC protocol;
//! - [`human`]: people answering on the annotation page, through the queue of the [`HumanDesk`].
//!
//! The catalogue (`crate::catalog`) builds the configuration's `[[expert]]` tables from these.

pub mod human;
pub mod worker;

use std::sync::Arc;

use stagger_core::{Action, Expert, Space};

pub use human::{AnnotatorScope, DeskLimits, HumanDesk, HumanExpert, LabelRequest};
pub use worker::WorkerExpert;

use crate::error::ServiceError;

/// States labelled inline by an in-process expert; larger batches go to the blocking pool.
const INLINE_BATCH: usize = 32;

/// The source of an expert's labels.
#[derive(Clone)]
pub enum Labeller {
    /// An expert computed in the server process.
    InProcess(Arc<dyn Expert>),
    /// An expert worker process.
    Worker(Arc<WorkerExpert>),
    /// People on the annotation page.
    Human(Arc<HumanExpert>),
}

impl std::fmt::Debug for Labeller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.kind())
    }
}

impl Labeller {
    /// `in_process`, `worker` or `human`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::InProcess(_) => "in_process",
            Self::Worker(_) => "worker",
            Self::Human(_) => "human",
        }
    }

    /// Labels a batch of states (already checked against the observation space), one action per
    /// state, each checked against `action_space`. `ask` says whose request it is (a human
    /// expert's queue bounds accounts, takes them in turns, shows the run and keeps given labels
    /// for a retry under the same key). An error means nothing was delivered, and so nothing may
    /// be charged.
    pub async fn label(
        &self,
        ask: &LabelRequest,
        states: Vec<Vec<f32>>,
        action_space: &Space,
    ) -> Result<Vec<Action>, ServiceError> {
        let count = states.len();
        let actions = match self {
            Self::InProcess(expert) => {
                let expert = expert.clone();
                let labelled = if count <= INLINE_BATCH {
                    expert.try_act_batch(&states)
                } else {
                    tokio::task::spawn_blocking(move || expert.try_act_batch(&states))
                        .await
                        .map_err(|e| {
                            ServiceError::Internal(format!("labelling task failed: {e}"))
                        })?
                };
                let actions = labelled.map_err(|e| {
                    ServiceError::Internal(format!(
                        "the expert failed to label the batch ({e}); nothing was charged"
                    ))
                })?;
                // A label the expert got wrong (a NaN from an extreme state, say) is not an
                // action: it must never be charged, nor stored as a replay no client could read.
                for (index, action) in actions.iter().enumerate() {
                    action_space.check_action(action).map_err(|e| {
                        ServiceError::InvalidArgument(format!(
                            "the expert cannot label state {index} of the batch (its action is \
                             invalid: {e}); nothing was charged"
                        ))
                    })?;
                }
                return Ok(actions);
            }
            Self::Worker(worker) => worker.act(&states).await?,
            Self::Human(human) => human.label(ask, states).await?,
        };
        if actions.len() != count {
            return Err(ServiceError::Internal(format!(
                "the {} expert answered {} actions for {count} states; nothing was charged",
                self.kind(),
                actions.len()
            )));
        }
        for (index, action) in actions.iter().enumerate() {
            action_space.check_action(action).map_err(|e| {
                ServiceError::Internal(format!(
                    "the {} expert's action for state {index} is not in its action space ({e}); \
                     nothing was charged",
                    self.kind()
                ))
            })?;
        }
        Ok(actions)
    }
}
