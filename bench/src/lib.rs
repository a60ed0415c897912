//! `stagger-bench`: a load tool for any server of the `annotation.v1` API (this project's or
//! another implementation of the same proto), over gRPC or HTTP/JSON. N concurrent clients send
//! single states or batches, each request with an idempotency key of its own, for a duration or a
//! number of requests; it reports requests/s, labels/s, latency percentiles, errors by status, and
//! checks that the server's usage grew by exactly the labels the clients received. It depends only
//! on the wire contract (`stagger-proto`) and the HTTP/JSON API, never on the server crate. The
//! server's throughput bench uses this library for its clients, so its figures come from the code a
//! user runs.
//!
//! - [`tool`]: one invocation of the command as a function (connect, open or take a run, measure,
//!   check), its configuration and errors.
//! - [`load`]: the concurrent clients: load shape, lanes (server, key, run), counting.
//! - [`client`]: one server with one key over either transport: the operations a load needs.
//! - [`options`]: how to connect (the transport, connections, timeout, CA).
//! - [`answers`]: what the drivers deliver (labels counted, the run).
//! - [`grpc`]: the gRPC driver (`stagger-client`'s gRPC client).
//! - [`http`]: the HTTP/JSON driver (`stagger-client`'s HTTP client, the `/v1` routes).
//!
//! A refused or failed request is `stagger-client`'s [`ClientError`], counted by its status and
//! the server's error code ([`ClientError::group`]).
//! - [`latency`]: the latency histogram (HdrHistogram) and its percentile summary.
//! - [`usage`]: the usage of a run and the check of its growth against what was received.
//! - [`states`]: the states sent: given, or drawn inside the catalogue's observation space.
//! - [`report`]: the outcome as text or JSON.

pub mod answers;
pub mod client;
pub mod grpc;
pub mod http;
pub mod latency;
pub mod load;
pub mod options;
pub mod report;
pub mod states;
pub mod tool;
pub mod usage;

pub use answers::{Delivered, RunStatus};
pub use client::Client;
pub use latency::{Latency, LatencySummary};
pub use load::{ErrorCount, Kind, Lane, LoadResult, LoadSpec};
pub use options::{ConnectOptions, Transport};
pub use report::Report;
pub use stagger_client::ClientError;
pub use states::{Space, StateSet};
pub use tool::{RunChoice, ToolConfig, ToolError};
pub use usage::{Received, Usage, UsageCheck};
