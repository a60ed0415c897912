//! A sampled expert (`kind = "sampled"`, the papers' "noisy expert") served by a real server: its
//! labels are draws from the zoo model's Gaussian, not its mean; a retry under the same key replays
//! the same labels and charges nothing, also after a restart; another key draws other labels; a
//! demonstration replays the same trajectories; and the tables that cannot work are refused at
//! start with their reason.

use stagger_proto::v1 as pb;
use stagger_server::config::{DeclaredExpert, ExpertSource};
use stagger_server::{LocalServer, ServerConfig};

use crate::harness::{TestServer, annotate, catalog_entry, demo_request, open_run_of, usage};

fn sampled(name: &str, of: &str) -> DeclaredExpert {
    DeclaredExpert {
        name: name.into(),
        environment: None,
        description: None,
        observation_space: None,
        action_space: None,
        source: ExpertSource::Sampled { of: of.into() },
    }
}

/// `n` pendulum states where the expert's mean torque is well inside its bounds of +-2.
fn pendulum_states(n: usize) -> Vec<Vec<f32>> {
    let expert = stagger_core::registry::make_expert("pendulum").unwrap();
    (0..10_000)
        .map(|i| {
            let theta = 2.0 * (i as f32 / 10_000.0) - 1.0;
            vec![theta.cos(), theta.sin(), 0.0]
        })
        .filter(|s| match expert.act(s) {
            stagger_core::Action::Continuous(m) => m[0].abs() < 1.0,
            _ => false,
        })
        .step_by(7)
        .take(n)
        .collect()
}

fn values(actions: &[pb::Action]) -> Vec<f32> {
    actions
        .iter()
        .map(|a| match &a.kind {
            Some(pb::action::Kind::Continuous(c)) => c.values[0],
            other => panic!("not a continuous action: {other:?}"),
        })
        .collect()
}

async fn demo_actions(c: &mut crate::harness::Client, run: &str, key: &str) -> Vec<f32> {
    let mut stream = c
        .demonstrate(demo_request(run, key, 1, 11))
        .await
        .expect("demonstrate")
        .into_inner();
    let mut out = Vec::new();
    while let Some(t) = stream.message().await.expect("a trajectory") {
        for s in t.steps {
            out.extend(values(&[s.action.expect("an action")]));
        }
    }
    out
}

#[tokio::test]
async fn sampled_labels_are_draws_that_replay_under_their_key() {
    let mut ts = TestServer::start_with(|c| {
        c.declared_experts = vec![
            sampled("pendulum-sampled", "pendulum"),
            sampled("hopper-sampled", "hopper-bullet"),
        ];
        c.prices.offline = 1;
        c.prices.interactive = 2;
    })
    .await;
    let (_, key) = ts.account("noisy", 100_000).await;
    let mut c = ts.client(Some(&key)).await;
    let entry = catalog_entry(&mut c, "pendulum-sampled").await;
    assert_eq!(entry.environment, "pendulum", "the built-in's environment");
    // A twin in a bridged environment publishes its built-in's verified return (the listing
    // above did not wait for 20 Hopper episodes through the bridge).
    let hopper = catalog_entry(&mut c, "hopper-sampled").await;
    let verified = stagger_core::registry::experts()
        .into_iter()
        .find(|e| e.name == "hopper-bullet")
        .and_then(|e| e.verified_return);
    assert!(verified.is_some());
    assert_eq!(hopper.reference_return, verified);
    let run = open_run_of(&mut c, "pendulum-sampled").await;
    let states = pendulum_states(40);
    let first = annotate(&mut c, &run, "s-1", &states).await.unwrap();
    assert_eq!(first.charged, 80);
    let again = annotate(&mut c, &run, "s-1", &states).await.unwrap();
    assert!(again.replayed);
    assert_eq!(again.actions, first.actions, "a retry gets the same draws");
    let other = annotate(&mut c, &run, "s-2", &states).await.unwrap();
    assert_ne!(
        values(&other.actions),
        values(&first.actions),
        "another key draws again"
    );
    // The draws scatter around the deterministic expert's mean.
    let mean_run = open_run_of(&mut c, "pendulum").await;
    let mean = values(
        &annotate(&mut c, &mean_run, "m-1", &states)
            .await
            .unwrap()
            .actions,
    );
    let noisy = values(&first.actions);
    // (A draw beyond a torque bound is clipped to it, as the mean may be.)
    let moved = noisy.iter().zip(&mean).filter(|(a, b)| a != b).count();
    assert!(moved >= 36, "draws, not the mean: {moved} of 40 moved");
    let spread = noisy
        .iter()
        .zip(&mean)
        .map(|(a, b)| (a - b).abs())
        .sum::<f32>()
        / 40.0;
    assert!(spread < 1.5, "draws far from the mean: {spread}");
    assert_eq!(
        usage(&mut c, &run).await.spent,
        160,
        "the replay charged nothing"
    );
    // Demonstrations: the expert acts by its draws; a replay regenerates the same ones.
    let d1 = demo_actions(&mut c, &run, "d-1").await;
    let d1_again = demo_actions(&mut c, &run, "d-1").await;
    let d2 = demo_actions(&mut c, &run, "d-2").await;
    assert_eq!(d1.len(), 200);
    assert_eq!(d1, d1_again);
    assert_ne!(d1, d2, "same episode seed, another key: other draws");
    let spent = usage(&mut c, &run).await.spent;
    assert_eq!(spent, 160 + 400);
    // After a restart the stored labels answer the retry.
    ts.restart().await;
    let mut c = ts.client(Some(&key)).await;
    let after = annotate(&mut c, &run, "s-1", &states).await.unwrap();
    assert!(after.replayed);
    assert_eq!(after.actions, first.actions);
    assert_eq!(usage(&mut c, &run).await.spent, spent);
}

#[tokio::test]
async fn sampled_tables_that_cannot_work_are_refused_at_start() {
    for (of, want) in [
        ("no-such-expert", "is not a built-in expert"),
        ("xor", "has no action distribution"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let config = ServerConfig {
            declared_experts: vec![sampled("noisy", of)],
            ..ServerConfig::with_data_dir(dir.path())
        };
        let err = LocalServer::start(config)
            .await
            .err()
            .unwrap_or_else(|| panic!("a sampled {of} must not start"));
        assert!(err.to_string().contains(want), "{of}: {err}");
    }
}
