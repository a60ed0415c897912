//! `stagger-client`: the client of the `annotation.v1` API, over gRPC (tonic, the generated client
//! of `stagger-proto`) and over HTTP/JSON (reqwest, the `/v1` routes). It depends on the wire
//! contract and the values it carries, never on the server, so it talks to any implementation of
//! the API; the learner, the load tool and the tests all reach the server through it.
//!
//! - [`target`]: where the server is and how to connect: plain or TLS with a CA, timeouts.
//! - [`bearer`]: the API key on every gRPC call (`authorization: Bearer <key>`).
//! - [`error`]: [`ClientError`], a failed call on either transport: the status the server
//!   answered (or that none arrived), its stable error code, the delay a rate limit asks for.
//! - [`retry`]: [`RetryPolicy`] and [`retry`](retry::retry): the same request again after a
//!   transient failure, so the same idempotency key, with exponential backoff.
//! - [`grpc`]: [`GrpcClient`], connections shared by stubs, the unary calls and the
//!   demonstration and annotation stream drivers; feature `fault-injection` adds a hook that loses
//!   answers, for tests.
//! - [`http`]: [`HttpClient`], the key as a bearer token and JSON in and out.

pub mod bearer;
pub mod error;
pub mod grpc;
pub mod http;
pub mod retry;
pub mod target;

pub use bearer::Bearer;
pub use error::{ClientError, Status};
pub use grpc::{AdminStub, AnnotateStream, AnnotationStub, GrpcClient};
pub use http::HttpClient;
pub use retry::{RetryPolicy, retry};
pub use target::Target;
