//! Server configuration: a raw layer (TOML file, `STAGGER_*` environment variables, clap flags, all
//! optional) merged in that order (flags win) and validated into [`ServerConfig`].
//!
//! Prices are per annotated state, in integer credit units. The hybrid experiments' ratio
//! interactive = 2 x offline is one line of TOML:
//! ```toml
//! [prices]
//! interactive = 2
//! ```

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::experts::DeskLimits;

mod experts;
mod network;
pub use experts::{
    AnnotatorConfig, DEFAULT_HUMAN_DEADLINE_MS, DEFAULT_WORKER_DEADLINE_MS, DeclaredExpert,
    ExpertSource, RawAnnotator, RawExpert,
};
pub use network::{MAX_DURATION_MS, NetworkConfig, RawNetwork};

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The config file is not valid TOML of the expected shape.
    #[error("invalid config file {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// An environment variable has a value of the wrong type.
    #[error("environment variable {name}={value:?}: {message}")]
    Env {
        /// The variable.
        name: String,
        /// Its value.
        value: String,
        /// What was expected.
        message: String,
    },
    /// A value is out of its allowed range.
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

/// Price override of one expert (absent fields keep the defaults).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PriceOverride {
    /// Offline price per state.
    pub offline: Option<u64>,
    /// Interactive price per state.
    pub interactive: Option<u64>,
}

/// Prices per annotated state.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PriceConfig {
    /// Default offline price (states inside demonstrations). Default 1.
    pub offline: u64,
    /// Default interactive price (single states asked about). Default 1.
    pub interactive: u64,
    /// Per-expert overrides, by expert name.
    pub experts: BTreeMap<String, PriceOverride>,
}

impl Default for PriceConfig {
    fn default() -> Self {
        Self {
            offline: 1,
            interactive: 1,
            experts: BTreeMap::new(),
        }
    }
}

impl PriceConfig {
    /// The (offline, interactive) prices of an expert before per-account overrides.
    pub fn for_expert(&self, expert: &str) -> (u64, u64) {
        let o = self.experts.get(expert).copied().unwrap_or_default();
        (
            o.offline.unwrap_or(self.offline),
            o.interactive.unwrap_or(self.interactive),
        )
    }
}

/// Request limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Limits {
    /// Most states in one annotate request. Default 4096.
    pub max_batch: usize,
    /// Most episodes in one demonstrate request. Default 1000.
    pub max_demo_episodes: u32,
    /// Largest gRPC/HTTP message in bytes. Default 16 MiB.
    pub max_message_bytes: usize,
    /// Most charges the ledger writer groups into one transaction. Default 512.
    pub max_group_commit: usize,
    /// Requests per second one account may make (each call, and each message of a stream);
    /// 0 turns the limit off. Default 0: budgets bound what an account spends and the connection
    /// limits what it holds; a shared deployment sets this (see docs/reliability.md).
    pub rate_per_sec: u32,
    /// Requests an account may make at once above its rate, after a pause. Default 0: the rate.
    pub rate_burst: u32,
    /// Demonstrations (rollouts, replays too) one account may have in progress at once; more are
    /// refused as rate limited. Default 2.
    pub max_demos_per_account: u32,
    /// Rollouts running at once on the whole server; more wait their turn. Default 0: one per
    /// CPU core.
    pub max_rollouts: u32,
    /// Most states in one annotate request on an expert answered by people (each is a person's
    /// time, and a request is paid only when every state is labelled). Default 16.
    pub max_human_batch: usize,
    /// Requests one account may have waiting for people at once; more are refused as rate
    /// limited. Default 4.
    pub max_human_requests_per_account: usize,
    /// States one account may have waiting for people at once. Default 64.
    pub max_human_states_per_account: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_batch: 4096,
            max_demo_episodes: 1000,
            max_message_bytes: 16 << 20,
            max_group_commit: 512,
            rate_per_sec: 0,
            rate_burst: 0,
            max_demos_per_account: 2,
            max_rollouts: 0,
            max_human_batch: 16,
            max_human_requests_per_account: DeskLimits::default().requests_per_account,
            max_human_states_per_account: DeskLimits::default().states_per_account,
        }
    }
}

/// The validated server configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServerConfig {
    /// Directory of the ledger database and the generated admin key. Default `./data`.
    pub data_dir: PathBuf,
    /// Where the ledger is: `None` (the default, or `"sqlite"` in the file, environment or flag)
    /// for the embedded SQLite ledger in the data directory, which one server process opens; a
    /// `postgres://user@host:port/database` URL for a PostgreSQL database that any number of
    /// server replicas share.
    pub ledger: Option<String>,
    /// gRPC listen address. Default `127.0.0.1:50051`.
    pub grpc_addr: SocketAddr,
    /// HTTP listen address. Default `127.0.0.1:8080`.
    pub http_addr: SocketAddr,
    /// Admin key; when absent one is generated at first start and saved in the data directory.
    pub admin_key: Option<String>,
    /// Prices.
    pub prices: PriceConfig,
    /// Limits.
    pub limits: Limits,
    /// Built-in experts to serve, by name; `None` serves every built-in expert.
    pub experts: Option<Vec<String>>,
    /// Experts declared in `[[expert]]` tables (ONNX files, worker processes, people), always
    /// served beside the built-in ones.
    pub declared_experts: Vec<DeclaredExpert>,
    /// Who may answer on the annotation page of human experts: name -> SHA-256 hex of the key and
    /// the human experts they answer for (all when not said). The admin key may answer too (as
    /// `admin`, for every human expert).
    pub annotators: BTreeMap<String, AnnotatorConfig>,
    /// More environments to demonstrate in, beyond the built-in ones: Gymnasium ids through the
    /// environment bridge (`gym:CartPole-v1`, `gym:LunarLander-v3{"continuous": true}`). Each is
    /// started once when the server starts, so an unknown id is an error then. Clients cannot name
    /// other `gym:` ids: a Gymnasium id may import a Python module, which is the operator's call.
    /// Hybrid toy MDPs of other sizes (`hybrid-toy:good=50,recovery=250,actions=20,horizon=50`)
    /// may be listed too; each comes with its tabular expert of the same name.
    pub environments: Vec<String>,
    /// `GET /metrics` without a key (the Prometheus convention). Default true: the metrics hold
    /// request counts and totals, no account's data; set false to require the admin key.
    pub public_metrics: bool,
    /// Connection timeouts and caps of both listeners, and TLS.
    pub network: NetworkConfig,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::from("data"),
            ledger: None,
            grpc_addr: SocketAddr::from(([127, 0, 0, 1], 50051)),
            http_addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            admin_key: None,
            prices: PriceConfig::default(),
            limits: Limits::default(),
            experts: None,
            declared_experts: Vec::new(),
            annotators: BTreeMap::new(),
            environments: Vec::new(),
            public_metrics: true,
            network: NetworkConfig::default(),
        }
    }
}

impl ServerConfig {
    /// The defaults with another data directory (what tests use).
    pub fn with_data_dir(path: impl Into<PathBuf>) -> Self {
        Self {
            data_dir: path.into(),
            ..Self::default()
        }
    }

    /// Path of the SQLite ledger file.
    pub fn ledger_path(&self) -> PathBuf {
        self.data_dir.join("ledger.sqlite")
    }

    /// Path of the generated admin key file.
    pub fn admin_key_path(&self) -> PathBuf {
        self.data_dir.join("admin.key")
    }

    /// Checks ranges; every constructor path ends here.
    pub fn validate(self) -> Result<Self, ConfigError> {
        let l = &self.limits;
        if l.max_batch == 0
            || l.max_demo_episodes == 0
            || l.max_group_commit == 0
            || l.max_demos_per_account == 0
            || l.max_human_batch == 0
            || l.max_human_requests_per_account == 0
            || l.max_human_states_per_account == 0
        {
            return Err(ConfigError::Invalid(
                "limits.max_batch, limits.max_demo_episodes, limits.max_group_commit, \
                 limits.max_demos_per_account, limits.max_human_batch, \
                 limits.max_human_requests_per_account and limits.max_human_states_per_account \
                 must be at least 1"
                    .into(),
            ));
        }
        if l.rate_burst > 0 && l.rate_per_sec == 0 {
            return Err(ConfigError::Invalid(
                "limits.rate_burst needs limits.rate_per_sec".into(),
            ));
        }
        if l.max_message_bytes < 1024 {
            return Err(ConfigError::Invalid(
                "limits.max_message_bytes must be at least 1024".into(),
            ));
        }
        if let Some(k) = &self.admin_key
            && (k.len() < 16 || k.chars().any(char::is_whitespace))
        {
            return Err(ConfigError::Invalid(
                "admin_key must be at least 16 characters without whitespace".into(),
            ));
        }
        if self.data_dir.as_os_str().is_empty() {
            return Err(ConfigError::Invalid("data_dir must not be empty".into()));
        }
        if let Some(url) = &self.ledger {
            if !(url.starts_with("postgres://") || url.starts_with("postgresql://")) {
                return Err(ConfigError::Invalid(
                    "ledger must be \"sqlite\" or a postgres:// URL".into(),
                ));
            }
            crate::ledger::postgres::parse_url(url)
                .map_err(|e| ConfigError::Invalid(format!("ledger: {e}")))?;
        }
        self.network.validate()?;
        for e in &self.declared_experts {
            let deadline = match &e.source {
                ExpertSource::Worker { deadline_ms, .. } | ExpertSource::Human { deadline_ms } => {
                    *deadline_ms
                }
                ExpertSource::Onnx { .. } | ExpertSource::Sampled { .. } => continue,
            };
            // The listeners cut a request at network.request_timeout_ms: a longer deadline could
            // never be reached.
            if deadline >= self.network.request_timeout_ms {
                return Err(ConfigError::Invalid(format!(
                    "expert {:?}: deadline_ms ({deadline}) must be shorter than \
                     network.request_timeout_ms ({}); raise that too",
                    e.name, self.network.request_timeout_ms
                )));
            }
        }
        Ok(self)
    }

    /// Builds the configuration: defaults, then the file, then `STAGGER_*` variables of `env`, then
    /// the flags.
    pub fn load(
        args: &CliArgs,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Self, ConfigError> {
        let mut raw = match &args.config {
            Some(path) => RawConfig::from_file(path)?,
            None => RawConfig::default(),
        };
        raw.merge(RawConfig::from_env(env)?);
        raw.merge(args.to_raw());
        raw.into_config()
    }
}

/// Command-line flags of `stagger-server`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CliArgs {
    /// TOML configuration file.
    #[arg(long, short = 'c')]
    pub config: Option<PathBuf>,
    /// Data directory (ledger, generated admin key).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// The ledger: "sqlite" (the embedded default, in the data directory) or a PostgreSQL URL,
    /// postgres://user@host:5432/database, shared by any number of server replicas.
    #[arg(long)]
    pub ledger: Option<String>,
    /// gRPC listen address.
    #[arg(long)]
    pub grpc_addr: Option<SocketAddr>,
    /// HTTP listen address.
    #[arg(long)]
    pub http_addr: Option<SocketAddr>,
    /// Default offline price per state.
    #[arg(long)]
    pub offline_price: Option<u64>,
    /// Default interactive price per state.
    #[arg(long)]
    pub interactive_price: Option<u64>,
    /// Most states per annotate request.
    #[arg(long)]
    pub max_batch: Option<usize>,
    /// Most episodes per demonstrate request.
    #[arg(long)]
    pub max_demo_episodes: Option<u32>,
    /// Requests per second per account (0: no limit).
    #[arg(long)]
    pub rate_per_sec: Option<u32>,
    /// Experts to serve (comma-separated); default all built-in experts.
    #[arg(
        long,
        value_delimiter = ',',
        value_parser = clap::builder::PossibleValuesParser::new(stagger_core::registry::expert_names())
    )]
    pub experts: Option<Vec<String>>,
    /// Extra environment to demonstrate in through the bridge (repeatable): gym:<Gymnasium id>.
    #[arg(long = "environment")]
    pub environments: Vec<String>,
    /// PEM certificate chain: serve TLS on both listeners (with --tls-key).
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

impl CliArgs {
    fn to_raw(&self) -> RawConfig {
        RawConfig {
            data_dir: self.data_dir.clone(),
            ledger: self.ledger.clone(),
            grpc_addr: self.grpc_addr,
            http_addr: self.http_addr,
            admin_key: None,
            prices: RawPrices {
                offline: self.offline_price,
                interactive: self.interactive_price,
                experts: BTreeMap::new(),
            },
            limits: RawLimits {
                max_batch: self.max_batch,
                max_demo_episodes: self.max_demo_episodes,
                rate_per_sec: self.rate_per_sec,
                ..RawLimits::default()
            },
            experts: self.experts.clone(),
            declared_experts: Vec::new(),
            annotators: BTreeMap::new(),
            environments: (!self.environments.is_empty()).then(|| self.environments.clone()),
            public_metrics: None,
            network: RawNetwork {
                tls_cert: self.tls_cert.clone(),
                tls_key: self.tls_key.clone(),
                ..RawNetwork::default()
            },
        }
    }
}

/// The raw, unvalidated layer; every field optional so layers merge.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    /// See [`ServerConfig::data_dir`].
    pub data_dir: Option<PathBuf>,
    /// See [`ServerConfig::ledger`].
    pub ledger: Option<String>,
    /// See [`ServerConfig::grpc_addr`].
    pub grpc_addr: Option<SocketAddr>,
    /// See [`ServerConfig::http_addr`].
    pub http_addr: Option<SocketAddr>,
    /// See [`ServerConfig::admin_key`].
    pub admin_key: Option<String>,
    /// See [`ServerConfig::prices`].
    #[serde(default)]
    pub prices: RawPrices,
    /// See [`ServerConfig::limits`].
    #[serde(default)]
    pub limits: RawLimits,
    /// See [`ServerConfig::experts`].
    pub experts: Option<Vec<String>>,
    /// See [`ServerConfig::declared_experts`]: the `[[expert]]` tables (file only).
    #[serde(default, rename = "expert")]
    pub declared_experts: Vec<RawExpert>,
    /// See [`ServerConfig::annotators`] (file only).
    #[serde(default)]
    pub annotators: BTreeMap<String, RawAnnotator>,
    /// See [`ServerConfig::environments`].
    pub environments: Option<Vec<String>>,
    /// See [`ServerConfig::public_metrics`].
    pub public_metrics: Option<bool>,
    /// See [`ServerConfig::network`].
    #[serde(default)]
    pub network: RawNetwork,
}

/// Raw prices.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPrices {
    /// Default offline price.
    pub offline: Option<u64>,
    /// Default interactive price.
    pub interactive: Option<u64>,
    /// Per-expert overrides.
    #[serde(default)]
    pub experts: BTreeMap<String, PriceOverride>,
}

/// Raw limits.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLimits {
    /// See [`Limits::max_batch`].
    pub max_batch: Option<usize>,
    /// See [`Limits::max_demo_episodes`].
    pub max_demo_episodes: Option<u32>,
    /// See [`Limits::max_message_bytes`].
    pub max_message_bytes: Option<usize>,
    /// See [`Limits::max_group_commit`].
    pub max_group_commit: Option<usize>,
    /// See [`Limits::rate_per_sec`].
    pub rate_per_sec: Option<u32>,
    /// See [`Limits::rate_burst`].
    pub rate_burst: Option<u32>,
    /// See [`Limits::max_demos_per_account`].
    pub max_demos_per_account: Option<u32>,
    /// See [`Limits::max_rollouts`].
    pub max_rollouts: Option<u32>,
    /// See [`Limits::max_human_batch`].
    pub max_human_batch: Option<usize>,
    /// See [`Limits::max_human_requests_per_account`].
    pub max_human_requests_per_account: Option<usize>,
    /// See [`Limits::max_human_states_per_account`].
    pub max_human_states_per_account: Option<usize>,
}

impl RawConfig {
    /// Parses TOML text.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })
    }

    /// Reads and parses a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// Reads the `STAGGER_*` variables among `env`; others are ignored.
    pub fn from_env(env: impl IntoIterator<Item = (String, String)>) -> Result<Self, ConfigError> {
        fn parse<T: std::str::FromStr>(name: &str, value: &str) -> Result<T, ConfigError>
        where
            T::Err: std::fmt::Display,
        {
            value.trim().parse().map_err(|e: T::Err| ConfigError::Env {
                name: name.into(),
                value: value.into(),
                message: e.to_string(),
            })
        }
        let mut raw = RawConfig::default();
        for (name, value) in env {
            match name.as_str() {
                "STAGGER_DATA_DIR" => raw.data_dir = Some(PathBuf::from(value)),
                "STAGGER_LEDGER" => raw.ledger = Some(value),
                "STAGGER_GRPC_ADDR" => raw.grpc_addr = Some(parse(&name, &value)?),
                "STAGGER_HTTP_ADDR" => raw.http_addr = Some(parse(&name, &value)?),
                "STAGGER_ADMIN_KEY" => raw.admin_key = Some(value),
                "STAGGER_OFFLINE_PRICE" => raw.prices.offline = Some(parse(&name, &value)?),
                "STAGGER_INTERACTIVE_PRICE" => raw.prices.interactive = Some(parse(&name, &value)?),
                "STAGGER_MAX_BATCH" => raw.limits.max_batch = Some(parse(&name, &value)?),
                "STAGGER_MAX_DEMO_EPISODES" => {
                    raw.limits.max_demo_episodes = Some(parse(&name, &value)?)
                }
                "STAGGER_MAX_MESSAGE_BYTES" => {
                    raw.limits.max_message_bytes = Some(parse(&name, &value)?)
                }
                "STAGGER_PUBLIC_METRICS" => raw.public_metrics = Some(parse(&name, &value)?),
                "STAGGER_RATE_PER_SEC" => raw.limits.rate_per_sec = Some(parse(&name, &value)?),
                "STAGGER_RATE_BURST" => raw.limits.rate_burst = Some(parse(&name, &value)?),
                "STAGGER_MAX_DEMOS_PER_ACCOUNT" => {
                    raw.limits.max_demos_per_account = Some(parse(&name, &value)?)
                }
                "STAGGER_MAX_ROLLOUTS" => raw.limits.max_rollouts = Some(parse(&name, &value)?),
                "STAGGER_ENVIRONMENTS" => {
                    // Semicolon-separated: a gym: name's keyword arguments may hold commas.
                    raw.environments = Some(
                        value
                            .split(';')
                            .map(|s| s.trim().to_owned())
                            .filter(|s| !s.is_empty())
                            .collect(),
                    )
                }
                "STAGGER_EXPERTS" => {
                    raw.experts = Some(
                        value
                            .split(',')
                            .map(|s| s.trim().to_owned())
                            .filter(|s| !s.is_empty())
                            .collect(),
                    )
                }
                _ => raw.network.set_from_env(&name, &value)?,
            }
        }
        Ok(raw)
    }

    /// Overlays `other` on `self`: fields set in `other` win.
    pub fn merge(&mut self, other: RawConfig) {
        fn over<T>(a: &mut Option<T>, b: Option<T>) {
            if b.is_some() {
                *a = b;
            }
        }
        over(&mut self.data_dir, other.data_dir);
        over(&mut self.ledger, other.ledger);
        over(&mut self.grpc_addr, other.grpc_addr);
        over(&mut self.http_addr, other.http_addr);
        over(&mut self.admin_key, other.admin_key);
        over(&mut self.prices.offline, other.prices.offline);
        over(&mut self.prices.interactive, other.prices.interactive);
        for (k, v) in other.prices.experts {
            self.prices.experts.insert(k, v);
        }
        over(&mut self.limits.max_batch, other.limits.max_batch);
        over(
            &mut self.limits.max_demo_episodes,
            other.limits.max_demo_episodes,
        );
        over(
            &mut self.limits.max_message_bytes,
            other.limits.max_message_bytes,
        );
        over(
            &mut self.limits.max_group_commit,
            other.limits.max_group_commit,
        );
        over(&mut self.limits.rate_per_sec, other.limits.rate_per_sec);
        over(&mut self.limits.rate_burst, other.limits.rate_burst);
        over(
            &mut self.limits.max_demos_per_account,
            other.limits.max_demos_per_account,
        );
        over(&mut self.limits.max_rollouts, other.limits.max_rollouts);
        over(
            &mut self.limits.max_human_batch,
            other.limits.max_human_batch,
        );
        over(
            &mut self.limits.max_human_requests_per_account,
            other.limits.max_human_requests_per_account,
        );
        over(
            &mut self.limits.max_human_states_per_account,
            other.limits.max_human_states_per_account,
        );
        over(&mut self.experts, other.experts);
        self.declared_experts.extend(other.declared_experts);
        self.annotators.extend(other.annotators);
        over(&mut self.environments, other.environments);
        over(&mut self.public_metrics, other.public_metrics);
        self.network.merge(other.network);
    }

    /// Fills defaults and validates.
    pub fn into_config(self) -> Result<ServerConfig, ConfigError> {
        let d = ServerConfig::default();
        let dl = d.limits;
        let mut price_overrides = self.prices.experts;
        let declared_experts =
            experts::validate_declared(self.declared_experts, &mut price_overrides)?;
        let annotators = experts::validate_annotators(self.annotators)?;
        ServerConfig {
            data_dir: self.data_dir.unwrap_or(d.data_dir),
            ledger: self.ledger.filter(|l| l.trim() != "sqlite"),
            grpc_addr: self.grpc_addr.unwrap_or(d.grpc_addr),
            http_addr: self.http_addr.unwrap_or(d.http_addr),
            admin_key: self.admin_key,
            prices: PriceConfig {
                offline: self.prices.offline.unwrap_or(d.prices.offline),
                interactive: self.prices.interactive.unwrap_or(d.prices.interactive),
                experts: price_overrides,
            },
            limits: Limits {
                max_batch: self.limits.max_batch.unwrap_or(dl.max_batch),
                max_demo_episodes: self
                    .limits
                    .max_demo_episodes
                    .unwrap_or(dl.max_demo_episodes),
                max_message_bytes: self
                    .limits
                    .max_message_bytes
                    .unwrap_or(dl.max_message_bytes),
                max_group_commit: self.limits.max_group_commit.unwrap_or(dl.max_group_commit),
                rate_per_sec: self.limits.rate_per_sec.unwrap_or(dl.rate_per_sec),
                rate_burst: self.limits.rate_burst.unwrap_or(dl.rate_burst),
                max_demos_per_account: self
                    .limits
                    .max_demos_per_account
                    .unwrap_or(dl.max_demos_per_account),
                max_rollouts: self.limits.max_rollouts.unwrap_or(dl.max_rollouts),
                max_human_batch: self.limits.max_human_batch.unwrap_or(dl.max_human_batch),
                max_human_requests_per_account: self
                    .limits
                    .max_human_requests_per_account
                    .unwrap_or(dl.max_human_requests_per_account),
                max_human_states_per_account: self
                    .limits
                    .max_human_states_per_account
                    .unwrap_or(dl.max_human_states_per_account),
            },
            experts: self.experts,
            declared_experts,
            annotators,
            environments: self.environments.unwrap_or_default(),
            public_metrics: self.public_metrics.unwrap_or(d.public_metrics),
            network: self.network.into_config(),
        }
        .validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ledger_is_sqlite_by_default_or_a_postgres_url_from_any_layer() {
        let load = |args: &CliArgs, env: &[(&str, &str)]| {
            ServerConfig::load(
                args,
                env.iter().map(|(k, v)| (k.to_string(), v.to_string())),
            )
        };
        assert_eq!(load(&CliArgs::default(), &[]).unwrap().ledger, None);
        let url = "postgres://stagger@db:5432/stagger";
        let from_env = load(&CliArgs::default(), &[("STAGGER_LEDGER", url)]).unwrap();
        assert_eq!(from_env.ledger.as_deref(), Some(url));
        // The flag wins, and "sqlite" names the default.
        let flag = CliArgs {
            ledger: Some("sqlite".into()),
            ..CliArgs::default()
        };
        assert_eq!(
            load(&flag, &[("STAGGER_LEDGER", url)]).unwrap().ledger,
            None
        );
        for bad in ["mysql://db/x", "postgres://db:notaport/x", "ledger.sqlite"] {
            let e = load(&CliArgs::default(), &[("STAGGER_LEDGER", bad)])
                .unwrap_err()
                .to_string();
            assert!(e.contains("ledger"), "{bad}: {e}");
        }
    }

    #[test]
    fn sampled_expert_tables_are_checked() {
        let parse = |table: &str| {
            RawConfig::from_toml(
                &format!("[[expert]]\nname = \"noisy\"\n{table}"),
                Path::new("x.toml"),
            )
            .unwrap()
            .into_config()
        };
        let c = parse("kind = \"sampled\"\nof = \"pendulum\"\n").unwrap();
        assert_eq!(
            c.declared_experts[0].source,
            ExpertSource::Sampled {
                of: "pendulum".into()
            }
        );
        assert_eq!(
            c.declared_experts[0].environment, None,
            "the built-in's, at start"
        );
        for (table, want) in [
            ("kind = \"sampled\"\n", "needs `of`"),
            (
                "kind = \"sampled\"\nof = \"pendulum\"\ndeadline_ms = 5\n",
                "deadline_ms",
            ),
            (
                "kind = \"sampled\"\nof = \"pendulum\"\naction_space = { type = \"discrete\", n = 2 }\n",
                "spaces are its built-in expert's",
            ),
            (
                "kind = \"human\"\nof = \"pendulum\"\nenvironment = \"pendulum\"\n",
                "`of` does not apply",
            ),
        ] {
            let e = parse(table).unwrap_err().to_string();
            assert!(e.contains(want), "{table}: {e}");
        }
    }

    #[test]
    fn interactive_twice_offline_is_one_line() {
        let raw = RawConfig::from_toml("[prices]\ninteractive = 2\n", Path::new("x.toml")).unwrap();
        let c = raw.into_config().unwrap();
        assert_eq!(c.prices.for_expert("cartpole"), (1, 2));
    }

    #[test]
    fn per_expert_override_and_layers() {
        let mut raw = RawConfig::from_toml(
            "data_dir = \"/tmp/a\"\n[prices]\noffline = 3\n[prices.experts.cartpole]\ninteractive = 7\n",
            Path::new("x.toml"),
        )
        .unwrap();
        raw.merge(
            RawConfig::from_env([
                ("STAGGER_DATA_DIR".to_string(), "/tmp/b".to_string()),
                ("STAGGER_OFFLINE_PRICE".to_string(), "5".to_string()),
                ("HOME".to_string(), "/ignored".to_string()),
            ])
            .unwrap(),
        );
        let flags = CliArgs {
            data_dir: Some(PathBuf::from("/tmp/c")),
            ..CliArgs::default()
        };
        raw.merge(flags.to_raw());
        let c = raw.into_config().unwrap();
        assert_eq!(c.data_dir, PathBuf::from("/tmp/c"));
        assert_eq!(c.prices.for_expert("cartpole"), (5, 7));
        assert_eq!(c.prices.for_expert("acrobot"), (5, 1));
    }

    #[test]
    fn the_example_file_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("stagger-server.example.toml");
        let c = RawConfig::from_file(&path).unwrap().into_config().unwrap();
        assert_eq!(c.prices.for_expert("cartpole"), (1, 2));
        assert_eq!(c.prices.for_expert("pendulum"), (1, 3));
        assert_eq!(c, c.clone().validate().unwrap());
    }

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: CliArgs,
    }

    #[test]
    fn an_unknown_expert_flag_is_refused_with_the_known_ones() {
        use clap::Parser;
        let e = match Cli::try_parse_from(["stagger-server", "--experts", "cartpole,nope"]) {
            Ok(_) => panic!("an unknown expert was accepted"),
            Err(e) => e,
        };
        assert_eq!(e.kind(), clap::error::ErrorKind::InvalidValue, "{e}");
        let e = e.to_string();
        assert!(
            e.contains("nope") && e.contains("acrobot") && e.contains("hybrid-toy"),
            "{e}"
        );
        let cli = Cli::try_parse_from(["stagger-server", "--experts", "cartpole,xor"]).unwrap();
        assert_eq!(
            cli.args.experts,
            Some(vec!["cartpole".to_string(), "xor".to_string()])
        );
    }

    #[test]
    fn bad_values_are_refused_with_a_message() {
        let e = RawConfig::from_env([("STAGGER_MAX_BATCH".to_string(), "many".to_string())])
            .unwrap_err();
        assert!(e.to_string().contains("STAGGER_MAX_BATCH"), "{e}");
        let e = RawConfig::from_toml("[limits]\nmax_batch = 0\n", Path::new("x.toml"))
            .unwrap()
            .into_config()
            .unwrap_err();
        assert!(e.to_string().contains("max_batch"), "{e}");
        let e = RawConfig::from_toml("colour = 3\n", Path::new("x.toml")).unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
        let e = ServerConfig {
            admin_key: Some("short".into()),
            ..ServerConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("admin_key"), "{e}");
    }
}
