//! Records the ledger tests of both backends build on.

use stagger_core::AnnotationKind;

use super::{ChargeRequest, NewAccount, RunRecord};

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
