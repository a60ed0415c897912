//! Throughput of the annotation server with the durable SQLite ledger on (WAL, `synchronous=FULL`,
//! group commit): annotations per second and latency percentiles over gRPC and HTTP/JSON for
//! single-state unary requests at 1, 16 and 64 concurrent clients, batches of 256, and the gRPC
//! bidirectional stream, next to the in-process expert's labels per second (`Expert::act_batch`).
//! The `in-process` rows call `Service::annotate` directly (service and ledger, no transport), which
//! separates transport cost from ledger cost.
//!
//! A real `LocalServer` on 127.0.0.1 with a temporary data directory (`STAGGER_BENCH_DIR`, default
//! the system temp dir) and the real cartpole expert; clients run in the same process and share the
//! machine's cores with the server. The gRPC and HTTP clients are the load tool's library
//! (`stagger-bench`, the code behind the `stagger-bench` command): its clients, its latency
//! histogram and its usage check. Every row opens its own run, and at the end of each row the run's
//! usage, read through the API, must equal the annotations the clients received (the bench fails
//! otherwise, and on any failed request).
//!
//! The last section runs rows on SQLite, on PostgreSQL with one replica and with two replicas on one
//! database, side by side (a scratch database on the server `STAGGER_TEST_POSTGRES` names).
//!
//! `cargo bench -p stagger-server --bench throughput` (release). Duration per row: `--secs N` or
//! `STAGGER_BENCH_SECS` (default 3). `--only SUBSTRING` runs the matching rows.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use rand::SeedableRng;
use rand::rngs::StdRng;
use stagger_bench::{
    Client, ConnectOptions, Kind, Lane, Latency, LatencySummary, LoadSpec, StateSet, Usage,
    UsageCheck,
};
use stagger_core::{ExpertPolicy, registry, rollout};
use stagger_server::service::{Caller, OpenRun};
use stagger_server::{LocalServer, ServerConfig};

/// The allocator the `stagger-server` binary uses.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const EXPERT: &str = "cartpole";
const BATCH: usize = 256;

/// Options from flags and the environment.
struct Options {
    secs: f64,
    only: Option<String>,
}

impl Options {
    fn parse() -> anyhow::Result<Self> {
        let mut secs: f64 = match std::env::var("STAGGER_BENCH_SECS") {
            Ok(v) => v.parse().context("STAGGER_BENCH_SECS must be a number")?,
            Err(_) => 3.0,
        };
        let mut only = None;
        let mut args = std::env::args().skip(1);
        while let Some(a) = args.next() {
            match a.as_str() {
                "--secs" => {
                    secs = args
                        .next()
                        .context("--secs needs a value")?
                        .parse()
                        .context("--secs must be a number")?
                }
                "--only" => only = Some(args.next().context("--only needs a value")?),
                // `cargo bench` passes `--bench`; other harness flags are ignored too.
                _ => {}
            }
        }
        if !(secs > 0.0 && secs.is_finite()) {
            bail!("the duration per row must be positive");
        }
        Ok(Self { secs, only })
    }
}

/// How a row talks to the server.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Transport {
    GrpcUnary,
    GrpcStream,
    Http,
    /// `Service::annotate` called directly: the service and the ledger without a transport.
    InProcess,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Transport::GrpcUnary => "gRPC unary",
            Transport::GrpcStream => "gRPC stream",
            Transport::Http => "HTTP/JSON",
            Transport::InProcess => "in-process",
        }
    }
}

/// One measured row.
struct Row {
    label: String,
    annotations: u64,
    requests: u64,
    secs: f64,
    latency: LatencySummary,
}

impl Row {
    fn rate(&self) -> f64 {
        self.annotations as f64 / self.secs
    }
}

/// What the clients of one server share, before a row opens its run: the load tool's clients of
/// that server with one account's key, and the states.
struct Ctx {
    grpc: Client,
    http: Client,
    key: String,
    states: Arc<Vec<Vec<f32>>>,
    /// The same states for the load tool (with their JSON text).
    state_set: Arc<StateSet>,
}

/// `n` distinct valid states from seeded expert rollouts.
fn states(n: usize, seed: u64) -> anyhow::Result<Vec<Vec<f32>>> {
    let mut env = registry::make_env(EXPERT)?;
    let expert = ExpertPolicy(registry::make_expert(EXPERT)?);
    // The expert is deterministic: the generator `rollout` asks for is never drawn from.
    let mut rng = StdRng::seed_from_u64(seed);
    Ok((0..)
        .flat_map(|episode| {
            rollout(env.as_mut(), &expert, seed.wrapping_add(episode), &mut rng)
                .unwrap()
                .steps
        })
        .map(|step| step.obs)
        .take(n)
        .collect())
}

/// One in-process client: `Service::annotate` with `batch` states until `deadline`; returns
/// (states, requests, latencies).
async fn in_process_client(
    service: Arc<stagger_server::Service>,
    caller: Caller,
    run_id: String,
    states: Arc<Vec<Vec<f32>>>,
    id: usize,
    batch: usize,
    deadline: Instant,
) -> anyhow::Result<(u64, u64, Latency)> {
    let mut lat = Latency::new();
    let mut annotated = 0u64;
    let mut seq = 0u64;
    let n_states = states.len();
    let mut at = id * 7919 % n_states;
    while Instant::now() < deadline {
        let params = stagger_server::service::AnnotateParams {
            run_id: run_id.clone(),
            idempotency_key: format!("{run_id}-p{id}-{seq}"),
            states: (0..batch)
                .map(|i| states[(at + i) % n_states].clone())
                .collect(),
        };
        let t = Instant::now();
        let r = service.annotate(&caller, params).await?;
        lat.record(t.elapsed());
        if r.actions.len() != batch {
            bail!("bad in-process response");
        }
        annotated += batch as u64;
        seq += 1;
        at = (at + batch) % n_states;
    }
    Ok((annotated, seq, lat))
}

async fn measure(
    server: &LocalServer,
    base: &Ctx,
    transport: Transport,
    clients: usize,
    batch: usize,
    secs: f64,
) -> anyhow::Result<Row> {
    measure_replicas(
        &[server],
        std::slice::from_ref(base),
        transport,
        clients,
        batch,
        secs,
    )
    .await
}

/// One row with the clients spread over `servers` (replicas on one ledger; `bases[i]` reaches
/// `servers[i]`): client `i` talks to replica `i % n`. The network rows are one load of the
/// `stagger-bench` library; every row ends with its usage check, the usage read through the API.
async fn measure_replicas(
    servers: &[&LocalServer],
    bases: &[Ctx],
    transport: Transport,
    clients: usize,
    batch: usize,
    secs: f64,
) -> anyhow::Result<Row> {
    // One run per account among the bases (bases with the same key share it), opened on the
    // first server.
    let mut runs: Vec<(String, Caller, String)> = Vec::new();
    for base in bases {
        if runs.iter().any(|(k, _, _)| *k == base.key) {
            continue;
        }
        let caller = Caller::Account(account_of(servers[0], &base.key).await?);
        let run = servers[0]
            .service()
            .open_run(
                &caller,
                OpenRun {
                    expert: EXPERT.into(),
                    label: format!("bench {} x{clients} b{batch}", transport.name()),
                    ..OpenRun::default()
                },
            )
            .await?;
        runs.push((base.key.clone(), caller, run.run_id));
    }
    let run_of = |base: &Ctx| {
        runs.iter()
            .find(|(k, _, _)| *k == base.key)
            .map(|(_, caller, run_id)| (caller.clone(), run_id.clone()))
            .expect("a run per key")
    };
    let usage = async || -> anyhow::Result<Usage> {
        let mut total = Usage::default();
        for (key, _, run_id) in &runs {
            let base = bases
                .iter()
                .find(|b| b.key == *key)
                .expect("a base per key");
            total = total + base.grpc.usage(Some(run_id)).await?;
        }
        Ok(total)
    };
    let before = usage().await?;
    let (annotations, requests, secs, latency, received) = if transport == Transport::InProcess {
        let start = Instant::now();
        let deadline = start + Duration::from_secs_f64(secs);
        let tasks: Vec<_> = (0..clients)
            .map(|id| {
                let i = id % bases.len();
                let (caller, run_id) = run_of(&bases[i]);
                tokio::spawn(in_process_client(
                    servers[i].service().clone(),
                    caller,
                    run_id,
                    bases[i].states.clone(),
                    id,
                    batch,
                    deadline,
                ))
            })
            .collect();
        let (mut annotations, mut requests, mut latency) = (0, 0, Latency::new());
        for t in tasks {
            let (a, r, l) = t.await??;
            annotations += a;
            requests += r;
            latency.merge(&l);
        }
        let received = stagger_bench::Received {
            interactive: annotations,
            offline: 0,
            // Price 1: one credit per state.
            charged: annotations,
        };
        let secs = start.elapsed().as_secs_f64();
        (annotations, requests, secs, latency.summary(), received)
    } else {
        let lanes: Vec<Lane> = bases
            .iter()
            .map(|base| Lane {
                client: match transport {
                    Transport::Http => base.http.clone(),
                    _ => base.grpc.clone(),
                },
                run_id: run_of(base).1,
            })
            .collect();
        let spec = LoadSpec {
            clients,
            batch,
            kind: Kind::Interactive,
            stream: transport == Transport::GrpcStream,
            duration: Some(Duration::from_secs_f64(secs)),
            requests: None,
        };
        let r = stagger_bench::load::run(&lanes, &spec, bases[0].state_set.clone())
            .await
            .map_err(anyhow::Error::msg)?;
        if !r.errors.is_empty() || r.replayed > 0 {
            bail!(
                "{} failed requests, {} replays: {:?}",
                r.failed(),
                r.replayed,
                r.errors
            );
        }
        (
            r.received.interactive,
            r.answered,
            r.elapsed_secs,
            r.latency,
            r.received,
        )
    };
    // The ledger must hold exactly what the clients received.
    let check = UsageCheck::new(before, usage().await?, received);
    if !check.passed() || received.charged != annotations {
        bail!(
            "ledger mismatch: clients received {annotations} labels; {}",
            check.mismatches.join("; ")
        );
    }
    Ok(Row {
        label: format!(
            "{:<12} {:>3} clients  batch {:>3}",
            transport.name(),
            clients,
            batch
        ),
        annotations,
        requests,
        secs,
        latency,
    })
}

async fn account_of(server: &LocalServer, key: &str) -> anyhow::Result<String> {
    match server
        .service()
        .authenticate(Some(&format!("Bearer {key}")))
        .await?
    {
        Caller::Account(id) => Ok(id),
        Caller::Admin => bail!("expected an account key"),
    }
}

/// Labels per second of the in-process expert on batches of [`BATCH`] states, one thread.
fn expert_rate(states: &[Vec<f32>], secs: f64) -> anyhow::Result<(f64, f64)> {
    let expert = registry::make_expert(EXPERT)?;
    let batches: Vec<Vec<Vec<f32>>> = states.chunks(BATCH).map(|c| c.to_vec()).collect();
    let mut labels = 0u64;
    let start = Instant::now();
    let deadline = start + Duration::from_secs_f64(secs);
    let mut i = 0;
    while Instant::now() < deadline {
        let b = &batches[i % batches.len()];
        let a = std::hint::black_box(expert.act_batch(std::hint::black_box(b)));
        labels += a.len() as u64;
        i += 1;
    }
    let batch_rate = labels as f64 / start.elapsed().as_secs_f64();
    let mut single = 0u64;
    let start = Instant::now();
    let deadline = start + Duration::from_secs_f64(secs.min(1.0));
    while Instant::now() < deadline {
        for s in states.iter().take(1024) {
            std::hint::black_box(expert.act(std::hint::black_box(s)));
            single += 1;
        }
    }
    Ok((batch_rate, single as f64 / start.elapsed().as_secs_f64()))
}

/// The load tool's clients of one server with `key` (8 gRPC connections, as the tool's default).
async fn base_ctx(
    server: &LocalServer,
    key: &str,
    states: &Arc<Vec<Vec<f32>>>,
    state_set: &Arc<StateSet>,
) -> anyhow::Result<Ctx> {
    let opts = ConnectOptions::default();
    Ok(Ctx {
        grpc: Client::grpc(&server.grpc_url(), key, &opts).await?,
        http: Client::http(&server.http_url(), key, &opts)?,
        key: key.to_owned(),
        states: states.clone(),
        state_set: state_set.clone(),
    })
}

/// The ledgers side by side: SQLite (one server), PostgreSQL with one replica and with two
/// replicas on one database (in this process, sharing its runtime and the machine's cores with
/// the clients and the database server), the same rows on each.
async fn ledger_comparison(
    opts: &Options,
    sqlite: (&LocalServer, &Ctx),
    states: &Arc<Vec<Vec<f32>>>,
    state_set: &Arc<StateSet>,
) -> anyhow::Result<()> {
    use stagger_server::ledger::postgres::ScratchDatabase;
    let db = ScratchDatabase::for_tests()
        .await
        .context("the PostgreSQL rows need a server (STAGGER_TEST_POSTGRES)")?;
    let dirs = [tempfile::tempdir()?, tempfile::tempdir()?];
    let mut replicas = Vec::new();
    for dir in &dirs {
        let mut config = ServerConfig::with_data_dir(dir.path());
        config.experts = Some(vec![EXPERT.into()]);
        config.ledger = Some(db.url().to_owned());
        config.admin_key = Some("bench-admin-key-0123456789".into());
        replicas.push(LocalServer::start(config).await?);
    }
    let (_, key) = replicas[0].create_account("bench", u64::MAX / 4).await?;
    let mut bases = Vec::new();
    for r in &replicas {
        bases.push(base_ctx(r, &key, states, state_set).await?);
    }
    // The same two replicas with the clients on 8 accounts (4 per replica): no row lock shared.
    let mut spread_servers = Vec::new();
    let mut spread = Vec::new();
    for a in 0..8 {
        let (_, key) = replicas[0]
            .create_account(&format!("bench-{a}"), u64::MAX / 64)
            .await?;
        let r = &replicas[a % 2];
        spread_servers.push(r);
        spread.push(base_ctx(r, &key, states, state_set).await?);
    }
    // Warm-up: connections, prepared statements.
    measure_replicas(
        &[&replicas[0], &replicas[1]],
        &bases,
        Transport::GrpcUnary,
        16,
        1,
        0.3,
    )
    .await?;
    let plan = [
        (Transport::GrpcUnary, 64, 1),
        (Transport::Http, 64, 1),
        (Transport::GrpcUnary, 16, BATCH),
    ];
    println!();
    println!("ledgers side by side (PostgreSQL at {}):", db.url());
    println!(
        "{:<28} {:<38} {:>12} {:>10} {:>9} {:>9}",
        "ledger", "row", "annot/s", "requests", "p50 ms", "p99 ms"
    );
    for (t, clients, batch) in plan {
        let label = format!("{} {clients} {batch}", t.name());
        if let Some(o) = &opts.only
            && !label.contains(o.as_str())
        {
            continue;
        }
        let sides: [(&str, Vec<&LocalServer>, &[Ctx]); 4] = [
            (
                "SQLite, 1 server",
                vec![sqlite.0],
                std::slice::from_ref(sqlite.1),
            ),
            ("PostgreSQL, 1 replica", vec![&replicas[0]], &bases[..1]),
            (
                "PostgreSQL, 2 replicas",
                vec![&replicas[0], &replicas[1]],
                &bases[..],
            ),
            (
                "PostgreSQL, 2 repl., 8 acc.",
                spread_servers.clone(),
                &spread[..],
            ),
        ];
        let mut rates = Vec::new();
        for (name, servers, ctxs) in sides {
            let row = measure_replicas(&servers, ctxs, t, clients, batch, opts.secs).await?;
            println!(
                "{:<28} {:<38} {:>12.0} {:>10} {:>9.2} {:>9.2}",
                name,
                row.label,
                row.rate(),
                row.requests,
                row.latency.p50_ms,
                row.latency.p99_ms
            );
            rates.push(row.rate());
        }
        println!(
            "{:<28} {label}: PostgreSQL 2 replicas / SQLite = {:.2} (on 8 accounts {:.2}), 1 replica / SQLite = {:.2}",
            "ratio",
            rates[2] / rates[0],
            rates[3] / rates[0],
            rates[1] / rates[0]
        );
    }
    for r in replicas {
        r.shutdown().await;
    }
    Ok(())
}

async fn bench(opts: Options) -> anyhow::Result<()> {
    let root = std::env::var_os("STAGGER_BENCH_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let dir = tempfile::tempdir_in(&root).context("temp data dir")?;
    let mut config = ServerConfig::with_data_dir(dir.path());
    config.experts = Some(vec![EXPERT.into()]);
    let server = LocalServer::start(config).await?;
    let (_, key) = server.create_account("bench", u64::MAX / 4).await?;
    let states = states(8192, 1)?;
    let state_set = Arc::new(StateSet::new(states.clone()).map_err(anyhow::Error::msg)?);
    let states = Arc::new(states);
    let base = base_ctx(&server, &key, &states, &state_set).await?;

    println!(
        "annotation server throughput: expert {EXPERT}, durable SQLite ledger in {}, {} cores, {:.1} s per row",
        root.display(),
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        opts.secs
    );
    let (expert_batch, expert_single) = expert_rate(&base.states, opts.secs)?;

    // Warm-up: connections, caches, the ledger's first pages.
    measure(&server, &base, Transport::GrpcUnary, 16, 1, 0.3).await?;
    measure(&server, &base, Transport::Http, 16, 1, 0.3).await?;

    let plan: Vec<(Transport, usize, usize)> = vec![
        (Transport::GrpcUnary, 1, 1),
        (Transport::GrpcUnary, 16, 1),
        (Transport::GrpcUnary, 64, 1),
        (Transport::Http, 1, 1),
        (Transport::Http, 16, 1),
        (Transport::Http, 64, 1),
        (Transport::GrpcStream, 1, 1),
        (Transport::GrpcStream, 16, 1),
        (Transport::GrpcStream, 64, 1),
        (Transport::InProcess, 1, 1),
        (Transport::InProcess, 64, 1),
        (Transport::GrpcUnary, 1, BATCH),
        (Transport::GrpcUnary, 16, BATCH),
        (Transport::Http, 1, BATCH),
        (Transport::Http, 16, BATCH),
        (Transport::GrpcStream, 16, BATCH),
        (Transport::InProcess, 16, BATCH),
    ];
    println!();
    println!(
        "{:<38} {:>12} {:>10} {:>9} {:>9}",
        "row", "annot/s", "requests", "p50 ms", "p99 ms"
    );
    let mut rows = Vec::new();
    for (t, clients, batch) in plan {
        let label = format!("{} {clients} {batch}", t.name());
        if let Some(o) = &opts.only
            && !label.contains(o.as_str())
        {
            continue;
        }
        let row = measure(&server, &base, t, clients, batch, opts.secs).await?;
        println!(
            "{:<38} {:>12.0} {:>10} {:>9.2} {:>9.2}",
            row.label,
            row.rate(),
            row.requests,
            row.latency.p50_ms,
            row.latency.p99_ms
        );
        rows.push((t, clients, batch, row));
    }
    println!(
        "{:<38} {:>12.0}   (single-state act: {:.0}/s)",
        format!("in-process expert act_batch({BATCH})"),
        expert_batch,
        expert_single
    );

    println!();
    for (t, clients, batch, row) in &rows {
        if *clients == 64 && *batch == 1 && matches!(t, Transport::GrpcUnary | Transport::Http) {
            let ok = row.rate() >= 20_000.0 && row.latency.p99_ms < 10.0;
            println!(
                "target {} x64 single-state: >= 20000 annot/s and p99 < 10 ms: {:.0}/s, p99 {:.2} ms -> {}",
                t.name(),
                row.rate(),
                row.latency.p99_ms,
                if ok { "met" } else { "NOT met" }
            );
        }
    }
    if let Some((t, c, _, best)) = rows
        .iter()
        .filter(|r| r.2 == BATCH && r.0 != Transport::InProcess)
        .max_by(|a, b| a.3.rate().total_cmp(&b.3.rate()))
    {
        let ratio = best.rate() / expert_batch;
        println!(
            "target batched >= 0.5 x in-process expert: best {} x{c} {:.0}/s / {:.0}/s = {:.2} -> {}",
            t.name(),
            best.rate(),
            expert_batch,
            ratio,
            if ratio >= 0.5 { "met" } else { "NOT met" }
        );
    }
    ledger_comparison(&opts, (&server, &base), &states, &state_set).await?;
    server.shutdown().await;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let opts = Options::parse()?;
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(bench(opts))
}
