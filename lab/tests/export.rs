//! The dataset export of a run directory (`dataset.parquet`, `dataset.jsonl`), produced by real runs
//! of `stagger-learner` against its embedded server and read from Python with pandas and Hugging
//! Face `datasets` (the repository's `.venv`, made by `scripts/python-env`).

mod support;

use std::path::{Path, PathBuf};
use std::process::Command;

use support::{assert_ok, json, json_lines, run};

/// The repository's Python; the test fails (never skips) without it.
fn python() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let python = root.join(".venv").join("bin").join("python");
    assert!(
        python.exists(),
        "{} is missing: run scripts/python-env (it installs pandas, pyarrow and datasets)",
        python.display()
    );
    python
}

/// Runs the Python reader on `dir` and returns the rows it counted.
fn read_from_python(dir: &Path) -> u64 {
    let cache = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_dataset.py");
    let o = Command::new(python())
        .arg(&script)
        .arg(dir)
        .arg(cache.path())
        .env("HF_HOME", cache.path())
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_HUB_DISABLE_TELEMETRY", "1")
        .output()
        .unwrap();
    assert_ok("read_dataset.py", &o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let n = stdout
        .lines()
        .find_map(|l| l.strip_prefix("ok "))
        .unwrap_or_else(|| panic!("read_dataset.py said {stdout}"));
    n.trim().parse().unwrap()
}

/// The dataset rows agree with the run's summary and ledger; returns them.
fn check_rows(dir: &Path) -> Vec<serde_json::Value> {
    let rows = json_lines(dir, "dataset.jsonl");
    let summary = json(dir, "summary.json");
    let run_id = summary["run_id"].as_str().unwrap();
    let tally = &summary["tally"];
    let bought = tally["offline"].as_u64().unwrap() + tally["interactive"].as_u64().unwrap();
    assert_eq!(rows.len() as u64, bought);
    let cost: u64 = rows.iter().map(|r| r["unit_cost"].as_u64().unwrap()).sum();
    assert_eq!(cost, summary["server_usage"]["spent"].as_u64().unwrap());
    let mut last_request = 0;
    for r in &rows {
        assert_eq!(r["run_id"], run_id);
        let request = r["request"].as_u64().unwrap();
        assert!(
            request == last_request || request == last_request + 1,
            "{r}"
        );
        last_request = request;
        assert_eq!(
            r["idempotency_key"].as_str().unwrap(),
            format!("{run_id}:{request}")
        );
    }
    rows
}

#[test]
fn a_discrete_run_exports_every_bought_state_readable_by_pandas_and_datasets() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("warm-stagger");
    // Offline and interactive labels at different prices, some held out for model selection.
    let args = [
        "--algo",
        "warm-stagger",
        "--env",
        "cartpole",
        "--budget",
        "80",
        "--offline-price",
        "1",
        "--interactive-price",
        "2",
        "--eval-every",
        "20",
        "--eval-episodes",
        "2",
        "--select",
        "best",
        "--seed",
        "1",
    ];
    assert_ok("the run", &run(&args, &out, &[]));
    let rows = check_rows(&out);
    let count = |k: &str, v: &str| rows.iter().filter(|r| r[k] == v).count();
    assert!(count("kind", "offline") > 0 && count("kind", "interactive") > 0);
    assert!(count("split", "held_out") > 0 && count("split", "train") > 0);
    for r in &rows {
        let price = if r["kind"] == "offline" { 1 } else { 2 };
        assert_eq!(r["unit_cost"], price, "{r}");
        assert!(r["action"].is_u64(), "{r}");
    }
    // Stagger's iterations: each interactive label after the offline start follows one more update.
    let rounds: Vec<u64> = rows
        .iter()
        .filter(|r| r["kind"] == "interactive")
        .map(|r| r["round"].as_u64().unwrap())
        .collect();
    assert!(rounds.windows(2).all(|w| w[1] == w[0] + 1), "{rounds:?}");
    assert_eq!(read_from_python(&out), rows.len() as u64);
}

#[test]
fn a_continuous_run_exports_action_vectors() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("dagger");
    let args = [
        "--algo",
        "dagger",
        "--env",
        "pendulum",
        "--budget",
        "420",
        "--eval-every",
        "100",
        "--eval-episodes",
        "1",
        "--seed",
        "2",
    ];
    assert_ok("the run", &run(&args, &out, &[]));
    let rows = check_rows(&out);
    assert!(rows.iter().all(|r| r["action"].is_array()));
    // DAgger's round 0 is the demonstration, round j the labels of the j-th rollout.
    assert!(
        rows.iter()
            .filter(|r| r["kind"] == "offline")
            .all(|r| r["round"] == 0)
    );
    assert!(
        rows.iter()
            .filter(|r| r["kind"] == "interactive")
            .all(|r| r["round"].as_u64().unwrap() >= 1)
    );
    assert_eq!(read_from_python(&out), rows.len() as u64);
}
