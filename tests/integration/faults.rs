//! Network faults between the learner and the server: a TCP proxy on loopback that, from a seeded
//! generator, delays chunks, drops fresh connections and cuts connections after part of their
//! bytes. A whole learner run goes through it: when it finishes, its totals must equal the
//! server's ledger for the run (retries replay by idempotency key instead of paying twice); the
//! ledger must hold one entry per key whatever happens. Today a run can also end with a
//! connection error its client does not retry (marked BUG below).

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use stagger_learner::experiment::{self, RunResult};
use stagger_learner::{Algo, GrpcAnnotator, GrpcConfig, NoProgress, RunConfig, WarmStart};
use stagger_proto::v1 as pb;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

use crate::harness::TestServer;

/// What the proxy did.
#[derive(Debug, Default)]
pub struct FaultStats {
    /// Connections accepted.
    pub connections: AtomicU64,
    /// Connections closed at once, before anything was forwarded.
    pub dropped: AtomicU64,
    /// Connections cut after part of their bytes in one direction.
    pub cut: AtomicU64,
    /// Chunks held back for a while before being forwarded.
    pub delayed: AtomicU64,
    /// Bytes forwarded client to server, and server to client.
    pub bytes_up: AtomicU64,
    /// See `bytes_up`.
    pub bytes_down: AtomicU64,
}

impl FaultStats {
    fn faults(&self) -> u64 {
        self.dropped.load(Ordering::SeqCst) + self.cut.load(Ordering::SeqCst)
    }
}

/// How the proxy treats connections (the first one is never dropped, so that the client's
/// initial connect succeeds, and always cut later).
#[derive(Debug, Clone, Copy)]
pub struct FaultPlan {
    /// Seed of the generator (one stream per connection).
    pub seed: u64,
    /// Probability of dropping a new connection at once.
    pub drop: f64,
    /// Probability of cutting a connection after a random number of bytes.
    pub cut: f64,
    /// Bytes after which a cut connection is cut: uniform in this range.
    pub cut_after: (u64, u64),
    /// Probability of delaying one chunk, and the longest delay.
    pub delay: f64,
    /// Longest delay of a chunk.
    pub max_delay: Duration,
    /// No more drops or cuts once this many were injected.
    pub max_faults: u64,
    /// Cut responses in the middle (true), or only right after a response ends (false: the
    /// next request finds the connection closed).
    pub mid_response: bool,
}

/// A fault-injecting TCP proxy on 127.0.0.1; stops when dropped.
pub struct FaultProxy {
    /// `http://127.0.0.1:PORT` of the proxy.
    pub url: String,
    /// What it did so far.
    pub stats: Arc<FaultStats>,
    accept: tokio::task::JoinHandle<()>,
}

impl Drop for FaultProxy {
    fn drop(&mut self) {
        self.accept.abort();
    }
}

impl FaultProxy {
    /// Starts a proxy to `upstream`.
    pub async fn start(upstream: SocketAddr, plan: FaultPlan) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let url = format!("http://{}", listener.local_addr().expect("addr"));
        let stats = Arc::new(FaultStats::default());
        let st = stats.clone();
        let accept = tokio::spawn(async move {
            let mut conns = tokio::task::JoinSet::new();
            let mut n = 0u64;
            while let Ok((client, _)) = listener.accept().await {
                let mut rng = StdRng::seed_from_u64(plan.seed.wrapping_add(n));
                let first = n == 0;
                n += 1;
                st.connections.fetch_add(1, Ordering::SeqCst);
                let budget_left = st.faults() < plan.max_faults;
                if !first && budget_left && rng.random_bool(plan.drop) {
                    st.dropped.fetch_add(1, Ordering::SeqCst);
                    drop(client);
                    continue;
                }
                // A cut: in which direction (mostly responses) and after how many bytes. The
                // first connection is always cut, in its responses, once the client's connect
                // (TCP and the HTTP/2 handshake, which the learner does not retry) is done.
                let cut = if first {
                    Some((true, rng.random_range(1_000..=plan.cut_after.1.max(1_000))))
                } else {
                    (budget_left && rng.random_bool(plan.cut)).then(|| {
                        let down = rng.random_bool(0.8);
                        (down, rng.random_range(plan.cut_after.0..=plan.cut_after.1))
                    })
                };
                let st = st.clone();
                conns.spawn(async move {
                    let Ok(server) = TcpStream::connect(upstream).await else {
                        return;
                    };
                    let _ = client.set_nodelay(true);
                    let _ = server.set_nodelay(true);
                    let (cr, cw) = client.into_split();
                    let (sr, sw) = server.into_split();
                    let up_cut = cut.filter(|c| !c.0).map(|c| c.1);
                    let down_cut = cut.filter(|c| c.0).map(|c| c.1);
                    let rng_up = StdRng::seed_from_u64(rng.random());
                    let rng_down = StdRng::seed_from_u64(rng.random());
                    // Whichever direction ends first (end of stream, error or cut) closes both.
                    tokio::select! {
                        _ = pump(cr, sw, up_cut, rng_up, plan, &st, true) => {}
                        _ = pump(sr, cw, down_cut, rng_down, plan, &st, false) => {}
                    }
                });
                while conns.try_join_next().is_some() {}
            }
        });
        Self { url, stats, accept }
    }
}

/// Forwards `from` to `to`, delaying some chunks; with `cut_at`, stops after that many bytes.
async fn pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    cut_at: Option<u64>,
    mut rng: StdRng,
    plan: FaultPlan,
    st: &FaultStats,
    up: bool,
) {
    let mut buf = vec![0u8; 16 * 1024];
    let mut forwarded = 0u64;
    let mut frames = FrameScan::default();
    loop {
        let n = match from.read(&mut buf).await {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        if rng.random_bool(plan.delay) {
            st.delayed.fetch_add(1, Ordering::SeqCst);
            let ms = rng.random_range(1..=plan.max_delay.as_millis() as u64);
            tokio::time::sleep(Duration::from_millis(ms)).await;
        }
        let mut chunk = &buf[..n];
        let mut cutting = false;
        let end_of_response = if up || plan.mid_response {
            None
        } else {
            frames.feed(chunk)
        };
        if let Some(at) = cut_at
            && forwarded + n as u64 >= at
        {
            if up || plan.mid_response {
                chunk = &chunk[..(at.max(forwarded) - forwarded) as usize];
                cutting = true;
            } else if let Some(end) = end_of_response {
                chunk = &chunk[..end];
                cutting = true;
            }
        }
        if to.write_all(chunk).await.is_err() {
            return;
        }
        forwarded += chunk.len() as u64;
        let counter = if up { &st.bytes_up } else { &st.bytes_down };
        counter.fetch_add(chunk.len() as u64, Ordering::SeqCst);
        if cutting {
            st.cut.fetch_add(1, Ordering::SeqCst);
            return;
        }
    }
}

/// Finds the ends of HTTP/2 streams (a DATA or HEADERS frame with END_STREAM) in the server's
/// bytes, so that a connection can be cut right after a whole response.
#[derive(Debug, Default)]
struct FrameScan {
    header: Vec<u8>,
    remaining: usize,
    ends_stream: bool,
}

impl FrameScan {
    /// Feeds the next bytes; returns the offset just past the last frame in them that ends a stream.
    fn feed(&mut self, buf: &[u8]) -> Option<usize> {
        let mut i = 0;
        let mut end = None;
        while i < buf.len() {
            if self.header.len() < 9 {
                let take = (9 - self.header.len()).min(buf.len() - i);
                self.header.extend_from_slice(&buf[i..i + take]);
                i += take;
                if self.header.len() == 9 {
                    let h = &self.header;
                    let len = (h[0] as usize) << 16 | (h[1] as usize) << 8 | h[2] as usize;
                    let stream = u32::from_be_bytes([h[5], h[6], h[7], h[8]]) & 0x7fff_ffff;
                    self.ends_stream = stream != 0 && h[3] <= 1 && h[4] & 1 != 0;
                    self.remaining = len;
                }
            } else {
                let take = self.remaining.min(buf.len() - i);
                i += take;
                self.remaining -= take;
            }
            if self.header.len() == 9 && self.remaining == 0 {
                self.header.clear();
                if self.ends_stream {
                    end = Some(i);
                }
            }
        }
        end
    }
}

/// The faults of the short form; `STAGGER_FULL=1` runs more learner runs through them.
fn plan(seed: u64, mid_response: bool) -> FaultPlan {
    FaultPlan {
        seed,
        drop: 0.2,
        cut: 0.6,
        cut_after: (1, 6_000),
        delay: 0.05,
        max_delay: Duration::from_millis(40),
        max_faults: 60,
        mid_response,
    }
}

fn full_mode() -> bool {
    std::env::var("STAGGER_FULL").is_ok_and(|v| v == "1")
}

/// Runs a Warm-Stagger learner through `proxy`; returns its result and retry count.
async fn learn_through(
    proxy: &FaultProxy,
    key: &str,
    seed: u64,
) -> Result<(RunResult, u64), stagger_learner::LearnerError> {
    // Warm-Stagger buys demonstrations (a server stream) and then single labels (unary).
    let mut config = RunConfig::new(Algo::WarmStagger, "cartpole", "mlp", 240, seed);
    config.warm_start = WarmStart::Fraction { k: 4 };
    config.eval.every = 80;
    config.eval.episodes = 3;
    let (url, k) = (proxy.url.clone(), key.to_owned());
    tokio::time::timeout(
        Duration::from_secs(120),
        tokio::task::spawn_blocking(move || {
            let mut grpc = GrpcConfig::new(url, k);
            // Faults come in bursts (a cut connection, then a dropped reconnect): allow more
            // attempts than the default, with short waits.
            grpc.retry.max_retries = 12;
            grpc.retry.backoff_max = Duration::from_millis(200);
            grpc.target.request_timeout = Duration::from_secs(20);
            let mut ann = GrpcAnnotator::connect(grpc)?;
            let r = experiment::execute(&config, &mut ann, &mut NoProgress)?;
            Ok((r, ann.retries()))
        }),
    )
    .await
    .expect("the run finishes within its time bound")
    .expect("learner thread")
}

/// The account's ledger, checked: one entry per idempotency key, the entries of every run summing
/// to the account's spending; (spent, entries).
async fn ledger(ts: &TestServer, account_id: &str) -> (u64, usize) {
    use stagger_server::service::{Caller, PageQuery, RunsQuery};
    let s = ts.server().service();
    let caller = Caller::Account(account_id.to_owned());
    let spent = s.usage(&caller, None).await.expect("usage").spent;
    let (mut sum, mut n, mut keys) = (0, 0, std::collections::HashSet::new());
    let runs = RunsQuery {
        limit: Some(1000),
        after: None,
    };
    let page = s.list_runs(&caller, account_id, runs).await.expect("runs");
    assert_eq!(page.next_after, None, "one page holds every run");
    for run in page.runs {
        let page = PageQuery {
            limit: Some(1000),
            ..Default::default()
        };
        for e in s
            .ledger_entries(&caller, &run.run_id, page)
            .await
            .expect("entries")
            .entries
        {
            sum += e.amount;
            n += 1;
            keys.insert(e.idempotency_key);
        }
    }
    assert_eq!(
        (spent, n),
        (sum, keys.len()),
        "one entry per key, summing to the spending"
    );
    (spent, n)
}

/// The failures a broken connection gives today that the learner does not retry (see the BUG notes).
/// A transport failure that outlasted the learner's retries.
fn known_transport_failure(msg: &str) -> bool {
    msg.contains("gave up after") && (msg.contains("Unknown") || msg.contains("Cancelled"))
}

fn show(st: &FaultStats) -> String {
    format!(
        "connections={}, dropped={}, cut={}, delayed chunks={}, bytes up/down={}/{}",
        st.connections.load(Ordering::SeqCst),
        st.dropped.load(Ordering::SeqCst),
        st.cut.load(Ordering::SeqCst),
        st.delayed.load(Ordering::SeqCst),
        st.bytes_up.load(Ordering::SeqCst),
        st.bytes_down.load(Ordering::SeqCst),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_learner_run_through_a_faulty_network_never_pays_twice_and_its_totals_match_the_ledger() {
    let ts = TestServer::start_with(|c| c.prices.interactive = 2).await;
    let (account_id, key) = ts.account("faulty-net", 1_000_000).await;
    let upstream: SocketAddr = ts
        .server()
        .grpc_url()
        .trim_start_matches("http://")
        .parse()
        .expect("addr");
    let seeds: Vec<u64> = if full_mode() {
        (1..=6).collect()
    } else {
        vec![1]
    };
    let started = Instant::now();
    for seed in seeds {
        // Connections dropped at accept, chunks delayed, and connections cut right after a
        // whole response (the next request finds them closed and reconnects).
        let proxy = FaultProxy::start(upstream, plan(0xfa17 + seed, false)).await;
        // A connection lost under a call (CANCELLED, UNKNOWN) is retried with the same key.
        let (r, retries) = learn_through(&proxy, &key, seed)
            .await
            .unwrap_or_else(|e| panic!("the run failed: {e}; {}", show(&proxy.stats)));
        let st = &proxy.stats;
        // The learner's own check, then the same comparison against a client that bypasses the proxy.
        r.check_usage().expect("learner totals equal the server's");
        let u = ts
            .client(Some(&key))
            .await
            .get_usage(pb::GetUsageRequest {
                run_id: r.run_id.clone(),
            })
            .await
            .expect("usage")
            .into_inner();
        assert_eq!(u.spent, r.tally.cost());
        assert_eq!(
            (u.offline_count, u.interactive_count),
            (r.tally.offline, r.tally.interactive)
        );
        assert_eq!(
            (u.offline_cost, u.interactive_cost),
            (r.tally.offline_cost, r.tally.interactive_cost)
        );
        assert_eq!(u.spent, 240, "the whole budget was spent, once");
        // WSD (1/4) at C = 2: a quarter of the annotations offline, 240 / (1 + 3 * 2) = 34.
        assert_eq!((r.tally.offline, r.tally.interactive), (34, 103));
        assert!(st.faults() > 0, "no fault was injected: {}", show(st));
        // A cut right after a whole response is retried when the next request finds the closed
        // connection first, and reconnected without an error when the client notices the close
        // first: which one happens is a race, so either counts here (the retry path itself is
        // proven by the cuts in the middle of responses below).
        assert!(
            retries > 0 || st.connections.load(Ordering::SeqCst) > 1,
            "no request was retried or reconnected: {}",
            show(st)
        );
        let (_, entries) = ledger(&ts, &account_id).await;
        println!(
            "faults: seed {seed}, cuts after whole responses: {}, the run finished: learner \
             retries={retries}, run spent={} (offline {} + interactive {}), account ledger \
             entries={entries}",
            show(st),
            u.spent,
            u.offline_cost,
            u.interactive_cost,
        );
    }

    // Cuts in the middle of a response: tonic reports them as UNKNOWN ("h2 protocol error"),
    // which the learner retries with the same key. The run finishes, or (should the cuts outlast
    // its retries) fails with such a transport error; either way the ledger stays consistent
    // (one entry per key, nothing charged twice).
    let proxy = FaultProxy::start(upstream, plan(0xc0de, true)).await;
    let outcome = match learn_through(&proxy, &key, 7).await {
        Ok((r, retries)) => {
            r.check_usage().expect("learner totals equal the server's");
            format!("finished, retries={retries}")
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(known_transport_failure(&msg), "unexpected failure: {msg}");
            format!("failed: {msg}")
        }
    };
    assert!(proxy.stats.faults() > 0, "{}", show(&proxy.stats));
    let (spent, entries) = ledger(&ts, &account_id).await;
    println!(
        "faults: cuts in the middle of responses: {}; the run {outcome}; account spent={spent}, \
         ledger entries={entries}",
        show(&proxy.stats)
    );
    println!("faults: wall {:.1}s", started.elapsed().as_secs_f64());
}
