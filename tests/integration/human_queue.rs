//! The human queue attacked as a hostile account would, against the real server (gRPC for the
//! learners, the annotation API over HTTP for the person, the admin key as the annotator): a flood
//! of big requests is bounded per account and does not hide another account's request, labels
//! given to a request that expires are kept for its retry, concurrent requests cannot all pass a
//! budget that pays for one (credits are held before anyone is asked), and a stream whose client
//! goes away takes its state out of the queue. Runs on both ledgers.

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use stagger_proto::v1 as pb;

use crate::harness::{
    JsonAnswer, TestServer, annotate, discrete, human_expert, open_run_of, pb_states, usage,
};

fn people(name: &str, deadline_ms: u64) -> stagger_server::config::DeclaredExpert {
    human_expert(name, "cartpole", deadline_ms)
}

/// A person at the annotation API (the admin key answers for every human expert).
struct Person {
    http: reqwest::Client,
    base: String,
    key: String,
}

impl Person {
    fn of(ts: &TestServer) -> Self {
        Self {
            http: reqwest::Client::new(),
            base: ts.server().http_url(),
            key: ts.server().admin_key().to_owned(),
        }
    }

    async fn queue(&self) -> Vec<Value> {
        let v: Value = self
            .http
            .get(format!("{}/v1/human/queue?limit=100", self.base))
            .bearer_auth(&self.key)
            .answer()
            .await;
        v["items"].as_array().unwrap().clone()
    }

    /// Waits until `n` states wait (at most 10 s).
    async fn queue_of(&self, n: usize) -> Vec<Value> {
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            let q = self.queue().await;
            if q.len() == n || Instant::now() > until {
                assert_eq!(q.len(), n, "states waiting: {q:?}");
                return q;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn label(&self, item: &Value, action: u32) -> reqwest::StatusCode {
        self.http
            .post(format!(
                "{}/v1/human/items/{}/label",
                self.base,
                item["id"].as_u64().unwrap()
            ))
            .bearer_auth(&self.key)
            .json(&json!({ "action": action }))
            .send()
            .await
            .unwrap()
            .status()
    }

    async fn stats(&self) -> Value {
        self.http
            .get(format!("{}/v1/dashboard/human", self.base))
            .bearer_auth(&self.key)
            .answer()
            .await
    }
}

/// Waits until `n` of the requests have ended (refused, for the ones over a bound), by `until`.
async fn finished<T>(tasks: &[tokio::task::JoinHandle<T>], n: usize, until: Instant) {
    while tasks.iter().filter(|t| t.is_finished()).count() < n {
        assert!(Instant::now() < until, "the refusals did not come at once");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Request `r`'s states: `[0.1 r, 0.1 i, 0, 0]`, so an item on the page says whose it is.
fn states_of(r: usize, n: usize) -> Vec<Vec<f32>> {
    (0..n)
        .map(|i| vec![0.1 * r as f32, 0.1 * i as f32, 0.0, 0.0])
        .collect()
}

fn request_of(item: &Value) -> usize {
    (item["state"][0].as_f64().unwrap() * 10.0).round() as usize
}

/// A server with one human expert, `people`, whose requests wait `deadline_ms`, at `price` per
/// interactive state, and the person who labels for it.
async fn people_server(deadline_ms: u64, price: u64) -> (TestServer, Person) {
    let ts = TestServer::start_with(|c| {
        c.declared_experts = vec![people("people", deadline_ms)];
        c.prices.interactive = price;
    })
    .await;
    let person = Person::of(&ts);
    (ts, person)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_is_bounded_per_account_and_another_accounts_request_is_served() {
    let (ts, person) = people_server(4_000, 2).await;
    let (_, flood_key) = ts.account("flood", 1_000_000).await;
    let mut flood = ts.client(Some(&flood_key)).await;
    let run = open_run_of(&mut flood, "people").await;

    // Above the human batch limit: refused at once, nothing queued.
    let e = annotate(&mut flood, &run, "big", &states_of(0, 17))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
    assert!(e.message().contains("max_human_batch"), "{e:?}");

    // Twenty concurrent 16-state requests: four wait (64 states, the account's bound), sixteen
    // are refused as rate limited at once.
    let started = Instant::now();
    let mut tasks = Vec::new();
    for r in 1..=20 {
        let (mut c, run) = (flood.clone(), run.clone());
        tasks.push(tokio::spawn(async move {
            annotate(&mut c, &run, &format!("flood-{r}"), &states_of(r, 16)).await
        }));
    }
    let waiting = person.queue_of(64).await;
    let mut queued: Vec<usize> = waiting.iter().map(request_of).collect();
    queued.sort();
    queued.dedup();
    assert_eq!(queued.len(), 4, "{queued:?}");
    finished(&tasks, 16, started + Duration::from_secs(3)).await;
    let (refused, tasks): (Vec<_>, Vec<_>) = tasks.into_iter().partition(|t| t.is_finished());
    assert_eq!((refused.len(), tasks.len()), (16, 4));
    for t in refused {
        let e = t.await.unwrap().unwrap_err();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
        assert!(e.message().contains("waiting for people"), "{e:?}");
    }

    // Another account's one state comes second on the page, not 65th, and is served.
    let (_, other_key) = ts.account("other", 100).await;
    let mut other = ts.client(Some(&other_key)).await;
    let other_run = open_run_of(&mut other, "people").await;
    let asking = {
        let (mut c, run) = (other.clone(), other_run.clone());
        tokio::spawn(async move { annotate(&mut c, &run, "one", &states_of(0, 1)).await })
    };
    let page = person.queue_of(65).await;
    assert_eq!(page[1]["run_id"].as_str(), Some(other_run.as_str()));
    assert_eq!(person.label(&page[1], 1).await, 200);
    let answer = asking.await.unwrap().unwrap();
    assert_eq!((discrete(&answer.actions), answer.charged), (vec![1], 2));

    // The dashboard's queue length is bounded too.
    let stats = person.stats().await;
    assert_eq!(stats["queues"][0]["pending"], json!(64));

    // Five labels for one flooding request, then its deadline passes: nothing charged, and the
    // retry with the same key asks people only about the eleven states left.
    let target = queued[0];
    let mine: Vec<&Value> = page
        .iter()
        .filter(|i| request_of(i) == target)
        .take(5)
        .collect();
    let mut given = [None; 16];
    for (n, item) in mine.iter().enumerate() {
        let a = (n % 2) as u32;
        assert_eq!(person.label(item, a).await, 200);
        given[item["index"].as_u64().unwrap() as usize] = Some(a);
    }
    for t in tasks.into_iter() {
        if let Ok(r) = t.await.unwrap() {
            panic!("nobody labelled a whole flooding request: {r:?}");
        }
    }
    assert_eq!(usage(&mut flood, &run).await.spent, 0);
    person.queue_of(0).await;
    let retry = {
        let (mut c, run) = (flood.clone(), run.clone());
        tokio::spawn(async move {
            annotate(
                &mut c,
                &run,
                &format!("flood-{target}"),
                &states_of(target, 16),
            )
            .await
        })
    };
    let rest = person.queue_of(11).await;
    for item in &rest {
        assert_eq!(request_of(item), target);
        assert!(given[item["index"].as_u64().unwrap() as usize].is_none());
        assert_eq!(person.label(item, 1).await, 200);
    }
    let answer = retry.await.unwrap().unwrap();
    let actions = discrete(&answer.actions);
    for (i, g) in given.iter().enumerate() {
        assert_eq!(actions[i], g.unwrap_or(1), "state {i}");
    }
    assert_eq!(answer.charged, 32);
    assert_eq!(usage(&mut flood, &run).await.spent, 32);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_requests_cannot_all_pass_a_budget_that_pays_for_one() {
    let (ts, person) = people_server(20_000, 20).await;
    let (_, key) = ts.account("poor", 40).await;
    let mut c = ts.client(Some(&key)).await;
    let run = open_run_of(&mut c, "people").await;
    // Ten concurrent one-state requests on a budget of 40 at price 20: two are held and queued,
    // eight are refused before anyone is asked.
    let mut tasks = Vec::new();
    for r in 0..10 {
        let (mut c, run) = (c.clone(), run.clone());
        tasks.push(tokio::spawn(async move {
            annotate(&mut c, &run, &format!("race-{r}"), &states_of(r, 1)).await
        }));
    }
    let waiting = person.queue_of(2).await;
    finished(&tasks, 8, Instant::now() + Duration::from_secs(10)).await;
    assert_eq!(
        person.queue().await.len(),
        2,
        "exactly what the budget pays"
    );
    // While two are held, an in-process expert's request on the same account cannot spend them.
    let cheap = open_run_of(&mut c, "cartpole").await;
    let e = annotate(&mut c, &cheap, "in-process", &states_of(0, 1))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
    for item in &waiting {
        assert_eq!(person.label(item, 0).await, 200);
    }
    let mut charged = 0;
    let mut refused = 0;
    for t in tasks {
        match t.await.unwrap() {
            Ok(a) => charged += a.charged,
            Err(e) => {
                assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
                assert!(e.message().contains("budget"), "{e:?}");
                refused += 1;
            }
        }
    }
    assert_eq!((charged, refused), (40, 8));
    assert_eq!(usage(&mut c, "").await.spent, 40);
    // Every label the person gave was paid for: the dashboard counts no expired request.
    let stats = person.stats().await;
    assert_eq!(stats["queues"][0]["labelled"], json!(2));
    assert_eq!(stats["queues"][0]["expired_requests"], json!(0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_whose_client_goes_away_leaves_the_queue_and_charges_nothing() {
    let (ts, person) = people_server(50_000, 1).await;
    let (_, key) = ts.account("streamer", 100).await;
    let mut c = ts.client(Some(&key)).await;
    let run = open_run_of(&mut c, "people").await;
    {
        // Its own channel, dropped with the stream: the client is gone.
        let mut gone = ts.client(Some(&key)).await;
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        tx.send(pb::AnnotateRequest {
            run_id: run.clone(),
            idempotency_key: "s-1".into(),
            states: pb_states(&states_of(1, 1)),
        })
        .await
        .unwrap();
        let mut responses = gone
            .annotate_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
            .unwrap()
            .into_inner();
        person.queue_of(1).await;
        let pending = tokio::time::timeout(Duration::from_millis(200), responses.message()).await;
        assert!(pending.is_err(), "nobody labelled it yet: {pending:?}");
        drop(responses);
        drop(tx);
    }
    // The server notices, the state leaves the queue, and nothing is charged.
    person.queue_of(0).await;
    let stats = person.stats().await;
    assert_eq!(stats["queues"][0]["expired_requests"], json!(1));
    assert_eq!(usage(&mut c, &run).await.spent, 0);
    // The key is free again at once (not ABORTED as in flight): a retry is queued and charged once.
    let retry = {
        let (mut c, run) = (c.clone(), run.clone());
        tokio::spawn(async move { annotate(&mut c, &run, "s-1", &states_of(1, 1)).await })
    };
    let q = person.queue_of(1).await;
    assert_eq!(person.label(&q[0], 1).await, 200);
    let answer = retry.await.unwrap().unwrap();
    assert_eq!((answer.charged, answer.replayed), (1, false));
    assert_eq!(usage(&mut c, &run).await.spent, 1);
}
