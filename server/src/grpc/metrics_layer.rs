//! Request metrics of every gRPC call, outermost layer: one request-counter increment and one
//! latency sample per call through [`crate::metrics::record_request`], labelled like HTTP's.
//!
//! A call ends when its final `grpc-status` is known: in the response head for trailers-only
//! responses (errors from handlers and from the authentication layer), else in the trailers at the
//! end of the body, which is after the last message of a stream. A call whose future or body is
//! dropped before that is labelled `cancelled`. Internal errors are logged here, once per call.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Instant;

use http::{HeaderMap, Request, Response};
use http_body::{Body, Frame, SizeHint};
use stagger_proto::v1::admin_server::AdminServer;
use stagger_proto::v1::annotation_server::AnnotationServer;
use tonic::server::NamedService;
use tower::{Layer, Service as TowerService};

use super::status::outcome;
use super::{AdminGrpc, AnnotationGrpc};

/// The methods of each served service; any other path is labelled `unknown`, so a client cannot
/// grow the label set.
const METHODS: [(&str, &[&str]); 2] = [
    (
        <AnnotationServer<AnnotationGrpc> as NamedService>::NAME,
        &[
            "ListCatalog",
            "OpenRun",
            "GetRun",
            "CloseRun",
            "Demonstrate",
            "Annotate",
            "AnnotateStream",
            "GetUsage",
        ],
    ),
    (
        <AdminServer<AdminGrpc> as NamedService>::NAME,
        &[
            "CreateAccount",
            "TopUp",
            "ListAccounts",
            "CreateApiKey",
            "ListApiKeys",
            "RevokeApiKey",
            "RotateApiKey",
        ],
    ),
];

/// The `method` label of a request path `/package.Service/Method`.
fn method_label(path: &str) -> &'static str {
    let Some((service, method)) = path.strip_prefix('/').and_then(|p| p.split_once('/')) else {
        return "unknown";
    };
    METHODS
        .iter()
        .filter(|(name, _)| *name == service)
        .flat_map(|(_, methods)| methods.iter())
        .find(|m| **m == method)
        .copied()
        .unwrap_or("unknown")
}

/// Records the metrics of every call of the wrapped service.
#[derive(Debug, Clone, Copy, Default)]
pub struct MetricsLayer;

impl<S> Layer<S> for MetricsLayer {
    type Service = Metered<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Metered { inner }
    }
}

/// The service built by [`MetricsLayer`].
#[derive(Debug, Clone)]
pub struct Metered<S> {
    inner: S,
}

/// One call being measured; recorded exactly once, by [`Call::finish`] or, if the call is
/// abandoned first, on drop as `cancelled`.
#[derive(Debug)]
struct Call {
    method: &'static str,
    start: Instant,
    done: bool,
}

impl Call {
    fn finish(&mut self, code: &'static str, headers: Option<&HeaderMap>) {
        if std::mem::replace(&mut self.done, true) {
            return;
        }
        if code == "internal" {
            let message = headers
                .and_then(tonic::Status::from_header_map)
                .map(|s| s.message().to_owned())
                .unwrap_or_default();
            tracing::error!(method = self.method, error = %message, "internal error");
        }
        crate::metrics::record_request(
            "grpc",
            self.method,
            code,
            self.start.elapsed().as_secs_f64(),
        );
    }
}

impl Drop for Call {
    fn drop(&mut self) {
        self.finish("cancelled", None);
    }
}

/// The boxed future of a layered call.
type BoxFuture<T, E> = Pin<Box<dyn Future<Output = Result<T, E>> + Send + 'static>>;

impl<S, B, ResBody> TowerService<Request<B>> for Metered<S>
where
    S: TowerService<Request<B>, Response = Response<ResBody>>,
    S::Future: Send + 'static,
    ResBody: Body + 'static,
{
    type Response = Response<MeteredBody<ResBody>>;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: Request<B>) -> Self::Future {
        let mut call = Call {
            method: method_label(req.uri().path()),
            start: Instant::now(),
            done: false,
        };
        let future = self.inner.call(req);
        Box::pin(async move {
            let mut response = match future.await {
                Ok(r) => r,
                Err(e) => {
                    call.finish("internal", None);
                    return Err(e);
                }
            };
            super::status::decode_failure_as_invalid_argument(response.headers_mut());
            // Recorded before the head is sent, so a client that has its answer sees it counted.
            let call = match outcome(response.headers()) {
                Some(code) => {
                    call.finish(code, Some(response.headers()));
                    None
                }
                None => Some(call),
            };
            Ok(response.map(|inner| MeteredBody { inner, call }))
        })
    }
}

/// A response body that records its call when the trailers pass (before they are sent).
#[derive(Debug)]
pub struct MeteredBody<B> {
    inner: B,
    call: Option<Call>,
}

impl<B: Body + Unpin> Body for MeteredBody<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        let this = &mut *self;
        let polled = Pin::new(&mut this.inner).poll_frame(cx);
        let (Poll::Ready(end), Some(call)) = (&polled, this.call.as_mut()) else {
            return polled;
        };
        match end {
            Some(Ok(frame)) => match frame.trailers_ref() {
                Some(trailers) => {
                    call.finish(outcome(trailers).unwrap_or("unknown"), Some(trailers))
                }
                None => return polled,
            },
            Some(Err(_)) => call.finish("internal", None),
            // gRPC responses end with trailers; a body that ends without is not a success.
            None => call.finish("unknown", None),
        }
        this.call = None;
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_served_methods_become_labels() {
        assert_eq!(
            method_label("/annotation.v1.Annotation/Annotate"),
            "Annotate"
        );
        assert_eq!(method_label("/annotation.v1.Admin/TopUp"), "TopUp");
        assert_eq!(
            method_label("/annotation.v1.Admin/RotateApiKey"),
            "RotateApiKey"
        );
        assert_eq!(method_label("/annotation.v1.Admin/Annotate"), "unknown");
        assert_eq!(method_label("/annotation.v1.Annotation/Nope"), "unknown");
        assert_eq!(method_label("/x"), "unknown");
        assert_eq!(method_label(""), "unknown");
    }
}
