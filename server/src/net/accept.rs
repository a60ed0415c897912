//! The accept loop of a listener: admits connections under the cap, wraps them (TCP_NODELAY,
//! lingering close, idle timeout, TLS) and hands them to the HTTP server over a channel.
//!
//! A failed `accept` never makes the loop spin. When the process or the system is out of file
//! descriptors or buffers (EMFILE, ENFILE, ENOBUFS, ENOMEM) the pending connection stays in the
//! backlog and the listener stays readable, so retrying at once would fail again at once, forever:
//! the loop sleeps instead, 50 ms doubling to 1 s while the failures last, and logs one warning per
//! burst. Errors that concern only the connection being accepted (aborted or reset before it was
//! taken, interrupted) are skipped without a pause. Anything else is treated like exhaustion.

use std::io;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio_rustls::TlsAcceptor;

use super::idle::Idle;
use super::limit::ConnectionLimit;
use super::linger::LingeringTcp;
use super::{Conn, tls};

/// First pause after an accept failed for lack of resources.
pub const BACKOFF_MIN: Duration = Duration::from_millis(50);
/// Longest pause between accept attempts while the failures last.
pub const BACKOFF_MAX: Duration = Duration::from_secs(1);

/// What a failed `accept` means for the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AcceptFailure {
    /// The connection went away before it was taken: skip it, accept the next one now.
    Connection,
    /// Out of descriptors or memory, or unknown: pause before trying again.
    Resources,
}

impl AcceptFailure {
    /// The class of an `accept` error.
    pub fn of(e: &io::Error) -> Self {
        use io::ErrorKind as K;
        if matches!(
            e.kind(),
            K::ConnectionAborted | K::ConnectionReset | K::Interrupted | K::WouldBlock
        ) {
            return Self::Connection;
        }
        match e.raw_os_error() {
            // Linux reports network errors of the new connection on accept (accept(2)).
            Some(libc::EPROTO | libc::ENOPROTOOPT | libc::EHOSTDOWN | libc::ENONET)
            | Some(libc::EHOSTUNREACH | libc::EOPNOTSUPP | libc::ENETUNREACH) => Self::Connection,
            _ => Self::Resources,
        }
    }
}

/// The pause schedule of one listener's failed accepts, and its once-per-burst logging.
#[derive(Debug)]
pub struct Backoff {
    listener: &'static str,
    next: Duration,
    /// Failures in the current burst (0: none).
    failures: u64,
}

impl Backoff {
    /// No failures yet.
    pub fn new(listener: &'static str) -> Self {
        Self {
            listener,
            next: BACKOFF_MIN,
            failures: 0,
        }
    }

    /// How long to pause after `e` (`None`: do not pause).
    pub fn failed(&mut self, e: &io::Error) -> Option<Duration> {
        match AcceptFailure::of(e) {
            AcceptFailure::Connection => {
                tracing::debug!(listener = self.listener, error = %e, "accept failed; skipped");
                None
            }
            AcceptFailure::Resources => {
                if self.failures == 0 {
                    tracing::warn!(
                        listener = self.listener,
                        error = %e,
                        "cannot accept connections; retrying with backoff (raise the open-file \
                         limit or lower network.max_connections)"
                    );
                }
                self.failures += 1;
                let pause = self.next;
                self.next = (self.next * 2).min(BACKOFF_MAX);
                Some(pause)
            }
        }
    }

    /// An accept succeeded: the burst, if any, is over.
    pub fn succeeded(&mut self) {
        if self.failures > 0 {
            tracing::info!(
                listener = self.listener,
                failed_accepts = self.failures,
                "accepting connections again"
            );
        }
        self.failures = 0;
        self.next = BACKOFF_MIN;
    }
}

/// What the accept loop does with each connection.
#[derive(Clone)]
pub struct AcceptSettings {
    /// Listener name for logs ("gRPC", "HTTP").
    pub listener: &'static str,
    /// The cap.
    pub limit: ConnectionLimit,
    /// Idle timeout of every connection.
    pub idle_timeout: Duration,
    /// TLS acceptor, when the listener serves TLS.
    pub tls: Option<TlsAcceptor>,
    /// Time a client has to finish the TLS handshake.
    pub handshake_timeout: Duration,
}

impl std::fmt::Debug for AcceptSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AcceptSettings")
            .field("listener", &self.listener)
            .field("limit", &self.limit)
            .field("idle_timeout", &self.idle_timeout)
            .field("tls", &self.tls.is_some())
            .field("handshake_timeout", &self.handshake_timeout)
            .finish()
    }
}

/// Starts accepting on `listener` in a task; connections arrive on the returned channel. The task
/// ends, closing the listener, when the receiver is dropped.
pub fn spawn(listener: TcpListener, settings: AcceptSettings) -> mpsc::Receiver<Conn> {
    let (tx, rx) = mpsc::channel(64);
    tokio::spawn(accept_loop(listener, settings, tx));
    rx
}

async fn accept_loop(listener: TcpListener, s: AcceptSettings, tx: mpsc::Sender<Conn>) {
    let mut backoff = Backoff::new(s.listener);
    loop {
        let accepted = tokio::select! {
            accepted = listener.accept() => accepted,
            _ = tx.closed() => return,
        };
        let tcp = match accepted {
            Ok((tcp, _)) => {
                backoff.succeeded();
                tcp
            }
            Err(e) => {
                if let Some(pause) = backoff.failed(&e) {
                    tokio::select! {
                        _ = tokio::time::sleep(pause) => {}
                        _ = tx.closed() => return,
                    }
                }
                continue;
            }
        };
        let Some(slot) = s.limit.admit(s.listener) else {
            drop(tcp);
            continue;
        };
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::warn!(listener = s.listener, error = %e, "could not set TCP_NODELAY");
        }
        let info = tonic::transport::server::TcpConnectInfo {
            local_addr: tcp.local_addr().ok(),
            remote_addr: tcp.peer_addr().ok(),
        };
        let io = Idle::new(LingeringTcp::new(tcp, Some(slot)), s.idle_timeout);
        match &s.tls {
            None => {
                if tx.send(Conn::plain(io, info)).await.is_err() {
                    return;
                }
            }
            // The handshake runs beside the loop, so a slow client holds only its own slot.
            Some(acceptor) => {
                let (acceptor, tx, timeout) = (acceptor.clone(), tx.clone(), s.handshake_timeout);
                tokio::spawn(async move {
                    if let Some(stream) = tls::handshake(&acceptor, io, timeout).await {
                        let _ = tx.send(Conn::tls(stream, info)).await;
                    }
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exhaustion_backs_off_doubling_and_connection_errors_do_not() {
        let mut b = Backoff::new("t");
        let emfile = io::Error::from_raw_os_error(libc::EMFILE);
        let pauses: Vec<_> = (0..7).map(|_| b.failed(&emfile).unwrap()).collect();
        let ms: Vec<u128> = pauses.iter().map(|d| d.as_millis()).collect();
        assert_eq!(ms, [50, 100, 200, 400, 800, 1000, 1000]);
        for kind in [
            io::ErrorKind::ConnectionAborted,
            io::ErrorKind::ConnectionReset,
            io::ErrorKind::Interrupted,
        ] {
            assert_eq!(b.failed(&io::Error::from(kind)), None);
        }
        assert_eq!(
            b.failed(&io::Error::from_raw_os_error(libc::ECONNABORTED)),
            None
        );
        b.succeeded();
        assert_eq!(b.failed(&emfile), Some(BACKOFF_MIN));
        for errno in [libc::ENFILE, libc::ENOBUFS, libc::ENOMEM] {
            let e = io::Error::from_raw_os_error(errno);
            assert_eq!(AcceptFailure::of(&e), AcceptFailure::Resources, "{e}");
        }
    }
}
