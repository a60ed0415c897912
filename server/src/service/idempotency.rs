//! The one idempotency protocol of every charging operation: the in-flight slot of a key, the
//! charge with the request's payload hash, and the mapping of the ledger's outcome to the result.
//!
//! The ledger's charge decides a known key atomically, before anything else: the same payload
//! replays the first charge (even on a run closed since, as the key check comes before the run
//! check), another payload is refused with `IdempotencyMismatch`, and a new key is checked against
//! the run's state and the budgets; every refusal writes nothing. The protocol adds the in-flight
//! slot, which refuses a second request with a key still being processed (`InFlight`): first in
//! this process's own set, then in the ledger's claims, which every server on a shared ledger
//! (PostgreSQL replicas) sees.

use std::collections::HashSet;
use std::future::Future;

use parking_lot::Mutex;
use sha2::{Digest, Sha256};
use stagger_core::AnnotationKind;

use super::Service;
use super::types::{DemoMode, DemonstrateParams};
use super::validate::now_ms;
use crate::error::ServiceError;
use crate::ledger::{
    ChargeOutcome, ChargeRequest, Hold, HoldRequest, IdempotencyRecord, RunRecord,
};

/// When a charging operation learns that its key was used before.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum KeyCheck {
    /// From the charge itself, after the work. No ledger read comes before the work, which is
    /// right when the work costs less than a ledger round trip (labelling a batch of states).
    InCharge,
    /// From a read of the key's record before the work, for work that is expensive (rolling out
    /// whole episodes, a person's or a worker's time): a mismatched payload, a new key on a
    /// closed run, or a new key whose request costs at least `least_cost` credits when less is
    /// left, is refused before any of it, and a replay skips the charge. A new key holds
    /// `least_cost` credits in the ledger until its charge ([`Hold`]), so concurrent requests
    /// cannot all pass the check. The charge still checks the key and the budget atomically.
    BeforeWork {
        /// The least the request can cost whatever the work delivers (0: no early budget check).
        least_cost: u64,
    },
}

/// The credits a fresh request may still spend, read before its work, and the scope that binds
/// them (`"account"` or `"run"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Left {
    /// Credits left.
    pub credits: u64,
    /// Which budget leaves them.
    pub scope: &'static str,
}

/// One charging request as the protocol sees it.
pub(super) struct Charge<'a> {
    /// The run charged (its price of `kind` is the unit price).
    pub run: &'a RunRecord,
    /// The calling account.
    pub account: &'a str,
    /// What is charged.
    pub kind: AnnotationKind,
    /// The client's idempotency key.
    pub key: &'a str,
    /// Hash of everything in the request that determines its response.
    pub payload_hash: String,
    /// When a used key is detected.
    pub check: KeyCheck,
}

/// What an operation's work produced.
pub(super) struct Work<T> {
    /// The operation's answer.
    pub value: T,
    /// Number of states to charge.
    pub count: u64,
    /// The response the ledger stores for replays (empty if a replay regenerates it).
    pub response: Vec<u8>,
}

/// How a charging request ended.
pub(super) enum Settled<T> {
    /// Charged now.
    Charged {
        /// The work's answer.
        value: T,
        /// Credits charged.
        amount: u64,
    },
    /// The key was charged before with the same payload; nothing is charged now.
    Replayed {
        /// The work's answer, computed again.
        value: T,
        /// The first request's record (stored response and amount).
        first: IdempotencyRecord,
    },
}

/// Removes an idempotency key from the in-flight set when the request ends, however it ends.
pub(super) struct InFlightGuard<'a> {
    set: &'a Mutex<HashSet<(String, String)>>,
    slot: (String, String),
}

impl Drop for InFlightGuard<'_> {
    fn drop(&mut self) {
        self.set.lock().remove(&self.slot);
    }
}

impl Service {
    /// Takes the in-flight slot of `(account, key)`, or refuses with `InFlight`.
    pub(super) fn enter_flight(
        &self,
        account: &str,
        key: &str,
    ) -> Result<InFlightGuard<'_>, ServiceError> {
        let slot = (account.to_owned(), key.to_owned());
        if !self.in_flight.lock().insert(slot.clone()) {
            return Err(ServiceError::InFlight {
                key: key.to_owned(),
            });
        }
        Ok(InFlightGuard {
            set: &self.in_flight,
            slot,
        })
    }

    /// Runs `work` for a charging request under the key's in-flight slot and charges its result
    /// once: a fresh key is charged, a used key with the same payload is replayed, a used key with
    /// another payload is refused. Nothing is charged for a refused request or failed work.
    ///
    /// `work` is given the credits left before it for a fresh key checked
    /// [`KeyCheck::BeforeWork`] (so it can stop as soon as it delivers more than can be paid
    /// for), and `None` when it must run whole: a replay, or a key checked in the charge.
    pub(super) async fn charge_once<T, F>(
        &self,
        c: Charge<'_>,
        work: impl FnOnce(Option<Left>) -> F,
    ) -> Result<Settled<T>, ServiceError>
    where
        F: Future<Output = Result<Work<T>, ServiceError>>,
    {
        let _guard = self.enter_flight(c.account, c.key)?;
        // Then for every server on the ledger (a no-op on a ledger only this process opens).
        let Some(claim) = self.ledger.claim_key(c.account, c.key).await? else {
            return Err(ServiceError::InFlight {
                key: c.key.to_owned(),
            });
        };
        // Dropped before the claim: the credits set aside for the work, until its charge.
        let mut held: Option<Hold> = None;
        let first = match c.check {
            KeyCheck::InCharge => None,
            KeyCheck::BeforeWork { least_cost } => {
                let first = self.ledger.idempotency(c.account, c.key).await?;
                match &first {
                    Some(rec) => same_payload(&c, rec)?,
                    // The ledger would refuse these too, but only after the work, which an
                    // unfunded caller could then have the server do for free.
                    None if c.run.closed => {
                        return Err(ServiceError::RunClosed {
                            run_id: c.run.run_id.clone(),
                        });
                    }
                    // Reserve before work: the least the request costs is held, so that
                    // concurrent requests cannot all pass a budget that pays for one of them.
                    None => {
                        let hold = self
                            .ledger
                            .hold(HoldRequest {
                                account_id: c.account.to_owned(),
                                run_id: c.run.run_id.clone(),
                                idempotency_key: c.key.to_owned(),
                                amount: least_cost,
                            })
                            .await?;
                        held = Some(hold);
                    }
                }
                first
            }
        };
        let Work {
            value,
            count,
            response,
        } = work(held.as_ref().map(|h| Left {
            credits: h.left,
            scope: h.scope,
        }))
        .await?;
        if let Some(first) = first {
            return Ok(Settled::Replayed { value, first });
        }
        let outcome = self
            .ledger
            .charge(ChargeRequest {
                run_id: c.run.run_id.clone(),
                account_id: c.account.to_owned(),
                kind: c.kind,
                count,
                unit_price: c.run.prices().of(c.kind),
                idempotency_key: c.key.to_owned(),
                payload_hash: c.payload_hash.clone(),
                response,
                at_ms: now_ms(),
            })
            .await?;
        // The ledger decided the key's charge, which released its claim.
        claim.settled();
        match outcome {
            ChargeOutcome::Charged { amount, .. } => {
                record_charge(c.kind, count, amount);
                Ok(Settled::Charged { value, amount })
            }
            ChargeOutcome::Replayed(first) => {
                // The SQLite ledger refuses a mismatch itself; this keeps the guarantee for any
                // ledger that only hands the record back.
                same_payload(&c, &first)?;
                Ok(Settled::Replayed { value, first })
            }
        }
    }
}

/// Refuses a used key whose first request had another payload.
fn same_payload(c: &Charge<'_>, first: &IdempotencyRecord) -> Result<(), ServiceError> {
    if first.payload_hash == c.payload_hash {
        Ok(())
    } else {
        Err(ServiceError::IdempotencyMismatch {
            key: c.key.to_owned(),
        })
    }
}

fn record_charge(kind: AnnotationKind, count: u64, amount: u64) {
    metrics::counter!("stagger_annotations_total", "kind" => kind.as_str()).increment(count);
    metrics::counter!("stagger_credits_total", "kind" => kind.as_str()).increment(amount);
}

/// Payload hash of an annotate request: the run and every state's exact bits, except that `-0.0`
/// counts as `0.0` (they compare equal, give the expert the same labels, and a client's serialiser
/// may drop the sign of a zero between a request and its retry).
pub(super) fn annotate_hash(run_id: &str, states: &[Vec<f32>]) -> String {
    let mut h = Sha256::new();
    h.update(b"annotate\0");
    h.update(run_id.as_bytes());
    h.update([0]);
    h.update((states.len() as u64).to_le_bytes());
    for s in states {
        h.update((s.len() as u64).to_le_bytes());
        for &v in s {
            let v = if v == 0.0 { 0.0f32 } else { v };
            h.update(v.to_bits().to_le_bytes());
        }
    }
    hex::encode(h.finalize())
}

/// Payload hash of a demonstrate request.
pub(super) fn demonstrate_hash(run_id: &str, p: &DemonstrateParams) -> String {
    let mut h = Sha256::new();
    h.update(b"demonstrate\0");
    h.update(run_id.as_bytes());
    h.update([0]);
    h.update(p.episodes.to_le_bytes());
    h.update(p.seed.to_le_bytes());
    match p.mode {
        DemoMode::Full => h.update([0u8]),
        DemoMode::OneStatePerEpisode => h.update([1u8]),
        DemoMode::Subsampled { every } => {
            h.update([2u8]);
            h.update(every.to_le_bytes());
        }
    }
    hex::encode(h.finalize())
}

#[cfg(test)]
mod tests {
    use crate::error::ServiceError;
    use crate::service::tests::{TestDir, account, cartpole_run, params, service};
    use crate::service::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_key_in_flight_is_aborted_then_free_again() {
        let dir = TestDir::new().await;
        let s = service(&dir).await;
        let (caller, account_id) = account(&s, "a", 100).await;
        let run = cartpole_run(&s, &caller).await;
        let guard = s.enter_flight(&account_id, "k").unwrap();
        let e = s
            .annotate(&caller, params(&run.run_id, "k", 2))
            .await
            .unwrap_err();
        assert_eq!(e, ServiceError::InFlight { key: "k".into() });
        assert_eq!(s.usage(&caller, None).await.unwrap().spent, 0);
        drop(guard);
        let a = s
            .annotate(&caller, params(&run.run_id, "k", 2))
            .await
            .unwrap();
        assert_eq!((a.charged, a.replayed), (2, false));
    }

    /// The charging operations, driven alike.
    #[derive(Debug, Clone, Copy)]
    enum Op {
        Annotate,
        Demonstrate,
    }

    /// What a client sees of a charging answer; `answer` is its content without the replay flags.
    #[derive(Debug, Clone, PartialEq)]
    struct Seen {
        charged: u64,
        replayed: bool,
        answer: String,
    }

    /// Sends one request of `op`; `size` (states or episodes) is part of the payload.
    async fn send(
        s: &Service,
        caller: &Caller,
        op: Op,
        run_id: &str,
        key: &str,
        size: usize,
    ) -> Result<Seen, ServiceError> {
        match op {
            Op::Annotate => {
                let a = s.annotate(caller, params(run_id, key, size)).await?;
                Ok(Seen {
                    charged: a.charged,
                    replayed: a.replayed,
                    answer: serde_json::to_string(&a.actions).unwrap(),
                })
            }
            Op::Demonstrate => {
                let d = s
                    .demonstrate(
                        caller,
                        DemonstrateParams {
                            run_id: run_id.into(),
                            idempotency_key: key.into(),
                            episodes: size as u32,
                            seed: 7,
                            mode: DemoMode::Full,
                        },
                    )
                    .await?;
                let mut trajectories = d.trajectories;
                for t in &mut trajectories {
                    assert_eq!(t.replayed, d.replayed, "{op:?}");
                    t.replayed = false;
                }
                Ok(Seen {
                    charged: d.charged,
                    replayed: d.replayed,
                    answer: serde_json::to_string(&trajectories).unwrap(),
                })
            }
        }
    }

    /// The outcome without the payload, for comparing the operations.
    fn kind(r: &Result<Seen, ServiceError>) -> String {
        match r {
            Ok(seen) if seen.replayed => "replayed".into(),
            Ok(_) => "charged".into(),
            Err(e) => e.category().as_str().into(),
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn annotate_and_demonstrate_follow_the_same_idempotency_protocol() {
        let dir = TestDir::new().await;
        let s = service(&dir).await;
        let mut sequences = Vec::new();
        for op in [Op::Annotate, Op::Demonstrate] {
            // Keys are scoped by account: one account per operation lets both use the same keys.
            let (caller, account_id) = account(&s, &format!("{op:?}"), 1_000_000).await;
            let run = cartpole_run(&s, &caller).await;
            let spent = async || s.usage(&caller, Some(&run.run_id)).await.unwrap().spent;
            let mut seq = Vec::new();

            let first = send(&s, &caller, op, &run.run_id, "k", 2).await;
            seq.push(kind(&first));
            let first = first.unwrap();
            assert!(first.charged > 0 && !first.replayed, "{op:?}");
            assert_eq!(spent().await, first.charged, "{op:?}");

            // Same key, same payload: the first answer, nothing charged.
            let again = send(&s, &caller, op, &run.run_id, "k", 2).await;
            seq.push(kind(&again));
            let again = again.unwrap();
            assert_eq!(
                again,
                Seen {
                    replayed: true,
                    ..first.clone()
                },
                "{op:?}"
            );
            assert_eq!(spent().await, first.charged, "{op:?}");

            // Same key, another payload: refused.
            let other = send(&s, &caller, op, &run.run_id, "k", 1).await;
            seq.push(kind(&other));
            assert_eq!(
                other,
                Err(ServiceError::IdempotencyMismatch { key: "k".into() }),
                "{op:?}"
            );

            // A key in flight is refused, a used one as well as a new one.
            let guards = [
                s.enter_flight(&account_id, "k").unwrap(),
                s.enter_flight(&account_id, "new").unwrap(),
            ];
            for key in ["k", "new"] {
                let r = send(&s, &caller, op, &run.run_id, key, 2).await;
                seq.push(kind(&r));
                assert_eq!(r, Err(ServiceError::InFlight { key: key.into() }), "{op:?}");
            }
            drop(guards);
            assert_eq!(spent().await, first.charged, "{op:?}");

            // A closed run still replays its keys and refuses everything else.
            s.close_run(&caller, &run.run_id).await.unwrap();
            let closed = send(&s, &caller, op, &run.run_id, "k", 2).await;
            seq.push(kind(&closed));
            assert_eq!(closed, Ok(again.clone()), "{op:?}");
            let other = send(&s, &caller, op, &run.run_id, "k", 1).await;
            seq.push(kind(&other));
            assert_eq!(
                other,
                Err(ServiceError::IdempotencyMismatch { key: "k".into() }),
                "{op:?}"
            );
            let fresh = send(&s, &caller, op, &run.run_id, "new", 2).await;
            seq.push(kind(&fresh));
            assert_eq!(
                fresh,
                Err(ServiceError::RunClosed {
                    run_id: run.run_id.clone()
                }),
                "{op:?}"
            );
            assert_eq!(spent().await, first.charged, "{op:?}");
            let entries = s
                .ledger_entries(&caller, &run.run_id, PageQuery::default())
                .await
                .unwrap();
            assert_eq!(entries.entries.len(), 1, "{op:?}");
            sequences.push(seq);
        }
        assert_eq!(sequences[0], sequences[1]);
    }
}
