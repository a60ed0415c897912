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
//! - [`grpc`]: the gRPC driver (tonic, the generated client of `stagger-proto`).
//! - [`http`]: the HTTP/JSON driver (reqwest, the `/v1` routes).
//! - [`failure`]: a refused or failed request, grouped by status and the server's error code.
//! - [`latency`]: the latency histogram (HdrHistogram) and its percentile summary.
//! - [`usage`]: the usage of a run and the check of its growth against what was received.
//! - [`states`]: the states sent: given, or drawn inside the catalogue's observation space.
//! - [`report`]: the outcome as text or JSON.

pub mod client;
pub mod failure;
pub mod grpc;
pub mod http;
pub mod latency;
pub mod load;
pub mod report;
pub mod states;
pub mod tool;
pub mod usage;

pub use client::{Client, ConnectOptions, Labels, RunInfo};
pub use failure::Failure;
pub use latency::{Latency, LatencySummary};
pub use load::{ErrorCount, Kind, Lane, LoadResult, LoadSpec};
pub use report::Report;
pub use states::{Space, StateSet};
pub use tool::{RunChoice, ToolConfig, ToolError, Transport};
pub use usage::{Received, Usage, UsageCheck};
