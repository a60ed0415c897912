//! Crash safety: the real binary under concurrent annotate load over gRPC and HTTP is killed with
//! SIGKILL at random moments, restarted on the same data directory, and every idempotency key ever
//! sent is sent again. A key answered before a kill must replay identically (durable before
//! delivery), no key may be charged twice, and the budget is never exceeded. On the suite's
//! ledger: SQLite, or PostgreSQL with `STAGGER_TEST_LEDGER=postgres`.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::json;
use stagger_core::Action;

use crate::common::*;

/// One request the test sent: its run, its states (the key's payload, the same on every resend).
#[derive(Debug, Clone)]
struct Sent {
    run: usize,
    states: Vec<Vec<f32>>,
}

/// What a client received for one request.
#[derive(Debug, Clone, PartialEq)]
enum Got {
    /// Labels: the actions, the credits the key cost, whether it was a replay.
    Labels {
        actions: Vec<Action>,
        charged: u64,
        replayed: bool,
    },
    /// A refusal with its error code.
    Refused(String),
    /// No answer (the server died, or the connection did).
    NoAnswer,
}

/// What the test knows of one key.
#[derive(Debug, Default, Clone)]
struct Known {
    /// The first labels received (actions and cost).
    answer: Option<(Vec<Action>, u64)>,
    /// A refusal received (a budget refusal writes nothing: the key is still free).
    refused: Option<String>,
}

#[derive(Default)]
struct Book {
    sent: BTreeMap<String, Sent>,
    known: HashMap<String, Known>,
    /// Keys answered before a kill, checked again after the restart.
    answered_before_kill: usize,
    /// Keys the server had charged whose answer the kill cut off (their resend was a replay).
    committed_unanswered: usize,
    /// Resends whose answer differed from the first one.
    lost_or_changed: Vec<String>,
    requests: u64,
    no_answer: u64,
    refused_by_code: BTreeMap<String, u64>,
}

/// Sends one annotate request over `grpc` (Some) or HTTP.
async fn send(
    grpc: Option<&mut Grpc>,
    http: &Http,
    runs: &[String],
    account_key: &str,
    req_key: &str,
    sent: &Sent,
) -> Got {
    let run_id = &runs[sent.run];
    match grpc {
        Some(g) => {
            let call = g.annotate(annotate_request(run_id, req_key, &sent.states));
            match tokio::time::timeout(REQUEST_TIMEOUT, call).await {
                Ok(Ok(r)) => {
                    let r = r.into_inner();
                    Got::Labels {
                        actions: pb_actions(&r),
                        charged: r.charged,
                        replayed: r.replayed,
                    }
                }
                Ok(Err(s)) if s.metadata().get("x-stagger-error").is_some() => {
                    Got::Refused(grpc_error_code(&s))
                }
                _ => Got::NoAnswer,
            }
        }
        None => {
            let body = json!({"idempotency_key": req_key, "states": sent.states});
            let path = format!("/v1/runs/{run_id}/annotate");
            match http
                .send(reqwest::Method::POST, &path, account_key, Some(&body))
                .await
            {
                Ok((200, v)) => Got::Labels {
                    actions: json_actions(&v),
                    charged: u64_of(&v["charged"]),
                    replayed: v["replayed"] == true,
                },
                Ok((_, v)) => Got::Refused(str_of(&v["error"]["code"])),
                Err(_) => Got::NoAnswer,
            }
        }
    }
}

/// Records a first-time answer of a fresh request.
fn record_fresh(book: &mut Book, key: &str, got: &Got) {
    book.requests += 1;
    let k = book.known.entry(key.to_owned()).or_default();
    match got {
        Got::Labels {
            actions, charged, ..
        } => {
            assert!(k.answer.is_none(), "{key} answered twice as fresh");
            k.answer = Some((actions.clone(), *charged));
        }
        Got::Refused(code) => {
            *book.refused_by_code.entry(code.clone()).or_default() += 1;
            k.refused = Some(code.clone());
        }
        Got::NoAnswer => book.no_answer += 1,
    }
}

/// Checks and records the answer to a resend of a key after a restart.
fn record_resend(book: &mut Book, key: &str, got: Got) {
    book.requests += 1;
    let k = book.known.get(key).cloned().unwrap_or_default();
    match (&k.answer, got) {
        (Some((actions, charged)), got) => {
            book.answered_before_kill += 1;
            let same = Got::Labels {
                actions: actions.clone(),
                charged: *charged,
                replayed: true,
            };
            if got != same {
                book.lost_or_changed.push(format!(
                    "{key}: first {actions:?}/{charged}, resend {got:?}"
                ));
            }
        }
        (
            None,
            Got::Labels {
                actions,
                charged,
                replayed,
            },
        ) => {
            if replayed {
                book.committed_unanswered += 1;
            }
            book.known.get_mut(key).expect("known").answer = Some((actions, charged));
            book.known.get_mut(key).expect("known").refused = None;
        }
        (None, Got::Refused(code)) => {
            assert_eq!(code, "budget_exhausted", "{key}: resend refused");
            *book.refused_by_code.entry(code.clone()).or_default() += 1;
            book.known.get_mut(key).expect("known").refused = Some(code);
        }
        (None, Got::NoAnswer) => panic!("{key}: no answer from a running server"),
    }
}

/// Load: `clients` tasks send fresh keys until `stop`; half over gRPC, half over HTTP.
#[allow(clippy::too_many_arguments)]
async fn load(
    server: &ServerProcess,
    account_key: &str,
    runs: &Arc<Vec<String>>,
    book: &Arc<Mutex<Book>>,
    clients: usize,
    round: usize,
    seed: u64,
    stop: &Arc<AtomicBool>,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut tasks = Vec::new();
    for c in 0..clients {
        let over_grpc = c % 2 == 0;
        let mut g = if over_grpc {
            Some(grpc(&server.grpc_url, account_key).await)
        } else {
            None
        };
        let http = Http::new(&server.http_url);
        let (runs, book, stop) = (runs.clone(), book.clone(), stop.clone());
        let account_key = account_key.to_owned();
        let mut rng = StdRng::seed_from_u64(seed ^ ((round as u64) << 32) ^ c as u64);
        tasks.push(tokio::spawn(async move {
            let mut n = 0u64;
            while !stop.load(Ordering::SeqCst) {
                n += 1;
                let key = format!("r{round}-c{c}-{n}");
                let count = rng.random_range(1..=4);
                let sent = Sent {
                    run: rng.random_range(0..runs.len()),
                    states: cartpole_states(&mut rng, count),
                };
                book.lock().sent.insert(key.clone(), sent.clone());
                let got = send(g.as_mut(), &http, &runs, &account_key, &key, &sent).await;
                let dead = got == Got::NoAnswer;
                record_fresh(&mut book.lock(), &key, &got);
                if dead {
                    // The server is gone: wait for the test to notice and stop the round.
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            }
        }));
    }
    tasks
}

/// Sends every key of the book again, over the other transport for every other key, and checks
/// each answer against what was seen before.
async fn resend_all(
    server: &ServerProcess,
    account_key: &str,
    runs: &[String],
    book: &Arc<Mutex<Book>>,
) {
    let sent: Vec<(String, Sent)> = book
        .lock()
        .sent
        .iter()
        .map(|(k, s)| (k.clone(), s.clone()))
        .collect();
    let workers = 8;
    let sent = Arc::new(sent);
    let runs = Arc::new(runs.to_vec());
    let mut tasks = Vec::new();
    for w in 0..workers {
        let (sent, runs, book) = (sent.clone(), runs.clone(), book.clone());
        let mut g = grpc(&server.grpc_url, account_key).await;
        let http = Http::new(&server.http_url);
        let account_key = account_key.to_owned();
        tasks.push(tokio::spawn(async move {
            for (i, (key, s)) in sent.iter().enumerate().skip(w).step_by(workers) {
                let over = if i % 2 == 0 { Some(&mut g) } else { None };
                let got = send(over, &http, &runs, &account_key, key, s).await;
                record_resend(&mut book.lock(), key, got);
            }
        }));
    }
    for t in tasks {
        t.await.expect("resend worker");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_under_load_loses_no_answered_charge_and_charges_no_key_twice() {
    tokio::time::timeout(Duration::from_secs(170), crash_test())
        .await
        .expect("the crash test finishes within its time bound");
}

async fn crash_test() {
    let full = full_mode();
    let kills = if full { 10 } else { 3 };
    let clients = if full { 16 } else { 8 };
    let budget: u64 = if full { 200_000 } else { 25_000 };
    let seed = 0x5eed_c4a5;
    let mut rng = StdRng::seed_from_u64(seed);
    let started = Instant::now();

    let dir = tempfile::tempdir().expect("temp dir");
    // The suite's ledger: SQLite in the data directory, or a scratch PostgreSQL database.
    let (_database, ledger) = suite_ledger().await;
    let ledger: Vec<&str> = ledger.iter().map(String::as_str).collect();
    let mut server = ServerProcess::start(dir.path(), &ledger);
    let http = Http::new(&server.http_url);
    let (_, key) = http.account("crash", budget).await;
    let runs = Arc::new(vec![
        http.open_run(&key, "crash-a").await,
        http.open_run(&key, "crash-b").await,
    ]);
    let book = Arc::new(Mutex::new(Book::default()));

    for round in 0..kills {
        let stop = Arc::new(AtomicBool::new(false));
        let tasks = load(&server, &key, &runs, &book, clients, round, seed, &stop).await;
        // A random moment of the load, then SIGKILL, with requests in flight.
        let at = Duration::from_millis(rng.random_range(200..1200));
        tokio::time::sleep(at).await;
        let before = book.lock().requests;
        server.kill();
        stop.store(true, Ordering::SeqCst);
        for t in tasks {
            tokio::time::timeout(Duration::from_secs(30), t)
                .await
                .expect("a client stops after the kill")
                .expect("client task");
        }
        println!(
            "crash: round {round}: killed after {} ms, {before} requests sent so far",
            at.as_millis()
        );
        server = ServerProcess::start(dir.path(), &ledger);
        resend_all(&server, &key, &runs, &book).await;
    }

    // Spend what is left: fresh keys until the budget refuses them.
    let http = Http::new(&server.http_url);
    let stop = Arc::new(AtomicBool::new(false));
    let drain = load(&server, &key, &runs, &book, clients, kills, seed, &stop).await;
    let deadline = Instant::now() + Duration::from_secs(if full { 120 } else { 40 });
    loop {
        let usage = http.ok_get("/v1/usage", &key).await;
        if u64_of(&usage["remaining"]) < 4 || Instant::now() > deadline {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    stop.store(true, Ordering::SeqCst);
    for t in drain {
        tokio::time::timeout(Duration::from_secs(30), t)
            .await
            .expect("a client stops")
            .expect("client task");
    }
    // One last kill and restart before the reconciliation: it reads what survived.
    server.kill();
    let server = ServerProcess::start(dir.path(), &ledger);
    let http = Http::new(&server.http_url);
    resend_all(&server, &key, &runs, &book).await;

    // What the server says, read before the book is locked.
    let usage = http.ok_get("/v1/usage", &key).await;
    let spent = u64_of(&usage["spent"]);
    let mut entries = Vec::new();
    for run in runs.iter() {
        entries.extend(http.entries(&key, run).await);
    }
    let book = book.lock();
    assert!(
        book.lost_or_changed.is_empty(),
        "{} answered keys did not replay identically after a kill:\n{}",
        book.lost_or_changed.len(),
        book.lost_or_changed.join("\n")
    );
    // Every key ever sent is settled now: labels, or a budget refusal.
    let unsettled = book
        .sent
        .keys()
        .filter(|k| {
            book.known
                .get(*k)
                .is_none_or(|k| k.answer.is_none() && k.refused.is_none())
        })
        .count();
    assert_eq!(unsettled, 0);
    let refused_at_end = book.known.values().filter(|k| k.answer.is_none()).count();

    // The ledger: one entry per charged key, and its sums are the account's spending.
    let charged_keys: HashMap<&str, u64> = book
        .known
        .iter()
        .filter_map(|(k, v)| v.answer.as_ref().map(|(_, c)| (k.as_str(), *c)))
        .collect();
    let charged_sum: u64 = charged_keys.values().sum();
    let mut entry_keys: HashMap<String, u64> = HashMap::new();
    for e in &entries {
        let k = str_of(&e["idempotency_key"]);
        let states = book.sent[&k].states.len() as u64;
        assert_eq!(u64_of(&e["count"]), states, "{e}");
        assert!(
            entry_keys.insert(k.clone(), u64_of(&e["amount"])).is_none(),
            "key {k} charged twice"
        );
    }
    let entry_sum: u64 = entry_keys.values().sum();
    assert_eq!(
        entries.len(),
        charged_keys.len(),
        "one ledger entry per charged key"
    );
    assert_eq!(spent, charged_sum, "spent == sum over keys of their charge");
    assert_eq!(spent, entry_sum, "spent == sum of the ledger entries");
    for (k, c) in &charged_keys {
        assert_eq!(entry_keys.get(*k), Some(c), "{k}");
    }
    assert!(spent <= budget, "spent {spent} over the budget {budget}");
    // The drain ran the budget down: what is left cannot pay the largest request.
    assert!(
        budget - spent < 4,
        "the budget was not exhausted: {spent} of {budget}"
    );
    assert!(
        book.refused_by_code
            .get("budget_exhausted")
            .copied()
            .unwrap_or(0)
            > 0,
        "no budget refusal seen"
    );
    assert_eq!(
        book.refused_by_code.keys().collect::<Vec<_>>(),
        vec!["budget_exhausted"],
        "only budget refusals are expected"
    );

    println!(
        "crash: kills={} (+1 before the reconciliation), requests={}, keys={}, charged keys={}, \
         ledger entries={}, spent={spent} of {budget}, replays of answered keys checked={}, \
         charged-but-unanswered keys recovered={}, no-answer requests={}, keys refused at the end={}, \
         refusals={:?}, lost=0, double charges=0, wall={:.1}s",
        kills,
        book.requests,
        book.sent.len(),
        charged_keys.len(),
        entries.len(),
        book.answered_before_kill,
        book.committed_unanswered,
        book.no_answer,
        refused_at_end,
        book.refused_by_code,
        started.elapsed().as_secs_f64()
    );
}
