//! Connections that close after a while without traffic.
//!
//! [`Idle`] wraps a connection's byte stream: when neither a read nor a write has moved a byte for
//! its timeout, the pending read or write fails with [`io::ErrorKind::TimedOut`], and the HTTP
//! server over it closes the connection. This is what frees the socket of a client that connected
//! and went silent, or that stopped reading, on either listener. A live HTTP/2 client is not idle:
//! the server's keep-alive pings and the client's answers are traffic.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::time::{Instant, Sleep};

/// A byte stream that fails its pending I/O after `timeout` without traffic.
#[derive(Debug)]
pub struct Idle<T> {
    inner: T,
    timeout: Duration,
    last_traffic: Instant,
    timer: Pin<Box<Sleep>>,
}

impl<T> Idle<T> {
    /// Wraps `inner`; the clock starts now.
    pub fn new(inner: T, timeout: Duration) -> Self {
        let now = Instant::now();
        Self {
            inner,
            timeout,
            last_traffic: now,
            timer: Box::pin(tokio::time::sleep_until(now + timeout)),
        }
    }

    /// The wrapped stream.
    pub fn get_ref(&self) -> &T {
        &self.inner
    }

    fn traffic(&mut self) {
        self.last_traffic = Instant::now();
    }

    /// Ready with the error once the connection has been idle for the whole timeout; the timer is
    /// moved on lazily, so traffic costs one clock read and no timer update.
    fn poll_expired(&mut self, cx: &mut Context<'_>) -> Poll<io::Error> {
        loop {
            if self.timer.as_mut().poll(cx).is_pending() {
                return Poll::Pending;
            }
            let deadline = self.last_traffic + self.timeout;
            if deadline <= Instant::now() {
                return Poll::Ready(io::Error::new(
                    io::ErrorKind::TimedOut,
                    format!("no traffic for {} ms", self.timeout.as_millis()),
                ));
            }
            self.timer.as_mut().reset(deadline);
        }
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for Idle<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(&mut self.inner).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if buf.filled().len() > before {
                    self.traffic();
                }
                Poll::Ready(r)
            }
            Poll::Pending => self.poll_expired(cx).map(Err),
        }
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for Idle<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        match Pin::new(&mut self.inner).poll_write(cx, buf) {
            Poll::Ready(r) => {
                if matches!(r, Ok(n) if n > 0) {
                    self.traffic();
                }
                Poll::Ready(r)
            }
            Poll::Pending => self.poll_expired(cx).map(Err),
        }
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        match Pin::new(&mut self.inner).poll_write_vectored(cx, bufs) {
            Poll::Ready(r) => {
                if matches!(r, Ok(n) if n > 0) {
                    self.traffic();
                }
                Poll::Ready(r)
            }
            Poll::Pending => self.poll_expired(cx).map(Err),
        }
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match Pin::new(&mut self.inner).poll_flush(cx) {
            Poll::Ready(r) => Poll::Ready(r),
            Poll::Pending => self.poll_expired(cx).map(Err),
        }
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;

    #[tokio::test]
    async fn a_silent_stream_times_out_and_traffic_resets_the_clock() {
        let timeout = Duration::from_millis(200);
        let (a, mut b) = tokio::io::duplex(64);
        let mut idle = Idle::new(a, timeout);
        let mut buf = [0u8; 8];
        // Traffic every 100 ms keeps it open for twice the timeout.
        let start = Instant::now();
        for _ in 0..4 {
            tokio::time::sleep(Duration::from_millis(100)).await;
            b.write_all(b"x").await.unwrap();
            assert_eq!(idle.read(&mut buf).await.unwrap(), 1);
        }
        assert!(start.elapsed() >= 2 * timeout);
        let start = Instant::now();
        let e = idle.read(&mut buf).await.unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::TimedOut);
        let took = start.elapsed();
        assert!(took >= timeout && took < 5 * timeout, "{took:?}");
        // Writes count too.
        let (a, mut b) = tokio::io::duplex(64);
        let mut idle = Idle::new(a, timeout);
        tokio::time::sleep(Duration::from_millis(150)).await;
        idle.write_all(b"y").await.unwrap();
        let start = Instant::now();
        assert!(idle.read(&mut buf).await.is_err());
        let took = start.elapsed();
        assert!(took >= timeout && took < 5 * timeout, "{took:?}");
        assert_eq!(b.read(&mut buf).await.unwrap(), 1);
    }
}
