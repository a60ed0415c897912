//! Load generation: N concurrent clients, each sending one request at a time until a deadline or
//! until a total number of requests has been sent, every request with an idempotency key of its
//! own; what they received, how long the answered requests took and how the others failed,
//! counted by status.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::Rng;
use serde::Serialize;

use crate::answers::Delivered;
use crate::client::Client;
use crate::grpc::GrpcStream;
use crate::latency::{Latency, LatencySummary};
use crate::states::StateSet;
use crate::usage::Received;
use stagger_client::{ClientError, Status};

/// What the requests ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// `Annotate`: a batch of states, charged at the interactive price.
    Interactive,
    /// `Demonstrate`: full expert episodes rolled out by the server, charged per delivered state at
    /// the offline price (the batch size is the number of episodes per request).
    Offline,
}

/// The shape of one load.
#[derive(Debug, Clone)]
pub struct LoadSpec {
    /// Concurrent clients (each with one request in flight).
    pub clients: usize,
    /// States per annotate request, or episodes per demonstrate request.
    pub batch: usize,
    /// What the requests ask for.
    pub kind: Kind,
    /// Interactive requests over one `AnnotateStream` per client instead of unary calls (gRPC).
    pub stream: bool,
    /// Stop sending when this much time has passed.
    pub duration: Option<Duration>,
    /// Stop after this many requests in total (answered or failed).
    pub requests: Option<u64>,
}

impl LoadSpec {
    /// Refuses a load that could not run or would never end.
    pub fn validate(&self) -> Result<(), String> {
        if self.clients == 0 {
            return Err("at least one client is needed".into());
        }
        if self.batch == 0 {
            return Err("the batch size must be at least 1".into());
        }
        if self.kind == Kind::Offline && self.stream {
            return Err("demonstrations have no stream transport: use unary gRPC or HTTP".into());
        }
        if self.kind == Kind::Offline && u32::try_from(self.batch).is_err() {
            return Err("too many episodes per request".into());
        }
        match (self.duration, self.requests) {
            (None, None) => Err("give a duration or a number of requests".into()),
            (Some(d), _) if d.is_zero() => Err("the duration must be positive".into()),
            (_, Some(0)) => Err("the number of requests must be positive".into()),
            _ => Ok(()),
        }
    }
}

/// Where clients send: a client of one server (with one key) and the run they charge. Client `i`
/// of a load uses lane `i % lanes`.
#[derive(Debug, Clone)]
pub struct Lane {
    /// The server and key.
    pub client: Client,
    /// The run charged.
    pub run_id: String,
}

/// How many failures of one status, with the first one's message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ErrorCount {
    /// Failed requests.
    pub count: u64,
    /// The first failure's message.
    pub example: String,
}

/// What one load did.
#[derive(Debug, Clone, Serialize)]
pub struct LoadResult {
    /// From the first request to the last answer, seconds.
    pub elapsed_secs: f64,
    /// Requests sent (answered or failed).
    pub requests: u64,
    /// Requests answered with labels.
    pub answered: u64,
    /// Answered requests that were idempotent replays (none are expected: every key is new).
    pub replayed: u64,
    /// Labels received in answers that were not replays, and the credits those answers reported.
    pub received: Received,
    /// Failed requests by status (`ClientError::group`).
    pub errors: BTreeMap<String, ErrorCount>,
    /// Latency of the answered requests.
    pub latency: LatencySummary,
}

impl LoadResult {
    /// Answered requests per second.
    pub fn requests_per_sec(&self) -> f64 {
        self.answered as f64 / self.elapsed_secs
    }

    /// Labels received (interactive and offline) per second.
    pub fn labels_per_sec(&self) -> f64 {
        (self.received.interactive + self.received.offline) as f64 / self.elapsed_secs
    }

    /// Failed requests.
    pub fn failed(&self) -> u64 {
        self.errors.values().map(|e| e.count).sum()
    }
}

/// What one client did.
#[derive(Default)]
struct ClientResult {
    requests: u64,
    answered: u64,
    replayed: u64,
    received: Received,
    errors: BTreeMap<String, ErrorCount>,
    latency: Latency,
}

impl ClientResult {
    fn answered(&mut self, l: Delivered, kind: Kind, took: Duration) {
        self.latency.record(took);
        self.answered += 1;
        if l.replayed {
            self.replayed += 1;
            return;
        }
        match kind {
            Kind::Interactive => self.received.interactive += l.labels,
            Kind::Offline => self.received.offline += l.labels,
        }
        self.received.charged += l.charged;
    }

    fn failed(&mut self, f: ClientError) {
        self.errors
            .entry(f.group())
            .or_insert_with(|| ErrorCount {
                count: 0,
                example: f.message,
            })
            .count += 1;
    }
}

/// Shared by the clients of one load.
struct Shared {
    states: Arc<StateSet>,
    spec: LoadSpec,
    deadline: Option<Instant>,
    sent: AtomicU64,
    /// Part of every idempotency key, fresh per load so that reruns on a run never replay.
    nonce: u64,
}

impl Shared {
    /// Whether client may send one more request (and counts it).
    fn next(&self) -> bool {
        if self.deadline.is_some_and(|d| Instant::now() >= d) {
            return false;
        }
        match self.spec.requests {
            Some(limit) => self.sent.fetch_add(1, Ordering::Relaxed) < limit,
            None => true,
        }
    }
}

/// Runs one load over `lanes` with the states of `states`.
pub async fn run(
    lanes: &[Lane],
    spec: &LoadSpec,
    states: Arc<StateSet>,
) -> Result<LoadResult, String> {
    spec.validate()?;
    if lanes.is_empty() {
        return Err("a load needs at least one lane".into());
    }
    let start = Instant::now();
    let shared = Arc::new(Shared {
        states,
        spec: spec.clone(),
        deadline: spec.duration.map(|d| start + d),
        sent: AtomicU64::new(0),
        nonce: rand::rng().random(),
    });
    let tasks: Vec<_> = (0..spec.clients)
        .map(|id| {
            let lane = lanes[id % lanes.len()].clone();
            tokio::spawn(client(shared.clone(), lane, id))
        })
        .collect();
    let mut total = ClientResult::default();
    for t in tasks {
        let r = t.await.map_err(|e| format!("a client task failed: {e}"))?;
        total.requests += r.requests;
        total.answered += r.answered;
        total.replayed += r.replayed;
        total.received.interactive += r.received.interactive;
        total.received.offline += r.received.offline;
        total.received.charged += r.received.charged;
        for (group, e) in r.errors {
            total
                .errors
                .entry(group)
                .or_insert(ErrorCount {
                    count: 0,
                    example: e.example,
                })
                .count += e.count;
        }
        total.latency.merge(&r.latency);
    }
    Ok(LoadResult {
        elapsed_secs: start.elapsed().as_secs_f64(),
        requests: total.requests,
        answered: total.answered,
        replayed: total.replayed,
        received: total.received,
        errors: total.errors,
        latency: total.latency.summary(),
    })
}

/// One client: one request at a time while [`Shared::next`] allows.
async fn client(shared: Arc<Shared>, lane: Lane, id: usize) -> ClientResult {
    let spec = &shared.spec;
    let states = &shared.states;
    let mut out = ClientResult::default();
    let mut stream: Option<GrpcStream> = None;
    let mut at = id * 7919 % states.len();
    let mut seq = 0u64;
    while shared.next() {
        out.requests += 1;
        let key = format!("{}-{:016x}-c{id}-{seq}", lane.run_id, shared.nonce);
        seq += 1;
        let result = match spec.kind {
            Kind::Interactive if spec.stream => {
                if stream.is_none() {
                    match lane.client.open_stream(id).await {
                        Ok(s) => stream = Some(s),
                        Err(f) => {
                            pause_after(&f).await;
                            out.failed(f);
                            continue;
                        }
                    }
                }
                let s = stream.as_mut().expect("opened above");
                let t = Instant::now();
                s.annotate(&lane.run_id, &key, states, at, spec.batch)
                    .await
                    .map(|l| (l, t.elapsed()))
            }
            Kind::Interactive => {
                let t = Instant::now();
                lane.client
                    .annotate(id, &lane.run_id, &key, states, at, spec.batch)
                    .await
                    .map(|l| (l, t.elapsed()))
            }
            Kind::Offline => {
                let t = Instant::now();
                let seed = ((id as u64) << 32) | seq;
                lane.client
                    .demonstrate(id, &lane.run_id, &key, spec.batch as u32, seed)
                    .await
                    .map(|l| (l, t.elapsed()))
            }
        };
        match result {
            Ok((labels, took)) => out.answered(labels, spec.kind, took),
            Err(f) => {
                // A failed stream is over.
                stream = None;
                pause_after(&f).await;
                out.failed(f);
            }
        }
        at = (at + spec.batch) % states.len();
    }
    out
}

/// After a failure without an answer (the server is unreachable), waits a little instead of
/// retrying in a tight loop; refusals the server answered are retried at once.
async fn pause_after(f: &ClientError) {
    if f.status == Status::Transport {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> LoadSpec {
        LoadSpec {
            clients: 4,
            batch: 1,
            kind: Kind::Interactive,
            stream: false,
            duration: Some(Duration::from_secs(1)),
            requests: None,
        }
    }

    #[test]
    fn impossible_loads_are_refused() {
        assert!(spec().validate().is_ok());
        for bad in [
            LoadSpec {
                clients: 0,
                ..spec()
            },
            LoadSpec { batch: 0, ..spec() },
            LoadSpec {
                duration: None,
                ..spec()
            },
            LoadSpec {
                duration: Some(Duration::ZERO),
                ..spec()
            },
            LoadSpec {
                requests: Some(0),
                ..spec()
            },
            LoadSpec {
                kind: Kind::Offline,
                stream: true,
                ..spec()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_request_limit_is_shared_by_the_clients() {
        let shared = Shared {
            states: Arc::new(StateSet::new(vec![vec![0.0]]).unwrap()),
            spec: LoadSpec {
                duration: None,
                requests: Some(5),
                ..spec()
            },
            deadline: None,
            sent: AtomicU64::new(0),
            nonce: 0,
        };
        let granted = (0..20).filter(|_| shared.next()).count();
        assert_eq!(granted, 5);
    }

    #[test]
    fn failures_are_counted_by_status_and_replays_apart() {
        let mut r = ClientResult::default();
        r.failed(ClientError::http(
            402,
            br#"{"error":{"code":"budget_exhausted","message":"m1"}}"#,
            None,
        ));
        r.failed(ClientError::http(
            402,
            br#"{"error":{"code":"budget_exhausted","message":"m2"}}"#,
            None,
        ));
        r.failed(ClientError::transport("refused"));
        let ok = Delivered {
            labels: 4,
            charged: 8,
            replayed: false,
        };
        r.answered(ok, Kind::Interactive, Duration::from_millis(1));
        r.answered(
            Delivered {
                replayed: true,
                ..ok
            },
            Kind::Interactive,
            Duration::from_millis(1),
        );
        assert_eq!(r.errors["HTTP 402 budget_exhausted"].count, 2);
        assert_eq!(r.errors["HTTP 402 budget_exhausted"].example, "m1");
        assert_eq!(r.errors["transport"].count, 1);
        assert_eq!(r.answered, 2);
        assert_eq!(r.replayed, 1);
        assert_eq!(r.received.interactive, 4);
        assert_eq!(r.received.charged, 8);
        assert_eq!(r.latency.count(), 2);
    }
}
