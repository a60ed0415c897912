//! The standard `grpc.health.v1.Health` service (tonic-health) and server reflection
//! (tonic-reflection), both open without a key, as probes and `grpcurl list` expect.
//!
//! Health follows readiness (the HTTP `/readyz`): every service, and the whole server (`""`), is
//! `SERVING` while the server accepts work and its ledger answers, `NOT_SERVING` while the ledger
//! does not (checked every [`CHECK_EVERY`]) and from the moment shutdown begins.

use std::sync::Arc;
use std::time::Duration;

use stagger_proto::v1::admin_server::AdminServer;
use stagger_proto::v1::annotation_server::AnnotationServer;
use tokio::sync::watch;
use tonic::server::NamedService;
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use super::{AdminGrpc, AnnotationGrpc};
use crate::service::Service;

/// How often the health service asks the ledger whether it answers.
pub const CHECK_EVERY: Duration = Duration::from_secs(2);

/// Paths served without authentication: the health checks and reflection.
pub fn is_open_path(path: &str) -> bool {
    path.starts_with("/grpc.health.v1.Health/")
        || path.starts_with("/grpc.reflection.v1.ServerReflection/")
        || path.starts_with("/grpc.reflection.v1alpha.ServerReflection/")
}

async fn set_all(reporter: &HealthReporter, status: ServingStatus) {
    for name in [
        "",
        <AnnotationServer<AnnotationGrpc> as NamedService>::NAME,
        <AdminServer<AdminGrpc> as NamedService>::NAME,
    ] {
        reporter.set_service_status(name, status).await;
    }
}

/// The health service, kept up to date until `stop` turns true.
pub async fn health(
    service: Arc<Service>,
    mut stop: watch::Receiver<bool>,
) -> tonic_health::pb::health_server::HealthServer<impl tonic_health::pb::health_server::Health> {
    let (reporter, server) = tonic_health::server::health_reporter();
    set_all(&reporter, ServingStatus::Serving).await;
    tokio::spawn(async move {
        loop {
            let stopping = tokio::select! {
                changed = stop.changed() => changed.is_err() || *stop.borrow(),
                _ = tokio::time::sleep(CHECK_EVERY) => false,
            };
            if stopping {
                set_all(&reporter, ServingStatus::NotServing).await;
                return;
            }
            let status = match service.ledger().ping().await {
                Ok(()) => ServingStatus::Serving,
                Err(_) => ServingStatus::NotServing,
            };
            set_all(&reporter, status).await;
        }
    });
    server
}

/// Server reflection (v1 and v1alpha) over the annotation API and the health service.
pub fn reflection() -> Result<
    (
        tonic_reflection::server::v1::ServerReflectionServer<
            impl tonic_reflection::server::v1::ServerReflection,
        >,
        tonic_reflection::server::v1alpha::ServerReflectionServer<
            impl tonic_reflection::server::v1alpha::ServerReflection,
        >,
    ),
    tonic_reflection::server::Error,
> {
    let builder = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(stagger_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    Ok((builder().build_v1()?, builder().build_v1alpha()?))
}
