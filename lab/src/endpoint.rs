//! Where a command's labels come from: `--server` with `--api-key` (checked with one connection),
//! or the embedded server on loopback with an account of the command's budget.

use std::path::PathBuf;

use anyhow::Result;
use stagger_learner::embedded::{EmbeddedConfig, EmbeddedServer};
use stagger_learner::{GrpcAnnotator, GrpcConfig, LearnerError};

use crate::cli::Common;

/// Where the labels come from.
pub struct Endpoint {
    url: String,
    key: String,
    ca_cert: Option<std::path::PathBuf>,
    /// The embedded server, when there is no `--server`.
    pub server: Option<EmbeddedServer>,
    /// How the command names it (`embedded server at URL`, or the URL).
    pub label: String,
}

/// The client settings of `url` with `key`, trusting `ca_cert` if given.
pub fn grpc_config(url: &str, key: &str, ca_cert: &Option<std::path::PathBuf>) -> GrpcConfig {
    let mut config = GrpcConfig::new(url, key);
    config.target.ca_cert = ca_cert.clone();
    config
}

impl Endpoint {
    /// Checks --server and --api-key with one connection (fails fast when the server is unreachable
    /// or refuses the key), or starts the embedded server with an account of `budget` credits
    /// (`ledger`: its data directory instead of --data-dir, and an account of it to take up again).
    pub fn open(
        common: &Common,
        budget: u64,
        ledger: Option<(PathBuf, Option<String>)>,
    ) -> Result<Endpoint> {
        let (url, key, server, label) = match (&common.server, &common.api_key) {
            (Some(url), Some(key)) => (url.clone(), key.clone(), None, url.clone()),
            _ => {
                let (data_dir, account) = match ledger {
                    Some((dir, account)) => (Some(dir), account),
                    None => (common.data_dir.clone(), None),
                };
                let server = EmbeddedServer::start(&EmbeddedConfig {
                    data_dir,
                    account,
                    budget,
                    offline_price: common.offline_price,
                    interactive_price: common.interactive_price,
                    environments: (common.env.starts_with("gym:")
                        || common.env.starts_with(stagger_core::registry::TOY_PREFIX))
                    .then(|| common.env.clone())
                    .into_iter()
                    .collect(),
                })?;
                let label = format!("embedded server at {}", server.url());
                (
                    server.url().to_string(),
                    server.api_key().to_string(),
                    Some(server),
                    label,
                )
            }
        };
        let ca_cert = common.ca_cert.clone().filter(|_| server.is_none());
        drop(GrpcAnnotator::connect(grpc_config(&url, &key, &ca_cert))?);
        Ok(Endpoint {
            url,
            key,
            ca_cert,
            server,
            label,
        })
    }

    /// One more connection to it.
    pub fn connect(&self) -> Result<GrpcAnnotator, LearnerError> {
        Ok(GrpcAnnotator::connect(grpc_config(
            &self.url,
            &self.key,
            &self.ca_cert,
        ))?)
    }

    /// Stops the embedded server, if any (after every connection was dropped, so its graceful
    /// shutdown has no open stream to wait for).
    pub fn close(self) {
        if let Some(s) = self.server {
            s.shutdown();
        }
    }
}
