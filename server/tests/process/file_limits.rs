//! The open-file limit and the connection caps (`stagger_server::net::descriptors`), on the real
//! binary with its default `network.max_connections` of 400 per listener:
//!
//! - under a soft limit of 256 whose hard limit is as low (so it cannot be raised), the caps are
//!   lowered to what the limit leaves after the server's own descriptors: with 400 idle connections
//!   on a listener, a new client is refused at once (accepted and closed) instead of waiting in the
//!   listen backlog until its timeout, and the other listener still serves;
//! - with room under the hard limit, the soft limit is raised as far as the caps need, and the
//!   server holds more connections than the limit it started with allowed.

#![cfg(target_os = "linux")]

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::common::*;

/// The time a new client may take to be served or refused.
const ONE_SECOND: Duration = Duration::from_secs(1);

/// What a new client got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Answer {
    /// An answer: `/healthz` 200, or a gRPC status from the service.
    Served,
    /// The connection was closed (or reset) without an answer.
    Refused,
}

/// The socket address of `http://A`.
fn socket(url: &str) -> SocketAddr {
    url.strip_prefix("http://")
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("not an http:// address: {url}"))
}

/// The soft and hard open-file limits of process `pid`, from `/proc/PID/limits`.
fn file_limits(pid: u32) -> (u64, u64) {
    let limits = std::fs::read_to_string(format!("/proc/{pid}/limits")).expect("/proc/PID/limits");
    let line = limits
        .lines()
        .find(|l| l.starts_with("Max open files"))
        .expect("a Max open files line");
    let numbers: Vec<u64> = line
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    (numbers[0], numbers[1])
}

/// Descriptors open in process `pid`.
fn open_descriptors(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .expect("/proc/PID/fd")
        .count()
}

/// The `fields` of the first JSON log line whose message contains `needle`, within 10 s.
fn logged(logs: &mpsc::Receiver<String>, needle: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = logs
            .recv_timeout(left)
            .unwrap_or_else(|e| panic!("no log line saying {needle:?} ({e})"));
        let Ok(v) = serde_json::from_str::<Value>(&line) else {
            continue;
        };
        if v["fields"]["message"]
            .as_str()
            .is_some_and(|m| m.contains(needle))
        {
            eprintln!("server logged: {line}");
            return v["fields"].clone();
        }
    }
}

/// `n` idle connections to `addr` (no bytes sent).
fn hold(addr: SocketAddr, n: usize) -> Vec<TcpStream> {
    (0..n)
        .map(|i| {
            TcpStream::connect_timeout(&addr, Duration::from_secs(5))
                .unwrap_or_else(|e| panic!("connection {i} to {addr}: {e}"))
        })
        .collect()
}

/// Waits until process `pid` has stopped taking descriptors (every pending connection accepted,
/// and kept or closed), at most 10 s; returns how many it has open.
fn settled(pid: u32) -> usize {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut last = open_descriptors(pid);
    loop {
        std::thread::sleep(Duration::from_millis(300));
        let now = open_descriptors(pid);
        if now == last || Instant::now() > deadline {
            return now;
        }
        last = now;
    }
}

/// `GET /healthz` from a new client: served or refused within a second, or `Err` (a timeout).
fn healthz(addr: SocketAddr) -> Result<Answer, String> {
    let start = Instant::now();
    let mut s =
        TcpStream::connect_timeout(&addr, ONE_SECOND).map_err(|e| format!("connect: {e}"))?;
    s.set_read_timeout(Some(ONE_SECOND)).unwrap();
    s.set_write_timeout(Some(ONE_SECOND)).unwrap();
    let refused = |e: &std::io::Error| {
        matches!(
            e.kind(),
            ErrorKind::ConnectionReset | ErrorKind::ConnectionAborted | ErrorKind::BrokenPipe
        )
    };
    if let Err(e) = s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n") {
        return if refused(&e) {
            Ok(Answer::Refused)
        } else {
            Err(format!("write: {e}"))
        };
    }
    let mut out = Vec::new();
    let answer = match s.read_to_end(&mut out) {
        Ok(_) if out.starts_with(b"HTTP/1.1 200") => Answer::Served,
        Ok(_) if out.is_empty() => Answer::Refused,
        Ok(_) => return Err(format!("answered {:?}", String::from_utf8_lossy(&out))),
        Err(e) if refused(&e) && out.is_empty() => Answer::Refused,
        Err(e) => return Err(format!("no answer within a second: {e}")),
    };
    let took = start.elapsed();
    if took > ONE_SECOND {
        return Err(format!("{answer:?} after {took:?}"));
    }
    Ok(answer)
}

/// A gRPC call without a key from a new client: served (UNAUTHENTICATED, from the service) or
/// refused (the connection closed) within a second, or `Err` (a timeout).
async fn grpc_call(url: &str) -> Result<Answer, String> {
    let call = async {
        let channel = match tonic::transport::Endpoint::from_shared(url.to_owned())
            .expect("url")
            .connect()
            .await
        {
            Ok(c) => c,
            Err(_) => return Answer::Refused,
        };
        let mut client = stagger_proto::v1::annotation_client::AnnotationClient::new(channel);
        match client
            .list_catalog(stagger_proto::v1::ListCatalogRequest {})
            .await
        {
            Err(s) if s.code() == tonic::Code::Unauthenticated => Answer::Served,
            _ => Answer::Refused,
        }
    };
    tokio::time::timeout(ONE_SECOND, call)
        .await
        .map_err(|_| "no answer within a second".to_owned())
}

/// Room for the test's own connections (800 and more) under this process's limit.
fn room_for_the_clients() {
    rlimit::increase_nofile_limit(4096).expect("the test's own open-file limit");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn under_a_soft_limit_of_256_a_client_over_the_cap_is_refused_at_once() {
    room_for_the_clients();
    let dir = tempfile::tempdir().unwrap();
    let (server, logs) =
        ServerProcess::start_under_file_limit(&dir.path().join("data"), &[], (256, 256), "warn");
    let pid = server.pid();
    let fit = logged(&logs, "lowered to fit the open-file limit");
    assert_eq!(
        file_limits(pid),
        (256, 256),
        "the hard limit allows no raise"
    );
    let per_listener = fit["per_listener"].as_u64().expect("per_listener");
    let reserve = fit["reserve"].as_u64().expect("reserve");
    assert_eq!(fit["max_connections"], 400);
    assert_eq!(fit["soft_limit"], 256);
    assert!(
        per_listener < 400 && 2 * per_listener + reserve <= 256,
        "both caps and the reserve fit the limit: {fit}"
    );
    let (http, grpc) = (socket(&server.http_url), socket(&server.grpc_url));
    assert_eq!(healthz(http), Ok(Answer::Served));

    // 400 idle connections on the HTTP listener, more than both its fitted cap and the descriptors
    // the limit has. The cap holds `per_listener` of them; the rest are closed as they come.
    let idle_http = hold(http, 400);
    let open_http = settled(pid);
    let took = Instant::now();
    assert_eq!(
        healthz(http),
        Ok(Answer::Refused),
        "a new /healthz over the cap"
    );
    let refused_in = took.elapsed();
    // The gRPC listener has its own cap, and the descriptors for it are still free.
    assert_eq!(grpc_call(&server.grpc_url).await, Ok(Answer::Served));

    // 400 more on the gRPC listener: a new gRPC client is refused at once as well.
    let idle_grpc = hold(grpc, 400);
    let open_both = settled(pid);
    assert_eq!(grpc_call(&server.grpc_url).await, Ok(Answer::Refused));
    assert_eq!(healthz(http), Ok(Answer::Refused));
    // Both caps full, under the limit: the server holds its connections and its own descriptors.
    assert!(
        open_both >= 2 * per_listener as usize && open_both < 256,
        "{open_both} descriptors open with both listeners at the cap of {per_listener}"
    );
    eprintln!(
        "soft limit 256 (hard 256): reserve {reserve}, cap {per_listener} per listener (configured \
         400); descriptors open {open_http} with 400 idle HTTP connections, {open_both} with 400 \
         more on gRPC; a new /healthz refused in {refused_in:?}"
    );

    // Once the clients leave, both serve again.
    drop(idle_http);
    drop(idle_grpc);
    let deadline = Instant::now() + Duration::from_secs(15);
    let (mut http_ok, mut grpc_ok) = (false, false);
    while Instant::now() < deadline && !(http_ok && grpc_ok) {
        http_ok = http_ok || healthz(http) == Ok(Answer::Served);
        grpc_ok = grpc_ok || grpc_call(&server.grpc_url).await == Ok(Answer::Served);
        if !(http_ok && grpc_ok) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    assert!(
        http_ok && grpc_ok,
        "serving again: HTTP {http_ok}, gRPC {grpc_ok}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_room_under_the_hard_limit_the_soft_limit_is_raised_and_the_caps_kept() {
    room_for_the_clients();
    let dir = tempfile::tempdir().unwrap();
    let (server, logs) =
        ServerProcess::start_under_file_limit(&dir.path().join("data"), &[], (256, 4096), "info");
    let pid = server.pid();
    let fit = logged(&logs, "the connection caps fit the open-file limit");
    let reserve = fit["reserve"].as_u64().expect("reserve");
    let (soft, hard) = file_limits(pid);
    assert_eq!(hard, 4096);
    assert_eq!(fit["soft_limit_at_start"], 256);
    assert_eq!(fit["soft_limit"], soft);
    assert_eq!(
        soft,
        (2 * 400 + reserve).min(4096),
        "raised as far as both caps of 400 and the reserve need"
    );

    // 300 idle connections: more than the limit it started with could hold beside its own.
    let http = socket(&server.http_url);
    let idle = hold(http, 300);
    let open = settled(pid);
    assert!(open > 300, "{open} descriptors open");
    assert_eq!(healthz(http), Ok(Answer::Served));
    assert_eq!(grpc_call(&server.grpc_url).await, Ok(Answer::Served));
    eprintln!(
        "soft limit 256 raised to {soft} (hard {hard}, reserve {reserve}); {open} descriptors open \
         with 300 idle connections, /healthz served"
    );
    drop(idle);
}
