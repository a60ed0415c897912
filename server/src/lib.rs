//! The annotation server: expert policies behind a metered gRPC and HTTP/JSON API.
//!
//! - [`config`]: [`ServerConfig`], validated from TOML, `STAGGER_*` variables and flags.
//! - [`service`]: the transport-free [`Service`] (validate -> charge -> label) and its serde types,
//!   including the dashboard queries.
//! - [`ledger`]: the [`Ledger`] trait, the embedded [`SqliteLedger`] (WAL, group commit) and the
//!   [`PostgresLedger`] that several server replicas share.
//! - [`catalog`]: environments and experts by name ([`Catalog::builtin`] from `stagger_core::registry`,
//!   [`Catalog::configured`] adding the configuration's `[[expert]]` tables).
//! - [`experts`]: where labels come from: in process (built-in, ONNX), an expert worker process
//!   (`expert.v1`), or people through the [`HumanDesk`](experts::HumanDesk) and the annotation page.
//! - [`auth`]: API keys, bearer parsing, the admin key file.
//! - `clock`: Unix milliseconds, the one clock of the service and the human queue.
//! - `error`: [`ServiceError`], one enum with the category of every failure.
//! - `state`: [`AppState`], what the adapters share.
//! - [`grpc`]: the tonic services (`Annotation`, `Admin`), conversions, the status mapping.
//! - [`http`]: the axum router: JSON API, dashboards, `/metrics`, `/openapi.json`.
//! - [`metrics`]: the process-wide Prometheus recorder and the metric names.
//! - [`net`]: connection hygiene of both listeners: the accept loop (backs off on EMFILE), the
//!   connection cap, idle and header-read timeouts, lingering close, TLS (rustls), the HTTP serve
//!   loop.
//! - [`private_files`]: the data directory and its files, created readable by the server's user only.
//! - `server`: [`run`] and [`LocalServer`].

pub mod auth;
pub mod catalog;
mod clock;
pub mod config;
mod error;
pub mod experts;
pub mod grpc;
pub mod http;
pub mod ledger;
pub mod metrics;
pub mod net;
pub mod private_files;
mod server;
pub mod service;
mod state;

pub use catalog::{Catalog, EnvSpec, ExpertSpec};
pub use config::{CliArgs, Limits, NetworkConfig, PriceConfig, PriceOverride, ServerConfig};
pub use error::{ErrorCategory, ServiceError};
pub use ledger::{Ledger, PostgresLedger, SqliteLedger};
pub use server::{LocalServer, Prepared, ServerError, open_ledger, prepare, run, serve};
pub use service::Service;
pub use state::AppState;
