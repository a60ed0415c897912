//! The HTTP listener's serve loop: hyper-util's HTTP/1 + HTTP/2 server over the accepted
//! [`Conn`]s, with the header-read timeout (a client that never finishes its headers is cut), HTTP/1
//! keep-alive, HTTP/2 keep-alive pings and stream limit, the request timeout, and a graceful drain.
//!
//! The request timeout drops the handler's future when it fires. For the charging routes that is
//! safe: a charge is one ledger job that, once queued, commits whether or not anyone waits for its
//! answer, and it is committed before anything is sent, so a timed-out request is either not
//! charged at all or charged once with its response stored; a retry with the same idempotency key
//! then replays that response without charging again (the writer orders the retry after the first
//! charge, see `service/idempotency.rs`).

use std::future::Future;
use std::time::Duration;

use axum::Router;
use axum::extract::{Request, State};
use axum::http::StatusCode;
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto;
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::sync::mpsc;
use tower::ServiceExt;

use super::Conn;
use crate::config::NetworkConfig;
use crate::http::ApiError;

/// Code of a request that did not finish within `network.request_timeout_ms`.
pub const TIMEOUT: &str = "request_timeout";

/// Serves `router` on the connections of `incoming` until `stopped` resolves, then stops accepting
/// and waits for the open connections to finish their requests and close.
pub async fn serve(
    router: Router,
    mut incoming: mpsc::Receiver<Conn>,
    net: &NetworkConfig,
    stopped: impl Future<Output = ()>,
) {
    let router = router.layer(middleware::from_fn_with_state(
        net.request_timeout(),
        request_timeout,
    ));
    let mut builder = auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(net.header_read_timeout())
        .keep_alive(true);
    builder
        .http2()
        .timer(TokioTimer::new())
        .max_concurrent_streams(net.max_concurrent_streams)
        .keep_alive_interval(net.http2_keepalive_interval())
        .keep_alive_timeout(net.http2_keepalive_timeout());
    let graceful = GracefulShutdown::new();
    let mut stopped = std::pin::pin!(stopped);
    loop {
        let conn = tokio::select! {
            conn = incoming.recv() => match conn {
                Some(conn) => conn,
                None => break,
            },
            _ = &mut stopped => break,
        };
        let service = router
            .clone()
            .map_request(|req: Request<Incoming>| req.map(axum::body::Body::new));
        let conn = builder
            .serve_connection_with_upgrades(TokioIo::new(conn), TowerToHyperService::new(service))
            .into_owned();
        let conn = graceful.watch(conn);
        tokio::spawn(async move {
            if let Err(e) = conn.await {
                tracing::debug!(error = %e, "HTTP connection ended with an error");
            }
        });
    }
    // Closes the listener: the accept loop ends when its receiver is gone.
    drop(incoming);
    graceful.shutdown().await;
}

/// Answers 503 `request_timeout` when the handler has not answered within the limit.
async fn request_timeout(State(limit): State<Duration>, req: Request, next: Next) -> Response {
    match tokio::time::timeout(limit, next.run(req)).await {
        Ok(response) => response,
        Err(_) => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            TIMEOUT,
            format!(
                "the request did not finish within {} ms; a charging request may have been \
                 charged: retry it with the same idempotency key to receive its answer",
                limit.as_millis()
            ),
        )
        .into_response(),
    }
}
