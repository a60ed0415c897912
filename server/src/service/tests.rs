//! Fixtures shared by the service's unit tests, and the tests that span several operation groups.

use std::sync::Arc;

use super::*;
use crate::catalog::Catalog;
use crate::config::ServerConfig;
use crate::error::ServiceError;
use crate::ledger::SqliteLedger;

pub(super) async fn service(dir: &std::path::Path) -> Service {
    let config = ServerConfig::with_data_dir(dir);
    let catalog = Catalog::builtin(Some(&["cartpole".to_string()])).unwrap();
    let ledger = Arc::new(SqliteLedger::open(&config.ledger_path(), 64).unwrap());
    Service::new(config, catalog, ledger, "admin-key-for-tests")
}

pub(super) async fn account(s: &Service, name: &str, budget: u64) -> (Caller, String) {
    let created = s
        .create_account(
            &Caller::Admin,
            NewAccountParams {
                name: name.into(),
                budget,
                ..Default::default()
            },
        )
        .await
        .unwrap();
    let caller = s
        .authenticate(Some(&format!("Bearer {}", created.api_key)))
        .await
        .unwrap();
    (caller, created.account.account_id)
}

/// A run of `caller` on the cartpole expert, with no cap.
pub(super) async fn cartpole_run(s: &Service, caller: &Caller) -> RunView {
    s.open_run(
        caller,
        OpenRun {
            expert: "cartpole".into(),
            ..Default::default()
        },
    )
    .await
    .unwrap()
}

pub(super) fn params(run_id: &str, key: &str, n: usize) -> AnnotateParams {
    AnnotateParams {
        run_id: run_id.into(),
        idempotency_key: key.into(),
        states: vec![vec![0.01, 0.0, 0.02, 0.0]; n],
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_queries_come_from_the_ledger_and_respect_ownership() {
    let dir = tempfile::tempdir().unwrap();
    let s = service(dir.path()).await;
    let (alice, alice_id) = account(&s, "alice", 1_000).await;
    let (bob, bob_id) = account(&s, "bob", 1_000).await;
    let run = s
        .open_run(
            &alice,
            OpenRun {
                expert: "cartpole".into(),
                label: "dash".into(),
                ..Default::default()
            },
        )
        .await
        .unwrap();
    for i in 0..5 {
        s.annotate(&alice, params(&run.run_id, &format!("k{i}"), i + 1))
            .await
            .unwrap();
    }
    let demo = s
        .demonstrate(
            &alice,
            DemonstrateParams {
                run_id: run.run_id.clone(),
                idempotency_key: "d".into(),
                episodes: 3,
                seed: 5,
                mode: DemoMode::OneStatePerEpisode,
            },
        )
        .await
        .unwrap();
    assert_eq!(demo.charged, 3);

    let sum = s.account_summary(&alice, &alice_id).await.unwrap();
    assert_eq!(sum.usage.interactive_count, 15);
    assert_eq!(sum.usage.offline_count, 3);
    assert_eq!(sum.usage.spent, 18);
    assert_eq!(sum.usage.remaining, 982);
    assert_eq!((sum.run_count, sum.open_runs), (1, 1));
    assert_eq!(sum.account.spent, 18);

    let runs = s.list_runs(&Caller::Admin, &alice_id).await.unwrap();
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0].usage.spent, 18);
    assert_eq!(runs[0].label, "dash");
    let summary = s.run_summary(&alice, &run.run_id).await.unwrap();
    assert_eq!(
        (summary.expert.as_str(), summary.environment.as_str()),
        ("cartpole", "cartpole")
    );

    let series = s
        .spending_series(
            &alice,
            SeriesQuery {
                bucket_ms: Some(3_600_000),
                ..Default::default()
            },
        )
        .await
        .unwrap();
    let total: u64 = series.buckets.iter().map(|b| b.spent).sum();
    assert_eq!(total, 18);
    assert_eq!(series.buckets.last().unwrap().cumulative, 18);

    let mut after = None;
    let mut seen = 0;
    loop {
        let page = s
            .ledger_entries(
                &alice,
                &run.run_id,
                PageQuery {
                    after,
                    limit: Some(4),
                },
            )
            .await
            .unwrap();
        assert!(page.entries.len() <= 4);
        seen += page.entries.len();
        match page.next_after {
            Some(a) => after = Some(a),
            None => break,
        }
    }
    assert_eq!(seen, 6);

    // Bob sees none of it; the admin sees all of it.
    for e in [
        s.account_summary(&bob, &alice_id).await.err(),
        s.run_summary(&bob, &run.run_id).await.err(),
        s.ledger_entries(&bob, &run.run_id, PageQuery::default())
            .await
            .err(),
        s.spending_series(
            &bob,
            SeriesQuery {
                run_id: Some(run.run_id.clone()),
                ..Default::default()
            },
        )
        .await
        .err(),
    ] {
        assert!(
            matches!(e, Some(ServiceError::PermissionDenied(_))),
            "{e:?}"
        );
    }
    assert_eq!(
        s.account_summary(&bob, &bob_id).await.unwrap().usage.spent,
        0
    );
    assert!(s.account_summary(&Caller::Admin, &alice_id).await.is_ok());
    assert!(matches!(
        s.spending_series(&Caller::Admin, SeriesQuery::default())
            .await,
        Err(ServiceError::InvalidArgument(_))
    ));
    assert!(matches!(
        s.ledger_entries(
            &alice,
            &run.run_id,
            PageQuery {
                after: None,
                limit: Some(0)
            }
        )
        .await,
        Err(ServiceError::InvalidArgument(_))
    ));
    assert!(matches!(
        s.top_up(&alice, &alice_id, 5, "t").await,
        Err(ServiceError::PermissionDenied(_))
    ));
    assert!(matches!(
        s.annotate(&Caller::Admin, params(&run.run_id, "x", 1))
            .await,
        Err(ServiceError::PermissionDenied(_))
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_label_that_is_not_an_action_is_refused_and_never_charged() {
    let dir = tempfile::tempdir().unwrap();
    let config = ServerConfig::with_data_dir(dir.path());
    let catalog = Catalog::builtin(Some(&["ant-bullet".to_string()])).unwrap();
    let ledger = Arc::new(SqliteLedger::open(&config.ledger_path(), 64).unwrap());
    let s = Service::new(config, catalog, ledger, "admin-key-for-tests");
    let expert = s.catalog_ref().expert("ant-bullet").unwrap().expert.clone();
    let (low, high) = match expert.observation_space() {
        stagger_core::Space::Box { low, high } => (low.clone(), high.clone()),
        other => panic!("ant-bullet observes a box, not {other:?}"),
    };
    let dim = low.len();
    // Most of its observation space is unbounded, so states of magnitude near f32::MAX there are
    // valid inputs; on some of them the network's answer is not finite.
    let bounded = |j: usize| low[j].is_finite() && high[j].is_finite();
    let extreme: Vec<Vec<f32>> = (0..32u32)
        .map(|i| {
            (0..dim)
                .map(|j| match (bounded(j), (i >> (j % 5)) & 1 == 1) {
                    (true, _) => (low[j] + high[j]) / 2.0,
                    (false, true) => 3.4e38,
                    (false, false) => -3.4e38,
                })
                .collect()
        })
        .collect();
    let bad = extreme
        .iter()
        .find(|x| expert.action_space().check_action(&expert.act(x)).is_err())
        .expect("some extreme state gives an invalid action")
        .clone();
    let good: Vec<f32> = (0..dim)
        .map(|j| {
            if bounded(j) {
                (low[j] + high[j]) / 2.0
            } else {
                0.0
            }
        })
        .collect();
    assert!(
        expert
            .action_space()
            .check_action(&expert.act(&good))
            .is_ok()
    );

    let (caller, _) = account(&s, "a", 100).await;
    let run = s
        .open_run(
            &caller,
            OpenRun {
                expert: "ant-bullet".into(),
                ..Default::default()
            },
        )
        .await
        .unwrap();
    let ask = |key: &str, states: Vec<Vec<f32>>| AnnotateParams {
        run_id: run.run_id.clone(),
        idempotency_key: key.into(),
        states,
    };
    let e = s
        .annotate(&caller, ask("k", vec![good.clone(), bad.clone()]))
        .await
        .unwrap_err();
    assert!(
        matches!(&e, ServiceError::InvalidArgument(m) if m.contains("state 1")),
        "{e:?}"
    );
    let usage = s.usage(&caller, Some(&run.run_id)).await.unwrap();
    assert_eq!((usage.spent, usage.interactive_count), (0, 0));
    // Nothing was stored under the key either: it is free for a request the expert can label.
    let a = s
        .annotate(&caller, ask("k", vec![good.clone()]))
        .await
        .unwrap();
    assert_eq!((a.charged, a.replayed), (1, false));
    let again = s.annotate(&caller, ask("k", vec![good])).await.unwrap();
    assert_eq!(
        (again.charged, again.replayed, again.actions),
        (1, true, a.actions)
    );
    assert_eq!(s.usage(&caller, None).await.unwrap().spent, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_demonstration_the_budget_cannot_pay_is_refused_before_any_rollout() {
    let dir = tempfile::tempdir().unwrap();
    let s = service(dir.path()).await;
    let (caller, _) = account(&s, "a", 10).await;
    let run = cartpole_run(&s, &caller).await;
    let demo = |key: &str, episodes: u32, mode: DemoMode| DemonstrateParams {
        run_id: run.run_id.clone(),
        idempotency_key: key.into(),
        episodes,
        seed: 3,
        mode,
    };
    // 11 episodes deliver at least 11 states: more than the 10 credits left. The refusal names
    // that least cost, not what a rollout would have delivered (cartpole's expert lasts 500 steps),
    // so it came before any rollout.
    let e = s
        .demonstrate(&caller, demo("big", 11, DemoMode::Full))
        .await
        .unwrap_err();
    assert_eq!(
        e,
        ServiceError::BudgetExhausted {
            scope: "account",
            remaining: 10,
            requested: 11
        }
    );
    // One that can pay is charged what it delivers; its key still replays once the budget is gone.
    let first = s
        .demonstrate(&caller, demo("ok", 10, DemoMode::OneStatePerEpisode))
        .await
        .unwrap();
    assert_eq!((first.charged, first.replayed), (10, false));
    assert_eq!(s.usage(&caller, None).await.unwrap().remaining, 0);
    let again = s
        .demonstrate(&caller, demo("ok", 10, DemoMode::OneStatePerEpisode))
        .await
        .unwrap();
    assert_eq!((again.charged, again.replayed), (10, true));
    assert_eq!(again.trajectories.len(), first.trajectories.len());
    let e = s
        .demonstrate(&caller, demo("more", 1, DemoMode::Full))
        .await
        .unwrap_err();
    assert!(
        matches!(e, ServiceError::BudgetExhausted { requested: 1, .. }),
        "{e:?}"
    );
    assert_eq!(s.usage(&caller, None).await.unwrap().spent, 10);
}
