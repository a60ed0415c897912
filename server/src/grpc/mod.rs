//! The gRPC adapter: tonic services `Annotation` and `Admin`, thin over [`Service`].
//!
//! Each handler authenticates the `authorization` metadata, converts the message (`convert`),
//! calls the service and maps errors in one place (`status`).

mod convert;
mod status;

use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use futures::Stream;
use stagger_proto::v1 as pb;
use stagger_proto::v1::admin_server::{Admin, AdminServer};
use stagger_proto::v1::annotation_server::{Annotation, AnnotationServer};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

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

/// Both tonic services, with the configured message size limits.
pub fn services(
    service: Arc<Service>,
) -> (AnnotationServer<AnnotationGrpc>, AdminServer<AdminGrpc>) {
    let max = service.config().limits.max_message_bytes;
    (
        AnnotationServer::new(AnnotationGrpc {
            service: service.clone(),
        })
        .max_decoding_message_size(max)
        .max_encoding_message_size(max),
        AdminServer::new(AdminGrpc { service })
            .max_decoding_message_size(max)
            .max_encoding_message_size(max),
    )
}

async fn caller<T>(service: &Service, req: &Request<T>) -> Result<Caller, ServiceError> {
    let header = match req.metadata().get("authorization") {
        Some(v) => Some(v.to_str().map_err(|_| {
            ServiceError::Unauthenticated("authorization metadata is not ASCII".into())
        })?),
        None => None,
    };
    service.authenticate(header).await
}

/// Records the request metrics and maps the error.
fn finish<T>(
    method: &'static str,
    start: Instant,
    r: Result<T, ServiceError>,
) -> Result<T, Status> {
    let code = match &r {
        Ok(_) => "ok",
        Err(e) => e.category().as_str(),
    };
    metrics::counter!("stagger_requests_total", "transport" => "grpc", "method" => method, "code" => code)
        .increment(1);
    metrics::histogram!("stagger_request_duration_seconds", "transport" => "grpc", "method" => method)
        .record(start.elapsed().as_secs_f64());
    r.map_err(|e| {
        metrics::counter!("stagger_errors_total", "transport" => "grpc", "code" => code)
            .increment(1);
        if e.category() == crate::ErrorCategory::Internal {
            tracing::error!(method, error = %e, "internal error");
        }
        to_status(&e)
    })
}

#[tonic::async_trait]
impl Annotation for AnnotationGrpc {
    async fn list_catalog(
        &self,
        req: Request<pb::ListCatalogRequest>,
    ) -> Result<Response<pb::Catalog>, Status> {
        let start = Instant::now();
        let r = async {
            caller(&self.service, &req).await?;
            Ok(convert::catalog(self.service.catalog().await))
        }
        .await;
        finish("ListCatalog", start, r).map(Response::new)
    }

    async fn open_run(
        &self,
        req: Request<pb::OpenRunRequest>,
    ) -> Result<Response<pb::Run>, Status> {
        let start = Instant::now();
        let r = async {
            let c = caller(&self.service, &req).await?;
            let run = self
                .service
                .open_run(&c, convert::open_run(req.into_inner()))
                .await?;
            Ok(convert::run(run))
        }
        .await;
        finish("OpenRun", start, r).map(Response::new)
    }

    async fn get_run(&self, req: Request<pb::GetRunRequest>) -> Result<Response<pb::Run>, Status> {
        let start = Instant::now();
        let r = async {
            let c = caller(&self.service, &req).await?;
            Ok(convert::run(
                self.service.get_run(&c, &req.get_ref().run_id).await?,
            ))
        }
        .await;
        finish("GetRun", start, r).map(Response::new)
    }

    async fn close_run(
        &self,
        req: Request<pb::CloseRunRequest>,
    ) -> Result<Response<pb::Run>, Status> {
        let start = Instant::now();
        let r = async {
            let c = caller(&self.service, &req).await?;
            Ok(convert::run(
                self.service.close_run(&c, &req.get_ref().run_id).await?,
            ))
        }
        .await;
        finish("CloseRun", start, r).map(Response::new)
    }

    type DemonstrateStream = BoxStream<pb::Trajectory>;

    async fn demonstrate(
        &self,
        req: Request<pb::DemonstrateRequest>,
    ) -> Result<Response<Self::DemonstrateStream>, Status> {
        let start = Instant::now();
        let c = finish("Demonstrate", start, caller(&self.service, &req).await)?;
        let params = convert::demonstrate(req.into_inner())?;
        // The whole request is charged and committed before the first trajectory is sent.
        let demo = finish(
            "Demonstrate",
            start,
            self.service.demonstrate(&c, params).await,
        )?;
        let stream = tokio_stream::iter(
            demo.trajectories
                .into_iter()
                .map(|t| Ok(convert::trajectory(t))),
        );
        Ok(Response::new(Box::pin(stream)))
    }

    async fn annotate(
        &self,
        req: Request<pb::AnnotateRequest>,
    ) -> Result<Response<pb::AnnotateResponse>, Status> {
        let start = Instant::now();
        let r = async {
            let c = caller(&self.service, &req).await?;
            let a = self
                .service
                .annotate(&c, convert::annotate(req.into_inner()))
                .await?;
            Ok(convert::annotation(a))
        }
        .await;
        finish("Annotate", start, r).map(Response::new)
    }

    type AnnotateStreamStream = BoxStream<pb::AnnotateResponse>;

    async fn annotate_stream(
        &self,
        req: Request<Streaming<pb::AnnotateRequest>>,
    ) -> Result<Response<Self::AnnotateStreamStream>, Status> {
        let start = Instant::now();
        let c = finish("AnnotateStream", start, caller(&self.service, &req).await)?;
        let mut inbound = req.into_inner();
        let service = self.service.clone();
        let (tx, rx) = tokio::sync::mpsc::channel(16);
        tokio::spawn(async move {
            while let Some(msg) = inbound.next().await {
                let start = Instant::now();
                let out = match msg {
                    Ok(m) => finish(
                        "AnnotateStream",
                        start,
                        service.annotate(&c, convert::annotate(m)).await,
                    )
                    .map(convert::annotation),
                    // The client went away or sent garbage: nothing to answer.
                    Err(_) => break,
                };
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
        let start = Instant::now();
        let r = async {
            let c = caller(&self.service, &req).await?;
            let run_id = req.get_ref().run_id.as_str();
            Ok(convert::usage(
                self.service
                    .usage(&c, Some(run_id).filter(|s| !s.is_empty()))
                    .await?,
            ))
        }
        .await;
        finish("GetUsage", start, r).map(Response::new)
    }
}

#[tonic::async_trait]
impl Admin for AdminGrpc {
    async fn create_account(
        &self,
        req: Request<pb::CreateAccountRequest>,
    ) -> Result<Response<pb::CreateAccountResponse>, Status> {
        let start = Instant::now();
        let r = async {
            let c = caller(&self.service, &req).await?;
            let m = req.into_inner();
            let created = self
                .service
                .create_account(
                    &c,
                    crate::service::NewAccountParams {
                        name: m.name,
                        budget: m.budget,
                        offline_price: m.offline_price,
                        interactive_price: m.interactive_price,
                    },
                )
                .await?;
            Ok(pb::CreateAccountResponse {
                account: Some(convert::account(created.account)),
                api_key: created.api_key,
            })
        }
        .await;
        finish("CreateAccount", start, r).map(Response::new)
    }

    async fn top_up(
        &self,
        req: Request<pb::TopUpRequest>,
    ) -> Result<Response<pb::Account>, Status> {
        let start = Instant::now();
        let r = async {
            let c = caller(&self.service, &req).await?;
            let m = req.get_ref();
            Ok(convert::account(
                self.service
                    .top_up(&c, &m.account_id, m.amount, &m.idempotency_key)
                    .await?,
            ))
        }
        .await;
        finish("TopUp", start, r).map(Response::new)
    }

    async fn list_accounts(
        &self,
        req: Request<pb::ListAccountsRequest>,
    ) -> Result<Response<pb::ListAccountsResponse>, Status> {
        let start = Instant::now();
        let r = async {
            let c = caller(&self.service, &req).await?;
            Ok(pb::ListAccountsResponse {
                accounts: self
                    .service
                    .list_accounts(&c)
                    .await?
                    .into_iter()
                    .map(convert::account)
                    .collect(),
            })
        }
        .await;
        finish("ListAccounts", start, r).map(Response::new)
    }
}
