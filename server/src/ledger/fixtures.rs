//! Records the ledger tests of both backends build on.

use stagger_core::AnnotationKind;

use super::{ChargeOutcome, ChargeRequest, Ledger, LedgerError, NewAccount, RunRecord, Scope};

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
