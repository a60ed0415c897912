//! Connection hygiene of both listeners, one concept per module:
//!
//! - [`accept`]: the accept loop, which backs off instead of spinning when the process runs out of
//!   file descriptors, and hands wrapped connections to the HTTP server on a channel.
//! - [`limit`]: the cap on open connections per listener.
//! - [`descriptors`]: the open-file budget: the soft limit raised at start and the caps clamped
//!   to what it leaves after the server's own descriptors.
//! - [`idle`]: closes a connection without traffic for `network.idle_timeout_ms`.
//! - `linger`: closes a connection without a TCP reset, so the tail of a response is not lost.
//! - [`tls`]: rustls (ring provider) from PEM files, the handshake under a timeout.
//! - `http`: the HTTP listener's serve loop on hyper-util (header-read timeout, keep-alive,
//!   HTTP/2 limits, graceful drain) and its request timeout.
//!
//! The gRPC listener feeds the same [`Conn`]s to tonic (`serve_with_incoming_shutdown`).

pub mod accept;
pub mod descriptors;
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
