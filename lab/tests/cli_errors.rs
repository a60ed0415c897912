//! A user error of the real `stagger-learner` binary is a message, not a trace: with
//! `RUST_BACKTRACE=1` set (as a developer's shell may have it), a flag value the configuration
//! refuses prints `error: ...` with its causes and exits with status 1, without a backtrace.

mod support;

use support::learner;

/// Runs `stagger-learner ARGS` with `RUST_BACKTRACE=1`; returns (exit code, stdout, stderr).
fn refused(args: &[&str]) -> (Option<i32>, String, String) {
    let dir = tempfile::tempdir().unwrap();
    let o = learner()
        .args(args)
        .arg("--out")
        .arg(dir.path().join("out"))
        .env("RUST_BACKTRACE", "1")
        .env("RUST_LIB_BACKTRACE", "1")
        .output()
        .expect("the stagger-learner binary starts");
    assert!(
        !dir.path().join("out").exists(),
        "a refused configuration writes nothing"
    );
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Fails unless `stderr` is the message alone: no backtrace header, no frames.
fn assert_no_trace(stderr: &str) {
    for trace in [
        "backtrace",
        "Backtrace",
        "stack",
        "   0: ",
        "at ./",
        "at /",
        ".rs:",
    ] {
        assert!(!stderr.contains(trace), "{trace:?} in:\n{stderr}");
    }
}

#[test]
fn a_bad_flag_value_is_a_message_and_a_failure_status_even_with_rust_backtrace_set() {
    let (code, stdout, stderr) = refused(&["run", "--algo", "bc", "--budget", "0"]);
    assert_eq!(code, Some(1), "stdout: {stdout}\nstderr: {stderr}");
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("error: ") && l.contains("the budget must be at least 1 credit")),
        "{stderr}"
    );
    assert_no_trace(&stderr);
    assert!(
        stderr.lines().count() <= 3,
        "a message of a few lines:\n{stderr}"
    );

    // The same in compare, whose options are checked the same way.
    let (code, _, stderr) = refused(&["compare", "--algos", "bc", "--budget", "0"]);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("error: "), "{stderr}");
    assert!(stderr.contains("at least 1 credit"), "{stderr}");
    assert_no_trace(&stderr);
}
