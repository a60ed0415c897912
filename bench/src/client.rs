//! A client of one annotation.v1 server over gRPC or HTTP/JSON, with one API key: the operations a
//! load needs (catalogue, open or read a run, usage, annotate, demonstrate, the annotate stream),
//! every failure a [`Failure`].

use std::path::PathBuf;
use std::time::Duration;

use serde::Serialize;

use crate::failure::Failure;
use crate::grpc::{GrpcClient, GrpcStream};
use crate::http::HttpClient;
use crate::states::{Space, StateSet};
use crate::usage::Usage;

/// How to connect.
#[derive(Debug, Clone)]
pub struct ConnectOptions {
    /// gRPC: HTTP/2 connections the clients share (client `i` uses connection `i % n`).
    pub connections: usize,
    /// Time a request may take before it counts as a `transport` failure (gRPC: `DEADLINE_EXCEEDED`).
    pub timeout: Duration,
    /// PEM file of the CA that signed an `https://` gRPC server's certificate.
    pub ca_cert: Option<PathBuf>,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        Self {
            connections: 8,
            timeout: Duration::from_secs(60),
            ca_cert: None,
        }
    }
}

/// What one answered request delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Labels {
    /// Labels received: actions for annotate, delivered steps for demonstrate.
    pub labels: u64,
    /// Credits the response says the request cost.
    pub charged: u64,
    /// True for an idempotent replay (nothing was charged now).
    pub replayed: bool,
}

/// A run, as `OpenRun`, `GetRun` or `/v1/runs` answer it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RunInfo {
    /// Identifier.
    pub run_id: String,
    /// The run's expert.
    pub expert: String,
    /// Closed runs refuse new charges.
    pub closed: bool,
}

/// A client of one server with one key.
#[derive(Debug, Clone)]
pub enum Client {
    /// Over gRPC (tonic).
    Grpc(GrpcClient),
    /// Over HTTP/JSON (reqwest).
    Http(HttpClient),
}

impl Client {
    /// Connects to the gRPC server at `url` (`http://host:port`, or `https://` with a CA).
    pub async fn grpc(url: &str, key: &str, opts: &ConnectOptions) -> Result<Self, Failure> {
        Ok(Client::Grpc(GrpcClient::connect(url, key, opts).await?))
    }

    /// A client of the HTTP/JSON API at `url` (`http://host:port`; connections open on demand).
    pub fn http(url: &str, key: &str, opts: &ConnectOptions) -> Result<Self, Failure> {
        Ok(Client::Http(HttpClient::new(url, key, opts)?))
    }

    /// The URL this client talks to.
    pub fn url(&self) -> &str {
        match self {
            Client::Grpc(c) => c.url(),
            Client::Http(c) => c.url(),
        }
    }

    /// The observation space of `expert` from the catalogue.
    pub async fn observation_space(&self, expert: &str) -> Result<Space, Failure> {
        match self {
            Client::Grpc(c) => c.observation_space(expert).await,
            Client::Http(c) => c.observation_space(expert).await,
        }
    }

    /// Opens a run of the key's account.
    pub async fn open_run(
        &self,
        expert: &str,
        environment: Option<&str>,
        label: &str,
    ) -> Result<RunInfo, Failure> {
        match self {
            Client::Grpc(c) => c.open_run(expert, environment, label).await,
            Client::Http(c) => c.open_run(expert, environment, label).await,
        }
    }

    /// Reads a run of the key's account.
    pub async fn get_run(&self, run_id: &str) -> Result<RunInfo, Failure> {
        match self {
            Client::Grpc(c) => c.get_run(run_id).await,
            Client::Http(c) => c.get_run(run_id).await,
        }
    }

    /// Usage of a run, or of the key's account with `None`.
    pub async fn usage(&self, run_id: Option<&str>) -> Result<Usage, Failure> {
        match self {
            Client::Grpc(c) => c.usage(run_id).await,
            Client::Http(c) => c.usage(run_id).await,
        }
    }

    /// One annotate request of `n` states of `states` from index `at`; `lane` picks the
    /// connection. A response with another number of actions than states is a `bad response`.
    pub async fn annotate(
        &self,
        lane: usize,
        run_id: &str,
        key: &str,
        states: &StateSet,
        at: usize,
        n: usize,
    ) -> Result<Labels, Failure> {
        match self {
            Client::Grpc(c) => c.annotate(lane, run_id, key, states, at, n).await,
            Client::Http(c) => c.annotate(run_id, key, states, at, n).await,
        }
    }

    /// One demonstrate request of `episodes` full episodes rolled out from `seed`.
    pub async fn demonstrate(
        &self,
        lane: usize,
        run_id: &str,
        key: &str,
        episodes: u32,
        seed: u64,
    ) -> Result<Labels, Failure> {
        match self {
            Client::Grpc(c) => c.demonstrate(lane, run_id, key, episodes, seed).await,
            Client::Http(c) => c.demonstrate(run_id, key, episodes, seed).await,
        }
    }

    /// Opens an `AnnotateStream` (gRPC only).
    pub async fn open_stream(&self, lane: usize) -> Result<GrpcStream, Failure> {
        match self {
            Client::Grpc(c) => c.open_stream(lane).await,
            Client::Http(_) => Err(Failure::transport(
                "the annotate stream is gRPC only (use --grpc)",
            )),
        }
    }
}

/// A `bad response` failure: the server answered something the API does not allow.
impl Labels {
    /// The labels of an annotate response with `actions` actions for `n` states: any other number
    /// of actions is a `bad response`.
    pub(crate) fn checked(
        n: usize,
        actions: usize,
        charged: u64,
        replayed: bool,
    ) -> Result<Self, Failure> {
        if actions != n {
            return Err(bad_response(format!("{actions} actions for {n} states")));
        }
        Ok(Self {
            labels: n as u64,
            charged,
            replayed,
        })
    }
}

pub(crate) fn bad_response(message: impl Into<String>) -> Failure {
    Failure {
        status: "bad response".into(),
        code: None,
        message: message.into(),
    }
}

/// An error with its chain of sources on one line.
pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut source = e.source();
    while let Some(c) = source {
        let m = c.to_string();
        if !s.contains(&m) {
            s.push_str(": ");
            s.push_str(&m);
        }
        source = c.source();
    }
    s
}
