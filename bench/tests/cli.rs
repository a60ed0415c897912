//! The `stagger-bench` binary's own contract without a server: its help names every option, and
//! what cannot run exits with status 2 and a reason (the runs against a real server are in the
//! workspace integration tests).

use std::process::{Command, Output};

fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_stagger-bench"))
        .args(args)
        .env_remove("STAGGER_API_KEY")
        .output()
        .expect("the binary runs")
}

#[test]
fn help_names_the_options() {
    let out = bench(&["--help"]);
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for option in [
        "--grpc",
        "--http",
        "--stream",
        "--key",
        "STAGGER_API_KEY",
        "--expert",
        "--environment",
        "--run",
        "--clients",
        "--duration",
        "--requests",
        "--batch",
        "--kind",
        "--json",
        "Exit status",
    ] {
        assert!(help.contains(option), "{option} missing from:\n{help}");
    }
}

#[test]
fn what_cannot_run_exits_with_2_and_says_why() {
    // No server named.
    let out = bench(&["--key", "k", "--expert", "cartpole"]);
    assert_eq!(out.status.code(), Some(2));
    // No key.
    let out = bench(&["--grpc", "http://127.0.0.1:1", "--expert", "cartpole"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--key"));
    // Both an expert and a run.
    let out = bench(&[
        "--http",
        "http://127.0.0.1:1",
        "--key",
        "k",
        "--expert",
        "cartpole",
        "--run",
        "r",
    ]);
    assert_eq!(out.status.code(), Some(2));
    // A stream over HTTP.
    let out = bench(&[
        "--http",
        "http://127.0.0.1:1",
        "--stream",
        "--key",
        "k",
        "--run",
        "r",
    ]);
    assert_eq!(out.status.code(), Some(2));
    // A duration that is not positive.
    for d in ["--duration=-1", "--duration=0"] {
        let out = bench(&[
            "--http",
            "http://127.0.0.1:1",
            "--key",
            "k",
            "--run",
            "r",
            d,
        ]);
        assert_eq!(out.status.code(), Some(2));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("--duration must be a positive"), "{stderr}");
    }
}

#[test]
fn an_unreachable_server_is_a_clear_error() {
    // A port nobody listens on any more.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    for (flag, scheme) in [("--grpc", "http"), ("--http", "http")] {
        let url = format!("{scheme}://127.0.0.1:{port}");
        let out = bench(&[
            flag,
            &url,
            "--key",
            "k",
            "--expert",
            "cartpole",
            "--timeout",
            "5",
        ]);
        assert_eq!(out.status.code(), Some(2), "{flag}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(&url), "{flag}: {stderr}");
        assert!(stderr.contains("transport"), "{flag}: {stderr}");
    }
}
