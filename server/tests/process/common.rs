//! What the process tests share: the real `stagger-server` binary started on a temporary data
//! directory and loopback ports, killed (SIGKILL) when dropped, and small clients of both transports.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use serde_json::{Value, json};
use stagger_client::Bearer;
use stagger_core::Action;
use stagger_proto::v1 as pb;
use stagger_proto::v1::annotation_client::AnnotationClient;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

/// The admin key every process test gives the server (through `STAGGER_ADMIN_KEY`).
pub const ADMIN_KEY: &str = "process-test-admin-key-0123456789";

/// How long one request may take before the test calls it lost.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(10);

/// True when `STAGGER_FULL=1` asks for the long form of the tests.
/// The suite's ledger as server flags: none (SQLite in the data directory), or `--ledger` with a
/// fresh scratch database when `STAGGER_TEST_LEDGER=postgres` (keep the database while the server
/// runs).
pub async fn suite_ledger() -> (
    Option<stagger_server::ledger::postgres::ScratchDatabase>,
    Vec<String>,
) {
    use stagger_server::ledger::postgres::{ScratchDatabase, tests_use_postgres};
    if !tests_use_postgres() {
        return (None, Vec::new());
    }
    let db = ScratchDatabase::for_tests()
        .await
        .expect("a scratch database");
    let args = vec!["--ledger".to_owned(), db.url().to_owned()];
    (Some(db), args)
}

pub fn full_mode() -> bool {
    std::env::var("STAGGER_FULL").is_ok_and(|v| v == "1")
}

/// A running `stagger-server` process; dropping it kills it.
pub struct ServerProcess {
    child: Child,
    /// `http://127.0.0.1:PORT` of its gRPC listener.
    pub grpc_url: String,
    /// `http://127.0.0.1:PORT` of its HTTP listener.
    pub http_url: String,
}

impl ServerProcess {
    /// Starts the binary on `data_dir` with ports chosen by the system, serving cartpole only, and
    /// waits until it prints where it listens.
    pub fn start(data_dir: &Path, extra_args: &[&str]) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_stagger-server"));
        command.env("STAGGER_LOG", "warn");
        Self::launch(command, data_dir, extra_args).0
    }

    /// [`ServerProcess::start`] under the open-file limits `soft` and `hard` (set by the shell's
    /// `ulimit` before it execs the server), logging JSON lines at `log_level`; also returns the
    /// lines it prints on stdout, where it logs.
    pub fn start_under_file_limit(
        data_dir: &Path,
        extra_args: &[&str],
        (soft, hard): (u64, u64),
        log_level: &str,
    ) -> (Self, mpsc::Receiver<String>) {
        let mut command = Command::new("sh");
        // The soft limit first: lowering the hard one below the soft one would fail.
        command
            .arg("-c")
            .arg(format!(
                r#"ulimit -S -n {soft} && ulimit -H -n {hard} && exec "$0" "$@""#
            ))
            .arg(env!("CARGO_BIN_EXE_stagger-server"))
            .arg("--json-logs")
            .env("STAGGER_LOG", log_level);
        Self::launch(command, data_dir, extra_args)
    }

    /// Starts `command` (the binary, or a shell that execs it, followed by its arguments) with the
    /// process tests' arguments, and waits until it says where it listens; the other lines it
    /// prints (its logs among them) come on the returned channel.
    fn launch(
        mut command: Command,
        data_dir: &Path,
        extra_args: &[&str],
    ) -> (Self, mpsc::Receiver<String>) {
        let mut child = command
            .arg("--data-dir")
            .arg(data_dir)
            .args(["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"])
            .args(["--experts", "cartpole"])
            .args(extra_args)
            .env("STAGGER_ADMIN_KEY", ADMIN_KEY)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("the server binary starts");
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = mpsc::channel();
        let (lines_tx, lines) = mpsc::channel();
        // Reads stdout to its end so that the server never blocks on a full pipe.
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if let Some(rest) = line.strip_prefix("stagger-server listening: gRPC ") {
                    let _ = tx.send(rest.to_owned());
                } else {
                    let _ = lines_tx.send(line);
                }
            }
        });
        let mut me = Self {
            child,
            grpc_url: String::new(),
            http_url: String::new(),
        };
        let line = match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(line) => line,
            Err(e) => {
                let status = me.child.try_wait();
                panic!("the server did not say where it listens ({e}); exit status {status:?}");
            }
        };
        // "http://A  HTTP http://B"
        let (grpc, http) = line.split_once("  HTTP ").expect("two addresses");
        me.grpc_url = grpc.trim().to_owned();
        me.http_url = http.trim().to_owned();
        (me, lines)
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Kills the process with SIGKILL (`Child::kill` on unix) and reaps it.
    pub fn kill(mut self) {
        self.child.kill().expect("SIGKILL");
        self.child.wait().expect("reaped");
    }

    /// Resident set size of the process in KiB, from `/proc/PID/status`.
    pub fn rss_kib(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.pid()))
            .expect("/proc/PID/status");
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .expect("a VmRSS line")
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// An authenticated annotation client.
pub type Grpc = AnnotationClient<InterceptedService<Channel, Bearer>>;

/// Connects an annotation client sending `key`.
pub async fn grpc(url: &str, key: &str) -> Grpc {
    let channel = Endpoint::from_shared(url.to_owned())
        .expect("url")
        .connect_timeout(Duration::from_secs(5))
        .timeout(REQUEST_TIMEOUT)
        .connect()
        .await
        .expect("gRPC connects");
    let bearer = Bearer::key(key).expect("ascii key");
    AnnotationClient::with_interceptor(channel, bearer)
}

/// A JSON client of one server's HTTP API.
#[derive(Clone)]
pub struct Http {
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    client: reqwest::Client,
}

impl Http {
    /// A client of `base` whose requests time out after [`REQUEST_TIMEOUT`].
    pub fn new(base: &str) -> Self {
        Self {
            base: base.to_owned(),
            client: reqwest::Client::builder()
                .timeout(REQUEST_TIMEOUT)
                .build()
                .expect("a client"),
        }
    }

    /// A request with a key; `Err` is a transport failure (no answer).
    pub async fn send(
        &self,
        method: reqwest::Method,
        path: &str,
        key: &str,
        body: Option<&Value>,
    ) -> Result<(u16, Value), String> {
        let mut req = self
            .client
            .request(method, format!("{}{path}", self.base))
            .bearer_auth(key);
        if let Some(b) = body {
            req = req.json(b);
        }
        let resp = req.send().await.map_err(|e| e.to_string())?;
        let status = resp.status().as_u16();
        let text = resp.text().await.map_err(|e| e.to_string())?;
        let value = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("a {status} body that is not JSON ({e}): {text}"));
        Ok((status, value))
    }

    /// POST that must succeed.
    pub async fn ok_post(&self, path: &str, key: &str, body: &Value) -> Value {
        let (status, v) = self
            .send(reqwest::Method::POST, path, key, Some(body))
            .await
            .unwrap_or_else(|e| panic!("POST {path}: {e}"));
        assert_eq!(status, 200, "POST {path}: {v}");
        v
    }

    /// GET that must succeed.
    pub async fn ok_get(&self, path: &str, key: &str) -> Value {
        let (status, v) = self
            .send(reqwest::Method::GET, path, key, None)
            .await
            .unwrap_or_else(|e| panic!("GET {path}: {e}"));
        assert_eq!(status, 200, "GET {path}: {v}");
        v
    }

    /// Creates an account with the admin key; returns `(account_id, api_key)`.
    pub async fn account(&self, name: &str, budget: u64) -> (String, String) {
        let v = self
            .ok_post(
                "/v1/admin/accounts",
                ADMIN_KEY,
                &json!({"name": name, "budget": budget}),
            )
            .await;
        (str_of(&v["account"]["account_id"]), str_of(&v["api_key"]))
    }

    /// Opens a cartpole run; returns its id.
    pub async fn open_run(&self, key: &str, label: &str) -> String {
        let v = self
            .ok_post(
                "/v1/runs",
                key,
                &json!({"expert": "cartpole", "label": label}),
            )
            .await;
        str_of(&v["run_id"])
    }

    /// Every ledger entry of a run, following the pages.
    pub async fn entries(&self, key: &str, run_id: &str) -> Vec<Value> {
        let mut out = Vec::new();
        let mut after = 0u64;
        loop {
            let page = self
                .ok_get(
                    &format!("/v1/dashboard/runs/{run_id}/entries?limit=1000&after={after}"),
                    key,
                )
                .await;
            out.extend(page["entries"].as_array().expect("entries").iter().cloned());
            match page["next_after"].as_u64() {
                Some(n) => after = n,
                None => return out,
            }
        }
    }
}

/// The string of a JSON value that must be one.
pub fn str_of(v: &Value) -> String {
    v.as_str()
        .unwrap_or_else(|| panic!("not a string: {v}"))
        .to_owned()
}

/// The unsigned integer of a JSON value that must be one.
pub fn u64_of(v: &Value) -> u64 {
    v.as_u64()
        .unwrap_or_else(|| panic!("not an unsigned integer: {v}"))
}

/// The actions of a JSON annotation.
pub fn json_actions(v: &Value) -> Vec<Action> {
    serde_json::from_value(v["actions"].clone()).expect("actions")
}

/// The actions of a gRPC annotation.
pub fn pb_actions(r: &pb::AnnotateResponse) -> Vec<Action> {
    r.actions
        .iter()
        .cloned()
        .map(|a| Action::try_from(a).expect("an action"))
        .collect()
}

/// The `x-stagger-error` code of a gRPC status, or its gRPC code when it has none.
pub fn grpc_error_code(s: &tonic::Status) -> String {
    s.metadata()
        .get("x-stagger-error")
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned)
        .unwrap_or_else(|| format!("grpc:{:?}", s.code()))
}

/// A request to annotate `states` over gRPC.
pub fn annotate_request(run_id: &str, key: &str, states: &[Vec<f32>]) -> pb::AnnotateRequest {
    pb::AnnotateRequest {
        run_id: run_id.to_owned(),
        idempotency_key: key.to_owned(),
        states: stagger_proto::convert::states(states),
    }
}

/// `n` valid cartpole states (small values well inside the observation space), drawn from `rng`.
pub fn cartpole_states(rng: &mut impl rand::Rng, n: usize) -> Vec<Vec<f32>> {
    (0..n)
        .map(|_| (0..4).map(|_| rng.random_range(-0.2f32..0.2)).collect())
        .collect()
}
