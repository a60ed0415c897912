//! The PostgreSQL ledger against a real server: a fresh scratch database per test.

use std::sync::Arc;

use super::scratch::to_url;
use super::*;
use crate::ledger::fixtures::{account, charge, check_charge_contract, check_hold_contract, run};

/// Another ledger (a replica) on `db`.
async fn connect(db: &ScratchDatabase) -> PostgresLedger {
    PostgresLedger::connect(db.url(), PostgresOptions::default())
        .await
        .unwrap()
}

async fn fresh() -> (ScratchDatabase, PostgresLedger) {
    let db = ScratchDatabase::for_tests().await.unwrap();
    let l = connect(&db).await;
    (db, l)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn charges_are_atomic_idempotent_and_survive_reconnecting() {
    let (db, l) = fresh().await;
    check_charge_contract(&l).await;
    drop(l);
    // The refusals of the PostgreSQL function that the contract does not reach.
    let l = connect(&db).await;
    assert_eq!(
        l.charge(charge("nope", "a", "k4", 1, 13))
            .await
            .unwrap_err(),
        LedgerError::NotFound("run nope".into())
    );
    l.close_run("r").await.unwrap();
    assert_eq!(
        l.charge(charge("r", "a", "k5", 1, 14)).await.unwrap_err(),
        LedgerError::RunClosed { run_id: "r".into() }
    );
    drop(l);
    let l = connect(&db).await;
    let t = l.totals(Scope::Run("r".into())).await.unwrap();
    assert_eq!((t.interactive_count, t.interactive_cost), (3, 6));
    assert_eq!(l.account("a").await.unwrap().unwrap().spent, 6);
    assert_eq!(l.run("r").await.unwrap().unwrap().spent, 6);
    // A closed run still replays its keys.
    assert!(matches!(
        l.charge(charge("r", "a", "k1", 3, 15)).await.unwrap(),
        ChargeOutcome::Replayed(_)
    ));
    let entries = l.entries("r", 0, 10).await.unwrap();
    assert_eq!(entries.len(), 1);
    assert_eq!(entries[0].idempotency_key, "k1");
    let series = l
        .series(Scope::Account("a".into()), 5, 0, 100)
        .await
        .unwrap();
    assert_eq!(series.len(), 1);
    assert_eq!(series[0].start_ms, 10);
    assert_eq!(series[0].totals.interactive_cost, 6);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_racing_for_the_last_credits_never_overspend() {
    let (db, a) = fresh().await;
    let b = connect(&db).await;
    let replicas = [Arc::new(a), Arc::new(b)];
    replicas[0]
        .create_account(account("acc", 1_000))
        .await
        .unwrap();
    replicas[0]
        .open_run(run("r", "acc", Some(500)))
        .await
        .unwrap();
    replicas[1].open_run(run("r2", "acc", None)).await.unwrap();
    let mut tasks = Vec::new();
    for i in 0..600 {
        let l = replicas[i % 2].clone();
        let run = if i % 3 == 0 { "r2" } else { "r" };
        tasks.push(tokio::spawn(async move {
            l.charge(charge(run, "acc", &format!("k{i}"), 3, i as i64))
                .await
        }));
    }
    let mut granted = 0;
    for t in tasks {
        match t.await.unwrap() {
            Ok(ChargeOutcome::Charged { amount, .. }) => granted += amount,
            Err(LedgerError::BudgetExhausted { .. }) => {}
            other => panic!("unexpected {other:?}"),
        }
    }
    // 6 credits a charge: the account's 1000 leave at most 166 charges (996 credits).
    assert!(granted <= 1_000 && granted > 1_000 - 6, "granted {granted}");
    let r = replicas[1].run("r").await.unwrap().unwrap();
    assert!(r.spent <= 500);
    let t = replicas[1]
        .totals(Scope::Account("acc".into()))
        .await
        .unwrap();
    assert_eq!(t.spent(), granted);
    assert_eq!(
        replicas[0].account("acc").await.unwrap().unwrap().spent,
        granted
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_key_is_charged_once_whichever_replicas_race_with_it() {
    let (db, a) = fresh().await;
    let b = connect(&db).await;
    let replicas = [Arc::new(a), Arc::new(b)];
    replicas[0]
        .create_account(account("acc", 10_000))
        .await
        .unwrap();
    replicas[0].open_run(run("r", "acc", None)).await.unwrap();
    // Every key sent to both replicas at once, 100 times.
    let mut tasks = Vec::new();
    for i in 0..200 {
        let l = replicas[i % 2].clone();
        tasks.push(tokio::spawn(async move {
            l.charge(charge("r", "acc", &format!("k{}", i / 2), 1, 0))
                .await
                .unwrap()
        }));
    }
    let mut charged = 0;
    for t in tasks {
        if let ChargeOutcome::Charged { .. } = t.await.unwrap() {
            charged += 1;
        }
    }
    assert_eq!(charged, 100);
    assert_eq!(
        replicas[1].account("acc").await.unwrap().unwrap().spent,
        200
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_claim_holds_a_key_on_every_replica_until_released_or_its_holder_is_gone() {
    let (db, a) = fresh().await;
    let b = connect(&db).await;
    let claim = a.claim_key("acc", "k").await.unwrap().expect("free");
    assert!(b.claim_key("acc", "k").await.unwrap().is_none());
    // Another account's key of the same name is another key.
    let other = b.claim_key("acc2", "k").await.unwrap().expect("free");
    drop(claim);
    // The release travels on a's claims connection; b sees the key free once it lands.
    let mut taken = None;
    for _ in 0..100 {
        taken = b.claim_key("acc", "k").await.unwrap();
        if taken.is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let taken = taken.expect("released");
    assert!(a.claim_key("acc", "k").await.unwrap().is_none());
    // b goes away without releasing: its claims connection closes, and its claims are stale.
    std::mem::forget(taken);
    std::mem::forget(other);
    b.shutdown().await;
    drop(b);
    let mut retaken = None;
    for _ in 0..200 {
        retaken = a.claim_key("acc", "k").await.unwrap();
        if retaken.is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(retaken.is_some(), "a dead holder's claim is taken over");
    // A charge releases its key's claim, whatever it decides.
    a.create_account(account("acc", 10)).await.unwrap();
    a.open_run(run("r", "acc", None)).await.unwrap();
    let c = a.claim_key("acc", "k2").await.unwrap().unwrap();
    a.charge(charge("r", "acc", "k2", 1, 0)).await.unwrap();
    c.settled();
    let c = connect(&db).await;
    assert!(c.claim_key("acc", "k2").await.unwrap().is_some());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_starting_together_migrate_once_and_a_newer_schema_is_refused() {
    let db = ScratchDatabase::for_tests().await.unwrap();
    let (a, b, c) = tokio::join!(
        PostgresLedger::connect(db.url(), PostgresOptions::default()),
        PostgresLedger::connect(db.url(), PostgresOptions::default()),
        PostgresLedger::connect(db.url(), PostgresOptions::default()),
    );
    let a = a.unwrap();
    b.unwrap();
    c.unwrap();
    let conn = a.conn().await.unwrap();
    let n: i64 = conn
        .query_one("SELECT count(*) FROM refinery_schema_history", &[])
        .await
        .unwrap()
        .get(0);
    assert_eq!(n, VERSION as i64);
    conn.execute(
        "INSERT INTO refinery_schema_history (version, name, applied_on, checksum) \
         VALUES ($1, 'from_the_future', '2030-01-01', '0')",
        &[&(VERSION + 1)],
    )
    .await
    .unwrap();
    drop(conn);
    let e = PostgresLedger::connect(db.url(), PostgresOptions::default())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&format!("schema version {}", VERSION + 1)) && e.contains("newer"),
        "{e}"
    );
}

#[tokio::test]
async fn bad_urls_and_refused_connections_are_clear_errors_at_start() {
    let e = PostgresLedger::connect("postgres://", PostgresOptions::default())
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("names no host"), "{e}");
    let e = PostgresLedger::connect("postgres://host:notaport/db", PostgresOptions::default())
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("not valid"), "{e}");
    // Nothing listens on port 1.
    let e = PostgresLedger::connect(
        "postgres://postgres@127.0.0.1:1/x",
        PostgresOptions::default(),
    )
    .await
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("cannot use the PostgreSQL ledger at 127.0.0.1:1/x"),
        "{e}"
    );
    let server = std::env::var(TEST_SERVER_VAR).unwrap_or_else(|_| DEFAULT_TEST_SERVER.into());
    let mut missing = parse_url(&server).unwrap();
    missing.dbname("stagger_no_such_database");
    let e = PostgresLedger::connect(&to_url(&missing), PostgresOptions::default())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("stagger_no_such_database") && e.contains("does not exist"),
        "{e}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_key_repeated_within_one_group_is_charged_once_and_answered_as_its_retry() {
    let (_db, l) = fresh().await;
    l.create_account(account("a", 1_000)).await.unwrap();
    l.open_run(run("r", "a", Some(8))).await.unwrap();
    // Sent together, so that they share groups: the same key with its payload and with another
    // payload, and a key the run's cap pays once.
    let same = charge("r", "a", "k", 1, 0);
    let mut other = charge("r", "a", "k", 1, 0);
    other.payload_hash = "another".into();
    let big = charge("r", "a", "big", 3, 0);
    let outcomes = futures::future::join_all(
        (0..4)
            .flat_map(|_| [same.clone(), other.clone(), big.clone(), big.clone()])
            .map(|c| l.charge(c)),
    )
    .await;
    let charged = outcomes
        .iter()
        .filter(|o| matches!(o, Ok(ChargeOutcome::Charged { .. })))
        .count();
    // "k" once (2 credits) and "big" once (3 states at price 2: the cap's other 6).
    assert_eq!(charged, 2, "{outcomes:?}");
    for o in &outcomes {
        match o {
            Ok(_) => {}
            Err(LedgerError::IdempotencyMismatch { key }) => assert_eq!(key, "k"),
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(l.run("r").await.unwrap().unwrap().spent, 8);
    assert_eq!(l.entries("r", 0, 10).await.unwrap().len(), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn holds_count_against_other_charges_until_charged_or_released() {
    let (_db, l) = fresh().await;
    check_hold_contract(&l).await;
    let c = l.conn().await.unwrap();
    let held: i64 = c
        .query_one("SELECT coalesce(sum(held), 0)::bigint FROM key_claims", &[])
        .await
        .unwrap()
        .get(0);
    assert_eq!(held, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hold_made_on_one_replica_counts_on_another() {
    let (db, a) = fresh().await;
    let b = connect(&db).await;
    a.create_account(account("a", 10)).await.unwrap();
    a.open_run(run("r", "a", None)).await.unwrap();
    let _claim = a.claim_key("a", "k").await.unwrap().unwrap();
    let _hold = a
        .hold(HoldRequest {
            account_id: "a".into(),
            run_id: "r".into(),
            idempotency_key: "k".into(),
            amount: 8,
        })
        .await
        .unwrap();
    assert_eq!(
        b.charge(charge("r", "a", "other", 2, 1)).await.unwrap_err(),
        LedgerError::BudgetExhausted {
            scope: "account",
            remaining: 2,
            requested: 4
        }
    );
    assert!(matches!(
        b.charge(charge("r", "a", "fits", 1, 2)).await.unwrap(),
        ChargeOutcome::Charged { amount: 2, .. }
    ));
}
