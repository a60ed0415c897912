//! Where an expert's labels come from. The ledger, prices, budgets, idempotency and dashboards do
//! not care: every source answers a batch of states with actions through [`Labeller::label`], and
//! the service charges only what was delivered.
//!
//! - in process ([`Labeller::InProcess`]): the built-in experts and ONNX models; these also roll
//!   out demonstrations;
//! - sampled ([`Labeller::Sampled`]): a built-in expert whose labels and demonstrations are draws
//!   from its action distribution, each request's draws seeded from its run and idempotency key
//!   ([`label_seed`], [`demo_seed`]);
//! - [`worker`]: an expert worker process behind the `expert.v1` gRPC protocol;
//! - [`human`]: people answering on the annotation page, through the queue of the [`HumanDesk`].
//!
//! The catalogue (`crate::catalog`) builds the configuration's `[[expert]]` tables from these.

pub mod human;
pub mod worker;

use std::sync::Arc;

use stagger_core::{Action, Expert, SampledExpert, Space};

pub use human::{AnnotatorScope, DeskLimits, HumanDesk, HumanExpert, LabelRequest};
pub use worker::WorkerExpert;

use crate::error::ServiceError;

/// States labelled inline by an in-process expert; larger batches go to the blocking pool.
const INLINE_BATCH: usize = 32;

/// The seed of the labels a sampled expert draws for request `key` of run `run_id`.
pub fn label_seed(run_id: &str, key: &str) -> u64 {
    seed_of(&[b"labels", run_id.as_bytes(), key.as_bytes()])
}

/// The seed of the actions a sampled expert draws in demonstration `key` of run `run_id`.
pub fn demo_seed(run_id: &str, key: &str) -> u64 {
    seed_of(&[b"demonstration", run_id.as_bytes(), key.as_bytes()])
}

/// The first 8 bytes of the SHA-256 of the length-prefixed `parts`.
fn seed_of(parts: &[&[u8]]) -> u64 {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p);
    }
    let d = h.finalize();
    u64::from_le_bytes(d[..8].try_into().expect("8 bytes"))
}

/// The source of an expert's labels.
#[derive(Clone)]
pub enum Labeller {
    /// An expert computed in the server process.
    InProcess(Arc<dyn Expert>),
    /// An expert computed in the server process whose labels are draws from its action
    /// distribution (the papers' "noisy expert"), seeded from the run and the request's
    /// idempotency key: a retry under the same key draws the same labels.
    Sampled(Arc<dyn Expert>),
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
            Self::Sampled(_) => "sampled",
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
                return label_in_process(expert.clone(), states, action_space).await;
            }
            Self::Sampled(expert) => {
                let drawn = SampledExpert::new(expert.clone(), label_seed(&ask.run_id, &ask.key));
                return label_in_process(Arc::new(drawn), states, action_space).await;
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

/// Labels `states` with an expert computed in the server (inline for small batches, on the blocking
/// pool for larger ones), each label checked against `action_space`.
async fn label_in_process(
    expert: Arc<dyn Expert>,
    states: Vec<Vec<f32>>,
    action_space: &Space,
) -> Result<Vec<Action>, ServiceError> {
    let count = states.len();
    let labelled = if count <= INLINE_BATCH {
        expert.try_act_batch(&states)
    } else {
        tokio::task::spawn_blocking(move || expert.try_act_batch(&states))
            .await
            .map_err(|e| ServiceError::Internal(format!("labelling task failed: {e}")))?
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
    Ok(actions)
}
