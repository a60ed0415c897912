//! `stagger-bench`: drives an annotation.v1 server with concurrent clients and checks its usage
//! against the labels received. The options become a [`stagger_bench::ToolConfig`]; the work is
//! [`stagger_bench::tool::run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{ArgGroup, Parser};
use stagger_bench::{ConnectOptions, Kind, LoadSpec, RunChoice, ToolConfig, Transport};

/// Load tool for any annotation.v1 server (gRPC or HTTP/JSON).
///
/// N concurrent clients each send one request at a time, single states or batches, every request
/// with an idempotency key of its own, for a duration or a number of requests. Prints requests/s,
/// labels/s, latency p50/p90/p99/max of the answered requests, failed requests by status, and
/// checks that the run's usage (read through the API before and after) grew by exactly the labels
/// received and the credits the answers reported.
///
/// Exit status: 0 when the usage check passed (failed requests, if any, are in the report), 1
/// when it did not, 2 when no load could run (options, connection, key, run).
#[derive(Debug, Parser)]
#[command(name = "stagger-bench", version)]
#[command(group(ArgGroup::new("server").required(true).args(["grpc", "http"])))]
#[command(group(ArgGroup::new("which_run").required(true).args(["expert", "run"])))]
#[command(after_help = "Examples:\n  \
    stagger-bench --grpc http://127.0.0.1:50051 --key $KEY --expert cartpole --clients 64 --duration 10\n  \
    stagger-bench --http http://127.0.0.1:8080 --expert cartpole --batch 256 --clients 16 --requests 10000\n  \
    stagger-bench --grpc http://127.0.0.1:50051 --stream --run RUN_ID --clients 64 --json")]
struct Args {
    /// gRPC URL of the server (`http://host:port`, or `https://` with --ca-cert).
    #[arg(long, value_name = "URL")]
    grpc: Option<String>,
    /// HTTP URL of the server's JSON API (`http://host:port`).
    #[arg(long, value_name = "URL")]
    http: Option<String>,
    /// With --grpc: send over one AnnotateStream per client instead of unary Annotate calls.
    #[arg(long, requires = "grpc")]
    stream: bool,
    /// An account's API key.
    #[arg(long, env = "STAGGER_API_KEY", hide_env_values = true)]
    key: String,
    /// Open a new run of this expert (see the server's catalogue).
    #[arg(long, value_name = "NAME")]
    expert: Option<String>,
    /// With --expert: the run's environment (default: the expert's own).
    #[arg(long, value_name = "NAME", requires = "expert")]
    environment: Option<String>,
    /// Charge this existing open run of the key's account instead of opening one.
    #[arg(long, value_name = "RUN_ID")]
    run: Option<String>,
    /// Concurrent clients, each with one request in flight.
    #[arg(long, default_value_t = 16)]
    clients: usize,
    /// Seconds to send for (default 10 unless --requests is given).
    #[arg(long, value_name = "SECS")]
    duration: Option<f64>,
    /// Requests to send in total (answered or failed); with --duration, whichever ends first.
    #[arg(long, value_name = "N")]
    requests: Option<u64>,
    /// States per annotate request (interactive), episodes per demonstrate request (offline).
    #[arg(long, default_value_t = 1)]
    batch: usize,
    /// Interactive annotation of states, or offline demonstrations (full episodes).
    #[arg(long, value_enum, default_value_t = Kind::Interactive)]
    kind: Kind,
    /// gRPC connections (HTTP/2) the clients share.
    #[arg(long, default_value_t = 8)]
    connections: usize,
    /// Seconds a request may take before it counts as failed.
    #[arg(long, value_name = "SECS", default_value_t = 60.0)]
    timeout: f64,
    /// PEM file of the CA that signed an https:// gRPC server's certificate.
    #[arg(long, value_name = "PEM")]
    ca_cert: Option<PathBuf>,
    /// Distinct states the clients cycle through, drawn in the expert's observation space.
    #[arg(long, default_value_t = 4096)]
    states: usize,
    /// Seed of those states.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print the report as one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn seconds(what: &str, s: f64) -> Result<Duration, String> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| format!("{what} must be a positive number of seconds"))
}

fn config(a: Args) -> Result<(ToolConfig, bool), String> {
    let (url, transport) = match (a.grpc, a.http) {
        (Some(u), None) if a.stream => (u, Transport::GrpcStream),
        (Some(u), None) => (u, Transport::Grpc),
        (None, Some(u)) => (u, Transport::Http),
        _ => return Err("give one of --grpc and --http".into()),
    };
    let run = match (a.expert, a.run) {
        (Some(expert), None) => RunChoice::Open {
            expert,
            environment: a.environment,
        },
        (None, Some(run)) => RunChoice::Existing(run),
        _ => return Err("give one of --expert and --run".into()),
    };
    let duration = match (a.duration, a.requests) {
        (Some(s), _) => Some(seconds("--duration", s)?),
        (None, None) => Some(Duration::from_secs(10)),
        (None, Some(_)) => None,
    };
    let cfg = ToolConfig {
        url,
        transport,
        key: a.key,
        run,
        spec: LoadSpec {
            clients: a.clients,
            batch: a.batch,
            kind: a.kind,
            stream: transport == Transport::GrpcStream,
            duration,
            requests: a.requests,
        },
        connect: ConnectOptions {
            connections: a.connections,
            timeout: seconds("--timeout", a.timeout)?,
            ca_cert: a.ca_cert,
        },
        seed: a.seed,
        states: a.states,
    };
    Ok((cfg, a.json))
}

fn main() -> ExitCode {
    let (cfg, json) = match config(Args::parse()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("stagger-bench: {e}");
            return ExitCode::from(2);
        }
    };
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("stagger-bench: cannot start the runtime: {e}");
            return ExitCode::from(2);
        }
    };
    match runtime.block_on(stagger_bench::tool::run(&cfg)) {
        Ok(report) => {
            if json {
                println!("{}", report.json());
            } else {
                print!("{}", report.text());
            }
            if report.passed() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("stagger-bench: {e}");
            ExitCode::from(2)
        }
    }
}
