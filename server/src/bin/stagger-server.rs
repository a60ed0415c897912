//! Runs the annotation server: `stagger-server` with no arguments serves every built-in expert on
//! loopback with `./data` as the data directory.

use anyhow::Context;
use clap::Parser;
use stagger_server::{Catalog, CliArgs, ServerConfig, auth::AdminKeySource};
use tracing_subscriber::EnvFilter;

/// mimalloc instead of the system allocator: request handling allocates many small buffers
/// (HTTP/2 frames, headers, protobuf messages); the throughput bench measured 15-50 % more
/// single-state requests per second with it, back to back with the system allocator.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The annotation server: expert policies behind a metered gRPC and HTTP/JSON API.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    args: CliArgs,
    /// Log as JSON lines instead of text.
    #[arg(long)]
    json_logs: bool,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let filter = EnvFilter::try_from_env("STAGGER_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    if cli.json_logs {
        tracing_subscriber::fmt()
            .json()
            .with_env_filter(filter)
            .init();
    } else {
        tracing_subscriber::fmt().with_env_filter(filter).init();
    }

    let config = ServerConfig::load(&cli.args, std::env::vars()).context("configuration")?;
    let catalog = Catalog::configured(&config)
        .await
        .context("loading experts")?;
    let grpc = tokio::net::TcpListener::bind(config.grpc_addr)
        .await
        .with_context(|| format!("binding gRPC on {}", config.grpc_addr))?;
    let http = tokio::net::TcpListener::bind(config.http_addr)
        .await
        .with_context(|| format!("binding HTTP on {}", config.http_addr))?;
    let (grpc_addr, http_addr) = (grpc.local_addr()?, http.local_addr()?);
    let key_path = config.admin_key_path();
    let data_dir = config.data_dir.clone();
    let scheme = if config.network.tls().is_some() {
        "https"
    } else {
        "http"
    };
    let prepared = stagger_server::prepare(config, catalog)
        .await
        .context("opening the data dir and the ledger")?;

    let experts: Vec<String> = prepared
        .service
        .catalog()
        .await
        .experts
        .into_iter()
        .map(|e| e.name)
        .collect();
    tracing::info!(%grpc_addr, %http_addr, data_dir = %data_dir.display(), ?experts, "listening");
    println!("stagger-server listening: gRPC {scheme}://{grpc_addr}  HTTP {scheme}://{http_addr}");
    println!("data dir: {}", data_dir.display());
    match prepared.admin_key_source {
        // Only where it is: the key itself would end up in terminal scroll-back and container logs.
        AdminKeySource::Generated => println!(
            "admin key generated and saved to {} (mode 0600)",
            key_path.display()
        ),
        AdminKeySource::File => println!("admin key: in {}", key_path.display()),
        AdminKeySource::Configured => println!("admin key: from the configuration"),
    }
    let key = key_path.display();
    let plaintext = if scheme == "http" { "-plaintext " } else { "" };
    println!("create an account (its API key is printed once), over HTTP or gRPC:");
    println!(
        "  curl -s -X POST {scheme}://{http_addr}/v1/admin/accounts -H \"authorization: Bearer $(cat {key})\" \\\n    \
         -H 'content-type: application/json' -d '{{\"name\":\"me\",\"budget\":10000}}'"
    );
    println!(
        "  grpcurl {plaintext}-import-path proto -proto annotation/v1/annotation.proto \\\n    \
         -H \"authorization: Bearer $(cat {key})\" -d '{{\"name\":\"me\",\"budget\":10000}}' \\\n    \
         {grpc_addr} annotation.v1.Admin/CreateAccount"
    );

    stagger_server::serve(prepared.service, grpc, http, shutdown_signal()).await?;
    tracing::info!("stopped");
    Ok(())
}

/// Resolves on Ctrl-C or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown requested: draining in-flight requests");
}
