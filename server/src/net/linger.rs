//! Accepted connections that close without a TCP reset.
//!
//! When the server closes a connection (graceful shutdown: GOAWAY, the open streams finish, the
//! connection is dropped) the client may still be sending small frames, such as HTTP/2 window
//! updates for the response it is reading. Closing a socket with unread bytes makes the kernel answer
//! with RST instead of FIN, and an RST makes the client's kernel throw away whatever it has received
//! but not yet handed to the client: the tail of a response the server did send. (Seen as
//! "connection reset" at the end of a large demonstration streamed during shutdown.)
//!
//! [`LingeringTcp`] avoids that: when dropped it shuts its write side (FIN, after everything
//! written) and keeps reading and discarding until the peer closes too, for at most
//! [`LINGER`], on a task of its own. The connection's slot under the listener's cap
//! ([`super::limit`]) is held until then, so lingering sockets count against the cap too.

use std::io;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::OwnedSemaphorePermit;
use tonic::transport::server::{Connected, TcpConnectInfo};

/// Longest a closed connection keeps draining what the peer still sends.
pub const LINGER: Duration = Duration::from_secs(2);

/// A TCP connection that closes gracefully when dropped (see the module docs).
#[derive(Debug)]
pub struct LingeringTcp {
    inner: Option<TcpStream>,
    slot: Option<OwnedSemaphorePermit>,
}

impl LingeringTcp {
    /// Wraps an accepted connection holding `slot` (if any) until it is closed.
    pub fn new(stream: TcpStream, slot: Option<OwnedSemaphorePermit>) -> Self {
        Self {
            inner: Some(stream),
            slot,
        }
    }

    fn stream(&mut self) -> Pin<&mut TcpStream> {
        Pin::new(self.inner.as_mut().expect("present until dropped"))
    }
}

impl AsyncRead for LingeringTcp {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        self.stream().poll_read(cx, buf)
    }
}

impl AsyncWrite for LingeringTcp {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        self.stream().poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        self.stream().poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.as_ref().is_some_and(|s| s.is_write_vectored())
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        self.stream().poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        self.stream().poll_shutdown(cx)
    }
}

impl Connected for LingeringTcp {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> TcpConnectInfo {
        self.inner
            .as_ref()
            .expect("present until dropped")
            .connect_info()
    }
}

impl Drop for LingeringTcp {
    fn drop(&mut self) {
        let Some(mut stream) = self.inner.take() else {
            return;
        };
        let slot = self.slot.take();
        // Outside a runtime (nothing to drain on) the stream just closes.
        let Ok(runtime) = tokio::runtime::Handle::try_current() else {
            return;
        };
        runtime.spawn(async move {
            let _ = stream.shutdown().await;
            let mut sink = [0u8; 4096];
            let _ = tokio::time::timeout(LINGER, async {
                while let Ok(n) = stream.read(&mut sink).await {
                    if n == 0 {
                        break;
                    }
                }
            })
            .await;
            drop(slot);
        });
    }
}
