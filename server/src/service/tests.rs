//! Fixtures shared by the service's unit tests, and the tests that span several operation groups.

use std::sync::Arc;

use super::*;
use crate::catalog::Catalog;
use crate::config::ServerConfig;
use crate::error::ServiceError;
use crate::ledger::postgres::{PostgresOptions, ScratchDatabase, tests_use_postgres};
use crate::ledger::{Ledger, PostgresLedger, SqliteLedger};

/// Where a test's ledger lives: a temporary data directory, and a fresh PostgreSQL database when
/// the suite runs on PostgreSQL (`STAGGER_TEST_LEDGER=postgres`). Every service made over one
/// `TestDir` opens the same ledger, as servers restarted on one data directory or replicas on one
/// database do; the database is dropped with the `TestDir`.
pub(super) struct TestDir {
    dir: tempfile::TempDir,
    database: Option<ScratchDatabase>,
}

impl TestDir {
    pub(super) async fn new() -> Self {
        let database = match tests_use_postgres() {
            true => Some(ScratchDatabase::for_tests().await.unwrap()),
            false => None,
        };
        Self {
            dir: tempfile::tempdir().unwrap(),
            database,
        }
    }

    pub(super) fn path(&self) -> &std::path::Path {
        self.dir.path()
    }
}

/// A service over the test suite's ledger.
pub(super) async fn service(dir: &TestDir) -> Service {
    service_with(dir, &["cartpole"], |_| {}).await
}

/// A service serving `experts`, over the ledger in `dir`, with a tuned configuration.
pub(super) async fn service_with(
    dir: &TestDir,
    experts: &[&str],
    tune: impl FnOnce(&mut ServerConfig),
) -> Service {
    let names: Vec<String> = experts.iter().map(|e| e.to_string()).collect();
    service_over(dir, Catalog::builtin(Some(&names)).unwrap(), tune).await
}

/// A service over `catalog`, with a tuned configuration, on the ledger of `dir`.
pub(super) async fn service_over(
    dir: &TestDir,
    catalog: Catalog,
    tune: impl FnOnce(&mut ServerConfig),
) -> Service {
    let mut config = ServerConfig::with_data_dir(dir.path());
    tune(&mut config);
    let ledger: Arc<dyn Ledger> = match &dir.database {
        Some(db) => {
            let options = PostgresOptions {
                max_group: 64,
                ..PostgresOptions::default()
            };
            Arc::new(PostgresLedger::connect(db.url(), options).await.unwrap())
        }
        None => Arc::new(SqliteLedger::open(&config.ledger_path(), 64).unwrap()),
    };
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
    let dir = TestDir::new().await;
    let s = service(&dir).await;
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

    let runs = s
        .list_runs(&Caller::Admin, &alice_id, RunsQuery::default())
        .await
        .unwrap();
    assert_eq!(runs.next_after, None);
    let runs = runs.runs;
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
    let mut seen = Vec::new();
    loop {
        let page = s
            .ledger_entries(
                &alice,
                &run.run_id,
                PageQuery {
                    after,
                    limit: Some(4),
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        assert!(page.entries.len() <= 4);
        assert_eq!(page.next_before, None);
        seen.extend(page.entries.iter().map(|e| e.entry_id));
        match page.next_after {
            Some(a) => after = Some(a),
            None => break,
        }
    }
    assert_eq!(seen.len(), 6);
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");

    // Newest first, paged back in time: the same entries in the reverse order.
    let mut before = None;
    let mut newest = Vec::new();
    loop {
        let page = s
            .ledger_entries(
                &alice,
                &run.run_id,
                PageQuery {
                    before,
                    limit: Some(4),
                    order: EntryOrder::Newest,
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        assert_eq!(page.next_after, None);
        newest.extend(page.entries.iter().map(|e| e.entry_id));
        match page.next_before {
            Some(b) => before = Some(b),
            None => break,
        }
    }
    seen.reverse();
    assert_eq!(newest, seen);
    // The other order's cursor is where the pages end: both bounds hold in either order, and the
    // pages stop at the bound (pages of 2 over the 4 entries between the oldest and the newest).
    let mut ids = newest.clone();
    ids.sort();
    let (low, high) = (ids[0], ids[5]);
    for order in [EntryOrder::Oldest, EntryOrder::Newest] {
        let (mut after, mut before) = (Some(low), Some(high));
        let mut got = Vec::new();
        loop {
            let page = s
                .ledger_entries(
                    &alice,
                    &run.run_id,
                    PageQuery {
                        after,
                        before,
                        order,
                        limit: Some(2),
                    },
                )
                .await
                .unwrap();
            got.extend(page.entries.iter().map(|e| e.entry_id));
            match (order, page.next_after, page.next_before) {
                (EntryOrder::Oldest, Some(a), None) => after = Some(a),
                (EntryOrder::Newest, None, Some(b)) => before = Some(b),
                (_, None, None) => break,
                other => panic!("{other:?}"),
            }
        }
        if order == EntryOrder::Newest {
            got.reverse();
        }
        assert_eq!(got, ids[1..5], "{order:?}");
    }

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
                limit: Some(0),
                ..Default::default()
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

/// Ant's real expert, except that it answers a non-finite torque on states whose first number is
/// at least 1e30. The built-in MLP experts cannot give such an answer on a finite state any more
/// (their fixed-order fused multiply-adds never form `inf - inf`, and tanh bounds what follows);
/// an expert of another kind can, and the server must refuse its answer.
struct NonFiniteOnHugeStates(Arc<dyn stagger_core::Expert>);

impl stagger_core::Expert for NonFiniteOnHugeStates {
    fn observation_space(&self) -> &stagger_core::Space {
        self.0.observation_space()
    }
    fn action_space(&self) -> &stagger_core::Space {
        self.0.action_space()
    }
    fn act(&self, obs: &[f32]) -> stagger_core::Action {
        match self.0.act(obs) {
            stagger_core::Action::Continuous(mut v) if obs[0] >= 1e30 => {
                v[0] = f32::NAN;
                stagger_core::Action::Continuous(v)
            }
            a => a,
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_label_that_is_not_an_action_is_refused_and_never_charged() {
    let dir = TestDir::new().await;
    let real = stagger_core::registry::make_expert("ant-bullet").unwrap();
    let expert: Arc<dyn stagger_core::Expert> = Arc::new(NonFiniteOnHugeStates(real.clone()));
    let catalog = Catalog::new().with_expert(crate::catalog::ExpertSpec::new(
        "ant-bullet",
        None,
        "ant's expert, non-finite on huge states",
        expert.clone(),
    ));
    let s = service_over(&dir, catalog, |_| {}).await;
    let (low, high) = match expert.observation_space() {
        stagger_core::Space::Box { low, high } => (low.clone(), high.clone()),
        other => panic!("ant-bullet observes a box, not {other:?}"),
    };
    let dim = low.len();
    let bounded = |j: usize| low[j].is_finite() && high[j].is_finite();
    assert!(!bounded(0), "ant's first observation is unbounded");
    // A valid, huge state: the real expert still answers an action on it (the new kernel's answer
    // stays finite), the faulty one does not.
    let bad: Vec<f32> = (0..dim)
        .map(|j| {
            if bounded(j) {
                (low[j] + high[j]) / 2.0
            } else {
                3.4e38
            }
        })
        .collect();
    assert!(real.action_space().check_action(&real.act(&bad)).is_ok());
    assert!(
        expert
            .action_space()
            .check_action(&expert.act(&bad))
            .is_err()
    );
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
    let dir = TestDir::new().await;
    let s = service(&dir).await;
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_demonstration_stops_as_soon_as_it_delivers_more_than_is_left() {
    let dir = TestDir::new().await;
    let s = service(&dir).await;
    let (caller, _) = account(&s, "a", 100).await;
    let run = cartpole_run(&s, &caller).await;
    let demo = |key: &str, episodes: u32| DemonstrateParams {
        run_id: run.run_id.clone(),
        idempotency_key: key.into(),
        episodes,
        seed: 3,
        mode: DemoMode::Full,
    };
    // Ten cartpole episodes deliver 5000 states; 100 credits pass the least-cost check (10) but
    // pay for 100 states. The rollout stops at the 101st, which the refusal names.
    let e = s.demonstrate(&caller, demo("big", 10)).await.unwrap_err();
    assert_eq!(
        e,
        ServiceError::BudgetExhausted {
            scope: "account",
            remaining: 100,
            requested: 101
        }
    );
    assert_eq!(s.usage(&caller, None).await.unwrap().spent, 0);
    // The run's cap binds the same way, and names its scope.
    let capped = s
        .open_run(
            &caller,
            OpenRun {
                expert: "cartpole".into(),
                budget_cap: Some(30),
                ..Default::default()
            },
        )
        .await
        .unwrap();
    let e = s
        .demonstrate(
            &caller,
            DemonstrateParams {
                run_id: capped.run_id.clone(),
                ..demo("capped", 1)
            },
        )
        .await
        .unwrap_err();
    assert!(
        matches!(
            e,
            ServiceError::BudgetExhausted {
                scope: "run",
                remaining: 30,
                requested: 31
            }
        ),
        "{e:?}"
    );
    // A replay regenerates the whole demonstration whatever is left.
    s.top_up(&Caller::Admin, &account_id_of(&caller), 400, "more")
        .await
        .unwrap();
    let first = s.demonstrate(&caller, demo("one", 1)).await.unwrap();
    let states = first.trajectories[0].steps.len() as u64;
    assert_eq!((first.charged, first.replayed), (states, false));
    let left = s.usage(&caller, None).await.unwrap().remaining;
    if left > 0 {
        s.annotate(&caller, params(&run.run_id, "rest", left as usize))
            .await
            .unwrap();
    }
    assert_eq!(s.usage(&caller, None).await.unwrap().remaining, 0);
    let again = s.demonstrate(&caller, demo("one", 1)).await.unwrap();
    assert_eq!((again.charged, again.replayed), (states, true));
    assert_eq!(again.trajectories[0].steps, first.trajectories[0].steps);
}

fn account_id_of(caller: &Caller) -> String {
    match caller {
        Caller::Account(id) => id.clone(),
        Caller::Admin => panic!("the admin has no account"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_account_with_its_demonstration_slots_in_use_is_refused_without_a_charge() {
    let dir = TestDir::new().await;
    let s = service_with(&dir, &["cartpole"], |c| c.limits.max_demos_per_account = 1).await;
    let (caller, account_id) = account(&s, "a", 10_000).await;
    let (other, _) = account(&s, "b", 10_000).await;
    let run = cartpole_run(&s, &caller).await;
    let other_run = cartpole_run(&s, &other).await;
    let demo = |run_id: &str| DemonstrateParams {
        run_id: run_id.into(),
        idempotency_key: "k".into(),
        episodes: 1,
        seed: 3,
        mode: DemoMode::OneStatePerEpisode,
    };
    let slot = s.admission.enter_demo(&account_id).unwrap();
    let e = s.demonstrate(&caller, demo(&run.run_id)).await.unwrap_err();
    assert!(
        matches!(&e, ServiceError::RateLimited { retry_after_ms, .. } if *retry_after_ms > 0),
        "{e:?}"
    );
    assert_eq!(e.category().as_str(), "rate_limited");
    // Another account is not held up, and the slot frees when the demonstration ends.
    s.demonstrate(&other, demo(&other_run.run_id))
        .await
        .unwrap();
    drop(slot);
    let d = s.demonstrate(&caller, demo(&run.run_id)).await.unwrap();
    assert_eq!((d.charged, d.replayed), (1, false));
    assert_eq!(s.admission.demos_of(&account_id), 0);
    assert_eq!(s.usage(&caller, None).await.unwrap().spent, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_request_rate_of_an_account_is_limited_and_the_admin_is_not() {
    let dir = TestDir::new().await;
    let s = service_with(&dir, &["cartpole"], |c| {
        c.limits.rate_per_sec = 1;
        c.limits.rate_burst = 3;
    })
    .await;
    let created = s
        .create_account(
            &Caller::Admin,
            NewAccountParams {
                name: "a".into(),
                budget: 10,
                ..Default::default()
            },
        )
        .await
        .unwrap();
    let bearer = format!("Bearer {}", created.api_key);
    for _ in 0..3 {
        s.authenticate(Some(&bearer)).await.unwrap();
    }
    let e = s.authenticate(Some(&bearer)).await.unwrap_err();
    let ServiceError::RateLimited { retry_after_ms, .. } = e else {
        panic!("the fourth call of a burst of three passed: {e:?}");
    };
    assert!((1..=1000).contains(&retry_after_ms), "{retry_after_ms}");
    for _ in 0..100 {
        s.authenticate(Some("Bearer admin-key-for-tests"))
            .await
            .unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_minus_zero_and_a_zero_are_the_same_payload() {
    let dir = TestDir::new().await;
    let s = service(&dir).await;
    let (caller, _) = account(&s, "a", 100).await;
    let run = cartpole_run(&s, &caller).await;
    let ask = |x: f32| AnnotateParams {
        run_id: run.run_id.clone(),
        idempotency_key: "k".into(),
        states: vec![vec![x, 0.0, 0.02, 0.0]],
    };
    let first = s.annotate(&caller, ask(0.0)).await.unwrap();
    let again = s.annotate(&caller, ask(-0.0)).await.unwrap();
    assert_eq!((again.replayed, again.actions), (true, first.actions));
    // A different number is still a different payload.
    assert_eq!(
        s.annotate(&caller, ask(1e-30)).await.unwrap_err(),
        ServiceError::IdempotencyMismatch { key: "k".into() }
    );
    assert_eq!(s.usage(&caller, None).await.unwrap().spent, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn labels_replay_after_their_expert_is_no_longer_served() {
    let dir = TestDir::new().await;
    let (caller, run_id, first) = {
        let s = service(&dir).await;
        let (caller, _) = account(&s, "a", 100).await;
        let run = cartpole_run(&s, &caller).await;
        let first = s
            .annotate(&caller, params(&run.run_id, "k", 3))
            .await
            .unwrap();
        s.ledger().shutdown().await;
        (caller, run.run_id, first)
    };
    // The same ledger, served by a server without the cartpole expert.
    let s = service_with(&dir, &["acrobot"], |_| {}).await;
    let again = s.annotate(&caller, params(&run_id, "k", 3)).await.unwrap();
    assert_eq!(
        (again.replayed, again.charged, &again.actions),
        (true, first.charged, &first.actions)
    );
    assert_eq!(
        s.annotate(&caller, params(&run_id, "k", 2))
            .await
            .unwrap_err(),
        ServiceError::IdempotencyMismatch { key: "k".into() }
    );
    // A new key is not served, and a demonstration (which a replay rolls out again) says why.
    let e = s
        .annotate(&caller, params(&run_id, "new", 3))
        .await
        .unwrap_err();
    assert_eq!(e.category().as_str(), "unavailable", "{e:?}");
    let e = s
        .demonstrate(
            &caller,
            DemonstrateParams {
                run_id: run_id.clone(),
                idempotency_key: "d".into(),
                episodes: 1,
                seed: 1,
                mode: DemoMode::Full,
            },
        )
        .await
        .unwrap_err();
    assert!(
        matches!(&e, ServiceError::Unavailable(m) if m.contains("rolled out again")),
        "{e:?}"
    );
    assert_eq!(s.usage(&caller, None).await.unwrap().spent, first.charged);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_top_up_keyed_initial_is_an_ordinary_top_up() {
    let dir = TestDir::new().await;
    let s = service(&dir).await;
    let (_, account_id) = account(&s, "a", 100).await;
    // The same amount as the initial budget, under the key the initial budget once used.
    let a = s
        .top_up(&Caller::Admin, &account_id, 100, "initial")
        .await
        .unwrap();
    assert_eq!(a.budget, 200);
    let a = s
        .top_up(&Caller::Admin, &account_id, 100, "initial")
        .await
        .unwrap();
    assert_eq!(a.budget, 200, "a retry is applied once");
    let e = s
        .top_up(&Caller::Admin, &account_id, 7, "initial")
        .await
        .unwrap_err();
    assert_eq!(e.category().as_str(), "idempotency_mismatch");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_runs_of_an_account_come_in_pages() {
    let dir = TestDir::new().await;
    let s = service(&dir).await;
    let (alice, alice_id) = account(&s, "alice", 100).await;
    let (bob, bob_id) = account(&s, "bob", 100).await;
    let mut opened = Vec::new();
    for _ in 0..5 {
        opened.push(cartpole_run(&s, &alice).await.run_id);
    }
    let bobs = cartpole_run(&s, &bob).await.run_id;
    let page = |after: Option<String>, limit: Option<u32>| RunsQuery { after, limit };
    let mut seen = Vec::new();
    let mut after = None;
    loop {
        let p = s
            .list_runs(&alice, &alice_id, page(after.clone(), Some(2)))
            .await
            .unwrap();
        assert!(p.runs.len() <= 2);
        seen.extend(p.runs.into_iter().map(|r| r.run_id));
        match p.next_after {
            Some(next) => after = Some(next),
            None => break,
        }
    }
    let all = s
        .list_runs(&Caller::Admin, &alice_id, page(None, None))
        .await
        .unwrap();
    assert_eq!((all.runs.len(), all.next_after), (5, None));
    // The pages follow the one order of the listing (creation time, then run id for runs opened
    // in the same millisecond), each run once.
    let listed: Vec<String> = all.runs.iter().map(|r| r.run_id.clone()).collect();
    assert_eq!(seen, listed);
    let (mut seen, mut opened) = (seen, opened);
    seen.sort();
    opened.sort();
    assert_eq!(seen, opened);
    for (bad, category) in [
        // A cursor names a run of the account: another account's, or none, names nothing here.
        (page(Some(bobs.clone()), None), "not_found"),
        (page(Some("run_nope".into()), None), "not_found"),
        (page(None, Some(0)), "invalid_argument"),
        (page(None, Some(1001)), "invalid_argument"),
    ] {
        let e = s
            .list_runs(&alice, &alice_id, bad.clone())
            .await
            .unwrap_err();
        assert_eq!(e.category().as_str(), category, "{bad:?}");
    }
    assert!(matches!(
        s.list_runs(&alice, &bob_id, page(None, None)).await,
        Err(ServiceError::PermissionDenied(_))
    ));
    let sum = s.account_summary(&alice, &alice_id).await.unwrap();
    assert_eq!((sum.run_count, sum.open_runs), (5, 5));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_expert_without_an_environment_cannot_demonstrate_and_charges_nothing() {
    // Every built-in expert has an environment now; one served without (a file the operator loaded,
    // say) labels submitted states only.
    let dir = TestDir::new().await;
    let expert = stagger_core::registry::make_expert("cartpole").unwrap();
    let catalog = Catalog::new().with_expert(crate::catalog::ExpertSpec::new(
        "solo",
        None,
        "an expert with no environment",
        expert,
    ));
    let s = service_over(&dir, catalog, |_| {}).await;
    let (caller, _) = account(&s, "a", 100).await;
    let run = s
        .open_run(
            &caller,
            OpenRun {
                expert: "solo".into(),
                ..Default::default()
            },
        )
        .await
        .unwrap();
    let e = s
        .demonstrate(
            &caller,
            DemonstrateParams {
                run_id: run.run_id.clone(),
                idempotency_key: "d".into(),
                episodes: 1,
                seed: 0,
                mode: DemoMode::Full,
            },
        )
        .await
        .unwrap_err();
    assert!(
        matches!(&e, ServiceError::InvalidArgument(m) if m.contains("no environment")),
        "{e:?}"
    );
    assert_eq!(s.usage(&caller, None).await.unwrap().spent, 0);
}
