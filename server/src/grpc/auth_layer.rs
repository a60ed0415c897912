//! Authentication in front of the tonic services: the caller is known from the request head, so
//! an unauthenticated request is refused before its body is read or decoded.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use http::{HeaderMap, Request, Response};
use tower::{Layer, Service as TowerService};

use super::status::to_status;
use crate::error::ServiceError;
use crate::service::{Caller, Service};

/// Authenticates the `authorization` header and hands the [`Caller`] to the handler in the
/// request extensions; refuses with UNAUTHENTICATED otherwise.
#[derive(Debug, Clone)]
pub struct AuthLayer {
    service: Arc<Service>,
}

impl AuthLayer {
    /// A layer authenticating against `service`.
    pub fn new(service: Arc<Service>) -> Self {
        Self { service }
    }
}

impl<S> Layer<S> for AuthLayer {
    type Service = Authenticated<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Authenticated {
            inner,
            service: self.service.clone(),
        }
    }
}

/// The service built by [`AuthLayer`].
#[derive(Debug, Clone)]
pub struct Authenticated<S> {
    inner: S,
    service: Arc<Service>,
}

/// The boxed future of a layered call.
type BoxFuture<T, E> = Pin<Box<dyn Future<Output = Result<T, E>> + Send + 'static>>;

impl<S, B, ResBody> TowerService<Request<B>> for Authenticated<S>
where
    S: TowerService<Request<B>, Response = Response<ResBody>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    B: Send + 'static,
    ResBody: Default + 'static,
{
    type Response = Response<ResBody>;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: Request<B>) -> Self::Future {
        // The clone may not be ready; the service `poll_ready` was called on is the one to use.
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        let service = self.service.clone();
        Box::pin(async move {
            if super::health::is_open_path(req.uri().path()) {
                return inner.call(req).await;
            }
            match caller(&service, req.headers()).await {
                Ok(caller) => {
                    req.extensions_mut().insert(caller);
                    inner.call(req).await
                }
                Err(e) => Ok(to_status(&e).into_http()),
            }
        })
    }
}

async fn caller(service: &Service, headers: &HeaderMap) -> Result<Caller, ServiceError> {
    let header = match headers.get(http::header::AUTHORIZATION) {
        Some(v) => Some(v.to_str().map_err(|_| {
            ServiceError::Unauthenticated("authorization metadata is not ASCII".into())
        })?),
        None => None,
    };
    service.authenticate(header).await
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use axum::body::Bytes;
    use tonic::Code;

    use super::*;
    use crate::catalog::Catalog;
    use crate::config::ServerConfig;

    /// An Annotate request whose body never yields a byte.
    fn endless_annotate(authorization: Option<&str>) -> Request<tonic::body::Body> {
        let never = futures::stream::pending::<Result<Bytes, std::io::Error>>();
        let mut req = Request::builder()
            .method("POST")
            .uri("/annotation.v1.Annotation/Annotate")
            .header("content-type", "application/grpc")
            .header("te", "trailers");
        if let Some(a) = authorization {
            req = req.header("authorization", a);
        }
        req.body(tonic::body::Body::new(axum::body::Body::from_stream(never)))
            .unwrap()
    }

    #[tokio::test]
    async fn refuses_without_reading_the_body_and_only_then() {
        let dir = tempfile::tempdir().unwrap();
        let prepared = crate::server::prepare(
            ServerConfig::with_data_dir(dir.path()),
            Catalog::builtin(Some(&["cartpole".to_owned()][..])).unwrap(),
        )
        .await
        .unwrap();
        let (annotation, admin) = super::super::services(prepared.service.clone());
        let routes = tonic::service::Routes::new(annotation).add_service(admin);
        let mut svc = AuthLayer::new(prepared.service.clone()).layer(routes);

        for auth in [None, Some("Bearer stg_wrong"), Some("Basic x")] {
            let res =
                tokio::time::timeout(Duration::from_secs(5), svc.call(endless_annotate(auth)))
                    .await
                    .expect("refused without waiting for the body")
                    .unwrap();
            let status = tonic::Status::from_header_map(res.headers()).expect("trailers-only");
            assert_eq!(status.code(), Code::Unauthenticated, "{auth:?}");
            assert_eq!(
                res.headers().get("x-stagger-error").unwrap(),
                "unauthenticated"
            );
        }

        // The same body with a valid key is waited for (the handler decodes it), which is what the
        // refusal above did not do.
        let admin_key = format!("Bearer {}", prepared.admin_key);
        let waited = tokio::time::timeout(
            Duration::from_millis(300),
            svc.call(endless_annotate(Some(&admin_key))),
        )
        .await;
        assert!(waited.is_err(), "an authenticated call reads its body");
        prepared.service.ledger().shutdown().await;
    }
}
