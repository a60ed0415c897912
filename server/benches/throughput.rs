//! Throughput of the annotation server with the durable SQLite ledger on (WAL, `synchronous=FULL`,
//! group commit): annotations per second and latency percentiles over gRPC and HTTP/JSON for
//! single-state unary requests at 1, 16 and 64 concurrent clients, batches of 256, and the gRPC
//! bidirectional stream, next to the in-process expert's labels per second (`Expert::act_batch`).
//! The `in-process` rows call `Service::annotate` directly (service and ledger, no transport), which
//! separates transport cost from ledger cost.
//!
//! A real `LocalServer` on 127.0.0.1 with a temporary data directory (`STAGGER_BENCH_DIR`, default
//! the system temp dir) and the real cartpole expert; clients run in the same process and share the
//! machine's cores with the server. Every row opens its own run, and at the end of each row the
//! run's ledger usage must equal the annotations the clients received (the bench fails otherwise).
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
use stagger_core::{ExpertPolicy, registry, rollout};
use stagger_proto::v1 as pb;
use stagger_proto::v1::annotation_client::AnnotationClient;
use stagger_server::service::{Caller, OpenRun};
use stagger_server::{LocalServer, ServerConfig};
use tokio_stream::StreamExt;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::Channel;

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
    latencies_us: Vec<u32>,
}

impl Row {
    fn rate(&self) -> f64 {
        self.annotations as f64 / self.secs
    }

    fn percentile_ms(&self, p: f64) -> f64 {
        if self.latencies_us.is_empty() {
            return f64::NAN;
        }
        let i = ((self.latencies_us.len() - 1) as f64 * p).round() as usize;
        f64::from(self.latencies_us[i]) / 1000.0
    }
}

/// What every client of a row shares.
struct Ctx {
    grpc: Vec<Channel>,
    bearer: MetadataValue<Ascii>,
    http: reqwest::Client,
    http_url: String,
    key: String,
    server: Option<Arc<stagger_server::Service>>,
    caller: Caller,
    run_id: String,
    states: Arc<Vec<Vec<f32>>>,
    /// The same states as JSON arrays, so the HTTP client does not serialize per request.
    states_json: Arc<Vec<String>>,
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

fn grpc_client(
    ch: Channel,
    bearer: MetadataValue<Ascii>,
) -> AnnotationClient<
    tonic::service::interceptor::InterceptedService<
        Channel,
        impl tonic::service::Interceptor + Clone,
    >,
> {
    AnnotationClient::with_interceptor(ch, move |mut req: tonic::Request<()>| {
        req.metadata_mut().insert("authorization", bearer.clone());
        Ok(req)
    })
    .max_decoding_message_size(64 << 20)
}

fn pb_batch(states: &[Vec<f32>], at: usize, n: usize) -> Vec<pb::State> {
    (0..n)
        .map(|i| pb::State {
            values: states[(at + i) % states.len()].clone(),
        })
        .collect()
}

/// One client: sends requests of `batch` states until `deadline`; returns (states, requests,
/// latencies in microseconds).
async fn client(
    ctx: Arc<Ctx>,
    transport: Transport,
    id: usize,
    batch: usize,
    deadline: Instant,
) -> anyhow::Result<(u64, u64, Vec<u32>)> {
    let mut lat = Vec::with_capacity(1 << 16);
    let mut annotated = 0u64;
    let mut seq = 0u64;
    let n_states = ctx.states.len();
    let mut at = id * 7919 % n_states;
    match transport {
        Transport::GrpcUnary => {
            let ch = ctx.grpc[id % ctx.grpc.len()].clone();
            let mut c = grpc_client(ch, ctx.bearer.clone());
            while Instant::now() < deadline {
                let req = pb::AnnotateRequest {
                    run_id: ctx.run_id.clone(),
                    idempotency_key: format!("{}-u{id}-{seq}", ctx.run_id),
                    states: pb_batch(&ctx.states, at, batch),
                };
                let t = Instant::now();
                let r = c.annotate(req).await.context("gRPC annotate")?.into_inner();
                lat.push(t.elapsed().as_micros() as u32);
                if r.actions.len() != batch || r.replayed {
                    bail!("bad gRPC response: {} actions", r.actions.len());
                }
                annotated += batch as u64;
                seq += 1;
                at = (at + batch) % n_states;
            }
        }
        Transport::GrpcStream => {
            let ch = ctx.grpc[id % ctx.grpc.len()].clone();
            let mut c = grpc_client(ch, ctx.bearer.clone());
            let (tx, rx) = tokio::sync::mpsc::channel(1);
            let mut inbound = c
                .annotate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await
                .context("open stream")?
                .into_inner();
            while Instant::now() < deadline {
                let req = pb::AnnotateRequest {
                    run_id: ctx.run_id.clone(),
                    idempotency_key: format!("{}-s{id}-{seq}", ctx.run_id),
                    states: pb_batch(&ctx.states, at, batch),
                };
                let t = Instant::now();
                tx.send(req).await.context("stream closed")?;
                let r = inbound
                    .next()
                    .await
                    .context("stream ended")?
                    .context("stream annotate")?;
                lat.push(t.elapsed().as_micros() as u32);
                if r.actions.len() != batch {
                    bail!("bad stream response");
                }
                annotated += batch as u64;
                seq += 1;
                at = (at + batch) % n_states;
            }
        }
        Transport::InProcess => {
            let service = ctx.server.clone().context("no service")?;
            while Instant::now() < deadline {
                let params = stagger_server::service::AnnotateParams {
                    run_id: ctx.run_id.clone(),
                    idempotency_key: format!("{}-p{id}-{seq}", ctx.run_id),
                    states: (0..batch)
                        .map(|i| ctx.states[(at + i) % n_states].clone())
                        .collect(),
                };
                let t = Instant::now();
                let r = service.annotate(&ctx.caller, params).await?;
                lat.push(t.elapsed().as_micros() as u32);
                if r.actions.len() != batch {
                    bail!("bad in-process response");
                }
                annotated += batch as u64;
                seq += 1;
                at = (at + batch) % n_states;
            }
        }
        Transport::Http => {
            let url = format!("{}/v1/runs/{}/annotate", ctx.http_url, ctx.run_id);
            while Instant::now() < deadline {
                let mut body = String::with_capacity(64 + batch * 48);
                body.push_str(&format!(
                    r#"{{"idempotency_key":"{}-h{id}-{seq}","states":["#,
                    ctx.run_id
                ));
                for i in 0..batch {
                    if i > 0 {
                        body.push(',');
                    }
                    body.push_str(&ctx.states_json[(at + i) % n_states]);
                }
                body.push_str("]}");
                let t = Instant::now();
                let r = ctx
                    .http
                    .post(&url)
                    .bearer_auth(&ctx.key)
                    .header("content-type", "application/json")
                    .body(body)
                    .send()
                    .await
                    .context("HTTP annotate")?;
                let status = r.status();
                let bytes = r.bytes().await.context("HTTP body")?;
                lat.push(t.elapsed().as_micros() as u32);
                if !status.is_success() {
                    bail!("HTTP {status}: {}", String::from_utf8_lossy(&bytes));
                }
                annotated += batch as u64;
                seq += 1;
                at = (at + batch) % n_states;
            }
        }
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
/// `servers[i]`): client `i` talks to replica `i % n`.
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
    let ctxs: Vec<Arc<Ctx>> = servers
        .iter()
        .zip(bases)
        .map(|(server, base)| {
            let (_, caller, run_id) = runs
                .iter()
                .find(|(k, _, _)| *k == base.key)
                .expect("a run per key");
            Arc::new(Ctx {
                grpc: base.grpc.clone(),
                bearer: base.bearer.clone(),
                http: base.http.clone(),
                http_url: base.http_url.clone(),
                key: base.key.clone(),
                server: Some(server.service().clone()),
                caller: caller.clone(),
                run_id: run_id.clone(),
                states: base.states.clone(),
                states_json: base.states_json.clone(),
            })
        })
        .collect();
    let start = Instant::now();
    let deadline = start + Duration::from_secs_f64(secs);
    let tasks: Vec<_> = (0..clients)
        .map(|id| {
            let ctx = ctxs[id % ctxs.len()].clone();
            tokio::spawn(client(ctx, transport, id, batch, deadline))
        })
        .collect();
    let mut annotations = 0;
    let mut requests = 0;
    let mut latencies_us = Vec::new();
    for t in tasks {
        let (a, r, l) = t.await??;
        annotations += a;
        requests += r;
        latencies_us.extend(l);
    }
    let secs = start.elapsed().as_secs_f64();
    latencies_us.sort_unstable();
    // The ledger must hold exactly what the clients received.
    let (mut charged, mut spent) = (0, 0);
    for (_, caller, run_id) in &runs {
        let usage = servers[0].service().usage(caller, Some(run_id)).await?;
        charged += usage.interactive_count;
        spent += usage.spent;
    }
    if charged != annotations || spent != annotations {
        bail!(
            "ledger mismatch: clients received {annotations} labels, the ledger charged {charged} states / {spent} credits"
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
        latencies_us,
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

/// What the clients of one server share, before a row opens its run.
async fn base_ctx(
    server: &LocalServer,
    key: &str,
    states: &Arc<Vec<Vec<f32>>>,
    states_json: &Arc<Vec<String>>,
) -> anyhow::Result<Ctx> {
    let mut grpc = Vec::new();
    for _ in 0..8 {
        grpc.push(
            Channel::from_shared(server.grpc_url())?
                .connect()
                .await
                .context("gRPC connect")?,
        );
    }
    Ok(Ctx {
        grpc,
        bearer: format!("Bearer {key}").parse()?,
        http: reqwest::Client::builder()
            .pool_max_idle_per_host(128)
            .build()?,
        http_url: server.http_url(),
        key: key.to_owned(),
        server: None,
        caller: Caller::Admin,
        run_id: String::new(),
        states: states.clone(),
        states_json: states_json.clone(),
    })
}

/// The ledgers side by side: SQLite (one server), PostgreSQL with one replica and with two
/// replicas on one database (in this process, sharing its runtime and the machine's cores with
/// the clients and the database server), the same rows on each.
async fn ledger_comparison(
    opts: &Options,
    sqlite: (&LocalServer, &Ctx),
    states: &Arc<Vec<Vec<f32>>>,
    states_json: &Arc<Vec<String>>,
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
        bases.push(base_ctx(r, &key, states, states_json).await?);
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
        spread.push(base_ctx(r, &key, states, states_json).await?);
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
                row.percentile_ms(0.5),
                row.percentile_ms(0.99)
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
    let states_json = states
        .iter()
        .map(serde_json::to_string)
        .collect::<Result<Vec<_>, _>>()?;
    let states = Arc::new(states);
    let states_json = Arc::new(states_json);
    let base = base_ctx(&server, &key, &states, &states_json).await?;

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
            row.percentile_ms(0.5),
            row.percentile_ms(0.99)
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
            let ok = row.rate() >= 20_000.0 && row.percentile_ms(0.99) < 10.0;
            println!(
                "target {} x64 single-state: >= 20000 annot/s and p99 < 10 ms: {:.0}/s, p99 {:.2} ms -> {}",
                t.name(),
                row.rate(),
                row.percentile_ms(0.99),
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
    ledger_comparison(&opts, (&server, &base), &states, &states_json).await?;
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
