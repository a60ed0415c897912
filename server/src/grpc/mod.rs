//! The gRPC adapter: tonic services `Annotation` and `Admin`, thin over [`Service`].
//!
//! Cross-cutting work runs in tower layers in front of the services ([`layers`]): the metrics of
//! every call (`metrics_layer`) and authentication from the request head (`auth_layer`), which
//! refuses before the body is decoded and hands the [`Caller`] to the handlers in the request
//! extensions. Handlers convert the message (`convert`), call the service and convert back;
//! errors map to statuses in one place (`status`), which puts the error category in the
//! `x-stagger-error` metadata, a stable machine-readable code like HTTP's `error.code`.

mod auth_layer;
mod convert;
pub mod health;
mod metrics_layer;
mod status;

use std::pin::Pin;
use std::sync::Arc;

use futures::Stream;
use stagger_proto::v1 as pb;
use stagger_proto::v1::admin_server::{Admin, AdminServer};
use stagger_proto::v1::annotation_server::{Annotation, AnnotationServer};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};
use tower::ServiceBuilder;
use tower::layer::util::{Identity, Stack};

pub use auth_layer::AuthLayer;
pub use metrics_layer::MetricsLayer;
pub use status::{code, to_status};

use crate::error::ServiceError;
use crate::service::{Caller, Service};

/// Boxed response stream.
type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

/// The learner-facing gRPC service.
#[derive(Debug, Clone)]
pub struct AnnotationGrpc {
    service: Arc<Service>,
}

/// The operator gRPC service.
#[derive(Debug, Clone)]
pub struct AdminGrpc {
    service: Arc<Service>,
}

/// Both tonic services, with the configured message size limits; serve them behind [`layers`].
pub fn services(
    service: Arc<Service>,
) -> (AnnotationServer<AnnotationGrpc>, AdminServer<AdminGrpc>) {
    use tonic::codec::CompressionEncoding::{Gzip, Zstd};
    let max = service.config().limits.max_message_bytes;
    // Compressed requests are accepted; a response is compressed when the client accepts it.
    (
        AnnotationServer::new(AnnotationGrpc {
            service: service.clone(),
        })
        .max_decoding_message_size(max)
        .max_encoding_message_size(max)
        .accept_compressed(Gzip)
        .accept_compressed(Zstd)
        .send_compressed(Gzip)
        .send_compressed(Zstd),
        AdminServer::new(AdminGrpc { service })
            .max_decoding_message_size(max)
            .max_encoding_message_size(max)
            .accept_compressed(Gzip)
            .accept_compressed(Zstd)
            .send_compressed(Gzip)
            .send_compressed(Zstd),
    )
}

/// The layers in front of [`services`], outermost first: metrics (so refused calls count too),
/// then authentication.
pub type Layers = ServiceBuilder<Stack<AuthLayer, Stack<MetricsLayer, Identity>>>;

/// The layers of [`Layers`] for `service`.
pub fn layers(service: Arc<Service>) -> Layers {
    ServiceBuilder::new()
        .layer(MetricsLayer)
        .layer(AuthLayer::new(service))
}

/// The caller the authentication layer put in the extensions, and the message.
fn authenticated<T>(req: Request<T>) -> Result<(Caller, T), Status> {
    let (_, mut extensions, message) = req.into_parts();
    match extensions.remove::<Caller>() {
        Some(c) => Ok((c, message)),
        None => Err(to_status(&ServiceError::Internal(
            "no authenticated caller: the gRPC services are served without their layers".into(),
        ))),
    }
}

#[tonic::async_trait]
impl Annotation for AnnotationGrpc {
    async fn list_catalog(
        &self,
        req: Request<pb::ListCatalogRequest>,
    ) -> Result<Response<pb::Catalog>, Status> {
        authenticated(req)?;
        Ok(Response::new(convert::catalog(
            self.service.catalog().await,
        )))
    }

    async fn open_run(
        &self,
        req: Request<pb::OpenRunRequest>,
    ) -> Result<Response<pb::Run>, Status> {
        let (c, m) = authenticated(req)?;
        let run = self.service.open_run(&c, convert::open_run(m)).await?;
        Ok(Response::new(convert::run(run)))
    }

    async fn get_run(&self, req: Request<pb::GetRunRequest>) -> Result<Response<pb::Run>, Status> {
        let (c, m) = authenticated(req)?;
        let run = self.service.get_run(&c, &m.run_id).await?;
        Ok(Response::new(convert::run(run)))
    }

    async fn close_run(
        &self,
        req: Request<pb::CloseRunRequest>,
    ) -> Result<Response<pb::Run>, Status> {
        let (c, m) = authenticated(req)?;
        let run = self.service.close_run(&c, &m.run_id).await?;
        Ok(Response::new(convert::run(run)))
    }

    type DemonstrateStream = BoxStream<pb::Trajectory>;

    async fn demonstrate(
        &self,
        req: Request<pb::DemonstrateRequest>,
    ) -> Result<Response<Self::DemonstrateStream>, Status> {
        let (c, m) = authenticated(req)?;
        let params = convert::demonstrate(m)?;
        // The whole request is charged and committed before the first trajectory is sent.
        let demo = self.service.demonstrate(&c, params).await?;
        let stream = tokio_stream::iter(demo.trajectories.into_iter().map(|t| Ok(t.into())));
        Ok(Response::new(Box::pin(stream)))
    }

    async fn annotate(
        &self,
        req: Request<pb::AnnotateRequest>,
    ) -> Result<Response<pb::AnnotateResponse>, Status> {
        let (c, m) = authenticated(req)?;
        let a = self.service.annotate(&c, convert::annotate(m)).await?;
        Ok(Response::new(convert::annotation(a)))
    }

    type AnnotateStreamStream = BoxStream<pb::AnnotateResponse>;

    async fn annotate_stream(
        &self,
        req: Request<Streaming<pb::AnnotateRequest>>,
    ) -> Result<Response<Self::AnnotateStreamStream>, Status> {
        // The key is checked again on every message (a cache lookup), so a stream stops being
        // served once its key is revoked.
        let authorization = req
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .map(str::to_owned);
        let (c, mut inbound) = authenticated(req)?;
        let service = self.service.clone();
        let (tx, rx) = tokio::sync::mpsc::channel(16);
        tokio::spawn(async move {
            while let Some(msg) = inbound.next().await {
                let answer = async {
                    match msg {
                        // Each message checks its key again (a revoked key stops the stream) and
                        // counts against the account's request rate.
                        Ok(m) => Some(
                            match service.reauthenticate(&c, authorization.as_deref()).await {
                                Ok(()) => service
                                    .annotate(&c, convert::annotate(m))
                                    .await
                                    .map(convert::annotation)
                                    .map_err(Status::from),
                                Err(e) => Err(Status::from(e)),
                            },
                        ),
                        // The client went away or sent garbage: nothing to answer.
                        Err(_) => None,
                    }
                };
                // A client that goes away cancels the request in progress, as a unary caller
                // does: its states leave a human expert's queue and nothing is charged (a charge
                // already committed stands, and its key replays).
                let out = tokio::select! {
                    out = answer => out,
                    () = tx.closed() => None,
                };
                let Some(out) = out else { break };
                let failed = out.is_err();
                if tx.send(out).await.is_err() || failed {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn get_usage(
        &self,
        req: Request<pb::GetUsageRequest>,
    ) -> Result<Response<pb::Usage>, Status> {
        let (c, m) = authenticated(req)?;
        let run_id = Some(m.run_id.as_str()).filter(|s| !s.is_empty());
        let usage = self.service.usage(&c, run_id).await?;
        Ok(Response::new(usage.into()))
    }
}

#[tonic::async_trait]
impl Admin for AdminGrpc {
    async fn create_account(
        &self,
        req: Request<pb::CreateAccountRequest>,
    ) -> Result<Response<pb::CreateAccountResponse>, Status> {
        let (c, m) = authenticated(req)?;
        let params = crate::service::NewAccountParams {
            name: m.name,
            budget: m.budget,
            offline_price: m.offline_price,
            interactive_price: m.interactive_price,
        };
        let created = self.service.create_account(&c, params).await?;
        Ok(Response::new(pb::CreateAccountResponse {
            account: Some(convert::account(created.account)),
            api_key: created.api_key,
            key_id: created.key_id,
        }))
    }

    async fn top_up(
        &self,
        req: Request<pb::TopUpRequest>,
    ) -> Result<Response<pb::Account>, Status> {
        let (c, m) = authenticated(req)?;
        let account = self
            .service
            .top_up(&c, &m.account_id, m.amount, &m.idempotency_key)
            .await?;
        Ok(Response::new(convert::account(account)))
    }

    async fn list_accounts(
        &self,
        req: Request<pb::ListAccountsRequest>,
    ) -> Result<Response<pb::ListAccountsResponse>, Status> {
        let (c, _) = authenticated(req)?;
        let accounts = self.service.list_accounts(&c).await?;
        Ok(Response::new(pb::ListAccountsResponse {
            accounts: accounts.into_iter().map(convert::account).collect(),
        }))
    }

    async fn create_api_key(
        &self,
        req: Request<pb::CreateApiKeyRequest>,
    ) -> Result<Response<pb::CreateApiKeyResponse>, Status> {
        let (c, m) = authenticated(req)?;
        let created = self.service.create_key(&c, &m.account_id, &m.label).await?;
        Ok(Response::new(pb::CreateApiKeyResponse {
            key: Some(convert::api_key(created.key)),
            api_key: created.api_key,
        }))
    }

    async fn list_api_keys(
        &self,
        req: Request<pb::ListApiKeysRequest>,
    ) -> Result<Response<pb::ListApiKeysResponse>, Status> {
        let (c, m) = authenticated(req)?;
        let keys = self.service.list_keys(&c, &m.account_id).await?;
        Ok(Response::new(pb::ListApiKeysResponse {
            keys: keys.into_iter().map(convert::api_key).collect(),
        }))
    }

    async fn revoke_api_key(
        &self,
        req: Request<pb::RevokeApiKeyRequest>,
    ) -> Result<Response<pb::ApiKey>, Status> {
        let (c, m) = authenticated(req)?;
        let key = self
            .service
            .revoke_key(&c, &m.account_id, &m.key_id)
            .await?;
        Ok(Response::new(convert::api_key(key)))
    }

    async fn rotate_api_key(
        &self,
        req: Request<pb::RotateApiKeyRequest>,
    ) -> Result<Response<pb::RotateApiKeyResponse>, Status> {
        let (c, m) = authenticated(req)?;
        let rotated = self
            .service
            .rotate_key(&c, &m.account_id, &m.key_id)
            .await?;
        Ok(Response::new(pb::RotateApiKeyResponse {
            key: Some(convert::api_key(rotated.key)),
            api_key: rotated.api_key,
            revoked: Some(convert::api_key(rotated.revoked)),
        }))
    }
}
