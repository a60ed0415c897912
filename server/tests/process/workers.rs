//! The environment bridge's worker processes never outlive the server that started them: a server
//! killed with SIGKILL (no destructor runs) leaves no Python worker behind. Needs the project's
//! Python environment (`scripts/python-env`).

use std::time::{Duration, Instant};

use serde_json::json;

use crate::common::*;

/// Process ids of the bridge workers whose parent is `parent`.
fn bridge_workers_of(parent: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").expect("/proc") {
        let Ok(entry) = entry else { continue };
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // pid (comm) state ppid ...: the fields after the last ')'.
        let after = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
        let ppid = after
            .split_whitespace()
            .nth(1)
            .and_then(|p| p.parse::<u32>().ok());
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        if ppid == Some(parent)
            && String::from_utf8_lossy(&cmdline).contains("stagger environment bridge")
        {
            out.push(pid);
        }
    }
    out
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit_once(')')
            .and_then(|(_, r)| r.split_whitespace().next())
            != Some("Z")
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bridge_workers_die_with_a_killed_server() {
    if let Err(e) = stagger_core::bridge::python() {
        panic!("this test needs the bridge's Python environment: {e}");
    }
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start(dir.path(), &["--experts", "hopper-bullet"]);
    let http = Http::new(&server.http_url);
    let (_, key) = http.account("bridge", 10_000).await;
    let run = http
        .ok_post(
            "/v1/runs",
            &key,
            &json!({"expert": "hopper-bullet", "label": "w"}),
        )
        .await;
    let run_id = str_of(&run["run_id"]);
    let demo = http
        .ok_post(
            &format!("/v1/runs/{run_id}/demonstrate"),
            &key,
            &json!({"idempotency_key": "d", "episodes": 1, "seed": 3, "mode": "one_state_per_episode"}),
        )
        .await;
    assert_eq!(u64_of(&demo["charged"]), 1, "{demo}");
    // The demonstration's worker waits in the pool for the next one.
    let workers = bridge_workers_of(server.pid());
    assert!(!workers.is_empty(), "no bridge worker under the server");
    server.kill();
    let deadline = Instant::now() + Duration::from_secs(5);
    while workers.iter().any(|&p| alive(p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let left: Vec<u32> = workers.into_iter().filter(|&p| alive(p)).collect();
    assert!(left.is_empty(), "workers {left:?} outlived their server");
}
