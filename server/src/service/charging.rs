//! The charging operations: interactive annotation and offline demonstrations. Each validates its
//! request, then hands its work to the one idempotency protocol (`idempotency`).

use stagger_core::{Action, AnnotationKind, DemoSpec};

use super::Service;
use super::demo;
use super::idempotency::{
    Charge, KeyCheck, Left, Settled, Work, annotate_hash, demonstrate_hash, unit_price,
};
use super::types::*;
use super::validate::check_text;
use crate::error::ServiceError;
use crate::ledger::IdempotencyRecord;

/// States labelled inline; larger batches go to the blocking pool.
const INLINE_BATCH: usize = 32;

/// Stored response of an annotate request (replayed byte for byte).
#[derive(serde::Serialize, serde::Deserialize)]
struct StoredAnnotation {
    actions: Vec<Action>,
}

impl Service {
    /// Interactive annotation: labels a batch of states, charging each at the run's interactive
    /// price, or replays the stored labels of an earlier request with the same key and payload.
    pub async fn annotate(
        &self,
        caller: &Caller,
        p: AnnotateParams,
    ) -> Result<Annotation, ServiceError> {
        let account = Self::require_account(caller)?;
        check_text("idempotency_key", &p.idempotency_key, true)?;
        if p.states.is_empty() {
            return Err(ServiceError::InvalidArgument(
                "no states to annotate".into(),
            ));
        }
        if p.states.len() > self.config.limits.max_batch {
            return Err(ServiceError::InvalidArgument(format!(
                "batch of {} states exceeds the limit of {}",
                p.states.len(),
                self.config.limits.max_batch
            )));
        }
        let run = self.own_run(caller, &p.run_id).await?;
        let expert = match self.served_expert(&run) {
            Ok(spec) => spec.expert.clone(),
            // The labels of a charged key are stored: they replay without the expert.
            Err(unserved) => return self.replay_without_expert(account, &run, p, unserved).await,
        };
        let space = expert.observation_space();
        for (index, s) in p.states.iter().enumerate() {
            space
                .check(s)
                .map_err(|source| ServiceError::InvalidState { index, source })?;
        }
        let charge = Charge {
            run: &run,
            account,
            kind: AnnotationKind::Interactive,
            key: &p.idempotency_key,
            payload_hash: annotate_hash(&run.run_id, &p.states),
            // Labelling again is cheaper than a round trip to the ledger before it.
            check: KeyCheck::InCharge,
        };
        let states = p.states;
        let work = |_left| async move {
            let count = states.len() as u64;
            let (expert, actions) = if states.len() <= INLINE_BATCH {
                let actions = expert.act_batch(&states);
                (expert, actions)
            } else {
                tokio::task::spawn_blocking(move || {
                    let actions = expert.act_batch(&states);
                    (expert, actions)
                })
                .await
                .map_err(|e| ServiceError::Internal(format!("labelling task failed: {e}")))?
            };
            // A label the expert got wrong (a NaN from an extreme state, say) is not an action: it
            // must never be charged, nor stored as a replay no client could read back.
            let space = expert.action_space();
            for (index, action) in actions.iter().enumerate() {
                space.check_action(action).map_err(|e| {
                    ServiceError::InvalidArgument(format!(
                        "the expert cannot label state {index} of the batch (its action is \
                         invalid: {e}); nothing was charged"
                    ))
                })?;
            }
            let stored = StoredAnnotation { actions };
            let response = serde_json::to_vec(&stored)
                .map_err(|e| ServiceError::Internal(format!("encoding response: {e}")))?;
            Ok(Work {
                value: stored.actions,
                count,
                response,
            })
        };
        match self.charge_once(charge, work).await? {
            Settled::Charged { value, amount } => Ok(Annotation {
                idempotency_key: p.idempotency_key,
                actions: value,
                charged: amount,
                replayed: false,
            }),
            Settled::Replayed { first, .. } => replayed_annotation(p.idempotency_key, first),
        }
    }

    /// Offline demonstrations: rolls the run's expert out in its environment for `episodes` seeded
    /// episodes, charges every delivered state at the offline price in one charge, and returns the
    /// trajectories. A replay regenerates the same trajectories from the stored request.
    pub async fn demonstrate(
        &self,
        caller: &Caller,
        p: DemonstrateParams,
    ) -> Result<Demonstration, ServiceError> {
        let account = Self::require_account(caller)?;
        check_text("idempotency_key", &p.idempotency_key, true)?;
        let max = self.config.limits.max_demo_episodes;
        if p.episodes == 0 || p.episodes > max {
            return Err(ServiceError::InvalidArgument(format!(
                "episodes must be between 1 and {max}, got {}",
                p.episodes
            )));
        }
        let run = self.own_run(caller, &p.run_id).await?;
        let _slot = self.admission.enter_demo(account)?;
        // A demonstration, a replay too, is rolled out again by its expert in its environment.
        let regenerated_by = |e: ServiceError| match e {
            ServiceError::Unavailable(m) => ServiceError::Unavailable(format!(
                "{m}; a demonstration, a replayed one too, is rolled out again by its expert"
            )),
            e => e,
        };
        let expert = self
            .served_expert(&run)
            .map_err(regenerated_by)?
            .expert
            .clone();
        let env = self
            .served_environment(&run)
            .map_err(regenerated_by)?
            .clone();
        let price = unit_price(&run, AnnotationKind::Offline);
        let charge = Charge {
            run: &run,
            account,
            kind: AnnotationKind::Offline,
            key: &p.idempotency_key,
            payload_hash: demonstrate_hash(&run.run_id, &p),
            // A rollout of up to `max_demo_episodes` episodes costs far more than one read, and
            // every episode delivers at least one state.
            check: KeyCheck::BeforeWork {
                least_cost: u64::from(p.episodes).saturating_mul(price),
            },
        };
        let spec = DemoSpec {
            episodes: p.episodes,
            seed: p.seed,
            mode: p.mode,
        };
        let work = |left: Option<Left>| async move {
            // A fresh key stops as soon as it delivers more than is left to pay for; a replay
            // regenerates the whole demonstration. Rollouts take turns on the cores.
            let turn = self.admission.rollout_turn().await?;
            let trajectories = tokio::task::spawn_blocking(move || {
                let _turn = turn;
                demo::roll_out(&env, expert.as_ref(), spec, price, left)
            })
            .await
            .map_err(|e| ServiceError::Internal(format!("rollout task failed: {e}")))??;
            Ok(Work {
                count: trajectories.iter().map(|t| t.steps.len() as u64).sum(),
                value: trajectories,
                // Nothing to store: a replay rolls the same seeded episodes out again.
                response: Vec::new(),
            })
        };
        Ok(match self.charge_once(charge, work).await? {
            Settled::Charged {
                value: trajectories,
                amount,
            } => Demonstration {
                trajectories: mark_replayed(trajectories, false),
                charged: amount,
                replayed: false,
            },
            Settled::Replayed {
                value: trajectories,
                first,
            } => Demonstration {
                trajectories: mark_replayed(trajectories, true),
                charged: first.amount,
                replayed: true,
            },
        })
    }
}

impl Service {
    /// Answers an annotate request on a run whose expert is no longer served: the stored labels
    /// of a key charged before with the same payload, else `unserved` (the request is not
    /// charged). A replay writes nothing, so it needs no in-flight slot.
    async fn replay_without_expert(
        &self,
        account: &str,
        run: &crate::ledger::RunRecord,
        p: AnnotateParams,
        unserved: ServiceError,
    ) -> Result<Annotation, ServiceError> {
        match self.ledger.idempotency(account, &p.idempotency_key).await? {
            Some(first) if first.payload_hash == annotate_hash(&run.run_id, &p.states) => {
                replayed_annotation(p.idempotency_key, first)
            }
            Some(_) => Err(ServiceError::IdempotencyMismatch {
                key: p.idempotency_key,
            }),
            None => Err(unserved),
        }
    }
}

/// The annotation stored by the first request with this key.
fn replayed_annotation(key: String, first: IdempotencyRecord) -> Result<Annotation, ServiceError> {
    let stored: StoredAnnotation = serde_json::from_slice(&first.response).map_err(|e| {
        ServiceError::Internal(format!("stored response of key {key:?} is unreadable: {e}"))
    })?;
    Ok(Annotation {
        idempotency_key: key,
        actions: stored.actions,
        charged: first.amount,
        replayed: true,
    })
}

fn mark_replayed(mut trajectories: Vec<TrajectoryView>, replayed: bool) -> Vec<TrajectoryView> {
    for t in &mut trajectories {
        t.replayed = replayed;
    }
    trajectories
}
