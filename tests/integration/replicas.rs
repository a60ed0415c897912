//! Several servers on one PostgreSQL ledger, and the database going away under load. These tests
//! always run on PostgreSQL (a fresh scratch database each), whatever `STAGGER_TEST_LEDGER` says.
//!
//! - Replicas: clients spread over three servers race for one account's budget; nothing is
//!   overspent, every retry through another replica replays and charges nothing, and every replica
//!   shows the same usage and ledger entries.
//! - A key in flight on one replica is refused ABORTED on another.
//! - Outage: a TCP switch between the server and PostgreSQL cuts every connection and refuses new
//!   ones mid-load; requests fail UNAVAILABLE, and after the database is back, retries with the same
//!   keys converge: spent equals the keys answered, each charged once.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use stagger_proto::v1 as pb;
use stagger_proto::v1::annotation_client::AnnotationClient;
use stagger_server::ledger::postgres::ScratchDatabase;
use stagger_server::{LocalServer, ServerConfig};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio_stream::StreamExt;
use tonic::Code;
use tonic::transport::Channel;

use crate::harness::{Bearer, Client, annotate, cartpole_states, usage};

const ADMIN_KEY: &str = "replica-admin-key-0123456789";

/// Servers on one scratch database; each has its own data directory.
struct Replicas {
    servers: Vec<LocalServer>,
    _dirs: Vec<tempfile::TempDir>,
    _database: ScratchDatabase,
}

impl Replicas {
    /// `n` servers on a fresh database, reached through `via` (the database's own address if
    /// `None`).
    async fn start(n: usize, via: Option<&Switch>) -> Self {
        let database = ScratchDatabase::for_tests()
            .await
            .expect("a scratch database");
        let url = match via {
            Some(s) => s.url_for(database.url()),
            None => database.url().to_owned(),
        };
        let mut servers = Vec::new();
        let mut dirs = Vec::new();
        for _ in 0..n {
            let dir = tempfile::tempdir().expect("temp dir");
            let mut config = ServerConfig::with_data_dir(dir.path());
            config.ledger = Some(url.clone());
            config.admin_key = Some(ADMIN_KEY.into());
            config.experts = Some(vec!["cartpole".into()]);
            servers.push(LocalServer::start(config).await.expect("replica starts"));
            dirs.push(dir);
        }
        Self {
            servers,
            _dirs: dirs,
            _database: database,
        }
    }

    async fn client(&self, i: usize, key: &str) -> Client {
        let channel = Channel::from_shared(self.servers[i].grpc_url())
            .expect("url")
            .connect()
            .await
            .expect("connects");
        let bearer = Bearer::key(key).expect("ascii key");
        AnnotationClient::with_interceptor(channel, bearer)
    }
}

async fn open_run(c: &mut Client) -> String {
    c.open_run(pb::OpenRunRequest {
        expert: "cartpole".into(),
        environment: String::new(),
        budget_cap: None,
        label: "replicas".into(),
    })
    .await
    .expect("open run")
    .into_inner()
    .run_id
}

/// Every ledger entry of `run` as one replica's HTTP dashboard pages them: (key, amount).
async fn entries(server: &LocalServer, key: &str, run: &str) -> Vec<(String, u64)> {
    let http = reqwest::Client::new();
    let mut out = Vec::new();
    let mut after = 0u64;
    loop {
        let v: serde_json::Value = http
            .get(format!(
                "{}/v1/dashboard/runs/{run}/entries?after={after}&limit=500",
                server.http_url()
            ))
            .bearer_auth(key)
            .send()
            .await
            .expect("entries")
            .json()
            .await
            .expect("json");
        let page = v["entries"].as_array().expect("entries array").clone();
        if page.is_empty() {
            return out;
        }
        for e in &page {
            out.push((
                e["idempotency_key"].as_str().unwrap().to_owned(),
                e["amount"].as_u64().unwrap(),
            ));
            after = e["entry_id"].as_u64().unwrap();
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_share_budgets_keys_and_dashboards_exactly() {
    let r = Replicas::start(3, None).await;
    let budget = 1_200u64;
    let (_, key) = r.servers[0].create_account("racers", budget).await.unwrap();
    let mut runs = Vec::new();
    for i in [1, 2] {
        runs.push(open_run(&mut r.client(i, &key).await).await);
    }
    let runs = Arc::new(runs);
    // 12 clients, four per replica, each with its own keys: 1800 single states for 1200 credits.
    let (clients, per_client) = (12usize, 150usize);
    let states = Arc::new(cartpole_states(per_client, 3));
    let mut tasks = Vec::new();
    for c in 0..clients {
        let mut client = r.client(c % 3, &key).await;
        let (runs, states) = (runs.clone(), states.clone());
        tasks.push(tokio::spawn(async move {
            let mut seen = Vec::new();
            for n in 0..per_client {
                let k = format!("c{c}-{n}");
                let run = &runs[n % 2];
                let got = annotate(&mut client, run, &k, &states[n..=n]).await;
                seen.push((k, n, got));
            }
            seen
        }));
    }
    let mut answered = BTreeMap::new();
    let mut refusals = BTreeMap::new();
    for (c, t) in tasks.into_iter().enumerate() {
        for (k, n, got) in t.await.unwrap() {
            match got {
                Ok(a) => {
                    assert!(!a.replayed && a.charged == 1, "{k}: {a:?}");
                    answered.insert(k, (c, n, a.actions));
                }
                Err(s) => *refusals.entry(format!("{:?}", s.code())).or_insert(0) += 1,
            }
        }
    }
    assert_eq!(answered.len() as u64, budget, "refusals: {refusals:?}");
    assert_eq!(
        refusals,
        BTreeMap::from([(
            "ResourceExhausted".to_owned(),
            clients * per_client - budget as usize
        )])
    );
    // Every answered key again, through the next replica: replayed, the same labels, nothing
    // charged.
    let mut retry_clients = Vec::new();
    for i in 0..3 {
        retry_clients.push(r.client(i, &key).await);
    }
    for (k, (c, n, actions)) in &answered {
        let client = &mut retry_clients[(c + 1) % 3];
        let again = annotate(client, &runs[n % 2], k, &states[*n..=*n])
            .await
            .unwrap();
        assert!(again.replayed && again.charged == 1, "{k}: {again:?}");
        assert_eq!(&again.actions, actions, "{k}");
    }
    // Every replica shows the same spending and the same entries.
    let mut views = Vec::new();
    for (i, client) in retry_clients.iter_mut().enumerate() {
        let account = usage(client, "").await;
        assert_eq!(
            (account.spent, account.remaining),
            (budget, 0),
            "replica {i}"
        );
        let mut all = Vec::new();
        for run in runs.iter() {
            all.extend(entries(&r.servers[i], &key, run).await);
        }
        all.sort();
        views.push((account, all));
    }
    assert_eq!(views[0].1.len() as u64, budget);
    assert!(views.windows(2).all(|w| w[0] == w[1]));
    let mut keys: Vec<&String> = answered.keys().collect();
    keys.sort();
    let entry_keys: Vec<&String> = views[0].1.iter().map(|(k, _)| k).collect();
    assert_eq!(entry_keys, keys);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_key_in_flight_on_one_replica_is_aborted_on_another() {
    let r = Replicas::start(2, None).await;
    let (_, key) = r.servers[0].create_account("jay", 1_000_000).await.unwrap();
    let mut a = r.client(0, &key).await;
    let mut b = r.client(1, &key).await;
    let run = open_run(&mut a).await;
    let demo = |run: String, mut c: Client| async move {
        let mut stream = c
            .demonstrate(crate::harness::demo_request(&run, "k", 200, 5))
            .await?
            .into_inner();
        let mut n = 0u64;
        while let Some(t) = stream.next().await {
            n += t?.steps.len() as u64;
        }
        Ok::<u64, tonic::Status>(n)
    };
    let first = tokio::spawn(demo(run.clone(), a.clone()));
    let service = r.servers[0].service().clone();
    while service.in_flight_requests() == 0 {
        assert!(!first.is_finished(), "the demonstration ended too soon");
        tokio::task::yield_now().await;
    }
    let states = cartpole_states(2, 1);
    let other = annotate(&mut b, &run, "k", &states).await.unwrap_err();
    assert_eq!(other.code(), Code::Aborted, "{other:?}");
    let again = demo(run.clone(), b.clone()).await;
    let n = first.await.unwrap().expect("the first request completes");
    if let Err(s) = &again {
        assert_eq!(s.code(), Code::Aborted, "{s:?}");
    }
    // Once the first is done, the other replica replays it.
    let replay = demo(run.clone(), b.clone()).await.expect("replay");
    assert_eq!(replay, n);
    let u = usage(&mut b, &run).await;
    assert_eq!((u.offline_count, u.spent), (n, n));
}

/// A TCP relay to PostgreSQL that can cut every connection and refuse new ones.
struct Switch {
    addr: SocketAddr,
    down: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Switch {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl Switch {
    async fn start(upstream: SocketAddr) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let addr = listener.local_addr().expect("addr");
        let (down, watch_down) = watch::channel(false);
        let task = tokio::spawn(async move {
            while let Ok((mut client, _)) = listener.accept().await {
                if *watch_down.borrow() {
                    drop(client);
                    continue;
                }
                let mut cut = watch_down.clone();
                tokio::spawn(async move {
                    let Ok(mut server) = TcpStream::connect(upstream).await else {
                        return;
                    };
                    tokio::select! {
                        _ = tokio::io::copy_bidirectional(&mut client, &mut server) => {}
                        _ = cut.wait_for(|d| *d) => {}
                    }
                });
            }
        });
        Self { addr, down, task }
    }

    /// `url` with its host and port replaced by the switch's.
    fn url_for(&self, url: &str) -> String {
        let (scheme, rest) = url.split_once("://").expect("a URL");
        let (auth, rest) = rest.split_once('@').expect("user@host");
        let (_, path) = rest.split_once('/').expect("/database");
        format!("{scheme}://{auth}@{}/{path}", self.addr)
    }

    fn set_down(&self, down: bool) {
        self.down.send_replace(down);
    }
}

/// The address of the tests' PostgreSQL server.
async fn postgres_addr() -> SocketAddr {
    use stagger_server::ledger::postgres::{DEFAULT_TEST_SERVER, TEST_SERVER_VAR, host_and_port};
    let url = std::env::var(TEST_SERVER_VAR).unwrap_or_else(|_| DEFAULT_TEST_SERVER.into());
    let (host, port) = host_and_port(&url).expect("a TCP PostgreSQL URL");
    tokio::net::lookup_host((host.as_str(), port))
        .await
        .expect("resolves")
        .next()
        .expect("an address")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_database_going_away_fails_requests_unavailable_and_retries_converge() {
    let switch = Switch::start(postgres_addr().await).await;
    let r = Replicas::start(1, Some(&switch)).await;
    let (_, key) = r.servers[0]
        .create_account("outage", 1_000_000)
        .await
        .unwrap();
    let mut c = r.client(0, &key).await;
    let run = open_run(&mut c).await;
    let states = Arc::new(cartpole_states(64, 9));
    let stop = Arc::new(AtomicBool::new(false));
    // Four clients send fresh single-state keys until told to stop.
    let mut tasks = Vec::new();
    for w in 0..4 {
        let mut client = r.client(0, &key).await;
        let (run, states, stop) = (run.clone(), states.clone(), stop.clone());
        tasks.push(tokio::spawn(async move {
            let mut seen = Vec::new();
            let mut n = 0usize;
            while !stop.load(Ordering::SeqCst) {
                let k = format!("w{w}-{n}");
                let got = annotate(&mut client, &run, &k, &states[n % 64..=n % 64]).await;
                seen.push((k, n % 64, got.map(|a| a.actions).map_err(|s| s.code())));
                n += 1;
                if seen.last().is_some_and(|s| s.2.is_err()) {
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
            }
            seen
        }));
    }
    let readyz = format!("{}/readyz", r.servers[0].http_url());
    let ready = || async {
        let r = reqwest::get(&readyz).await.expect("readyz answers");
        (r.status().as_u16(), r.text().await.unwrap())
    };
    assert_eq!(ready().await, (200, "ready".to_owned()));
    tokio::time::sleep(Duration::from_millis(400)).await;
    switch.set_down(true);
    tokio::time::sleep(Duration::from_millis(300)).await;
    // Not ready while the database is away, so that a load balancer stops sending work here.
    assert_eq!(ready().await, (503, "ledger unavailable".to_owned()));
    tokio::time::sleep(Duration::from_millis(1_200)).await;
    switch.set_down(false);
    let mut back = ready().await;
    for _ in 0..100 {
        if back.0 == 200 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
        back = ready().await;
    }
    assert_eq!(
        back,
        (200, "ready".to_owned()),
        "ready again once the database is back"
    );
    tokio::time::sleep(Duration::from_millis(800)).await;
    stop.store(true, Ordering::SeqCst);
    let mut sent = Vec::new();
    for t in tasks {
        sent.extend(t.await.unwrap());
    }
    let answered: Vec<_> = sent.iter().filter(|s| s.2.is_ok()).collect();
    let failed: Vec<_> = sent.iter().filter(|s| s.2.is_err()).collect();
    assert!(!failed.is_empty(), "the outage failed no request");
    assert!(
        failed.iter().all(|s| s.2 == Err(Code::Unavailable)),
        "{:?}",
        failed.iter().map(|s| s.2.clone()).collect::<Vec<_>>()
    );
    // Requests were answered before and after the outage.
    assert!(sent.first().unwrap().2.is_ok() && sent.last().unwrap().2.is_ok());
    // Nothing was charged that was not answered, except commits whose answer the cut lost (each
    // of those is one of the failed requests, settled by its retry below).
    let mut c = r.client(0, &key).await;
    let before = usage(&mut c, &run).await.spent;
    assert!(
        before >= answered.len() as u64 && before <= (answered.len() + failed.len()) as u64,
        "spent {before}, answered {}, failed {}",
        answered.len(),
        failed.len()
    );
    // Every failed key again: answered now, charged once in all.
    let mut replayed = 0;
    for (k, i, _) in &failed {
        let a = annotate(&mut c, &run, k, &states[*i..=*i]).await.unwrap();
        replayed += u64::from(a.replayed);
    }
    let after = usage(&mut c, &run).await;
    assert_eq!(after.spent, sent.len() as u64);
    assert_eq!(after.interactive_count, sent.len() as u64);
    assert_eq!(before - answered.len() as u64, replayed);
    let all = entries(&r.servers[0], &key, &run).await;
    assert_eq!(all.len(), sent.len());
    println!(
        "outage: {} answered, {} unavailable, {replayed} of those had been charged before the cut",
        answered.len(),
        failed.len()
    );
}
