//! Starting and stopping: [`run`] serves gRPC and HTTP on listeners the caller bound, until the
//! shutdown future resolves; [`LocalServer`] does it on 127.0.0.1:0 in a task (tests, embedded mode).

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_rustls::TlsAcceptor;
use tokio_stream::StreamExt;

use crate::auth::{self, AdminKeySource};
use crate::catalog::{Catalog, CatalogError};
use crate::config::{ConfigError, NetworkConfig, ServerConfig};
use crate::error::ServiceError;
use crate::ledger::postgres::PostgresOptions;
use crate::ledger::{Ledger, LedgerError, PostgresLedger, SqliteLedger};
use crate::net::accept::AcceptSettings;
use crate::net::descriptors::{self, NoDescriptors, Reserve};
use crate::net::limit::ConnectionLimit;
use crate::net::tls::{Tls, TlsError};
use crate::service::{Caller, NewAccountParams, Service};
use crate::state::AppState;

/// How long a graceful shutdown waits for in-flight requests and open streams.
const DRAIN_TIMEOUT: Duration = Duration::from_secs(30);

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The catalogue could not be built.
    #[error(transparent)]
    Catalog(#[from] CatalogError),
    /// The ledger could not be opened.
    #[error(transparent)]
    Ledger(#[from] LedgerError),
    /// A service call failed.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// Files or sockets.
    #[error("{context}: {source}")]
    Io {
        /// What was being done.
        context: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A transport failed while serving.
    #[error("{0}")]
    Transport(String),
    /// The TLS certificate or key could not be loaded.
    #[error(transparent)]
    Tls(#[from] TlsError),
    /// The open-file limit leaves no descriptor for connections.
    #[error(transparent)]
    FileLimit(#[from] NoDescriptors),
}

/// The TLS acceptors of `net`, when TLS is configured.
fn load_tls(net: &NetworkConfig) -> Result<Option<Tls>, ServerError> {
    Ok(match net.tls() {
        Some((cert, key)) => Some(Tls::load(cert, key)?),
        None => None,
    })
}

/// Listeners the server serves (gRPC and HTTP), each with its own connection cap.
const LISTENERS: usize = 2;

/// What `service` needs in file descriptors besides connections, by source (the rule is in
/// `net::descriptors`; the descriptors open now are counted when the caps are fitted).
fn descriptor_reserve(service: &Service) -> Reserve {
    let config = service.config();
    let catalog = service.catalog_ref();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as u64;
    // A bridged environment costs workers only when some served expert can demonstrate in it.
    let bridged = catalog
        .envs()
        .filter(|env| env.bridged)
        .filter(|env| {
            catalog.experts().any(|e| {
                e.in_process().is_some()
                    && crate::catalog::spaces_fit(
                        (&env.observation_space, &env.action_space),
                        (&e.observation_space, &e.action_space),
                    )
            })
        })
        .count() as u64;
    let rollouts = match config.limits.max_rollouts {
        0 => cores,
        n => u64::from(n),
    };
    Reserve {
        open: 0,
        ledger_connections: if config.ledger.is_some() {
            PostgresOptions::default().pool_size as u64 + 1
        } else {
            0
        },
        worker_experts: catalog
            .experts()
            .filter(|e| matches!(e.labeller, crate::experts::Labeller::Worker(_)))
            .count() as u64,
        bridge_workers: if bridged > 0 {
            bridged * cores + rollouts
        } else {
            0
        },
    }
}

/// A service ready to serve, with its admin key.
#[derive(Debug)]
pub struct Prepared {
    /// The service.
    pub service: Arc<Service>,
    /// The plain admin key.
    pub admin_key: String,
    /// Where the admin key came from.
    pub admin_key_source: AdminKeySource,
}

/// Opens the configured ledger: SQLite in the data directory, or the PostgreSQL database.
pub async fn open_ledger(config: &ServerConfig) -> Result<Arc<dyn Ledger>, ServerError> {
    Ok(match &config.ledger {
        None => Arc::new(SqliteLedger::open(
            &config.ledger_path(),
            config.limits.max_group_commit,
        )?),
        Some(url) => Arc::new(
            PostgresLedger::connect(
                url,
                PostgresOptions {
                    max_group: config.limits.max_group_commit,
                    ..PostgresOptions::default()
                },
            )
            .await?,
        ),
    })
}

/// Opens the data directory (ledger, admin key) and builds the service over `catalog`.
pub async fn prepare(config: ServerConfig, catalog: Catalog) -> Result<Prepared, ServerError> {
    let config = config.validate()?;
    // Loaded again by `serve`; checked here so that a bad file stops the start before the ledger
    // is opened.
    load_tls(&config.network)?;
    crate::private_files::create_dir(&config.data_dir).map_err(|source| ServerError::Io {
        context: format!("cannot create data dir {}", config.data_dir.display()),
        source,
    })?;
    crate::private_files::warn_if_shared(&config.data_dir, "data directory");
    let (admin_key, admin_key_source) =
        auth::load_or_create_admin_key(config.admin_key.as_deref(), &config.admin_key_path())
            .map_err(|source| ServerError::Io {
                context: format!("admin key file {}", config.admin_key_path().display()),
                source,
            })?;
    let ledger = open_ledger(&config).await?;
    let service = Arc::new(Service::new(config, catalog, ledger, &admin_key));
    Ok(Prepared {
        service,
        admin_key,
        admin_key_source,
    })
}

/// Serves a prepared service on the two listeners until `shutdown` resolves, then drains in-flight
/// requests and closes the ledger.
pub async fn serve(
    service: Arc<Service>,
    grpc: TcpListener,
    http: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    let net = service.config().network.clone();
    let tls = load_tls(&net)?;
    // Before anything is accepted: the soft limit raised as far as allowed, the caps clamped to
    // what it leaves (`net::descriptors`).
    let caps = match descriptors::fit(net.max_connections, LISTENERS, descriptor_reserve(&service))
    {
        Ok(caps) => caps,
        Err(e) => {
            service.ledger().shutdown().await;
            return Err(e.into());
        }
    };
    let state = AppState::new(service.clone());
    let (stop_tx, stop_rx) = watch::channel(false);
    let stop_tx = Arc::new(stop_tx);
    // Stops everything: on the caller's signal, and when either transport ends on its own (an
    // error), so the other one drains instead of serving half a server.
    let stop_all = {
        let (state, tx) = (state.clone(), stop_tx.clone());
        move || {
            state.set_ready(false);
            let _ = tx.send(true);
        }
    };
    let on_signal = stop_all.clone();
    tokio::spawn(async move {
        shutdown.await;
        on_signal();
    });
    let stopped = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };

    let accept = |listener: TcpListener, name: &'static str, tls: Option<TlsAcceptor>| {
        crate::net::accept::spawn(
            listener,
            AcceptSettings {
                listener: name,
                limit: ConnectionLimit::new(caps.per_listener),
                idle_timeout: net.idle_timeout(),
                tls,
                handshake_timeout: net.header_read_timeout(),
            },
        )
    };

    let (annotation, admin) = crate::grpc::services(service.clone());
    let health = crate::grpc::health::health(service.clone(), stop_rx.clone()).await;
    let (reflection_v1, reflection_v1alpha) = crate::grpc::health::reflection()
        .map_err(|e| ServerError::Transport(format!("server reflection: {e}")))?;
    // Connections come from the accept loop (`net::accept`): TCP_NODELAY set (without it, Nagle's
    // algorithm holds back the tail of larger responses until the peer's delayed ACK, about 40 ms
    // per unary batch of 256 labels), the cap, the idle timeout, TLS, and a close through
    // `LingeringTcp`, so the end of a stream sent during a graceful shutdown is not lost to a TCP
    // reset.
    let incoming = tokio_stream::wrappers::ReceiverStream::new(accept(
        grpc,
        "gRPC",
        tls.as_ref().map(|t| t.grpc.clone()),
    ))
    .map(Ok::<_, std::convert::Infallible>);
    // The timeout bounds the time to the response head: a unary call, or the work before a
    // Demonstrate stream's first message; an open AnnotateStream is not cut by it.
    let grpc_server = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(net.http2_keepalive_interval()))
        .http2_keepalive_timeout(Some(net.http2_keepalive_timeout()))
        .max_concurrent_streams(net.max_concurrent_streams)
        .timeout(net.request_timeout())
        .layer(crate::grpc::layers(service.clone()))
        .add_service(annotation)
        .add_service(admin)
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .serve_with_incoming_shutdown(incoming, stopped(stop_rx.clone()));
    let on_end = stop_all.clone();
    let grpc_task = tokio::spawn(async move {
        let r = grpc_server.await;
        on_end();
        r
    });
    let http_incoming = accept(http, "HTTP", tls.as_ref().map(|t| t.http.clone()));
    let router = crate::http::router(state);
    let http_stopped = stopped(stop_rx.clone());
    let on_end = stop_all;
    let http_task = tokio::spawn(async move {
        crate::net::http::serve(router, http_incoming, &net, http_stopped).await;
        on_end();
    });

    stopped(stop_rx).await;
    let drained = tokio::time::timeout(DRAIN_TIMEOUT, async {
        let g = grpc_task.await;
        let h = http_task.await;
        (g, h)
    })
    .await;
    service.ledger().shutdown().await;
    match drained {
        Ok((g, h)) => {
            g.map_err(|e| ServerError::Transport(format!("gRPC task: {e}")))?
                .map_err(|e| ServerError::Transport(format!("gRPC: {e}")))?;
            h.map_err(|e| ServerError::Transport(format!("HTTP task: {e}")))?;
            Ok(())
        }
        Err(_) => {
            tracing::warn!("shutdown drain timed out; open streams were cut");
            Ok(())
        }
    }
}

/// Runs the server with the catalogue of the configuration on listeners the caller bound (port 0 works), until
/// `shutdown` resolves.
pub async fn run(
    config: ServerConfig,
    grpc: TcpListener,
    http: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    let catalog = Catalog::configured(&config).await?;
    let prepared = prepare(config, catalog).await?;
    serve(prepared.service, grpc, http, shutdown).await
}

/// A server on 127.0.0.1 with OS-chosen ports, served in a task; for tests and the learner's
/// embedded mode. Dropping it without [`LocalServer::shutdown`] still signals the stop.
#[derive(Debug)]
pub struct LocalServer {
    grpc_addr: SocketAddr,
    http_addr: SocketAddr,
    /// `https` when the listeners serve TLS, else `http`.
    scheme: &'static str,
    admin_key: String,
    service: Arc<Service>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<Result<(), ServerError>>>,
}

impl LocalServer {
    /// Starts with the catalogue of the configuration ([`Catalog::configured`]).
    pub async fn start(config: ServerConfig) -> Result<Self, ServerError> {
        let catalog = Catalog::configured(&config).await?;
        Self::start_with_catalog(config, catalog).await
    }

    /// Starts with a custom catalogue.
    pub async fn start_with_catalog(
        config: ServerConfig,
        catalog: Catalog,
    ) -> Result<Self, ServerError> {
        let bind = |what: &'static str| async move {
            TcpListener::bind(("127.0.0.1", 0))
                .await
                .map_err(|source| ServerError::Io {
                    context: format!("cannot bind the {what} listener"),
                    source,
                })
        };
        let grpc = bind("gRPC").await?;
        let http = bind("HTTP").await?;
        let addr = |l: &TcpListener| {
            l.local_addr().map_err(|source| ServerError::Io {
                context: "local_addr".into(),
                source,
            })
        };
        let (grpc_addr, http_addr) = (addr(&grpc)?, addr(&http)?);
        let scheme = if config.network.tls().is_some() {
            "https"
        } else {
            "http"
        };
        let prepared = prepare(config, catalog).await?;
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let service = prepared.service.clone();
        let task = tokio::spawn(serve(prepared.service, grpc, http, async move {
            let _ = stopped.await;
        }));
        Ok(Self {
            grpc_addr,
            http_addr,
            scheme,
            admin_key: prepared.admin_key,
            service,
            stop: Some(stop),
            task: Some(task),
        })
    }

    /// `http://127.0.0.1:PORT` of the gRPC listener (`https://` with TLS).
    pub fn grpc_url(&self) -> String {
        format!("{}://{}", self.scheme, self.grpc_addr)
    }

    /// `http://127.0.0.1:PORT` of the HTTP listener (`https://` with TLS).
    pub fn http_url(&self) -> String {
        format!("{}://{}", self.scheme, self.http_addr)
    }

    /// The gRPC listener's address.
    pub fn grpc_addr(&self) -> SocketAddr {
        self.grpc_addr
    }

    /// The HTTP listener's address.
    pub fn http_addr(&self) -> SocketAddr {
        self.http_addr
    }

    /// The admin key.
    pub fn admin_key(&self) -> &str {
        &self.admin_key
    }

    /// The service, for in-process inspection.
    pub fn service(&self) -> &Arc<Service> {
        &self.service
    }

    /// Creates an account with the admin key; returns `(account_id, api_key)`.
    pub async fn create_account(
        &self,
        name: &str,
        budget: u64,
    ) -> Result<(String, String), ServerError> {
        let created = self
            .service
            .create_account(
                &Caller::Admin,
                NewAccountParams {
                    name: name.to_owned(),
                    budget,
                    ..NewAccountParams::default()
                },
            )
            .await?;
        Ok((created.account.account_id, created.api_key))
    }

    /// Graceful stop: refuses new connections, finishes in-flight requests, closes the ledger.
    pub async fn shutdown(mut self) {
        self.stop_and_wait().await;
    }

    async fn stop_and_wait(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(task) = self.task.take() {
            match task.await {
                Ok(Err(e)) => tracing::warn!(error = %e, "server stopped with an error"),
                Err(e) => tracing::warn!(error = %e, "server task failed"),
                Ok(Ok(())) => {}
            }
        }
    }
}

impl Drop for LocalServer {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

#[cfg(all(test, unix))]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;

    fn mode(p: &std::path::Path) -> u32 {
        std::fs::metadata(p).unwrap().permissions().mode() & 0o777
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_data_directory_and_its_files_are_private() {
        let tmp = tempfile::tempdir().unwrap();
        let data = tmp.path().join("data");
        let config = ServerConfig::with_data_dir(&data);
        let (ledger_path, key_path) = (config.ledger_path(), config.admin_key_path());
        let catalog = Catalog::builtin(Some(&["cartpole".to_string()])).unwrap();
        let prepared = prepare(config, catalog).await.unwrap();
        // A write, so that SQLite has made its WAL file.
        prepared
            .service
            .create_account(
                &Caller::Admin,
                NewAccountParams {
                    name: "a".into(),
                    budget: 1,
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        let mut wal = ledger_path.as_os_str().to_owned();
        wal.push("-wal");
        assert_eq!(mode(&data), 0o700);
        for file in [ledger_path.clone(), key_path, wal.into()] {
            assert_eq!(mode(&file), 0o600, "{}", file.display());
        }
        prepared.service.ledger().shutdown().await;
    }
}
