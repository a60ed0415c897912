//! The shared harness: a real [`LocalServer`] on 127.0.0.1:0 with a temporary data directory and a
//! real ledger, stopped when the [`TestServer`] is dropped, plus authenticated gRPC clients.
//!
//! The ledger is SQLite in the data directory, or, when `STAGGER_TEST_LEDGER=postgres`, a fresh
//! database of its own on the PostgreSQL server of `STAGGER_TEST_POSTGRES`: the same suite runs on
//! both backends (`scripts/test` runs it twice).

use std::path::Path;

use rand::SeedableRng;
use rand::rngs::StdRng;
use reqwest::StatusCode;
use serde_json::{Value, json};
use stagger_core::{ExpertPolicy, registry, rollout};
use stagger_proto::v1 as pb;
use stagger_proto::v1::admin_client::AdminClient;
use stagger_proto::v1::annotation_client::AnnotationClient;
use stagger_server::ledger::postgres::{ScratchDatabase, tests_use_postgres};
use stagger_server::{LocalServer, ServerConfig};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

pub use stagger_client::Bearer;

/// An annotation client that sends a key.
pub type Client = AnnotationClient<InterceptedService<Channel, Bearer>>;
/// An admin client that sends a key.
pub type Admin = AdminClient<InterceptedService<Channel, Bearer>>;

/// A running test server; dropping it stops the server and removes the data directory.
pub struct TestServer {
    /// The server (None only while restarting).
    pub server: Option<LocalServer>,
    /// The configuration it was started with (its `data_dir` is the temp dir).
    pub config: ServerConfig,
    /// The temporary data directory (kept alive, and reused by [`TestServer::restart`]).
    pub dir: tempfile::TempDir,
    /// The PostgreSQL database of the ledger, when the suite runs on PostgreSQL (held, not read:
    /// dropped after the server).
    pub database: Option<ScratchDatabase>,
}

/// A fresh scratch database when the suite runs on PostgreSQL.
pub async fn suite_database() -> Option<ScratchDatabase> {
    if tests_use_postgres() {
        Some(
            ScratchDatabase::for_tests()
                .await
                .expect("a scratch database"),
        )
    } else {
        None
    }
}

impl TestServer {
    /// Starts a server with the default configuration.
    pub async fn start() -> Self {
        Self::start_with(|_| {}).await
    }

    /// Starts a server after `tune` adjusted the default configuration.
    pub async fn start_with(tune: impl FnOnce(&mut ServerConfig)) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let database = suite_database().await;
        let mut config = ServerConfig::with_data_dir(dir.path());
        config.ledger = database.as_ref().map(|d| d.url().to_owned());
        tune(&mut config);
        let server = LocalServer::start(config.clone())
            .await
            .expect("server starts");
        Self {
            server: Some(server),
            config,
            dir,
            database,
        }
    }

    /// The running server.
    pub fn server(&self) -> &LocalServer {
        self.server.as_ref().expect("server is running")
    }

    /// Waits until the server has a request in flight; false if `finished()` says the request
    /// ended before it could be seen in flight.
    pub async fn caught_in_flight(&self, finished: impl Fn() -> bool) -> bool {
        let service = self.server().service();
        while service.in_flight_requests() == 0 {
            if finished() {
                return false;
            }
            tokio::task::yield_now().await;
        }
        true
    }

    /// The data directory.
    pub fn data_dir(&self) -> &Path {
        self.dir.path()
    }

    /// Stops the server gracefully and starts a new one on the same data directory.
    pub async fn restart(&mut self) {
        if let Some(s) = self.server.take() {
            s.shutdown().await;
        }
        self.server = Some(
            LocalServer::start(self.config.clone())
                .await
                .expect("server restarts"),
        );
    }

    async fn channel(&self) -> Channel {
        Channel::from_shared(self.server().grpc_url())
            .expect("url")
            .connect()
            .await
            .expect("connects")
    }

    /// An annotation client sending `key` (or no key).
    pub async fn client(&self, key: Option<&str>) -> Client {
        let bearer = key.map_or_else(Bearer::none, |k| Bearer::key(k).expect("ascii key"));
        AnnotationClient::with_interceptor(self.channel().await, bearer)
    }

    /// An admin client with the server's admin key.
    pub async fn admin(&self) -> Admin {
        let bearer = Bearer::key(self.server().admin_key()).expect("ascii key");
        AdminClient::with_interceptor(self.channel().await, bearer)
    }

    /// Creates an account through the admin gRPC API; returns `(account_id, api_key)`.
    pub async fn account(&self, name: &str, budget: u64) -> (String, String) {
        let r = self
            .admin()
            .await
            .create_account(pb::CreateAccountRequest {
                name: name.into(),
                budget,
                offline_price: None,
                interactive_price: None,
            })
            .await
            .expect("create account")
            .into_inner();
        (r.account.expect("account").account_id, r.api_key)
    }
}

/// States as protobuf messages.
pub fn pb_states(states: &[Vec<f32>]) -> Vec<pb::State> {
    stagger_proto::convert::states(states)
}

/// A request for `episodes` full demonstrations rolled out from `seed` in run `run`.
pub fn demo_request(run: &str, key: &str, episodes: u32, seed: u64) -> pb::DemonstrateRequest {
    pb::DemonstrateRequest {
        every: 0,
        run_id: run.into(),
        idempotency_key: key.into(),
        episodes,
        seed,
        mode: pb::DemonstrationMode::Full as i32,
    }
}

/// One unary annotate request.
pub async fn annotate(
    c: &mut Client,
    run: &str,
    key: &str,
    states: &[Vec<f32>],
) -> Result<pb::AnnotateResponse, tonic::Status> {
    c.annotate(pb::AnnotateRequest {
        run_id: run.into(),
        idempotency_key: key.into(),
        states: pb_states(states),
    })
    .await
    .map(|r| r.into_inner())
}

/// Opens a run of `expert` (in its own environment) and returns its id.
pub async fn open_run_of(c: &mut Client, expert: &str) -> String {
    c.open_run(pb::OpenRunRequest {
        expert: expert.into(),
        ..Default::default()
    })
    .await
    .expect("open run")
    .into_inner()
    .run_id
}

/// The catalogue's entry of expert `name` (panics when it is not listed).
pub async fn catalog_entry(c: &mut Client, name: &str) -> pb::ExpertInfo {
    c.list_catalog(pb::ListCatalogRequest {})
        .await
        .expect("catalogue")
        .into_inner()
        .experts
        .into_iter()
        .find(|e| e.name == name)
        .unwrap_or_else(|| panic!("{name} is not in the catalogue"))
}

/// The indices of discrete actions (panics on a continuous one).
pub fn discrete(actions: &[pb::Action]) -> Vec<u32> {
    actions
        .iter()
        .map(|a| match a.kind {
            Some(pb::action::Kind::Discrete(d)) => d,
            ref other => panic!("not a discrete action: {other:?}"),
        })
        .collect()
}

/// The usage of a run (`""`: of the caller's account).
pub async fn usage(c: &mut Client, run: &str) -> pb::Usage {
    c.get_usage(pb::GetUsageRequest { run_id: run.into() })
        .await
        .expect("usage")
        .into_inner()
}

/// `n` states visited by the real CartPole expert in seeded episodes (valid states to annotate).
pub fn cartpole_states(n: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut env = registry::make_env("cartpole").unwrap();
    let expert = ExpertPolicy(registry::make_expert("cartpole").unwrap());
    // The expert is deterministic: the generator `rollout` asks for is never drawn from.
    let mut rng = StdRng::seed_from_u64(seed);
    (0..)
        .flat_map(|episode| {
            rollout(env.as_mut(), &expert, seed.wrapping_add(episode), &mut rng)
                .unwrap()
                .steps
        })
        .map(|step| step.obs)
        .take(n)
        .collect()
}

/// The repository's root.
pub fn repo_root() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ is inside the repository")
        .to_path_buf()
}

/// `.venv/bin/python`, checked to import the Python client, pytest and gymnasium.
pub fn venv_python() -> std::path::PathBuf {
    let python = repo_root().join(".venv/bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run scripts/python-env (it makes .venv with the pinned packages and \
         installs the Python client)",
        python.display()
    );
    let out = std::process::Command::new(&python)
        .args(["-c", "import stagger_client, pytest, grpc, gymnasium"])
        .output()
        .expect("the venv's python runs");
    assert!(
        out.status.success(),
        "the Python client does not import from .venv: run scripts/python-env\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    python
}

/// Runs `config` as the account with `key` on `url`, on a blocking thread (the learner's gRPC
/// client drives a runtime of its own).
pub async fn learn(
    url: String,
    key: String,
    config: stagger_learner::RunConfig,
) -> Result<stagger_learner::experiment::RunResult, stagger_learner::LearnerError> {
    tokio::task::spawn_blocking(move || {
        let mut ann =
            stagger_learner::GrpcAnnotator::connect(stagger_learner::GrpcConfig::new(url, key))?;
        stagger_learner::experiment::execute(&config, &mut ann, &mut stagger_learner::NoProgress)
    })
    .await
    .expect("learner thread")
}

/// The environment variable that tells a test it runs in the child process [`rerun_alone`] started.
const ALONE: &str = "STAGGER_TEST_ALONE";

/// Runs the test named `test` (its path in this binary) again in a child process of its own, with
/// one test thread, so that no other test shares the process-wide metrics recorder with it. Returns
/// true in the parent, after the child passed (panics with its output otherwise), and false in the
/// child, which then does the work.
pub fn rerun_alone(test: &str) -> bool {
    rerun_alone_with(test, &[])
}

/// Runs `body` on a two-thread runtime in a process of its own ([`rerun_alone`]): for a test
/// whose exact counts read a process-wide recorder. `path` is the test function's path,
/// `concat!(module_path!(), "::name")`; its first segment (the binary's name) is dropped.
pub fn alone<F: std::future::Future<Output = ()>>(path: &str, body: impl FnOnce() -> F) {
    let name = path.split_once("::").map_or(path, |(_, test)| test);
    if rerun_alone(name) {
        return;
    }
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a runtime")
        .block_on(body());
}

/// [`rerun_alone`] with environment variables of the child's own (for what a test may not change
/// in a process whose other threads read the environment).
pub fn rerun_alone_with(test: &str, vars: &[(&str, &str)]) -> bool {
    if std::env::var(ALONE).as_deref() == Ok(test) {
        return false;
    }
    let exe = std::env::current_exe().expect("the test binary");
    let out = std::process::Command::new(exe)
        .args([test, "--exact", "--nocapture", "--test-threads", "1"])
        .env(ALONE, test)
        .envs(vars.iter().copied())
        .output()
        .expect("the test binary runs");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(
        out.status.success(),
        "{test} failed in its own process\n{stdout}\n{stderr}"
    );
    // A filter that matched nothing passes too: make sure the test did run.
    assert!(stdout.contains("1 passed"), "{test} did not run\n{stdout}");
    true
}

/// One sample of a Prometheus text exposition: name, labels, value.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Metric name (with `_count`, `_bucket`, ... suffixes).
    pub name: String,
    /// Label names and values.
    pub labels: std::collections::BTreeMap<String, String>,
    /// The value.
    pub value: f64,
}

/// The samples of a Prometheus text exposition (label values may contain braces and spaces).
pub fn samples(text: &str) -> Vec<Sample> {
    text.lines()
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|line| {
            let name_end = line.find(['{', ' ']).expect("a name");
            let name = line[..name_end].to_owned();
            let mut labels = std::collections::BTreeMap::new();
            let mut rest = &line[name_end..];
            if let Some(inner) = rest.strip_prefix('{') {
                rest = inner;
                while let Some((key, after)) = rest.split_once("=\"") {
                    let key = key.trim_start_matches(',');
                    let end = after.find('"').expect("a closed label value");
                    labels.insert(key.to_owned(), after[..end].to_owned());
                    rest = &after[end + 1..];
                    if let Some(r) = rest.strip_prefix('}') {
                        rest = r;
                        break;
                    }
                }
            }
            let value = rest.trim().parse().expect("a numeric value");
            Sample {
                name,
                labels,
                value,
            }
        })
        .collect()
}

/// `GET /metrics` of the server.
pub async fn scrape(server: &LocalServer) -> String {
    reqwest::get(format!("{}/metrics", server.http_url()))
        .await
        .expect("GET /metrics")
        .text()
        .await
        .expect("metrics text")
}

/// A human expert of `environment` answering within `deadline_ms`, as an `[[expert]]` table.
pub fn human_expert(
    name: &str,
    environment: &str,
    deadline_ms: u64,
) -> stagger_server::config::DeclaredExpert {
    stagger_server::config::DeclaredExpert {
        name: name.into(),
        environment: Some(environment.into()),
        description: None,
        observation_space: None,
        action_space: None,
        source: stagger_server::config::ExpertSource::Human { deadline_ms },
    }
}

/// A request's answer read as JSON, for tests that check the body whatever its status.
pub trait JsonAnswer {
    /// Sends the request and parses the answer's body as `T`; panics when no answer comes or the
    /// body is not that JSON.
    fn answer<T: serde::de::DeserializeOwned>(self) -> impl std::future::Future<Output = T> + Send;
}

impl JsonAnswer for reqwest::RequestBuilder {
    async fn answer<T: serde::de::DeserializeOwned>(self) -> T {
        self.send()
            .await
            .expect("the server answers")
            .json()
            .await
            .expect("a JSON answer")
    }
}

/// A JSON client of one server's HTTP API, for tests that check statuses and bodies.
pub struct Http {
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// The client (for requests the helpers do not make).
    pub client: reqwest::Client,
}

impl Http {
    /// A client of `t`'s HTTP listener.
    pub fn new(t: &TestServer) -> Self {
        Self {
            base: t.server().http_url(),
            client: reqwest::Client::new(),
        }
    }

    /// Sends `req` with `key` as its bearer token (none with `None`); the status and the body,
    /// which must be JSON.
    pub async fn send(
        &self,
        req: reqwest::RequestBuilder,
        key: Option<&str>,
    ) -> (StatusCode, Value) {
        let req = match key {
            Some(k) => req.bearer_auth(k),
            None => req,
        };
        let resp = req.send().await.expect("request is sent");
        let status = resp.status();
        let text = resp.text().await.expect("body is read");
        let value = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("body of a {status} response is not JSON ({e}): {text}"));
        (status, value)
    }

    /// GET `path`.
    pub async fn get(&self, path: &str, key: Option<&str>) -> (StatusCode, Value) {
        self.send(self.client.get(format!("{}{path}", self.base)), key)
            .await
    }

    /// POST `body` as JSON to `path`.
    pub async fn post(&self, path: &str, key: Option<&str>, body: &Value) -> (StatusCode, Value) {
        self.send(
            self.client.post(format!("{}{path}", self.base)).json(body),
            key,
        )
        .await
    }

    /// POST without a body (the actions on a key: revoke, rotate).
    pub async fn post_empty(&self, path: &str, key: Option<&str>) -> (StatusCode, Value) {
        self.send(self.client.post(format!("{}{path}", self.base)), key)
            .await
    }

    /// POST of a raw body with a JSON content type.
    pub async fn post_raw(
        &self,
        path: &str,
        key: Option<&str>,
        body: String,
    ) -> (StatusCode, Value) {
        self.send(
            self.client
                .post(format!("{}{path}", self.base))
                .header("content-type", "application/json")
                .body(body),
            key,
        )
        .await
    }

    /// GET `path` without a key, which must answer 200; its body as text.
    pub async fn text(&self, path: &str) -> String {
        let resp = self
            .client
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .expect("request is sent");
        assert_eq!(resp.status(), StatusCode::OK, "{path}");
        resp.text().await.expect("body")
    }

    /// Asserts success and returns the body.
    pub async fn ok_get(&self, path: &str, key: &str) -> Value {
        let (s, v) = self.get(path, Some(key)).await;
        assert_eq!(s, StatusCode::OK, "GET {path}: {v}");
        v
    }

    /// Asserts success and returns the body.
    pub async fn ok_post(&self, path: &str, key: &str, body: &Value) -> Value {
        let (s, v) = self.post(path, Some(key), body).await;
        assert_eq!(s, StatusCode::OK, "POST {path}: {v}");
        v
    }

    /// Creates an account with the admin key over HTTP; returns `(account_id, api_key)`.
    pub async fn account(&self, admin: &str, name: &str, budget: u64) -> (String, String) {
        let v = self
            .ok_post(
                "/v1/admin/accounts",
                admin,
                &json!({"name": name, "budget": budget}),
            )
            .await;
        (s(&v["account"]["account_id"]), s(&v["api_key"]))
    }

    /// Opens a run of `expert` with the spending cap `cap`; its id.
    pub async fn open(&self, key: &str, expert: &str, cap: Option<u64>) -> String {
        let v = self
            .ok_post(
                "/v1/runs",
                key,
                &json!({"expert": expert, "budget_cap": cap, "label": "http test"}),
            )
            .await;
        s(&v["run_id"])
    }

    /// The usage of run `run`.
    pub async fn usage(&self, key: &str, run: &str) -> Value {
        self.ok_get(&format!("/v1/runs/{run}/usage"), key).await
    }
}

/// The JSON string `v`; panics on anything else.
pub fn s(v: &Value) -> String {
    v.as_str()
        .unwrap_or_else(|| panic!("not a string: {v}"))
        .to_owned()
}
