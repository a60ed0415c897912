//! Connection hygiene of both listeners, one concept per module:
//!
//! - [`accept`]: the accept loop, which backs off instead of spinning when the process runs out of
//!   file descriptors, and hands wrapped connections to the HTTP server on a channel.
//! - [`limit`]: the cap on open connections per listener.
//! - [`idle`]: closes a connection without traffic for `network.idle_timeout_ms`.
//! - `linger`: closes a connection without a TCP reset, so the tail of a response is not lost.
//! - [`tls`]: rustls (ring provider) from PEM files, the handshake under a timeout.
//! - `http`: the HTTP listener's serve loop on hyper-util (header-read timeout, keep-alive,
//!   HTTP/2 limits, graceful drain) and its request timeout.
//!
//! The gRPC listener feeds the same [`Conn`]s to tonic (`serve_with_incoming_shutdown`).

pub mod accept;
pub(crate) mod http;
pub mod idle;
pub mod limit;
mod linger;
pub mod tls;

use std::io;
use std::pin::Pin;
use std::task::{Context, Poll};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio_rustls::server::TlsStream;
use tonic::transport::server::{Connected, TcpConnectInfo};

pub use linger::{LINGER, LingeringTcp};

/// The byte stream under an accepted connection, before TLS.
pub type Tcp = idle::Idle<LingeringTcp>;

/// An accepted connection, plain or TLS, as both HTTP servers read it.
#[derive(Debug)]
pub struct Conn {
    io: ConnIo,
    info: TcpConnectInfo,
}

#[derive(Debug)]
enum ConnIo {
    Plain(Tcp),
    Tls(Box<TlsStream<Tcp>>),
}

impl Conn {
    /// A plain-text connection.
    pub fn plain(io: Tcp, info: TcpConnectInfo) -> Self {
        Self {
            io: ConnIo::Plain(io),
            info,
        }
    }

    /// A connection after its TLS handshake.
    pub fn tls(io: TlsStream<Tcp>, info: TcpConnectInfo) -> Self {
        Self {
            io: ConnIo::Tls(Box::new(io)),
            info,
        }
    }

    /// Whether the connection is TLS.
    pub fn is_tls(&self) -> bool {
        matches!(self.io, ConnIo::Tls(_))
    }
}

impl Connected for Conn {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> TcpConnectInfo {
        self.info.clone()
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        match &mut self.io {
            ConnIo::Plain(s) => Pin::new(s).poll_read(cx, buf),
            ConnIo::Tls(s) => Pin::new(s.as_mut()).poll_read(cx, buf),
        }
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        match &mut self.io {
            ConnIo::Plain(s) => Pin::new(s).poll_write(cx, buf),
            ConnIo::Tls(s) => Pin::new(s.as_mut()).poll_write(cx, buf),
        }
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        match &mut self.io {
            ConnIo::Plain(s) => Pin::new(s).poll_write_vectored(cx, bufs),
            ConnIo::Tls(s) => Pin::new(s.as_mut()).poll_write_vectored(cx, bufs),
        }
    }

    fn is_write_vectored(&self) -> bool {
        match &self.io {
            ConnIo::Plain(s) => s.is_write_vectored(),
            ConnIo::Tls(s) => s.is_write_vectored(),
        }
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match &mut self.io {
            ConnIo::Plain(s) => Pin::new(s).poll_flush(cx),
            ConnIo::Tls(s) => Pin::new(s.as_mut()).poll_flush(cx),
        }
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match &mut self.io {
            ConnIo::Plain(s) => Pin::new(s).poll_shutdown(cx),
            ConnIo::Tls(s) => Pin::new(s.as_mut()).poll_shutdown(cx),
        }
    }
}

/// The process's soft open-file limit, where the system tells it (Linux `/proc/self/limits`).
pub fn open_file_limit() -> Option<u64> {
    let limits = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = limits.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

/// Warns when both listeners at their cap could exhaust the open-file limit (then the accept
/// loops back off, see [`accept`], and the ledger may fail to open a file).
pub fn warn_if_cap_exceeds_file_limit(max_connections: usize) {
    let Some(limit) = open_file_limit() else {
        return;
    };
    let needed = (max_connections as u64)
        .saturating_mul(2)
        .saturating_add(64);
    if needed > limit {
        tracing::warn!(
            open_file_limit = limit,
            max_connections,
            "2 x network.max_connections + 64 exceeds the open-file limit: raise `ulimit -n` or \
             lower network.max_connections"
        );
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_open_file_limit_is_read_on_linux() {
        if cfg!(target_os = "linux") {
            assert!(super::open_file_limit().is_some_and(|n| n > 0));
        }
    }
}
