//! The gRPC client: connections to one server shared by the generated stubs of `stagger-proto`,
//! the key on every call, the unary calls, the demonstration stream read to its end and the
//! annotation stream driven one request at a time. Every failure is a [`ClientError`]; retrying
//! is the caller's choice ([`crate::retry`]).

use tokio::sync::mpsc;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use stagger_proto::v1;
use stagger_proto::v1::admin_client::AdminClient;
use stagger_proto::v1::annotation_client::AnnotationClient;

use crate::bearer::Bearer;
use crate::error::ClientError;
use crate::target::Target;

/// Largest message sent or received (a demonstration of many long episodes is big).
const MAX_MESSAGE: usize = 256 << 20;

/// The connection under the stubs: tonic's channel (with the `fault-injection` feature, wrapped
/// in [`lossy::LossyChannel`]).
#[cfg(not(feature = "fault-injection"))]
pub type Transport = Channel;
/// The connection under the stubs: tonic's channel (with the `fault-injection` feature, wrapped
/// in [`lossy::LossyChannel`]).
#[cfg(feature = "fault-injection")]
pub type Transport = lossy::LossyChannel;

/// The generated annotation client over a shared connection, with the key.
pub type AnnotationStub = AnnotationClient<InterceptedService<Transport, Bearer>>;
/// The generated admin client over a shared connection, with the key.
pub type AdminStub = AdminClient<InterceptedService<Transport, Bearer>>;

/// A gRPC client of one server with one key, over one or more HTTP/2 connections.
#[derive(Clone)]
pub struct GrpcClient {
    url: String,
    channels: Vec<Transport>,
    bearer: Bearer,
    /// Answers still to lose (see [`GrpcClient::lose_next_responses`]).
    #[cfg(feature = "fault-injection")]
    lose: std::sync::Arc<std::sync::atomic::AtomicU32>,
}

impl std::fmt::Debug for GrpcClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrpcClient")
            .field("url", &self.url)
            .field("connections", &self.channels.len())
            .finish_non_exhaustive()
    }
}

impl GrpcClient {
    /// Opens `connections` (at least one) connections to `target`, sending `bearer` on every call.
    pub async fn connect(
        target: &Target,
        bearer: Bearer,
        connections: usize,
    ) -> Result<Self, ClientError> {
        let mut channels = Vec::new();
        for _ in 0..connections.max(1) {
            channels.push(target.channel().await?);
        }
        Ok(Self::over(&target.url, channels, bearer))
    }

    /// A client over connections already open to the server at `url` (at least one: an empty
    /// list is a bug of the caller and panics).
    pub fn over(url: &str, channels: Vec<Channel>, bearer: Bearer) -> Self {
        assert!(!channels.is_empty(), "a client needs a connection");
        #[cfg(feature = "fault-injection")]
        let lose = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(0));
        Self {
            url: url.to_owned(),
            #[cfg(feature = "fault-injection")]
            channels: channels
                .into_iter()
                .map(|c| lossy::LossyChannel::new(c, lose.clone()))
                .collect(),
            #[cfg(not(feature = "fault-injection"))]
            channels,
            bearer,
            #[cfg(feature = "fault-injection")]
            lose,
        }
    }

    /// The server's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The annotation stub on connection `lane` (modulo the connections).
    pub fn annotation(&self, lane: usize) -> AnnotationStub {
        let ch = self.channels[lane % self.channels.len()].clone();
        AnnotationClient::with_interceptor(ch, self.bearer.clone())
            .max_decoding_message_size(MAX_MESSAGE)
            .max_encoding_message_size(MAX_MESSAGE)
    }

    /// The admin stub on connection `lane` (modulo the connections).
    pub fn admin(&self, lane: usize) -> AdminStub {
        let ch = self.channels[lane % self.channels.len()].clone();
        AdminClient::with_interceptor(ch, self.bearer.clone())
            .max_decoding_message_size(MAX_MESSAGE)
            .max_encoding_message_size(MAX_MESSAGE)
    }

    /// The catalogue: experts, environments, prices.
    pub async fn catalog(&self) -> Result<v1::Catalog, ClientError> {
        Ok(self
            .annotation(0)
            .list_catalog(v1::ListCatalogRequest {})
            .await?
            .into_inner())
    }

    /// The catalogue's entry for `expert`; a [`crate::Status::Local`] failure when it has none.
    pub async fn expert(&self, expert: &str) -> Result<v1::ExpertInfo, ClientError> {
        self.catalog()
            .await?
            .experts
            .into_iter()
            .find(|e| e.name == expert)
            .ok_or_else(|| {
                ClientError::local(format!("the server's catalogue has no expert {expert:?}"))
            })
    }

    /// Opens a run of the key's account.
    pub async fn open_run(&self, req: v1::OpenRunRequest) -> Result<v1::Run, ClientError> {
        Ok(self.annotation(0).open_run(req).await?.into_inner())
    }

    /// Reads a run of the key's account.
    pub async fn get_run(&self, run_id: &str) -> Result<v1::Run, ClientError> {
        let req = v1::GetRunRequest {
            run_id: run_id.into(),
        };
        Ok(self.annotation(0).get_run(req).await?.into_inner())
    }

    /// Closes a run of the key's account.
    pub async fn close_run(&self, run_id: &str) -> Result<v1::Run, ClientError> {
        let req = v1::CloseRunRequest {
            run_id: run_id.into(),
        };
        Ok(self.annotation(0).close_run(req).await?.into_inner())
    }

    /// Usage of a run, or of the key's account with `None`.
    pub async fn usage(&self, run_id: Option<&str>) -> Result<v1::Usage, ClientError> {
        let req = v1::GetUsageRequest {
            run_id: run_id.unwrap_or_default().into(),
        };
        Ok(self.annotation(0).get_usage(req).await?.into_inner())
    }

    /// One unary annotate request on connection `lane`.
    pub async fn annotate(
        &self,
        lane: usize,
        req: v1::AnnotateRequest,
    ) -> Result<v1::AnnotateResponse, ClientError> {
        Ok(self.annotation(lane).annotate(req).await?.into_inner())
    }

    /// One demonstrate request on connection `lane`, its trajectories read to the end of the
    /// stream.
    pub async fn demonstrate(
        &self,
        lane: usize,
        req: v1::DemonstrateRequest,
    ) -> Result<Vec<v1::Trajectory>, ClientError> {
        let mut stream = self.annotation(lane).demonstrate(req).await?.into_inner();
        let mut out = Vec::new();
        while let Some(t) = stream.next().await {
            out.push(t?);
        }
        Ok(out)
    }

    /// Opens an `AnnotateStream` on connection `lane`.
    pub async fn open_stream(&self, lane: usize) -> Result<AnnotateStream, ClientError> {
        let (tx, rx) = mpsc::channel(1);
        let inbound = self
            .annotation(lane)
            .annotate_stream(ReceiverStream::new(rx))
            .await?
            .into_inner();
        Ok(AnnotateStream { tx, inbound })
    }

    /// Test hook: the next `n` answers of the server are thrown away after they arrived (any
    /// charge is committed) and reported as UNAVAILABLE, as a broken connection would. The
    /// retries that follow must replay, not pay again. Only with the `fault-injection` feature.
    #[cfg(feature = "fault-injection")]
    pub fn lose_next_responses(&self, n: u32) {
        self.lose.store(n, std::sync::atomic::Ordering::SeqCst);
    }
}

/// An open `AnnotateStream`: one request at a time, each answered before the next. After a
/// failure the stream is over; open another.
pub struct AnnotateStream {
    tx: mpsc::Sender<v1::AnnotateRequest>,
    inbound: tonic::Streaming<v1::AnnotateResponse>,
}

impl AnnotateStream {
    /// Sends one request on the stream and waits for its response.
    pub async fn annotate(
        &mut self,
        req: v1::AnnotateRequest,
    ) -> Result<v1::AnnotateResponse, ClientError> {
        if self.tx.send(req).await.is_err() {
            return Err(self.ended().await);
        }
        match self.inbound.next().await {
            Some(Ok(r)) => Ok(r),
            Some(Err(s)) => Err(ClientError::grpc(&s)),
            None => Err(ClientError::transport("the server ended the stream")),
        }
    }

    /// Why the stream is gone: its final status if the server sent one.
    async fn ended(&mut self) -> ClientError {
        match self.inbound.next().await {
            Some(Err(s)) => ClientError::grpc(&s),
            _ => ClientError::transport("the server ended the stream"),
        }
    }
}

/// The fault-injection hook, compiled only with the `fault-injection` feature (the workspace tests
/// enable it), so production calls go straight to tonic's channel.
#[cfg(feature = "fault-injection")]
pub mod lossy {
    use std::future::Future;
    use std::pin::Pin;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU32, Ordering};
    use std::task::{Context, Poll};

    use tonic::Status;
    use tonic::codegen::http;
    use tonic::transport::Channel;

    /// The channel, able to lose responses on purpose: after the server has answered (so any
    /// charge is committed), the answer is replaced by UNAVAILABLE, as a dropped connection would
    /// do. Used to test that retries reuse the idempotency key and never pay twice; inactive
    /// unless asked for.
    #[derive(Clone)]
    pub struct LossyChannel {
        inner: Channel,
        lose: Arc<AtomicU32>,
    }

    impl LossyChannel {
        /// Wraps `inner`; `lose` counts the answers still to lose.
        pub(super) fn new(inner: Channel, lose: Arc<AtomicU32>) -> Self {
            Self { inner, lose }
        }
    }

    impl tonic::codegen::Service<http::Request<tonic::body::Body>> for LossyChannel {
        type Response = http::Response<tonic::body::Body>;
        type Error = tonic::transport::Error;
        type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

        fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            tonic::codegen::Service::poll_ready(&mut self.inner, cx)
        }

        fn call(&mut self, req: http::Request<tonic::body::Body>) -> Self::Future {
            let fut = tonic::codegen::Service::call(&mut self.inner, req);
            let lose = self.lose.clone();
            Box::pin(async move {
                let resp = fut.await?;
                let lost = lose
                    .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
                    .is_ok();
                if lost {
                    // Response headers come only after the handler returned, so any charge is
                    // committed by now; dropping the answer is what a broken connection does.
                    drop(resp);
                    return Ok(Status::unavailable("response lost (injected)").into_http());
                }
                Ok(resp)
            })
        }
    }
}
