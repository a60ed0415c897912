//! The gRPC driver: the generated `annotation.v1.Annotation` client of `stagger-proto` over a few
//! shared tonic channels (HTTP/2 connections), the key in `authorization: Bearer` metadata.

use tokio::sync::mpsc;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use stagger_proto::v1 as pb;
use stagger_proto::v1::annotation_client::AnnotationClient;

use crate::client::{ConnectOptions, Labels, RunInfo, bad_response, error_chain};
use crate::failure::Failure;
use crate::states::{Space, StateSet};
use crate::usage::Usage;

/// Largest response accepted (a demonstration of many long episodes is big).
const MAX_MESSAGE: usize = 64 << 20;

/// Adds the bearer key to every call.
#[derive(Clone)]
struct Bearer(MetadataValue<Ascii>);

impl Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        req.metadata_mut().insert("authorization", self.0.clone());
        Ok(req)
    }
}

type Stub = AnnotationClient<InterceptedService<Channel, Bearer>>;

/// A gRPC client of one server with one key.
#[derive(Clone)]
pub struct GrpcClient {
    url: String,
    channels: Vec<Channel>,
    bearer: MetadataValue<Ascii>,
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
    /// Opens `opts.connections` connections to `url`.
    pub async fn connect(url: &str, key: &str, opts: &ConnectOptions) -> Result<Self, Failure> {
        let bearer: MetadataValue<Ascii> = format!("Bearer {key}")
            .parse()
            .map_err(|_| Failure::transport("the API key must be printable ASCII"))?;
        let mut endpoint = Endpoint::from_shared(url.to_owned())
            .map_err(|e| Failure::transport(format!("bad gRPC URL {url:?}: {e}")))?
            .timeout(opts.timeout)
            .connect_timeout(opts.timeout.min(std::time::Duration::from_secs(10)))
            .tcp_nodelay(true);
        if url.starts_with("https://") {
            let Some(ca) = &opts.ca_cert else {
                return Err(Failure::transport(format!(
                    "{url} is TLS: name the CA certificate that signed it (--ca-cert)"
                )));
            };
            let pem = std::fs::read(ca).map_err(|e| {
                Failure::transport(format!(
                    "cannot read the CA certificate {}: {e}",
                    ca.display()
                ))
            })?;
            endpoint = endpoint
                .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))
                .map_err(|e| Failure::transport(format!("TLS configuration: {e}")))?;
        }
        let mut channels = Vec::new();
        for _ in 0..opts.connections.max(1) {
            let ch = endpoint.connect().await.map_err(|e| {
                Failure::transport(format!("cannot connect to {url}: {}", error_chain(&e)))
            })?;
            channels.push(ch);
        }
        Ok(Self {
            url: url.to_owned(),
            channels,
            bearer,
        })
    }

    /// The server's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    fn stub(&self, lane: usize) -> Stub {
        let ch = self.channels[lane % self.channels.len()].clone();
        AnnotationClient::with_interceptor(ch, Bearer(self.bearer.clone()))
            .max_decoding_message_size(MAX_MESSAGE)
    }

    /// The observation space of `expert`.
    pub async fn observation_space(&self, expert: &str) -> Result<Space, Failure> {
        let catalog = self
            .stub(0)
            .list_catalog(pb::ListCatalogRequest {})
            .await
            .map_err(|s| Failure::grpc(&s))?
            .into_inner();
        let info = catalog
            .experts
            .into_iter()
            .find(|e| e.name == expert)
            .ok_or_else(|| unknown_expert(expert))?;
        let space = info
            .observation_space
            .ok_or_else(|| bad_response("the catalogue has no observation space"))?;
        Space::try_from(space).map_err(|e| bad_response(e.to_string()))
    }

    /// Opens a run.
    pub async fn open_run(
        &self,
        expert: &str,
        environment: Option<&str>,
        label: &str,
    ) -> Result<RunInfo, Failure> {
        let run = self
            .stub(0)
            .open_run(pb::OpenRunRequest {
                expert: expert.into(),
                environment: environment.unwrap_or_default().into(),
                budget_cap: None,
                label: label.into(),
            })
            .await
            .map_err(|s| Failure::grpc(&s))?
            .into_inner();
        Ok(run_info(run))
    }

    /// Reads a run.
    pub async fn get_run(&self, run_id: &str) -> Result<RunInfo, Failure> {
        let run = self
            .stub(0)
            .get_run(pb::GetRunRequest {
                run_id: run_id.into(),
            })
            .await
            .map_err(|s| Failure::grpc(&s))?
            .into_inner();
        Ok(run_info(run))
    }

    /// Usage of a run or (`None`) of the account.
    pub async fn usage(&self, run_id: Option<&str>) -> Result<Usage, Failure> {
        let u = self
            .stub(0)
            .get_usage(pb::GetUsageRequest {
                run_id: run_id.unwrap_or_default().into(),
            })
            .await
            .map_err(|s| Failure::grpc(&s))?
            .into_inner();
        Ok(u.into())
    }

    /// One unary annotate request.
    pub async fn annotate(
        &self,
        lane: usize,
        run_id: &str,
        key: &str,
        states: &StateSet,
        at: usize,
        n: usize,
    ) -> Result<Labels, Failure> {
        let r = self
            .stub(lane)
            .annotate(request(run_id, key, states, at, n))
            .await
            .map_err(|s| Failure::grpc(&s))?
            .into_inner();
        labels(&r, n)
    }

    /// One demonstrate request (full episodes), its trajectories read to the end.
    pub async fn demonstrate(
        &self,
        lane: usize,
        run_id: &str,
        key: &str,
        episodes: u32,
        seed: u64,
    ) -> Result<Labels, Failure> {
        let mut stream = self
            .stub(lane)
            .demonstrate(pb::DemonstrateRequest {
                run_id: run_id.into(),
                idempotency_key: key.into(),
                episodes,
                seed,
                mode: pb::DemonstrationMode::Full as i32,
            })
            .await
            .map_err(|s| Failure::grpc(&s))?
            .into_inner();
        let mut got = Labels::default();
        let mut trajectories = 0;
        while let Some(t) = stream.next().await {
            let t = t.map_err(|s| Failure::grpc(&s))?;
            got.labels += t.steps.len() as u64;
            got.charged += t.charged;
            got.replayed |= t.replayed;
            trajectories += 1;
        }
        if trajectories != episodes {
            return Err(bad_response(format!(
                "{trajectories} trajectories for {episodes} episodes"
            )));
        }
        Ok(got)
    }

    /// Opens an `AnnotateStream` on connection `lane`.
    pub async fn open_stream(&self, lane: usize) -> Result<GrpcStream, Failure> {
        let (tx, rx) = mpsc::channel(1);
        let inbound = self
            .stub(lane)
            .annotate_stream(ReceiverStream::new(rx))
            .await
            .map_err(|s| Failure::grpc(&s))?
            .into_inner();
        Ok(GrpcStream { tx, inbound })
    }
}

/// An open `AnnotateStream`: one request at a time, each answered before the next. After a
/// failure the stream is over; open another.
pub struct GrpcStream {
    tx: mpsc::Sender<pb::AnnotateRequest>,
    inbound: tonic::Streaming<pb::AnnotateResponse>,
}

impl GrpcStream {
    /// Sends one request on the stream and waits for its response.
    pub async fn annotate(
        &mut self,
        run_id: &str,
        key: &str,
        states: &StateSet,
        at: usize,
        n: usize,
    ) -> Result<Labels, Failure> {
        if self
            .tx
            .send(request(run_id, key, states, at, n))
            .await
            .is_err()
        {
            return Err(self.ended().await);
        }
        match self.inbound.next().await {
            Some(Ok(r)) => labels(&r, n),
            Some(Err(s)) => Err(Failure::grpc(&s)),
            None => Err(Failure::transport("the server ended the stream")),
        }
    }

    /// Why the stream is gone: its final status if the server sent one.
    async fn ended(&mut self) -> Failure {
        match self.inbound.next().await {
            Some(Err(s)) => Failure::grpc(&s),
            _ => Failure::transport("the server ended the stream"),
        }
    }
}

fn request(run_id: &str, key: &str, states: &StateSet, at: usize, n: usize) -> pb::AnnotateRequest {
    pb::AnnotateRequest {
        run_id: run_id.into(),
        idempotency_key: key.into(),
        states: (0..n)
            .map(|i| pb::State {
                values: states.state(at + i).to_vec(),
            })
            .collect(),
    }
}

fn labels(r: &pb::AnnotateResponse, n: usize) -> Result<Labels, Failure> {
    Labels::checked(n, r.actions.len(), r.charged, r.replayed)
}

fn run_info(r: pb::Run) -> RunInfo {
    RunInfo {
        run_id: r.run_id,
        expert: r.expert,
        closed: r.closed,
    }
}

pub(crate) fn unknown_expert(expert: &str) -> Failure {
    Failure {
        status: "not in the catalogue".into(),
        code: None,
        message: format!("the server's catalogue has no expert {expert:?}"),
    }
}
