//! The Python client (`clients/python`, import name `stagger_client`) against real servers: this
//! test starts a plain-text server and a TLS-only one (real ledger, real experts) and runs the
//! client's pytest suite on them, which opens runs, demonstrates, annotates numpy states, compares
//! the actions with the ones the Rust experts give here, checks usage against the charges, loses a
//! response for real behind a TCP proxy (the retry must replay, charged once), and checks the typed
//! errors (RESOURCE_EXHAUSTED, INVALID_ARGUMENT, ...), then runs the DAgger example.
//!
//! It needs the project's Python environment (`scripts/python-env`, which installs the client into
//! `.venv`); without it the test fails saying so.

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::SeedableRng;
use rand::rngs::StdRng;
use serde_json::{Value, json};
use stagger_core::{Action, ExpertPolicy, registry, rollout};

use crate::harness::{TestServer, repo_root as root, venv_python};

/// `n` states the expert of `name` visits (every 7th step of seeded episodes, so they spread over
/// the episodes) and the expert's actions on them, as JSON.
fn expert_labels(name: &str, n: usize, seed: u64) -> Value {
    let mut env = registry::make_env(name).expect("environment");
    let expert = ExpertPolicy(registry::make_expert(name).expect("expert"));
    let mut rng = StdRng::seed_from_u64(seed);
    let states: Vec<Vec<f32>> = (0..)
        .flat_map(|episode| {
            rollout(env.as_mut(), &expert, seed + episode, &mut rng)
                .expect("rollout")
                .steps
        })
        .step_by(7)
        .map(|step| step.obs)
        .take(n)
        .collect();
    let actions: Vec<Value> = expert
        .0
        .act_batch(&states)
        .into_iter()
        .map(|a| match a {
            Action::Discrete(i) => json!(i),
            Action::Continuous(v) => json!(v),
        })
        .collect();
    json!({ "states": states, "actions": actions })
}

/// A self-signed certificate for 127.0.0.1 and localhost in `dir`: (certificate, key) paths.
fn certificate(dir: &Path) -> (PathBuf, PathBuf) {
    let c = rcgen::generate_simple_self_signed(vec!["127.0.0.1".into(), "localhost".into()])
        .expect("a certificate");
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, c.cert.pem()).unwrap();
    std::fs::write(&key, c.signing_key.serialize_pem()).unwrap();
    (cert, key)
}

/// The count before `word` in pytest's summary line ("12 passed, 1 failed in 3.2s"), 0 if absent.
fn summary_count(summary: &str, word: &str) -> usize {
    let words: Vec<&str> = summary
        .split([' ', ','])
        .filter(|w| !w.is_empty())
        .collect();
    words
        .windows(2)
        .find(|w| w[1] == word)
        .and_then(|w| w[0].parse().ok())
        .unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_client_suite_passes_against_the_real_server() {
    let python = venv_python();
    let plain = TestServer::start().await;
    let files = tempfile::tempdir().unwrap();
    let (cert, key) = certificate(files.path());
    let tls = TestServer::start_with(|c| {
        c.network.tls_cert = Some(cert.clone());
        c.network.tls_key = Some(key.clone());
    })
    .await;
    assert!(tls.server().grpc_url().starts_with("https://"));
    let (_, tls_key) = tls
        .server()
        .create_account("python-tls", 1_000)
        .await
        .expect("an account on the TLS server");

    // The Rust experts' own answers, for the Python side to compare with the server's.
    let expected = files.path().join("expected.json");
    let labels = json!({
        "cartpole": expert_labels("cartpole", 64, 11),
        "pendulum": expert_labels("pendulum", 32, 5),
    });
    std::fs::write(&expected, labels.to_string()).unwrap();

    let mut cmd = Command::new("timeout");
    cmd.args(["--kill-after=10", "600"])
        .arg(&python)
        .args(["-m", "pytest", "clients/python/tests", "-q", "-rfEs"])
        .current_dir(root())
        .env("STAGGER_TEST_URL", plain.server().grpc_url())
        .env("STAGGER_TEST_ADMIN_KEY", plain.server().admin_key())
        .env("STAGGER_TEST_EXPECTED", &expected)
        .env("STAGGER_TEST_TLS_URL", tls.server().grpc_url())
        .env("STAGGER_TEST_TLS_CA", &cert)
        .env("STAGGER_TEST_TLS_API_KEY", &tls_key)
        .env("PYTHONDONTWRITEBYTECODE", "1");
    let out = tokio::task::spawn_blocking(move || cmd.output())
        .await
        .expect("the pytest thread")
        .expect("pytest starts (through timeout(1))");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(
        out.status.success(),
        "the Python client's tests failed ({})\n{stdout}\n{stderr}",
        out.status
    );
    let summary = stdout
        .lines()
        .rev()
        .find(|l| l.contains(" passed"))
        .unwrap_or_else(|| panic!("no pytest summary\n{stdout}\n{stderr}"));
    // Every test ran (none is skipped or deselected), and the suite is the whole one.
    let passed = summary_count(summary, "passed");
    assert!(passed >= 30, "only {passed} Python tests passed\n{stdout}");
    for word in [
        "failed",
        "skipped",
        "error",
        "errors",
        "deselected",
        "xfailed",
    ] {
        assert_eq!(
            summary_count(summary, word),
            0,
            "{word}: {summary}\n{stdout}"
        );
    }
    println!("{summary}");
}
