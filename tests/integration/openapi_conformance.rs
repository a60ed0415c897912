//! The OpenAPI document against the server that serves it. Schemathesis (pinned in
//! `scripts/python-requirements.txt`) reads `/openapi.json` from a real server (real ledger, real
//! experts), generates requests for every operation, valid ones and invalid ones, sends them, and
//! checks every answer against the document: no 5xx, every status documented, the content type and
//! the body as documented, valid data accepted, invalid data refused, and its other checks
//! (authentication enforced, other methods refused, created resources readable, ...).
//!
//! The requests carry keys as a client would: an account's key, the admin key on `/v1/admin` and
//! the annotation page's routes. The reads are pinned to a run and an account that have charges,
//! so the answers' schemas are checked on real data.
//!
//! Two parts, one run. Examples, coverage and fuzzing draw values from the document alone (not
//! from earlier answers): there a valid request must be accepted, whatever its shape. The stateful
//! part then chains the operations through the links schemathesis infers (an opened run's id into
//! annotate, a created account into its top-up, ...), and there some refusals depend on what the
//! server holds, which no document can say: a state outside the run's expert's observation space,
//! an expert paired with an environment of other spaces, a budget that would pass 2^63 - 1, an
//! idempotency key used before with another payload, a revoked key rotated, a spending series over
//! more than 100,000 buckets. For those operations, in that part only, that documented status
//! counts as an accepted answer.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use serde_json::{Value, json};

use crate::harness::{TestServer, venv_python};

/// Examples schemathesis draws per operation and part (`STAGGER_SCHEMATHESIS_EXAMPLES` for more).
const MAX_EXAMPLES: u32 = 40;
/// The seed of every draw (`STAGGER_SCHEMATHESIS_SEED` for another).
const SEED: u64 = 20_251_224;

/// `var` as a number, or `default`.
fn setting(var: &str, default: u64) -> u64 {
    std::env::var(var)
        .ok()
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{var}={v} is not a number"))
        })
        .unwrap_or(default)
}

/// The statuses schemathesis accepts for valid data by default.
const ACCEPTED: [&str; 8] = ["2xx", "3xx", "401", "403", "404", "409", "429", "5xx"];

/// The statuses schemathesis takes for a refusal of invalid data by default, and 413: an annotate
/// batch over `limits.max_batch` (the document's `maxItems`) is refused as too large.
const REFUSED: [&str; 13] = [
    "400", "401", "403", "404", "405", "406", "409", "413", "415", "422", "428", "429", "5xx",
];

/// POSTs `body` with `key`; the JSON answer, which must be a 200.
async fn post(base: &str, path: &str, key: &str, body: Value) -> Value {
    let r = reqwest::Client::new()
        .post(format!("{base}{path}"))
        .bearer_auth(key)
        .json(&body)
        .send()
        .await
        .expect("the server answers");
    assert_eq!(r.status(), 200, "POST {path}");
    r.json().await.expect("a JSON answer")
}

/// GETs `path` with `key`; the JSON answer, which must be a 200.
async fn get(base: &str, path: &str, key: &str) -> Value {
    let r = reqwest::Client::new()
        .get(format!("{base}{path}"))
        .bearer_auth(key)
        .send()
        .await
        .expect("the server answers");
    assert_eq!(r.status(), 200, "GET {path}");
    r.json().await.expect("a JSON answer")
}

fn text(v: &Value) -> String {
    v.as_str().expect("a string").to_owned()
}

/// A TOML string.
fn quoted(s: &str) -> String {
    Value::String(s.to_owned()).to_string()
}

/// The statuses valid data may get from `path` in the stateful part: the defaults and `extra`.
fn stateful_exception(path: &str, extra: &[&str], why: &str) -> String {
    let statuses: Vec<String> = ACCEPTED.iter().chain(extra).map(|s| quoted(s)).collect();
    format!(
        "\n# {why}\n[[operations]]\ninclude-path-regex = {}\n\
         phases.stateful.checks.positive_data_acceptance.expected-statuses = [{}]\n",
        quoted(&format!("^{}$", regex_escape(path))),
        statuses.join(", ")
    )
}

/// `path` as a regular expression matching itself.
fn regex_escape(path: &str) -> String {
    path.replace('{', "\\{").replace('}', "\\}")
}

/// The count before `word` in schemathesis' summary ("1440 generated, 1440 passed, 40 skipped").
fn count(output: &str, word: &str) -> Option<u64> {
    output.lines().rev().find_map(|line| {
        let words: Vec<&str> = line.split([' ', ',']).filter(|w| !w.is_empty()).collect();
        words
            .windows(2)
            .find(|w| w[1] == word)
            .and_then(|w| w[0].parse().ok())
    })
}

/// The schemathesis configuration: keys, pinned identifiers, the two parts' rules.
fn config(
    account_key: &str,
    admin_key: &str,
    account: &str,
    keys_account: &str,
    read_run: &str,
    close_run: &str,
) -> String {
    let pin = |path_regex: &str, name: &str, value: &str| {
        format!(
            "\n[[operations]]\ninclude-path-regex = {}\nparameters = {{ {} = {} }}\n",
            quoted(path_regex),
            quoted(&format!("path.{name}")),
            quoted(value)
        )
    };
    let mut toml = format!(
        "headers = {{ Authorization = {} }}\n\
         # Examples, coverage and fuzzing draw from the document alone.\n\
         [phases.examples.extra-data-sources]\nresponses = false\n\
         [phases.coverage.extra-data-sources]\nresponses = false\n\
         [phases.fuzzing.extra-data-sources]\nresponses = false\n\
         [checks.negative_data_rejection]\nexpected-statuses = [{}]\n\
         \n[[operations]]\ninclude-path-regex = {}\nheaders = {{ Authorization = {} }}\n",
        quoted(&format!("Bearer {account_key}")),
        REFUSED.map(quoted).join(", "),
        quoted("^/v1/(admin|human)/|^/v1/dashboard/human$"),
        quoted(&format!("Bearer {admin_key}")),
    );
    toml += &pin(
        "^/v1/admin/accounts/\\{account_id\\}/keys$",
        "account_id",
        keys_account,
    );
    toml += &pin(
        "^/v1/runs/\\{run_id\\}(/usage)?$|^/v1/dashboard/runs/",
        "run_id",
        read_run,
    );
    toml += &pin("^/v1/runs/\\{run_id\\}/close$", "run_id", close_run);
    toml += &pin("^/v1/dashboard/accounts/", "account_id", account);
    toml += &stateful_exception(
        "/v1/runs",
        &["400"],
        "An expert paired with an environment of other spaces.",
    );
    toml += &stateful_exception(
        "/v1/runs/{run_id}/annotate",
        &["400", "402", "422"],
        "States outside the run's expert's observation space; the budget; a key used before.",
    );
    toml += &stateful_exception(
        "/v1/runs/{run_id}/demonstrate",
        &["402", "422"],
        "The budget; a key used before with another payload.",
    );
    toml += &stateful_exception(
        "/v1/admin/accounts/{account_id}/top-up",
        &["400", "422"],
        "A budget that would pass 2^63 - 1; a key used before with another amount.",
    );
    toml += &stateful_exception(
        "/v1/admin/accounts/{account_id}/keys/{key_id}/rotate",
        &["400"],
        "A revoked key cannot be rotated.",
    );
    toml += &stateful_exception(
        "/v1/dashboard/series",
        &["400"],
        "Charges spread over more than 100,000 buckets of the width asked for.",
    );
    toml
}

/// Runs schemathesis in `dir`: its exit status and its output.
fn schemathesis(python: &Path, dir: &Path, schema_url: &str) -> (bool, String) {
    let mut cmd = Command::new("timeout");
    cmd.args(["--kill-after=10", "600"])
        .arg(python)
        .args([
            "-c",
            "import sys; from schemathesis.cli import schemathesis; sys.exit(schemathesis())",
            "--config-file",
            "schemathesis.toml",
            "--no-color",
            "run",
            schema_url,
            "--checks",
            "all",
            "--mode",
            "all",
            "--seed",
            &setting("STAGGER_SCHEMATHESIS_SEED", SEED).to_string(),
            "--max-examples",
            &setting("STAGGER_SCHEMATHESIS_EXAMPLES", MAX_EXAMPLES.into()).to_string(),
            "--workers",
            "1",
            // Slow generation on a loaded machine is no finding about the server.
            "--suppress-health-check",
            "too_slow",
            "--generation-database",
            "none",
        ])
        // Its caches and any report stay in the temporary directory.
        .current_dir(dir)
        .env("COLUMNS", "120")
        .env("PYTHONDONTWRITEBYTECODE", "1");
    let out = cmd
        .output()
        .expect("schemathesis starts (through timeout(1))");
    let output = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), output)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_the_server_as_its_openapi_document_says() {
    let python = venv_python();
    let probe = Command::new(&python)
        .args(["-c", "import schemathesis; print(schemathesis.__version__)"])
        .output()
        .expect("the venv's python runs");
    assert!(
        probe.status.success(),
        "schemathesis does not import from .venv: run scripts/python-env (it installs the pinned \
         packages of scripts/python-requirements.txt)\n{}",
        String::from_utf8_lossy(&probe.stderr)
    );
    let version = String::from_utf8_lossy(&probe.stdout).trim().to_owned();

    // Few experts (no bridged ones, whose rollouts take seconds), few episodes a demonstration.
    let t = TestServer::start_with(|c| {
        c.experts = Some(
            ["cartpole", "pendulum", "xor", "hybrid-toy"]
                .map(String::from)
                .to_vec(),
        );
        c.limits.max_demo_episodes = 3;
    })
    .await;
    let base = t.server().http_url();
    let admin = t.server().admin_key().to_owned();

    // The caller's account, with a run that has charges of both kinds (read), one to close, and
    // an account whose keys the admin operations create and list.
    let (account, key) = t
        .server()
        .create_account("caller", 1_000_000)
        .await
        .unwrap();
    let (keys_account, _) = t.server().create_account("keys", 10).await.unwrap();
    let open = |label: &str| json!({"expert": "cartpole", "label": label});
    let read_run = text(&post(&base, "/v1/runs", &key, open("read")).await["run_id"]);
    let close_run = text(&post(&base, "/v1/runs", &key, open("close")).await["run_id"]);
    let states = json!({"idempotency_key": "setup-a", "states": [[0.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0]]});
    post(
        &base,
        &format!("/v1/runs/{read_run}/annotate"),
        &key,
        states,
    )
    .await;
    let demo = json!({"idempotency_key": "setup-d", "episodes": 1, "seed": 1});
    post(
        &base,
        &format!("/v1/runs/{read_run}/demonstrate"),
        &key,
        demo,
    )
    .await;

    let dir = tempfile::tempdir().unwrap();
    let toml = config(&key, &admin, &account, &keys_account, &read_run, &close_run);
    std::fs::write(dir.path().join("schemathesis.toml"), &toml).unwrap();
    let started = Instant::now();
    let (ok, output) = {
        let (python, dir, url) = (
            python.clone(),
            dir.path().to_owned(),
            format!("{base}/openapi.json"),
        );
        tokio::task::spawn_blocking(move || schemathesis(&python, &dir, &url))
            .await
            .expect("the schemathesis thread")
    };
    let took = started.elapsed();
    assert!(
        ok,
        "schemathesis {version} found the server and its OpenAPI document disagreeing\n\
         {output}\nconfiguration:\n{toml}"
    );
    let generated = count(&output, "generated").unwrap_or(0);
    let passed = count(&output, "passed").unwrap_or(0);
    // Every operation of the document was tested, and every generated case passed.
    let doc: Value = reqwest::get(format!("{base}/openapi.json"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let operations: usize = doc["paths"]
        .as_object()
        .unwrap()
        .values()
        .map(|p| p.as_object().unwrap().len())
        .sum();
    // All but `GET /openapi.json`, which schemathesis reads rather than tests.
    let tested = operations - 1;
    assert!(
        output.contains(&format!("Selected: {tested}/{tested}"))
            && output.contains(&format!("Tested: {tested}")),
        "not all {tested} operations were tested\n{output}"
    );
    assert!(generated >= 1_000, "only {generated} cases\n{output}");
    assert_eq!(passed, generated, "{output}");
    for word in ["failure", "failures", "errors", "error"] {
        assert_eq!(count(&output, word), None, "{word}\n{output}");
    }

    // The server took it all as the rules say: it is still ready, no account spent more than its
    // budget, and the caller's spending is the sum of its runs' ledger entries.
    let ready = reqwest::get(format!("{base}/readyz")).await.unwrap();
    assert_eq!(ready.status(), 200);
    let accounts = get(&base, "/v1/admin/accounts", &admin).await;
    for a in accounts["accounts"].as_array().unwrap() {
        let (budget, spent) = (a["budget"].as_u64().unwrap(), a["spent"].as_u64().unwrap());
        assert!(spent <= budget, "{a}");
    }
    let mut charged = 0;
    let mut after: Option<String> = None;
    loop {
        let cursor = after
            .as_ref()
            .map(|a| format!("&after={a}"))
            .unwrap_or_default();
        let page = get(
            &base,
            &format!("/v1/dashboard/accounts/{account}/runs?limit=100{cursor}"),
            &key,
        )
        .await;
        for run in page["runs"].as_array().unwrap() {
            let id = text(&run["run_id"]);
            let mut entries_after = 0;
            loop {
                let entries = get(
                    &base,
                    &format!("/v1/dashboard/runs/{id}/entries?limit=1000&after={entries_after}"),
                    &key,
                )
                .await;
                for e in entries["entries"].as_array().unwrap() {
                    charged += e["amount"].as_u64().unwrap();
                }
                match entries["next_after"].as_u64() {
                    Some(a) => entries_after = a,
                    None => break,
                }
            }
        }
        match page["next_after"].as_str() {
            Some(a) => after = Some(a.to_owned()),
            None => break,
        }
    }
    let usage = get(&base, "/v1/usage", &key).await;
    assert_eq!(usage["spent"].as_u64().unwrap(), charged, "{usage}");
    println!(
        "schemathesis {version}: {generated} cases generated, {passed} passed, 0 failures, in \
         {:.1} s",
        took.as_secs_f64()
    );
}
