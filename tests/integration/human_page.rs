//! Human experts in a real browser: a learner's annotate requests wait in the queue while the
//! test plays the person on the annotation page (`/annotate`, headless Chromium over WebDriver):
//! it signs in with an annotator's key, reads each waiting state off the page, answers with the
//! action the CartPole expert would take by clicking its button (and types a torque for Pendulum),
//! and the learner receives exactly those actions, charged once each at the expert's price. A
//! request nobody answers before its deadline charges nothing and leaves the queue; a request that
//! cannot be paid for is refused before anyone is asked. The dashboard shows the queues and the
//! annotator's work. Screenshot: `annotate.png` in cargo's temporary directory
//! (`STAGGER_UPDATE_SCREENSHOTS=1` also writes `docs/img/annotate.png`).

use fantoccini::Locator;
use serde_json::json;
use stagger_core::registry;
use stagger_proto::v1 as pb;
use stagger_server::config::{AnnotatorConfig, DeclaredExpert};

use crate::browser::{Driver, browser, click, eventually, js, sign_in, text_of, visible};
use crate::harness::{
    JsonAnswer, TestServer, annotate, cartpole_states, discrete, human_expert as human,
    open_run_of, usage,
};

const ALICE_KEY: &str = "alice-annotator-key-0001";

/// The waiting state the page shows: (item id, values), once it shows one other than `after`.
async fn shown_item(b: &fantoccini::Client, after: Option<u64>) -> (u64, Vec<f32>) {
    eventually("a waiting state on the page", || async {
        let v = js(
            b,
            r#"const item = document.getElementById('item');
               if (item.hidden) return null;
               return { id: Number(item.dataset.id),
                        values: [...document.querySelectorAll('#values td[data-value]')]
                            .map(td => Number(td.dataset.value)) };"#,
        )
        .await;
        let id = v.get("id")?.as_u64()?;
        if Some(id) == after {
            return None;
        }
        let values: Vec<f64> = serde_json::from_value(v["values"].clone()).ok()?;
        Some((id, values.into_iter().map(|x| x as f32).collect()))
    })
    .await
}

/// A server with the human `experts` and alice as their annotator, at `price` per interactive
/// state when given.
async fn alice_server(experts: Vec<DeclaredExpert>, price: Option<u64>) -> TestServer {
    TestServer::start_with(|c| {
        c.declared_experts = experts;
        c.annotators.insert(
            "alice".into(),
            AnnotatorConfig::for_every_expert(stagger_server::auth::hash_key(ALICE_KEY)),
        );
        if let Some(p) = price {
            c.prices.interactive = p;
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn people_label_on_the_annotation_page_and_the_learner_gets_their_actions() {
    let ts = alice_server(
        vec![
            human("cartpole-people", "cartpole", 30_000),
            human("pendulum-people", "pendulum", 30_000),
            human("impatient-people", "cartpole", 1_500),
        ],
        Some(3),
    )
    .await;
    let (_, key) = ts.account("learner", 1_000).await;
    let mut c = ts.client(Some(&key)).await;
    let base = ts.server().http_url();
    let http = reqwest::Client::new();

    // An account key is not an annotator's.
    let r = http
        .get(format!("{base}/v1/human/queue"))
        .bearer_auth(&key)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 401);

    // The learner asks about three states; the request waits for people.
    let states = cartpole_states(3, 5);
    let run = open_run_of(&mut c, "cartpole-people").await;
    let asking = {
        let mut c = c.clone();
        let (run, states) = (run.clone(), states.clone());
        tokio::spawn(async move { annotate(&mut c, &run, "people-1", &states).await })
    };

    let driver = Driver::start();
    let b = browser(&driver).await;
    b.goto(&format!("{base}/annotate?refresh=200"))
        .await
        .unwrap();
    // A wrong key is refused and shows nothing.
    sign_in(&b, "not-an-annotator-key").await;
    let error = text_of(&b, "#sign-in-error").await;
    assert!(error.contains("annotator"), "{error}");
    assert!(!visible(&b, "desk").await);

    sign_in(&b, ALICE_KEY).await;
    let who = text_of(&b, "#who").await;
    assert_eq!(who, "annotator alice");
    assert_eq!(
        js(&b, "return sessionStorage.getItem('stagger.annotate.key');").await,
        json!(ALICE_KEY)
    );
    assert!(!b.current_url().await.unwrap().as_str().contains(ALICE_KEY));

    // Play the person: read each state off the page and press the CartPole expert's action.
    let expert = registry::make_expert("cartpole").unwrap();
    let mut pressed = Vec::new();
    let mut last = None;
    for (i, sent) in states.iter().enumerate() {
        let (id, values) = shown_item(&b, last).await;
        last = Some(id);
        assert_eq!(
            values, *sent,
            "the page shows the state as the learner sent it"
        );
        if i == 0 {
            // The cart and pole are drawn: the canvas is shown and not blank; a discrete action
            // space shows its buttons, not the number fields of a box.
            assert!(visible(&b, "scene").await);
            assert!(visible(&b, "discrete-actions").await);
            assert!(!visible(&b, "box-action").await);
            let inked = js(
                &b,
                r#"const c = document.getElementById('scene');
                   const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                   let n = 0; for (let k = 0; k < d.length; k += 4) if (d[k] < 128) n++;
                   return n;"#,
            )
            .await;
            assert!(inked.as_u64().unwrap() > 500, "{inked}");
            let png = b.screenshot().await.unwrap();
            assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
            let tmp = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("annotate.png");
            std::fs::write(&tmp, &png).unwrap();
            if std::env::var_os("STAGGER_UPDATE_SCREENSHOTS").is_some_and(|v| v == "1") {
                let docs = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/img/annotate.png");
                std::fs::write(docs, &png).unwrap();
            }
            // Not charged while people are still labelling.
            assert_eq!(usage(&mut c, &run).await.spent, 0);
        }
        let action = expert.act(&values).index();
        click(
            &b,
            &format!("#discrete-actions button[data-action=\"{action}\"]"),
        )
        .await;
        pressed.push(action as u32);
    }
    let answer = asking
        .await
        .unwrap()
        .expect("the learner's request completes");
    assert_eq!(discrete(&answer.actions), pressed);
    assert_eq!(answer.charged, 9);
    let u = usage(&mut c, &run).await;
    assert_eq!((u.spent, u.interactive_count), (9, 3));
    // A replay of the same key answers from the ledger; nobody is asked again.
    let again = annotate(&mut c, &run, "people-1", &states).await.unwrap();
    assert!(again.replayed && again.actions == answer.actions);
    assert!(
        http.get(format!("{base}/v1/human/queue"))
            .bearer_auth(ALICE_KEY)
            .send()
            .await
            .unwrap()
            .json::<serde_json::Value>()
            .await
            .unwrap()["items"]
            .as_array()
            .unwrap()
            .is_empty()
    );

    // A box action: the person types a torque; one outside the bounds is refused first.
    let prun = open_run_of(&mut c, "pendulum-people").await;
    let pstate = vec![1.0f32, 0.0, 0.5];
    let asking = {
        let mut c = c.clone();
        let (prun, s) = (prun.clone(), pstate.clone());
        tokio::spawn(async move { annotate(&mut c, &prun, "people-2", &[s]).await })
    };
    let (id, values) = shown_item(&b, last).await;
    assert_eq!(values, pstate);
    assert!(visible(&b, "box-action").await && !visible(&b, "discrete-actions").await);
    let r = http
        .post(format!("{base}/v1/human/items/{id}/label"))
        .bearer_auth(ALICE_KEY)
        .json(&json!({ "action": [5.0] }))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400, "the torque is bounded by 2");
    let input = b
        .find(Locator::Css("#box-inputs input[data-dim=\"0\"]"))
        .await
        .unwrap();
    input.send_keys("-1.25").await.unwrap();
    click(&b, "#box-send").await;
    let answer = asking.await.unwrap().expect("answered");
    assert_eq!(
        answer.actions[0].kind,
        Some(pb::action::Kind::Continuous(pb::ContinuousAction {
            values: vec![-1.25]
        }))
    );
    assert_eq!(usage(&mut c, &prun).await.spent, 3);

    // Nobody answers within the deadline: refused, nothing charged, the state leaves the queue.
    let irun = open_run_of(&mut c, "impatient-people").await;
    let e = annotate(&mut c, &irun, "people-3", &states[..1])
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
    assert!(e.message().contains("nothing was charged"), "{e:?}");
    assert_eq!(usage(&mut c, &irun).await.spent, 0);

    // A request that cannot be paid for is refused before anyone is asked.
    let (_, poor) = ts.account("poor", 2).await;
    let mut p = ts.client(Some(&poor)).await;
    let prun2 = open_run_of(&mut p, "cartpole-people").await;
    let e = annotate(&mut p, &prun2, "poor-1", &states[..1])
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");

    // The dashboard's counters (admin): labels, expired requests, the annotator's work.
    let stats: serde_json::Value = http
        .get(format!("{base}/v1/dashboard/human"))
        .bearer_auth(ts.server().admin_key())
        .answer()
        .await;
    let queue = |name: &str| {
        stats["queues"]
            .as_array()
            .unwrap()
            .iter()
            .find(|q| q["expert"] == name)
            .cloned()
            .unwrap()
    };
    assert_eq!(queue("cartpole-people")["labelled"], json!(3));
    assert_eq!(queue("cartpole-people")["pending"], json!(0));
    assert_eq!(queue("pendulum-people")["labelled"], json!(1));
    assert_eq!(queue("impatient-people")["expired_requests"], json!(1));
    assert_eq!(queue("impatient-people")["pending"], json!(0));
    assert_eq!(stats["annotators"][0]["name"], json!("alice"));
    assert_eq!(stats["annotators"][0]["labels"], json!(4));
    assert_eq!(stats["annotators"][0]["labels_last_minute"], json!(4));
    let r = http
        .get(format!("{base}/v1/dashboard/human"))
        .bearer_auth(&key)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 403, "the counters are the admin's");

    // The same numbers on the dashboard page.
    b.goto(&format!("{base}/dashboard?refresh=300"))
        .await
        .unwrap();
    sign_in(&b, ts.server().admin_key()).await;
    let labels = eventually("alice on the dashboard", || async {
        let v = js(
            &b,
            r#"const tr = document.querySelector('#annotators tr[data-annotator="alice"] td[data-field="labels"]');
               return tr ? tr.dataset.value : null;"#,
        )
        .await;
        v.as_str().map(str::to_owned)
    })
    .await;
    assert_eq!(labels, "4");
    assert!(visible(&b, "human").await);
    b.close().await.unwrap();
}

/// A state that leaves while the person looks at it (another annotator labelled it) is replaced
/// with its actions disarmed for a moment, and every action button names the state it was drawn
/// for, so a click already on its way cannot label a state nobody has seen; a state that still
/// waits is never swapped for another.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_state_is_never_swapped_under_a_pending_click() {
    let ts = alice_server(vec![human("cartpole-people", "cartpole", 30_000)], None).await;
    let (_, key) = ts.account("learner", 1_000).await;
    let mut c = ts.client(Some(&key)).await;
    let base = ts.server().http_url();
    let http = reqwest::Client::new();
    let run = open_run_of(&mut c, "cartpole-people").await;
    let states = cartpole_states(3, 9);
    let asking = {
        let (mut c, run, states) = (c.clone(), run.clone(), states.clone());
        tokio::spawn(async move { annotate(&mut c, &run, "swap-1", &states).await })
    };
    let driver = Driver::start();
    let b = browser(&driver).await;
    b.goto(&format!("{base}/annotate?refresh=100&guard=1500"))
        .await
        .unwrap();
    sign_in(&b, ALICE_KEY).await;
    let (first, _) = shown_item(&b, None).await;
    let armed = || async {
        js(
            &b,
            r#"const b = [...document.querySelectorAll('#discrete-actions button')];
               return { armed: document.getElementById('item').dataset.armed,
                        disabled: b.map(x => x.disabled),
                        items: b.map(x => Number(x.dataset.item)) };"#,
        )
        .await
    };
    let v = armed().await;
    assert_eq!(v["armed"], json!("1"), "{v}");
    assert_eq!(v["items"], json!([first, first]));

    // Someone else labels the shown state: the page moves on, disarmed.
    let label = |id: u64| {
        let (http, base) = (http.clone(), base.clone());
        let admin = ts.server().admin_key().to_owned();
        async move {
            http.post(format!("{base}/v1/human/items/{id}/label"))
                .bearer_auth(admin)
                .json(&json!({ "action": 0 }))
                .send()
                .await
                .unwrap()
                .status()
                .as_u16()
        }
    };
    assert_eq!(label(first).await, 200);
    let (second, _) = shown_item(&b, Some(first)).await;
    let v = armed().await;
    assert_eq!(v["armed"], json!("0"), "{v}");
    assert_eq!(v["disabled"], json!([true, true]));
    assert_eq!(v["items"], json!([second, second]));
    // A click now (one meant for the departed state) labels nothing.
    js(
        &b,
        "document.querySelector('#discrete-actions button[data-action=\"1\"]').click(); return 0;",
    )
    .await;
    let queue: serde_json::Value = http
        .get(format!("{base}/v1/human/queue"))
        .bearer_auth(ALICE_KEY)
        .answer()
        .await;
    assert_eq!(queue["items"].as_array().unwrap().len(), 2);
    // Once armed, the person's own click labels the state shown, and the next one comes armed.
    eventually("the actions armed again", || async {
        (armed().await["armed"] == json!("1")).then_some(())
    })
    .await;
    click(&b, "#discrete-actions button[data-action=\"1\"]").await;
    let (third, _) = shown_item(&b, Some(second)).await;
    assert_eq!(armed().await["armed"], json!("1"));
    click(&b, "#discrete-actions button[data-action=\"1\"]").await;
    let answer = asking.await.unwrap().expect("answered");
    assert_eq!(discrete(&answer.actions), vec![0, 1, 1]);
    assert!(third > second && second > first);
    b.close().await.unwrap();
}

/// The first waiting state of expert `expert` in the queue, once there is one (over HTTP).
async fn waiting_item(http: &reqwest::Client, base: &str, expert: &str) -> u64 {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    loop {
        let queue: serde_json::Value = http
            .get(format!("{base}/v1/human/queue"))
            .bearer_auth(ALICE_KEY)
            .answer()
            .await;
        let found = queue["items"]
            .as_array()
            .unwrap()
            .iter()
            .find(|i| i["expert"] == expert)
            .and_then(|i| i["id"].as_u64());
        if let Some(id) = found {
            return id;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "nothing of {expert} waits: {queue}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_label_of_the_wrong_kind_is_refused_saying_so() {
    let ts = alice_server(
        vec![
            human("cartpole-people", "cartpole", 30_000),
            human("pendulum-people", "pendulum", 30_000),
        ],
        None,
    )
    .await;
    let (_, key) = ts.account("learner", 100).await;
    let mut c = ts.client(Some(&key)).await;
    let base = ts.server().http_url();
    let http = reqwest::Client::new();
    let label = |id: u64, action: serde_json::Value| {
        let (http, base) = (http.clone(), base.clone());
        async move {
            let r = http
                .post(format!("{base}/v1/human/items/{id}/label"))
                .bearer_auth(ALICE_KEY)
                .json(&json!({ "action": action }))
                .send()
                .await
                .unwrap();
            let status = r.status().as_u16();
            (status, r.json::<serde_json::Value>().await.unwrap())
        }
    };

    // Pendulum's torque is a box of one value: a bare number is the wrong kind, not the wrong
    // length (it used to say "wrong length: expected 1 values, got 1").
    let prun = open_run_of(&mut c, "pendulum-people").await;
    let asking = {
        let mut c = c.clone();
        tokio::spawn(async move { annotate(&mut c, &prun, "p-1", &[vec![1.0, 0.0, 0.5]]).await })
    };
    let id = waiting_item(&http, &base, "pendulum-people").await;
    let (status, body) = label(id, json!(1)).await;
    assert_eq!(status, 400, "{body}");
    let message = body["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("wrong kind of action")
            && message.contains("a list of 1 number (it is a box), got a single number")
            && !message.contains("wrong length"),
        "{message}"
    );
    // Still waiting: the right kind is taken.
    let (status, body) = label(id, json!([1.0])).await;
    assert_eq!(status, 200, "{body}");
    let answer = asking.await.unwrap().expect("answered");
    assert_eq!(answer.charged, 1);

    // CartPole's action is discrete: a list, even of one value, is the wrong kind.
    let run = open_run_of(&mut c, "cartpole-people").await;
    let states = cartpole_states(1, 3);
    let asking = {
        let mut c = c.clone();
        tokio::spawn(async move { annotate(&mut c, &run, "c-1", &states).await })
    };
    let id = waiting_item(&http, &base, "cartpole-people").await;
    let (status, body) = label(id, json!([1.0])).await;
    assert_eq!(status, 400, "{body}");
    let message = body["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("wrong kind of action")
            && message.contains("one integer in 0..2 (it is discrete), got a list of 1 number"),
        "{message}"
    );
    let (status, body) = label(id, json!(1)).await;
    assert_eq!(status, 200, "{body}");
    let answer = asking.await.unwrap().expect("answered");
    assert_eq!(discrete(&answer.actions), vec![1]);
}
