//! The embedded annotation server: a [`LocalServer`] on loopback in its own runtime, with an account
//! created through the admin API, so one command runs the whole system over real gRPC. Started again
//! on the same data directory with the account's id, it takes that account up again (with a new API
//! key: the ledger keeps only key hashes), which is how an interrupted run resumes. Besides the
//! built-in experts it serves each one's sampled twin ([`sampled_twins`]).

use std::path::PathBuf;

use stagger_proto::v1;
use stagger_proto::v1::admin_client::AdminClient;
use stagger_server::{LocalServer, ServerConfig};

use crate::config::sampled_name;
use crate::error::LearnerError;

/// A running embedded server and the account the learner uses on it.
pub struct EmbeddedServer {
    rt: tokio::runtime::Runtime,
    server: Option<LocalServer>,
    url: String,
    admin_key: String,
    api_key: String,
    account_id: String,
    data_dir: PathBuf,
    _temp: Option<tempfile::TempDir>,
}

/// Settings of the embedded server.
#[derive(Debug, Clone, Default)]
pub struct EmbeddedConfig {
    /// Data directory of the ledger (default: a temporary directory removed at the end).
    pub data_dir: Option<PathBuf>,
    /// Credits of the learner's account.
    pub budget: u64,
    /// Per-account offline price (default: the server's, 1).
    pub offline_price: Option<u64>,
    /// Per-account interactive price (default: the server's, 1).
    pub interactive_price: Option<u64>,
    /// `gym:` environments (and `hybrid-toy:` sizes) the server should serve besides its built-in
    /// ones.
    pub environments: Vec<String>,
    /// An account of an earlier start on the same data directory to use again (a new API key is
    /// made for it); `None` creates a new account with `budget` and the prices.
    pub account: Option<String>,
}

/// A sampled twin ([`sampled_name`]) of every built-in expert that has an action distribution.
pub fn sampled_twins() -> Vec<stagger_server::config::DeclaredExpert> {
    use stagger_core::registry;
    registry::expert_names()
        .into_iter()
        .filter(|name| {
            registry::make_expert(name)
                .is_ok_and(|e| stagger_core::expert::has_distribution(e.as_ref()))
        })
        .map(|name| stagger_server::config::DeclaredExpert {
            name: sampled_name(name),
            environment: None,
            description: None,
            observation_space: None,
            action_space: None,
            source: stagger_server::config::ExpertSource::Sampled { of: name.into() },
        })
        .collect()
}

/// `message` with the admin key as its bearer token.
fn authorized<T>(admin_key: &str, message: T) -> Result<tonic::Request<T>, String> {
    let mut req = tonic::Request::new(message);
    let token = format!("Bearer {admin_key}")
        .parse()
        .map_err(|_| "admin key is not ASCII".to_string())?;
    req.metadata_mut().insert("authorization", token);
    Ok(req)
}

/// Creates an account through the admin API: its id and API key.
fn create_account(
    rt: &tokio::runtime::Runtime,
    url: &str,
    admin_key: &str,
    request: v1::CreateAccountRequest,
) -> Result<(String, String), String> {
    rt.block_on(async {
        let mut admin = AdminClient::connect(url.to_owned())
            .await
            .map_err(|e| e.to_string())?;
        let r = admin
            .create_account(authorized(admin_key, request)?)
            .await
            .map_err(|s| s.message().to_string())?
            .into_inner();
        let id = r.account.map(|a| a.account_id).unwrap_or_default();
        Ok((id, r.api_key))
    })
}

fn setup(what: &str, e: impl std::fmt::Display) -> LearnerError {
    LearnerError::Setup(format!("embedded server: {what}: {e}"))
}

impl EmbeddedServer {
    /// Starts the server on 127.0.0.1 (ephemeral ports) and creates the learner's account.
    pub fn start(config: &EmbeddedConfig) -> Result<Self, LearnerError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| setup("cannot start its runtime", e))?;
        let (temp, data_dir) = match &config.data_dir {
            Some(d) => (None, d.clone()),
            None => {
                let mut builder = tempfile::Builder::new();
                builder.prefix("stagger-ledger-");
                // Private like any data directory of the server (which warns about a shared one).
                #[cfg(unix)]
                builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o700));
                let t = builder
                    .tempdir()
                    .map_err(|e| setup("cannot create a data directory", e))?;
                let p = t.path().to_path_buf();
                (Some(t), p)
            }
        };
        let server = rt
            .block_on(LocalServer::start(ServerConfig {
                environments: config.environments.clone(),
                declared_experts: sampled_twins(),
                ..ServerConfig::with_data_dir(&data_dir)
            }))
            .map_err(|e| setup("cannot start", e))?;
        let url = server.grpc_url();
        let admin_key = server.admin_key().to_string();
        let (account_id, api_key) = match &config.account {
            None => create_account(
                &rt,
                &url,
                &admin_key,
                v1::CreateAccountRequest {
                    name: "stagger-learner".into(),
                    budget: config.budget,
                    offline_price: config.offline_price,
                    interactive_price: config.interactive_price,
                },
            )
            .map_err(|e| setup("cannot create the learner's account", e))?,
            Some(id) => {
                let request = v1::CreateApiKeyRequest {
                    account_id: id.clone(),
                    label: "stagger-learner resume".into(),
                };
                let key = rt
                    .block_on(async {
                        let mut admin = AdminClient::connect(url.clone())
                            .await
                            .map_err(|e| e.to_string())?;
                        admin
                            .create_api_key(authorized(&admin_key, request)?)
                            .await
                            .map(|r| r.into_inner().api_key)
                            .map_err(|s| s.message().to_string())
                    })
                    .map_err(|e| {
                        setup(
                            &format!(
                                "cannot take up account {id} again in the ledger at {}",
                                data_dir.display()
                            ),
                            e,
                        )
                    })?;
                (id.clone(), key)
            }
        };
        Ok(Self {
            rt,
            server: Some(server),
            url,
            admin_key,
            api_key,
            account_id,
            data_dir,
            _temp: temp,
        })
    }

    /// Creates another account named `name` with `budget` credits at `prices`; its API key.
    pub fn open_account(
        &self,
        name: &str,
        budget: u64,
        prices: crate::annotator::Prices,
    ) -> Result<String, LearnerError> {
        create_account(
            &self.rt,
            &self.url,
            &self.admin_key,
            v1::CreateAccountRequest {
                name: name.into(),
                budget,
                offline_price: Some(prices.offline),
                interactive_price: Some(prices.interactive),
            },
        )
        .map(|(_, key)| key)
        .map_err(|e| setup(&format!("cannot create account {name}"), e))
    }

    /// The gRPC address.
    pub fn url(&self) -> &str {
        &self.url
    }
    /// The learner account's API key.
    pub fn api_key(&self) -> &str {
        &self.api_key
    }
    /// The learner's account.
    pub fn account_id(&self) -> &str {
        &self.account_id
    }
    /// The ledger's data directory.
    pub fn data_dir(&self) -> &std::path::Path {
        &self.data_dir
    }

    /// Stops the server gracefully.
    pub fn shutdown(mut self) {
        if let Some(s) = self.server.take() {
            self.rt.block_on(s.shutdown());
        }
    }
}

impl Drop for EmbeddedServer {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            self.rt.block_on(s.shutdown());
        }
    }
}
