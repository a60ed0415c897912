//! A client of one annotation.v1 server over gRPC or HTTP/JSON, with one API key: the operations a
//! load needs (catalogue, open or read a run, usage, annotate, demonstrate, the annotate stream),
//! every failure a [`ClientError`].

use stagger_client::{ClientError, GrpcClient, HttpClient};

use crate::answers::{Delivered, RunStatus};
use crate::grpc::{self, GrpcStream};
use crate::http;
use crate::options::ConnectOptions;
use crate::states::{Space, StateSet};
use crate::usage::Usage;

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
    pub async fn grpc(url: &str, key: &str, opts: &ConnectOptions) -> Result<Self, ClientError> {
        Ok(Client::Grpc(grpc::connect(url, key, opts).await?))
    }

    /// A client of the HTTP/JSON API at `url` (`http://host:port`; connections open on demand).
    pub fn http(url: &str, key: &str, opts: &ConnectOptions) -> Result<Self, ClientError> {
        Ok(Client::Http(http::connect(url, key, opts)?))
    }

    /// The URL this client talks to.
    pub fn url(&self) -> &str {
        match self {
            Client::Grpc(c) => c.url(),
            Client::Http(c) => c.url(),
        }
    }

    /// The observation space of `expert` from the catalogue.
    pub async fn observation_space(&self, expert: &str) -> Result<Space, ClientError> {
        match self {
            Client::Grpc(c) => grpc::observation_space(c, expert).await,
            Client::Http(c) => http::observation_space(c, expert).await,
        }
    }

    /// Opens a run of the key's account.
    pub async fn open_run(
        &self,
        expert: &str,
        environment: Option<&str>,
        label: &str,
    ) -> Result<RunStatus, ClientError> {
        match self {
            Client::Grpc(c) => grpc::open_run(c, expert, environment, label).await,
            Client::Http(c) => http::open_run(c, expert, environment, label).await,
        }
    }

    /// Reads a run of the key's account.
    pub async fn get_run(&self, run_id: &str) -> Result<RunStatus, ClientError> {
        match self {
            Client::Grpc(c) => grpc::get_run(c, run_id).await,
            Client::Http(c) => http::get_run(c, run_id).await,
        }
    }

    /// Usage of a run, or of the key's account with `None`.
    pub async fn usage(&self, run_id: Option<&str>) -> Result<Usage, ClientError> {
        match self {
            Client::Grpc(c) => grpc::usage(c, run_id).await,
            Client::Http(c) => http::usage(c, run_id).await,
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
    ) -> Result<Delivered, ClientError> {
        match self {
            Client::Grpc(c) => grpc::annotate(c, lane, run_id, key, states, at, n).await,
            Client::Http(c) => http::annotate(c, run_id, key, states, at, n).await,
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
    ) -> Result<Delivered, ClientError> {
        match self {
            Client::Grpc(c) => grpc::demonstrate(c, lane, run_id, key, episodes, seed).await,
            Client::Http(c) => http::demonstrate(c, run_id, key, episodes, seed).await,
        }
    }

    /// Opens an `AnnotateStream` (gRPC only).
    pub async fn open_stream(&self, lane: usize) -> Result<GrpcStream, ClientError> {
        match self {
            Client::Grpc(c) => grpc::open_stream(c, lane).await,
            Client::Http(_) => Err(ClientError::local(
                "the annotate stream is gRPC only (use --grpc)",
            )),
        }
    }
}
