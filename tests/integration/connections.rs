//! Connection hygiene against a real server on loopback, with short timeouts: slow-header and
//! silent clients are cut, a live stream outlasts the idle timeout thanks to keep-alive pings, the
//! connection cap refuses the excess without starving the other listener, TLS end to end, and a
//! request cut by the request timeout is charged at most once and replayed on retry.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use stagger_learner::{GrpcAnnotator, GrpcConfig};
use stagger_proto::v1 as pb;
use stagger_proto::v1::annotation_client::AnnotationClient;
use stagger_server::{LocalServer, ServerConfig};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tonic::Code;
use tonic::transport::{Certificate, Channel, ClientTlsConfig};

use crate::harness::{Bearer, JsonAnswer, TestServer, cartpole_states, pb_states};

/// Short timeouts: header 300 ms, idle 600 ms, pings every 150 ms.
fn short(c: &mut ServerConfig) {
    c.network.header_read_timeout_ms = 300;
    c.network.idle_timeout_ms = 600;
    c.network.http2_keepalive_interval_ms = 150;
    c.network.http2_keepalive_timeout_ms = 1_000;
}

/// Reads until the server closes the connection (EOF or reset); the time it took, or `None` if
/// it was still open after `within`.
async fn closed_within(s: &mut TcpStream, within: Duration) -> Option<Duration> {
    let start = Instant::now();
    let mut sink = Vec::new();
    match tokio::time::timeout(within, s.read_to_end(&mut sink)).await {
        Ok(_) => Some(start.elapsed()),
        Err(_) => None,
    }
}

async fn healthz(addr: SocketAddr) -> bool {
    matches!(
        tokio::time::timeout(
            Duration::from_secs(3),
            reqwest::get(format!("http://{addr}/healthz"))
        )
        .await,
        Ok(Ok(r)) if r.status() == 200
    )
}

async fn open_run(c: &mut crate::harness::Client) -> String {
    c.open_run(pb::OpenRunRequest {
        expert: "cartpole".into(),
        environment: String::new(),
        budget_cap: None,
        label: "net".into(),
    })
    .await
    .expect("open run")
    .into_inner()
    .run_id
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_never_finishes_its_headers_is_cut_after_the_header_timeout() {
    let t = TestServer::start_with(|c| {
        short(c);
        c.network.idle_timeout_ms = 10_000;
    })
    .await;
    let mut s = TcpStream::connect(t.server().http_addr()).await.unwrap();
    s.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n").await.unwrap();
    let took = closed_within(&mut s, Duration::from_secs(5))
        .await
        .expect("the slow-header connection is still open after 5 s");
    assert!(
        took >= Duration::from_millis(200) && took < Duration::from_secs(3),
        "{took:?}"
    );
    // The listener still serves complete requests.
    assert!(healthz(t.server().http_addr()).await);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_connections_are_closed_after_the_idle_timeout_on_both_listeners() {
    let t = TestServer::start_with(|c| {
        short(c);
        // Longer than idle, so it is the idle timeout that closes the HTTP connection.
        c.network.header_read_timeout_ms = 10_000;
    })
    .await;
    let server = t.server();
    for addr in [server.grpc_addr(), server.http_addr()] {
        let mut s = TcpStream::connect(addr).await.unwrap();
        let took = closed_within(&mut s, Duration::from_secs(5))
            .await
            .unwrap_or_else(|| panic!("a silent connection to {addr} is open after 5 s"));
        assert!(
            took >= Duration::from_millis(450) && took < Duration::from_secs(3),
            "{addr}: {took:?}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_annotate_stream_outlasts_the_idle_and_request_timeouts() {
    let t = TestServer::start_with(|c| {
        short(c);
        // Shorter than the stream's life: it bounds the time to the response head only.
        c.network.request_timeout_ms = 400;
    })
    .await;
    let (_, key) = t.account("ada", 1_000).await;
    let mut c = t.client(Some(&key)).await;
    let run = open_run(&mut c).await;
    let states = cartpole_states(4, 1);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut answers = c
        .annotate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    let request = |i: usize| pb::AnnotateRequest {
        run_id: run.clone(),
        idempotency_key: format!("k{i}"),
        states: pb_states(&states[i..i + 1]),
    };
    tx.send(request(0)).await.unwrap();
    answers.next().await.unwrap().unwrap();
    // Silent for 2.5 idle timeouts: only the server's pings and the client's answers cross.
    tokio::time::sleep(Duration::from_millis(1_500)).await;
    tx.send(request(1)).await.unwrap();
    let r = tokio::time::timeout(Duration::from_secs(5), answers.next())
        .await
        .expect("an answer")
        .expect("the stream is open")
        .expect("the call succeeds");
    assert_eq!(r.idempotency_key, "k1");
    drop(tx);
    assert!(answers.next().await.is_none());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_the_connection_cap_new_connections_are_closed_and_the_other_listener_serves() {
    let t = TestServer::start_with(|c| {
        short(c);
        c.network.max_connections = 3;
    })
    .await;
    let server = t.server();
    let mut held = Vec::new();
    for _ in 0..3 {
        held.push(TcpStream::connect(server.grpc_addr()).await.unwrap());
    }
    // Give the accept loop a moment to admit the three.
    tokio::time::sleep(Duration::from_millis(100)).await;
    for _ in 0..2 {
        let mut extra = TcpStream::connect(server.grpc_addr()).await.unwrap();
        let took = closed_within(&mut extra, Duration::from_millis(400))
            .await
            .expect("a connection over the cap is closed at once");
        assert!(took < Duration::from_millis(400), "{took:?}");
    }
    // The HTTP listener has its own cap.
    assert!(healthz(server.http_addr()).await);
    // Once the idle ones are closed, a new client is served.
    for s in &mut held {
        closed_within(s, Duration::from_secs(3))
            .await
            .expect("an idle connection at the cap is closed");
    }
    // Lingering sockets hold their slot until the peer has closed too.
    drop(held);
    tokio::time::sleep(Duration::from_millis(100)).await;
    let (_, key) = tokio::time::timeout(Duration::from_secs(5), t.account("bo", 10))
        .await
        .expect("a new gRPC client is served once the idle connections are gone");
    assert!(!key.is_empty());
}

/// A self-signed certificate for 127.0.0.1 and localhost, written as PEM files in `dir`; returns
/// (certificate path, key path, certificate PEM).
fn test_certificate(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf, String) {
    let c = rcgen::generate_simple_self_signed(vec!["127.0.0.1".into(), "localhost".into()])
        .expect("a certificate");
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, c.cert.pem()).unwrap();
    std::fs::write(&key, c.signing_key.serialize_pem()).unwrap();
    (cert, key, c.cert.pem())
}

/// `GET /healthz` over TLS, trusting `ca_pem`; the raw response.
async fn https_healthz(addr: SocketAddr, ca_pem: &str) -> String {
    use rustls::pki_types::pem::PemObject;
    let mut roots = rustls::RootCertStore::empty();
    roots
        .add(rustls::pki_types::CertificateDer::from_pem_slice(ca_pem.as_bytes()).unwrap())
        .unwrap();
    let config = rustls::ClientConfig::builder_with_provider(stagger_server::net::tls::provider())
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let connector = tokio_rustls::TlsConnector::from(Arc::new(config));
    let tcp = TcpStream::connect(addr).await.unwrap();
    let name = rustls::pki_types::ServerName::try_from("127.0.0.1").unwrap();
    let mut tls = connector.connect(name, tcp).await.expect("TLS handshake");
    tls.write_all(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(5), tls.read_to_end(&mut out)).await;
    String::from_utf8_lossy(&out).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_https_and_grpc_and_refuses_plain_text_cleanly() {
    let certs = tempfile::tempdir().unwrap();
    let (cert, key, ca_pem) = test_certificate(certs.path());
    let t = TestServer::start_with(|c| {
        c.network.tls_cert = Some(cert.clone());
        c.network.tls_key = Some(key.clone());
        c.network.header_read_timeout_ms = 1_000;
    })
    .await;
    let server = t.server();
    assert!(
        server.grpc_url().starts_with("https://"),
        "{}",
        server.grpc_url()
    );

    let response = https_healthz(server.http_addr(), &ca_pem).await;
    assert!(response.starts_with("HTTP/1.1 200"), "{response}");
    assert!(response.ends_with("ok"), "{response}");

    // gRPC over TLS with tonic, trusting the test certificate.
    let channel = Channel::from_shared(server.grpc_url())
        .unwrap()
        .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&ca_pem)))
        .unwrap()
        .connect()
        .await
        .expect("a TLS channel");
    let admin_key = format!("Bearer {}", server.admin_key()).parse().unwrap();
    let mut admin = stagger_proto::v1::admin_client::AdminClient::with_interceptor(
        channel.clone(),
        Bearer(Some(admin_key)),
    );
    let created = admin
        .create_account(pb::CreateAccountRequest {
            name: "tls".into(),
            budget: 100,
            offline_price: None,
            interactive_price: None,
        })
        .await
        .expect("a call over TLS")
        .into_inner();

    // The learner's client with --ca-cert.
    let ca_file = certs.path().join("ca.pem");
    std::fs::write(&ca_file, &ca_pem).unwrap();
    let url = server.grpc_url();
    let api_key = created.api_key.clone();
    let learner = tokio::task::spawn_blocking(move || {
        let mut config = GrpcConfig::new(url.clone(), api_key.clone());
        config.target.ca_cert = Some(ca_file);
        let ok = GrpcAnnotator::connect(config).map(drop);
        let without_ca = GrpcAnnotator::connect(GrpcConfig::new(url, api_key)).err();
        (ok, without_ca)
    })
    .await
    .unwrap();
    learner
        .0
        .expect("the learner connects over TLS with the CA file");
    let e = learner
        .1
        .expect("https without a CA file is refused")
        .to_string();
    assert!(e.contains("CA certificate"), "{e}");

    // Plain text against the TLS listeners fails at once, without hanging.
    let plain = Channel::from_shared(format!("http://{}", server.grpc_addr()))
        .unwrap()
        .connect_timeout(Duration::from_secs(2))
        .timeout(Duration::from_secs(3));
    let start = Instant::now();
    let e = match plain.connect().await {
        Ok(ch) => AnnotationClient::new(ch)
            .list_catalog(pb::ListCatalogRequest {})
            .await
            .expect_err("a plain-text call to a TLS listener fails"),
        Err(e) => tonic::Status::unavailable(e.to_string()),
    };
    assert!(start.elapsed() < Duration::from_secs(3), "{e:?}");
    assert_ne!(e.code(), Code::Ok);
    let mut s = TcpStream::connect(server.http_addr()).await.unwrap();
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut out = Vec::new();
    let read = tokio::time::timeout(Duration::from_secs(3), s.read_to_end(&mut out)).await;
    assert!(
        read.is_ok(),
        "a plain-text HTTP request to the TLS port hangs"
    );
    assert!(!String::from_utf8_lossy(&out).contains("200"), "{out:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missing_or_unreadable_certificate_stops_the_start_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = ServerConfig::with_data_dir(dir.path().join("data"));
    config.network.tls_cert = Some(dir.path().join("missing-cert.pem"));
    config.network.tls_key = Some(dir.path().join("missing-key.pem"));
    let e = LocalServer::start(config.clone())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("TLS certificate file") && e.contains("missing-cert.pem"),
        "{e}"
    );
    let (cert, _, _) = test_certificate(dir.path());
    config.network.tls_cert = Some(cert);
    std::fs::write(dir.path().join("missing-key.pem"), "garbage").unwrap();
    let e = LocalServer::start(config).await.unwrap_err().to_string();
    assert!(e.contains("TLS key file"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_cut_by_the_request_timeout_is_charged_at_most_once_and_replays() {
    let mut t = TestServer::start().await;
    let (_, key) = t.account("cy", 1_000_000).await;
    let run_id = open_run(&mut t.client(Some(&key)).await).await;
    // 1 ms: shorter than an fsynced commit, so most requests are cut at some point of their work.
    t.config.network.request_timeout_ms = 1;
    t.restart().await;
    let http = format!("http://{}", t.server().http_addr());
    let client = reqwest::Client::new();
    let auth = format!("Bearer {key}");
    // 2048 states a request: labelling them alone takes the expert about 2 ms, so every request
    // outlasts the 1 ms timeout at some point of its work whatever the disk's speed.
    const STATES: usize = 2048;
    let states = cartpole_states(STATES, 2);
    let body = serde_json::json!({"idempotency_key": "", "states": states});
    let mut cut = 0;
    // At least 20 requests, and more (up to 100) until one is cut.
    let mut sent = 0;
    while sent < 20 || (cut == 0 && sent < 100) {
        let i = sent;
        sent += 1;
        let mut b = body.clone();
        b["idempotency_key"] = format!("t{i}").into();
        let r = client
            .post(format!("{http}/v1/runs/{run_id}/annotate"))
            .header("authorization", &auth)
            .json(&b)
            .send()
            .await
            .unwrap();
        if r.status() == 503 {
            let e: serde_json::Value = r.json().await.unwrap();
            assert_eq!(e["error"]["code"], "request_timeout", "{e}");
            cut += 1;
        } else {
            assert_eq!(r.status(), 200);
        }
    }
    assert!(cut > 0, "no request was cut by a 1 ms timeout");
    // Retry every key with time to answer: each is charged exactly once in all.
    t.config.network.request_timeout_ms = 60_000;
    t.restart().await;
    let http = format!("http://{}", t.server().http_addr());
    let mut replayed = 0;
    for i in 0..sent {
        let mut b = body.clone();
        b["idempotency_key"] = format!("t{i}").into();
        let r: serde_json::Value = client
            .post(format!("{http}/v1/runs/{run_id}/annotate"))
            .header("authorization", &auth)
            .json(&b)
            .answer()
            .await;
        assert_eq!(r["actions"].as_array().map(Vec::len), Some(STATES), "{r}");
        if r["replayed"] == true {
            replayed += 1;
        }
    }
    assert!(
        replayed >= sent - cut,
        "{replayed} replays, {cut} cut of {sent}"
    );
    let usage: serde_json::Value = client
        .get(format!("{http}/v1/runs/{run_id}/usage"))
        .header("authorization", &auth)
        .answer()
        .await;
    assert_eq!(usage["interactive_count"], sent * STATES, "{usage}");
}
