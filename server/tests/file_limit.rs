//! The real `stagger-server` binary out of file descriptors: more connections than it has
//! descriptors must not make it spin (its accept loops back off on EMFILE), and once the clients
//! leave it serves gRPC and HTTP again. The server fits its connection caps to the open-file limit
//! it starts with (`server/tests/process/file_limits.rs`), so here the limit is lowered under the
//! running process (prlimit), below what its caps were fitted to: descriptors nobody foresaw.

#![cfg(target_os = "linux")]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The server process, killed when dropped.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Seconds of CPU (user + system) the process has used, from `/proc/PID/stat`.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("the process runs");
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = &stat[stat.rfind(')').expect("a command name") + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    let ticks: u64 = fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
    let hz = Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse::<u64>().ok())
        .unwrap_or(100);
    ticks as f64 / hz as f64
}

/// `GET /healthz` with a plain socket; true on a 200 answer within a second.
fn healthz(addr: SocketAddr) -> bool {
    let Ok(mut s) = TcpStream::connect_timeout(&addr, Duration::from_secs(1)) else {
        return false;
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(1)));
    if s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .is_err()
    {
        return false;
    }
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    out.starts_with("HTTP/1.1 200")
}

/// A gRPC call without a key: answered UNAUTHENTICATED by a server that serves.
async fn grpc_answers(addr: SocketAddr) -> bool {
    let call = async {
        let channel = tonic::transport::Channel::from_shared(format!("http://{addr}"))
            .ok()?
            .connect()
            .await
            .ok()?;
        let mut client = stagger_proto::v1::annotation_client::AnnotationClient::new(channel);
        let status = client
            .list_catalog(stagger_proto::v1::ListCatalogRequest {})
            .await
            .err()?;
        Some(status.code() == tonic::Code::Unauthenticated)
    };
    matches!(
        tokio::time::timeout(Duration::from_secs(2), call).await,
        Ok(Some(true))
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn more_connections_than_file_descriptors_do_not_make_the_server_spin() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(r#"ulimit -S -n 1024 && ulimit -H -n 1024 && exec "$0" "$@""#)
        .arg(env!("CARGO_BIN_EXE_stagger-server"))
        .args(["--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"])
        .arg("--data-dir")
        .arg(dir.path().join("data"))
        .args(["--experts", "cartpole"])
        .env("STAGGER_LOG", "error")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("the server binary starts");
    let stdout = child.stdout.take().unwrap();
    let server = Server(child);
    let pid = server.0.id();
    // Read all it prints (a closed pipe would fail its later prints).
    let (lines_tx, lines) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = lines_tx.send(line);
        }
    });
    // "stagger-server listening: gRPC http://A  HTTP http://B"
    let line = loop {
        let line = lines
            .recv_timeout(Duration::from_secs(30))
            .expect("the server prints its addresses");
        if line.contains("listening:") {
            break line;
        }
    };
    let addrs: Vec<SocketAddr> = line
        .split_whitespace()
        .filter_map(|w| w.strip_prefix("http://"))
        .map(|a| a.parse().unwrap())
        .collect();
    let [grpc, http] = addrs[..] else {
        panic!("no addresses in {line:?}")
    };
    assert!(healthz(http));
    // Fitted to 1024 the caps stay at their default of 400; now only 128 descriptors are left.
    rlimit::prlimit(
        pid as libc::pid_t,
        rlimit::Resource::NOFILE,
        Some((128, 128)),
        None,
    )
    .expect("prlimit lowers the server's open-file limit");

    // 200 silent connections: the server can take some 100 before it runs out of descriptors
    // (well under its cap of 400); the rest wait in the listen backlog, which keeps the listener
    // readable.
    let held: Vec<TcpStream> = (0..200)
        .map(|_| TcpStream::connect_timeout(&grpc, Duration::from_secs(2)).expect("connects"))
        .collect();
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Every descriptor in use: the accept loops are failing with EMFILE, not refusing at the cap.
    let open = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .unwrap()
        .count();
    assert!(open >= 126, "{open} descriptors open, limit 128");
    let before = cpu_seconds(pid);
    let start = Instant::now();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let used = cpu_seconds(pid) - before;
    let wall = start.elapsed().as_secs_f64();
    assert!(
        used < 0.5,
        "the server used {used:.2} s of CPU in {wall:.2} s while out of file descriptors"
    );

    drop(held);
    let deadline = Instant::now() + Duration::from_secs(15);
    let (mut grpc_ok, mut http_ok) = (false, false);
    while Instant::now() < deadline && !(grpc_ok && http_ok) {
        grpc_ok = grpc_ok || grpc_answers(grpc).await;
        http_ok = http_ok || healthz(http);
        if !(grpc_ok && http_ok) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    assert!(grpc_ok, "gRPC is not served after the connections closed");
    assert!(http_ok, "HTTP is not served after the connections closed");
    eprintln!("CPU while out of descriptors ({open} open, limit 128): {used:.3} s in {wall:.2} s");
}
