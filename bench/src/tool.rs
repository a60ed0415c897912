//! What the `stagger-bench` command does, as a function: connect with the key, open a run (or
//! take an existing one), draw states in the expert's observation space, read the run's usage, run
//! the load, read the usage again and check it grew by exactly what the clients received.

use std::sync::Arc;

use crate::answers::RunStatus;
use crate::client::Client;
use crate::load::{self, Kind, Lane, LoadSpec};
use crate::options::{ConnectOptions, Transport};
use crate::report::Report;
use crate::states::StateSet;
use crate::usage::UsageCheck;
use stagger_client::ClientError;

/// Which run the load charges.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunChoice {
    /// Open a new run of `expert` (in `environment`, or the expert's own).
    Open {
        /// Expert name, as in the catalogue.
        expert: String,
        /// Environment name; `None`: the expert's own.
        environment: Option<String>,
    },
    /// An existing open run of the key's account.
    Existing(String),
}

/// Everything one invocation needs.
#[derive(Debug, Clone)]
pub struct ToolConfig {
    /// The server's gRPC or HTTP URL.
    pub url: String,
    /// How to reach it.
    pub transport: Transport,
    /// An account's API key.
    pub key: String,
    /// The run charged.
    pub run: RunChoice,
    /// The load (its `stream` flag follows `transport`).
    pub spec: LoadSpec,
    /// Connections, timeout, TLS.
    pub connect: ConnectOptions,
    /// Seed of the states drawn in the observation space.
    pub seed: u64,
    /// Distinct states the clients cycle through.
    pub states: usize,
}

/// Why the tool could not run a load (the usage check failing is not an error: see
/// [`Report::passed`]).
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    /// Options that cannot work.
    #[error("{0}")]
    Invalid(String),
    /// A step before or after the load failed.
    #[error("{step} at {url} failed: {failure}{}", hint(.failure))]
    Setup {
        /// What the tool was doing.
        step: &'static str,
        /// The server.
        url: String,
        /// How it failed.
        failure: ClientError,
    },
}

fn hint(f: &ClientError) -> &'static str {
    if f.is_unauthenticated() {
        " (the server refused the API key: check --key or STAGGER_API_KEY)"
    } else {
        ""
    }
}

/// Runs one invocation.
pub async fn run(cfg: &ToolConfig) -> Result<Report, ToolError> {
    let mut spec = cfg.spec.clone();
    spec.stream = cfg.transport == Transport::GrpcStream;
    spec.validate().map_err(ToolError::Invalid)?;
    if cfg.key.is_empty() {
        return Err(ToolError::Invalid(
            "an API key is needed: --key or STAGGER_API_KEY".into(),
        ));
    }
    let setup = |step: &'static str| {
        let url = cfg.url.clone();
        move |failure: ClientError| ToolError::Setup { step, url, failure }
    };
    let client = match cfg.transport {
        Transport::Grpc | Transport::GrpcStream => Client::grpc(&cfg.url, &cfg.key, &cfg.connect)
            .await
            .map_err(setup("connecting"))?,
        Transport::Http => {
            Client::http(&cfg.url, &cfg.key, &cfg.connect).map_err(setup("connecting"))?
        }
    };
    let run: RunStatus = match &cfg.run {
        RunChoice::Open {
            expert,
            environment,
        } => {
            let label = format!(
                "stagger-bench {} x{} b{}",
                cfg.transport.name(),
                spec.clients,
                spec.batch
            );
            client
                .open_run(expert, environment.as_deref(), &label)
                .await
                .map_err(setup("opening a run"))?
        }
        RunChoice::Existing(id) => {
            let run = client.get_run(id).await.map_err(setup("reading the run"))?;
            if run.closed {
                return Err(ToolError::Invalid(format!(
                    "run {id} is closed: it refuses new charges"
                )));
            }
            run
        }
    };
    let states = match spec.kind {
        Kind::Interactive => {
            let space = client
                .observation_space(&run.expert)
                .await
                .map_err(setup("reading the catalogue"))?;
            crate::states::sample(&space, cfg.states.max(1), cfg.seed)
                .and_then(StateSet::new)
                .map_err(ToolError::Invalid)?
        }
        // Demonstrations send no states.
        Kind::Offline => StateSet::new(vec![Vec::new()]).map_err(ToolError::Invalid)?,
    };
    let before = client
        .usage(Some(&run.run_id))
        .await
        .map_err(setup("reading the run's usage"))?;
    let lanes = [Lane {
        client: client.clone(),
        run_id: run.run_id.clone(),
    }];
    let result = load::run(&lanes, &spec, Arc::new(states))
        .await
        .map_err(ToolError::Invalid)?;
    let after = client
        .usage(Some(&run.run_id))
        .await
        .map_err(setup("reading the run's usage after the load"))?;
    let usage = UsageCheck::new(before, after, result.received);
    Ok(Report {
        url: cfg.url.clone(),
        transport: cfg.transport,
        kind: spec.kind,
        run_id: run.run_id,
        expert: run.expert,
        clients: spec.clients,
        batch: spec.batch,
        load: result,
        usage,
    })
}
