//! `stagger-learner run --resume`: a run killed midway (SIGKILL, SIGINT) and resumed from its
//! output directory ends with the result of an uninterrupted run with the same seed, and the
//! embedded server's ledger charged it exactly as much; other settings are refused, a finished run
//! is reported complete.

mod support;

use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use support::{assert_ok, json, json_lines, learner, ledger_charges, ledger_file, run, text};

/// A Stagger run on cartpole with held-out model selection (so the run draws labels to hold out
/// too), long enough to be interrupted midway.
const BUDGET: u64 = 240;
const ARGS: &[&str] = &[
    "--algo",
    "stagger",
    "--env",
    "cartpole",
    "--budget",
    "240",
    "--eval-every",
    "40",
    "--eval-episodes",
    "2",
    "--select",
    "best",
    "--seed",
    "5",
];

/// Starts the run in `out` and waits until the ledger has charged at least `credits`; fails if the
/// run ends first.
fn start_and_wait_for_charges(out: &Path, credits: u64) -> Child {
    let mut child = learner()
        .arg("run")
        .args(ARGS)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the stagger-learner binary starts");
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let (spent, _) = ledger_charges(&ledger_file(out));
        if spent >= credits {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before {credits} credits were charged ({spent})");
        }
        assert!(Instant::now() < deadline, "no charges after 120 s");
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run ended before it could be interrupted"
    );
    child
}

/// The summary without the server's run id (two ledgers name their runs differently).
fn summary_without_run_id(dir: &Path) -> serde_json::Value {
    let mut s = json(dir, "summary.json");
    s.as_object_mut().unwrap().remove("run_id");
    s
}

/// The dataset rows with the run id and the run-id part of the keys taken out.
fn dataset_without_run_id(dir: &Path) -> Vec<serde_json::Value> {
    let mut rows = json_lines(dir, "dataset.jsonl");
    for r in &mut rows {
        let o = r.as_object_mut().unwrap();
        let run_id = o.remove("run_id").unwrap();
        let key = o["idempotency_key"].as_str().unwrap().to_owned();
        let prefix = format!("{}:", run_id.as_str().unwrap());
        let n = key.strip_prefix(&prefix).expect("keys are run_id:counter");
        o.insert("idempotency_key".into(), n.into());
    }
    rows
}

/// Everything of `resumed` equals `reference` (the run id apart); returns the reference's cost.
fn assert_same_results(reference: &Path, resumed: &Path) -> u64 {
    assert_eq!(
        summary_without_run_id(resumed),
        summary_without_run_id(reference)
    );
    for file in ["curve.csv", "curve.jsonl", "labels.jsonl"] {
        assert_eq!(text(resumed, file), text(reference, file), "{file}");
    }
    assert_eq!(
        std::fs::read(resumed.join("model.safetensors")).unwrap(),
        std::fs::read(reference.join("model.safetensors")).unwrap(),
        "model.safetensors"
    );
    assert_eq!(
        dataset_without_run_id(resumed),
        dataset_without_run_id(reference)
    );
    let summary = json(reference, "summary.json");
    assert_eq!(summary["usage_matches"], true);
    summary["cost"].as_u64().unwrap()
}

#[test]
fn a_killed_run_resumes_to_the_uninterrupted_result_and_pays_the_same() {
    let tmp = tempfile::tempdir().unwrap();
    let reference = tmp.path().join("uninterrupted");
    let t = Instant::now();
    assert_ok("the uninterrupted run", &run(ARGS, &reference, &[]));
    eprintln!("uninterrupted run: {:?}", t.elapsed());
    let (reference_spent, reference_entries) = ledger_charges(&ledger_file(&reference));
    assert_eq!(reference_spent, BUDGET, "the run spends its budget");

    // Killed once a third of the budget is charged: SIGKILL, nothing is flushed or closed.
    let out = tmp.path().join("interrupted");
    let mut child = start_and_wait_for_charges(&out, BUDGET / 3);
    child.kill().unwrap();
    child.wait().unwrap();
    let (spent_at_kill, _) = ledger_charges(&ledger_file(&out));
    assert!(
        (BUDGET / 3..BUDGET).contains(&spent_at_kill),
        "{spent_at_kill}"
    );
    assert!(!out.join("summary.json").exists());
    let record = json(&out, "resume.json");
    assert_eq!(record["config"]["budget"], BUDGET);

    // Other settings than the recorded ones are refused, before anything is charged.
    let mut other = ARGS.to_vec();
    let budget_at = other.iter().position(|a| *a == "--budget").unwrap() + 1;
    other[budget_at] = "300";
    let refused = run(&other, &out, &["--resume"]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("cannot resume") && stderr.contains("budget: recorded 240, given 300"),
        "{stderr}"
    );
    let refused = run(ARGS, &out, &["--resume", "--interactive-price", "2"]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("interactive-price"), "{stderr}");
    // Nor does a fresh run start over it.
    let refused = run(ARGS, &out, &[]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("--resume"), "{stderr}");
    assert_eq!(ledger_charges(&ledger_file(&out)).0, spent_at_kill);

    let t = Instant::now();
    let resumed = run(ARGS, &out, &["--resume"]);
    assert_ok("the resumed run", &resumed);
    eprintln!("resumed after {spent_at_kill} credits: {:?}", t.elapsed());
    assert!(String::from_utf8_lossy(&resumed.stderr).contains("resuming run"));
    let cost = assert_same_results(&reference, &out);
    // The ledger charged the resumed run what it charged the uninterrupted one, one entry per
    // request: the labels bought before the kill were replayed, not paid again.
    assert_eq!(
        ledger_charges(&ledger_file(&out)),
        (reference_spent, reference_entries)
    );
    assert_eq!(cost, reference_spent);
    assert_eq!(json(&out, "summary.json")["run_id"], record["run_id"]);

    // A finished run is complete: nothing runs, nothing is charged.
    let again = run(ARGS, &out, &["--resume"]);
    assert_ok("resuming a finished run", &again);
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("complete"),
        "{}",
        String::from_utf8_lossy(&again.stdout)
    );
    assert_eq!(
        ledger_charges(&ledger_file(&out)),
        (reference_spent, reference_entries)
    );
    let nothing = run(ARGS, &tmp.path().join("never-started"), &["--resume"]);
    assert!(!nothing.status.success());
    assert!(String::from_utf8_lossy(&nothing.stderr).contains("nothing to resume"));
}

#[test]
fn an_interrupted_run_says_how_to_resume_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let child = start_and_wait_for_charges(&out, BUDGET / 2);
    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let interrupted = child.wait_with_output().unwrap();
    assert_eq!(interrupted.status.code(), Some(130));
    let stderr = String::from_utf8_lossy(&interrupted.stderr);
    assert!(
        stderr.contains("interrupted") && stderr.contains("--resume"),
        "{stderr}"
    );
    let spent_at_interrupt = ledger_charges(&ledger_file(&out)).0;
    assert!(spent_at_interrupt >= BUDGET / 2, "{spent_at_interrupt}");
    assert_ok("the resumed run", &run(ARGS, &out, &["--resume"]));
    let summary = json(&out, "summary.json");
    assert_eq!(summary["cost"], BUDGET);
    assert_eq!(summary["usage_matches"], true);
    assert_eq!(ledger_charges(&ledger_file(&out)).0, BUDGET);
}
