//! Expert workers (`expert.v1`): the repository's Python reference worker (`python -m
//! stagger_client.worker`, serving the CartPole expert from its safetensors file in numpy) behind
//! a real server, a learner run whose every label comes from it, reconciled with the ledger; and
//! workers that fail on purpose (`clients/python/tests/bad_worker.py`): down, slow past the
//! deadline, too few actions, an action of the wrong kind or outside the space, an exception, a
//! wrong space at start. Every failure refuses the request (UNAVAILABLE or INTERNAL over gRPC, 503
//! or 500 over HTTP) and charges nothing.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use stagger_learner::{Algo, RunConfig, StopReason};
use stagger_proto::v1 as pb;
use stagger_server::ServerConfig;
use stagger_server::config::{DeclaredExpert, ExpertSource};

use crate::harness::{
    JsonAnswer, TestServer, annotate, cartpole_states, catalog_entry, discrete, learn, open_run_of,
    repo_root, usage, venv_python,
};

/// A worker process, killed when dropped.
struct Worker {
    child: Child,
    address: String,
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Worker {
    /// Starts `args` under the venv's Python and waits for its `listening on HOST:PORT` line.
    fn start(args: &[&str]) -> Self {
        let mut child = Command::new(venv_python())
            .args(args)
            .current_dir(repo_root())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("the worker starts");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("the worker prints where it listens");
        let address = line
            .trim()
            .strip_prefix("listening on ")
            .unwrap_or_else(|| panic!("unexpected first line from the worker: {line:?}"))
            .to_owned();
        Self {
            child,
            address: format!("http://{address}"),
        }
    }

    /// The reference worker serving the CartPole expert.
    fn cartpole() -> Self {
        Self::start(&[
            "-m",
            "stagger_client.worker",
            "--expert",
            "core/experts/CartPole-v1.safetensors",
            "--port",
            "0",
        ])
    }

    /// A cartpole-shaped worker that answers wrongly in the way `fault` says.
    fn faulty(fault: &str) -> Self {
        Self::start(&[
            "clients/python/tests/bad_worker.py",
            "--fault",
            fault,
            "--port",
            "0",
            "--delay-ms",
            "3000",
        ])
    }
}

/// A worker expert acting in cartpole.
fn declared(name: &str, address: &str, deadline_ms: u64) -> DeclaredExpert {
    DeclaredExpert {
        name: name.into(),
        environment: Some("cartpole".into()),
        description: None,
        observation_space: None,
        action_space: None,
        source: ExpertSource::Worker {
            address: address.into(),
            deadline_ms,
        },
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_learner_run_labelled_by_the_python_worker_reconciles_with_the_ledger() {
    let worker = Worker::cartpole();
    let ts = TestServer::start_with(|c| {
        c.declared_experts = vec![declared("cartpole-worker", &worker.address, 5_000)];
        c.prices.interactive = 2;
    })
    .await;
    let (_, key) = ts.account("worker-user", 10_000).await;

    // The catalogue lists it with the worker's own description (not its address) and the
    // environment's spaces.
    let mut c = ts.client(Some(&key)).await;
    let listed = catalog_entry(&mut c, "cartpole-worker").await;
    assert_eq!(listed.environment, "cartpole");
    assert!(
        listed
            .description
            .starts_with("expert worker: ppo2 CartPole-v1 from rl-baselines-zoo"),
        "{listed:?}"
    );

    // Its labels are the built-in expert's, charged at the run's price.
    let states = cartpole_states(40, 7);
    let run = open_run_of(&mut c, "cartpole-worker").await;
    let got = annotate(&mut c, &run, "w-1", &states).await.unwrap();
    let builtin = stagger_core::registry::make_expert("cartpole")
        .unwrap()
        .act_batch(&states);
    let want: Vec<u32> = builtin.iter().map(|a| a.index() as u32).collect();
    assert_eq!(discrete(&got.actions), want);
    assert_eq!(got.charged, 80);
    // A replay answers from the ledger without asking the worker.
    let again = annotate(&mut c, &run, "w-1", &states).await.unwrap();
    assert!(again.replayed && again.charged == 80 && again.actions == got.actions);
    let u = usage(&mut c, &run).await;
    assert_eq!((u.spent, u.interactive_count), (80, 40));

    // Demonstrations need an expert that runs in the server: refused, nothing charged.
    let e = c
        .demonstrate(crate::harness::demo_request(&run, "d-1", 1, 0))
        .await
        .map(|_| ())
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
    assert!(e.message().contains("worker"), "{e:?}");
    assert_eq!(usage(&mut c, &run).await.spent, 80);

    // A whole learner run (Stagger: one query per rollout) whose labels all come from the worker.
    let mut config = RunConfig::new(Algo::Stagger, "cartpole", "mlp", 120, 3);
    config.expert = Some("cartpole-worker".into());
    config.eval.every = 60;
    config.eval.episodes = 3;
    let r = learn(ts.server().grpc_url(), key.clone(), config)
        .await
        .expect("the run");
    r.check_usage()
        .expect("the learner's tally equals the ledger's usage");
    assert_eq!(r.stop, StopReason::BudgetSpent);
    assert_eq!((r.tally.interactive, r.tally.offline), (60, 0));
    let mut c = ts.client(Some(&key)).await;
    let u = usage(&mut c, &r.run_id).await;
    assert_eq!(
        (u.spent, u.interactive_count, u.interactive_cost),
        (120, 60, 120)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_catalogue_shows_no_file_path_or_address_of_the_server() {
    let worker = Worker::cartpole();
    let onnx = repo_root().join("core/experts/onnx/CartPole-v1.onnx");
    let onnx_expert = |name: &str, description: Option<&str>| DeclaredExpert {
        name: name.into(),
        environment: Some("cartpole".into()),
        description: description.map(str::to_owned),
        observation_space: None,
        action_space: None,
        source: ExpertSource::Onnx { file: onnx.clone() },
    };
    let mut described = declared("described-worker", &worker.address, 5_000);
    described.description = Some("the lab's CartPole policy".into());
    let ts = TestServer::start_with(|c| {
        c.declared_experts = vec![
            declared("cartpole-worker", &worker.address, 5_000),
            described,
            onnx_expert("cartpole-onnx", None),
            onnx_expert("described-onnx", Some("CartPole, exported to ONNX")),
        ];
    })
    .await;
    let (_, key) = ts.account("reader", 10).await;

    // The whole catalogue, as an account reads it over gRPC and over HTTP.
    let mut c = ts.client(Some(&key)).await;
    let grpc = c
        .list_catalog(pb::ListCatalogRequest {})
        .await
        .unwrap()
        .into_inner();
    let http: serde_json::Value = reqwest::Client::new()
        .get(format!("{}/v1/catalog", ts.server().http_url()))
        .bearer_auth(&key)
        .answer()
        .await;
    let host_port = worker.address.trim_start_matches("http://");
    let data_dir = ts.data_dir().display().to_string();
    let private = [
        host_port,
        "127.0.0.1",
        "http://",
        onnx.to_str().unwrap(),
        "CartPole-v1.onnx",
        ".onnx",
        "core/experts",
        &data_dir,
    ];
    for (transport, text) in [("gRPC", format!("{grpc:?}")), ("HTTP", http.to_string())] {
        for p in private {
            assert!(
                !text.contains(p),
                "{transport}: the catalogue shows {p:?}: {text}"
            );
        }
    }

    // What it shows instead: the operator's description, else the kind (and the line the worker
    // describes itself with).
    let described = |name: &str| {
        let grpc = grpc
            .experts
            .iter()
            .find(|e| e.name == name)
            .unwrap_or_else(|| panic!("{name} over gRPC"))
            .description
            .clone();
        let http = http["experts"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == name)
            .unwrap_or_else(|| panic!("{name} over HTTP"))["description"]
            .as_str()
            .unwrap()
            .to_owned();
        assert_eq!(grpc, http, "{name}");
        grpc
    };
    assert_eq!(described("described-worker"), "the lab's CartPole policy");
    assert_eq!(described("described-onnx"), "CartPole, exported to ONNX");
    assert_eq!(described("cartpole-onnx"), "ONNX model run in the server");
    assert!(
        described("cartpole-worker")
            .starts_with("expert worker: ppo2 CartPole-v1 from rl-baselines-zoo"),
        "{grpc:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_worker_failure_refuses_the_request_and_charges_nothing() {
    let faults = [
        ("slow", tonic::Code::Unavailable, "did not answer within"),
        ("wrong-count", tonic::Code::Internal, "actions for"),
        (
            "wrong-kind",
            tonic::Code::Internal,
            "not in its action space",
        ),
        (
            "out-of-range",
            tonic::Code::Internal,
            "not in its action space",
        ),
        ("raise", tonic::Code::Internal, "expert worker"),
    ];
    let workers: Vec<Worker> = faults.iter().map(|(f, ..)| Worker::faulty(f)).collect();
    let down = Worker::cartpole();
    let down_address = down.address.clone();
    let ts = TestServer::start_with(|c| {
        c.declared_experts = faults
            .iter()
            .zip(&workers)
            .map(|((f, ..), w)| declared(f, &w.address, 1_000))
            .chain([declared("down", &down_address, 1_000)])
            .collect();
    })
    .await;
    // It served when the server started; now it is gone.
    drop(down);
    let (_, key) = ts.account("faults", 1_000).await;
    let mut c = ts.client(Some(&key)).await;
    let states = cartpole_states(4, 1);
    let expected =
        faults
            .iter()
            .copied()
            .chain([("down", tonic::Code::Unavailable, "expert worker down")]);
    // Where the workers are and what they or the channel answered, which clients must not read
    // (the operator's log has it): their addresses, the raised exception's text, and the words of
    // gRPC statuses and transport errors.
    let mut private: Vec<String> = workers
        .iter()
        .map(|w| w.address.trim_start_matches("http://").to_owned())
        .chain([down_address.trim_start_matches("http://").to_owned()])
        .collect();
    private.extend(
        [
            "127.0.0.1",
            "http://",
            "fails on purpose",
            "RuntimeError",
            "Exception",
            "transport",
            "connect",
            "currently unavailable",
            "Deadline",
            "Unknown",
        ]
        .map(String::from),
    );
    let private = |message: &str| {
        private
            .iter()
            .find(|p| message.contains(p.as_str()))
            .cloned()
    };
    for (name, code, says) in expected {
        let run = open_run_of(&mut c, name).await;
        let e = annotate(&mut c, &run, &format!("{name}-1"), &states)
            .await
            .unwrap_err();
        assert_eq!(e.code(), code, "{name}: {e:?}");
        assert!(e.message().contains(says), "{name}: {e:?}");
        assert!(e.message().contains("nothing was charged"), "{name}: {e:?}");
        assert_eq!(private(e.message()), None, "{name}: {e:?}");
        let u = usage(&mut c, &run).await;
        assert_eq!((u.spent, u.interactive_count), (0, 0), "{name}");
    }

    // Over HTTP the same failures are 503 and 500 with the error body, and charge nothing.
    let http = reqwest::Client::new();
    let base = ts.server().http_url();
    for (name, status) in [("slow", 503), ("wrong-count", 500)] {
        let run = open_run_of(&mut c, name).await;
        let r = http
            .post(format!("{base}/v1/runs/{run}/annotate"))
            .bearer_auth(&key)
            .json(&serde_json::json!({
                "idempotency_key": format!("{name}-http"),
                "states": states,
            }))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), status, "{name}");
        let body: serde_json::Value = r.json().await.unwrap();
        let message = body["error"]["message"].as_str().expect("a message");
        assert!(message.contains("nothing was charged"), "{body}");
        assert_eq!(private(message), None, "{body}");
        assert_eq!(usage(&mut c, &run).await.spent, 0, "{name}");
    }
    let account = c
        .get_usage(pb::GetUsageRequest {
            run_id: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(account.spent, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_that_does_not_fit_stops_the_server_at_start() {
    let wrong = Worker::faulty("wrong-space");
    let dir = tempfile::tempdir().unwrap();
    let mut config = ServerConfig::with_data_dir(dir.path());
    config.declared_experts = vec![declared("wrong", &wrong.address, 1_000)];
    let e = stagger_server::LocalServer::start(config.clone())
        .await
        .expect_err("a worker of another space is refused");
    let text = e.to_string();
    assert!(
        text.contains("\"wrong\"") && text.contains("Box(5)") && text.contains("Box(4)"),
        "{text}"
    );
    // Nobody listening there: a clear error at start too.
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = closed.local_addr().unwrap().port();
    drop(closed);
    config.declared_experts = vec![declared(
        "nobody",
        &format!("http://127.0.0.1:{port}"),
        1_000,
    )];
    let text = stagger_server::LocalServer::start(config)
        .await
        .expect_err("no worker there")
        .to_string();
    assert!(
        text.contains("\"nobody\"") && text.contains("cannot reach"),
        "{text}"
    );
}
