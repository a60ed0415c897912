//! The charging operations: interactive annotation and offline demonstrations. Each validates its
//! request, then hands its work to the one idempotency protocol (`idempotency`).

use stagger_core::{Action, AnnotationKind, DemoSpec};

use super::Service;
use super::demo;
use super::idempotency::{Charge, KeyCheck, Left, Settled, Work, annotate_hash, demonstrate_hash};
use super::types::*;
use super::validate::check_text;
use crate::error::ServiceError;
use crate::experts::{LabelRequest, Labeller};
use crate::ledger::IdempotencyRecord;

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
            Ok(spec) => spec,
            // The labels of a charged key are stored: they replay without the expert.
            Err(unserved) => return self.replay_without_expert(account, &run, p, unserved).await,
        };
        for (index, s) in p.states.iter().enumerate() {
            expert
                .observation_space
                .check(s)
                .map_err(|source| ServiceError::InvalidState { index, source })?;
        }
        if matches!(expert.labeller, Labeller::Human(_))
            && p.states.len() > self.config.limits.max_human_batch
        {
            return Err(ServiceError::InvalidArgument(format!(
                "batch of {} states exceeds the limit of {} for an expert answered by people \
                 (limits.max_human_batch)",
                p.states.len(),
                self.config.limits.max_human_batch
            )));
        }
        let check = match expert.labeller {
            // Labelling again is cheaper than a round trip to the ledger before it.
            Labeller::InProcess(_) | Labeller::Sampled(_) => KeyCheck::InCharge,
            // A person's or a worker's time is not spent on a request that cannot be paid for,
            // nor on a replay: the key and the budget are read first.
            Labeller::Worker(_) | Labeller::Human(_) => KeyCheck::BeforeWork {
                least_cost: run
                    .prices()
                    .cost(AnnotationKind::Interactive, p.states.len() as u64),
            },
        };
        let ask_again = matches!(check, KeyCheck::InCharge);
        let payload_hash = annotate_hash(&run.run_id, &p.states);
        let ask = LabelRequest {
            account: account.to_owned(),
            run_id: run.run_id.clone(),
            key: p.idempotency_key.clone(),
            payload_hash: payload_hash.clone(),
        };
        let charge = Charge {
            run: &run,
            account,
            kind: AnnotationKind::Interactive,
            key: &p.idempotency_key,
            payload_hash,
            check,
        };
        let states = p.states;
        let labeller = expert.labeller.clone();
        let action_space = expert.action_space.clone();
        let work = |left: Option<Left>| async move {
            let count = states.len() as u64;
            if left.is_none() && !ask_again {
                // A key checked before the work comes without `left` only when it is a replay:
                // its stored labels answer it (below), nobody is asked twice.
                return Ok(Work {
                    value: Vec::new(),
                    count,
                    response: Vec::new(),
                });
            }
            let actions = labeller.label(&ask, states, &action_space).await?;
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
        p.mode.validate().map_err(ServiceError::InvalidArgument)?;
        let run = self.own_run(caller, &p.run_id).await?;
        let _slot = self.admission.enter_demo(account)?;
        // A demonstration, a replay too, is rolled out again by its expert in its environment.
        let regenerated_by = |e: ServiceError| match e {
            ServiceError::Unavailable(m) => ServiceError::Unavailable(format!(
                "{m}; a demonstration, a replayed one too, is rolled out again by its expert"
            )),
            e => e,
        };
        let spec = self.served_expert(&run).map_err(regenerated_by)?;
        let seed = crate::experts::demo_seed(&run.run_id, &p.idempotency_key);
        let expert = spec.rollout_expert(seed).ok_or_else(|| {
            ServiceError::InvalidArgument(format!(
                "expert {} is answered by {}: it labels submitted states (annotate) only; \
                 demonstrations are rolled out by experts that run in the server",
                spec.name,
                match spec.labeller {
                    Labeller::Human(_) => "people",
                    _ => "a worker process",
                }
            ))
        })?;
        let env = self
            .served_environment(&run)
            .map_err(regenerated_by)?
            .clone();
        let price = run.prices().of(AnnotationKind::Offline);
        let charge = Charge {
            run: &run,
            account,
            kind: AnnotationKind::Offline,
            key: &p.idempotency_key,
            payload_hash: demonstrate_hash(&run.run_id, &p),
            // A rollout of up to `max_demo_episodes` episodes costs far more than one read, and
            // every episode delivers at least one state, except in a subsampled demonstration,
            // where an episode that ends before its phase delivers none (the rollout still stops
            // once it delivers more than is left to pay for).
            check: KeyCheck::BeforeWork {
                least_cost: if p.mode.delivers_every_episode() {
                    run.prices()
                        .cost(AnnotationKind::Offline, u64::from(p.episodes))
                } else {
                    0
                },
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
