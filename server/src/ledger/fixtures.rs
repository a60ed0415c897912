//! Records the ledger tests of both backends build on.

use stagger_core::AnnotationKind;

use super::{
    ChargeOutcome, ChargeRequest, HoldRequest, Ledger, LedgerError, NewAccount, RunRecord, Scope,
};

/// Account `id` with `budget` credits and interactive price 2.
pub(crate) fn account(id: &str, budget: u64) -> NewAccount {
    NewAccount {
        account_id: id.into(),
        name: id.into(),
        key_id: format!("key-{id}"),
        key_hash: format!("hash-{id}"),
        budget,
        offline_price: None,
        interactive_price: Some(2),
        created_at_ms: 1,
    }
}

/// Run `id` of `account`, interactive price 2, optionally capped.
pub(crate) fn run(id: &str, account: &str, cap: Option<u64>) -> RunRecord {
    RunRecord {
        run_id: id.into(),
        account_id: account.into(),
        expert: "cartpole".into(),
        environment: "cartpole".into(),
        offline_price: 1,
        interactive_price: 2,
        budget_cap: cap,
        spent: 0,
        closed: false,
        label: String::new(),
        created_at_ms: 2,
    }
}

/// An interactive charge of `count` states at price 2 under `key`.
pub(crate) fn charge(run: &str, account: &str, key: &str, count: u64, at_ms: i64) -> ChargeRequest {
    ChargeRequest {
        run_id: run.into(),
        account_id: account.into(),
        kind: AnnotationKind::Interactive,
        count,
        unit_price: 2,
        idempotency_key: key.into(),
        payload_hash: format!("h-{key}-{count}"),
        response: format!("resp-{key}").into_bytes(),
        at_ms,
    }
}

/// What every ledger does with one account of 10 credits and one run: a charge, its replay, a
/// mismatch, a budget refusal that writes nothing, a shutdown that refuses further charges.
pub(crate) async fn check_charge_contract(l: &dyn Ledger) {
    l.create_account(account("a", 10)).await.unwrap();
    l.open_run(run("r", "a", None)).await.unwrap();
    let out = l.charge(charge("r", "a", "k1", 3, 10)).await.unwrap();
    assert!(matches!(out, ChargeOutcome::Charged { amount: 6, .. }));
    // Same key and payload: replay with the stored response.
    match l.charge(charge("r", "a", "k1", 3, 11)).await.unwrap() {
        ChargeOutcome::Replayed(rec) => {
            assert_eq!(rec.response, b"resp-k1");
            assert_eq!(rec.amount, 6);
        }
        other => panic!("expected a replay, got {other:?}"),
    }
    // Same key, other payload.
    assert_eq!(
        l.charge(charge("r", "a", "k1", 2, 12)).await.unwrap_err(),
        LedgerError::IdempotencyMismatch { key: "k1".into() }
    );
    // Over budget: 4 left, 6 requested; nothing written.
    assert_eq!(
        l.charge(charge("r", "a", "k2", 3, 13)).await.unwrap_err(),
        LedgerError::BudgetExhausted {
            scope: "account",
            remaining: 4,
            requested: 6
        }
    );
    assert!(l.idempotency("a", "k2").await.unwrap().is_none());
    let t = l.totals(Scope::Run("r".into())).await.unwrap();
    assert_eq!((t.interactive_count, t.interactive_cost), (3, 6));
    l.shutdown().await;
    assert_eq!(
        l.charge(charge("r", "a", "k3", 1, 14)).await.unwrap_err(),
        LedgerError::Closed
    );
}

/// A hold of `amount` credits for `key` on run `r` of account `a`.
fn hold_of(key: &str, amount: u64) -> HoldRequest {
    HoldRequest {
        account_id: "a".into(),
        run_id: "r".into(),
        idempotency_key: key.into(),
        amount,
    }
}

/// What every ledger does with holds, on one account of 20 credits and one run capped at 16:
/// a hold counts against every other hold and charge, the key's own charge consumes it, a release
/// frees it, and refusals hold nothing.
pub(crate) async fn check_hold_contract(l: &dyn Ledger) {
    l.create_account(account("a", 20)).await.unwrap();
    l.open_run(run("r", "a", Some(16))).await.unwrap();
    let claim = |key: &'static str| async move { l.claim_key("a", key).await.unwrap().unwrap() };
    let c1 = claim("h1").await;
    let h1 = l.hold(hold_of("h1", 10)).await.unwrap();
    // The run's cap binds first: 16 left, the hold included.
    assert_eq!((h1.left, h1.scope), (16, "run"));
    let c2 = claim("h2").await;
    assert_eq!(
        l.hold(hold_of("h2", 8)).await.unwrap_err(),
        LedgerError::BudgetExhausted {
            scope: "run",
            remaining: 6,
            requested: 8
        }
    );
    // A charge of another key cannot spend what is held.
    assert_eq!(
        l.charge(charge("r", "a", "other", 4, 1)).await.unwrap_err(),
        LedgerError::BudgetExhausted {
            scope: "run",
            remaining: 6,
            requested: 8
        }
    );
    let h2 = l.hold(hold_of("h2", 6)).await.unwrap();
    assert_eq!(h2.left, 6);
    // The key's own charge turns its hold into the charge (10 held, 10 charged: it fits).
    let out = l.charge(charge("r", "a", "h1", 5, 2)).await.unwrap();
    assert!(
        matches!(out, ChargeOutcome::Charged { amount: 10, .. }),
        "{out:?}"
    );
    drop(h1);
    drop(c1);
    // Dropping a hold (and its claim) releases it.
    drop(h2);
    drop(c2);
    let c3 = claim("h3").await;
    let until = std::time::Instant::now() + std::time::Duration::from_secs(5);
    let h3 = loop {
        // A release may reach a shared ledger a moment after the drop.
        match l.hold(hold_of("h3", 6)).await {
            Ok(h) => break h,
            Err(e) if std::time::Instant::now() < until => {
                assert!(matches!(e, LedgerError::BudgetExhausted { .. }), "{e:?}");
                tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            }
            Err(e) => panic!("the released hold still counts: {e:?}"),
        }
    };
    assert_eq!(h3.left, 6);
    // Refusals hold nothing: a closed run, an unknown run.
    drop(h3);
    drop(c3);
    l.close_run("r").await.unwrap();
    let c4 = claim("h4").await;
    assert_eq!(
        l.hold(hold_of("h4", 1)).await.unwrap_err(),
        LedgerError::RunClosed { run_id: "r".into() }
    );
    let mut unknown = hold_of("h4", 1);
    unknown.run_id = "nope".into();
    assert!(matches!(
        l.hold(unknown).await.unwrap_err(),
        LedgerError::NotFound(_)
    ));
    drop(c4);
    let a = l.account("a").await.unwrap().unwrap();
    assert_eq!(a.spent, 10);
}
