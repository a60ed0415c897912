//! The dashboard page in a real browser: headless Chromium driven over WebDriver (Debian's
//! `chromium` and `chromium-driver`, installed by `scripts/browser-env`) against a real server with
//! real spending. Signs in, checks the numbers against the ledger, watches them change while
//! states are bought, pages the ledger entries, and is refused with a wrong key. The test saves a
//! screenshot (`dashboard.png` in cargo's temporary directory; `STAGGER_UPDATE_SCREENSHOTS=1` also
//! writes `docs/img/dashboard.png`, the one the README shows).

use fantoccini::{Client as Browser, Locator};
use futures::StreamExt;
use serde_json::json;
use stagger_proto::v1 as pb;

use crate::browser::{Driver, browser, click, eventually, js, sign_in, text_of, visible};
use crate::harness::{Client, TestServer, annotate, cartpole_states, usage};

/// The `data-value` numbers of the account row `account`, by field.
async fn account_row(b: &Browser, account: &str) -> Option<serde_json::Value> {
    let v = js(
        b,
        &format!(
            r#"const tr = document.querySelector('#accounts tr[data-account="{account}"]');
               if (!tr) return null;
               const out = {{}};
               for (const td of tr.querySelectorAll('td[data-field]'))
                   out[td.dataset.field] = td.dataset.value !== undefined && td.dataset.value !== ''
                       ? Number(td.dataset.value) : td.textContent;
               out.text = tr.textContent;
               return out;"#
        ),
    )
    .await;
    (!v.is_null()).then_some(v)
}

/// The entry ids shown in the entries table, top to bottom.
async fn shown_entries(b: &Browser) -> Vec<u64> {
    let v = js(
        b,
        "return [...document.querySelectorAll('#entries tbody tr')].map(tr => Number(tr.dataset.entry));",
    )
    .await;
    serde_json::from_value(v).unwrap()
}

/// Opens a run of the cartpole expert labelled `label`.
async fn open_run(c: &mut Client, label: &str) -> String {
    c.open_run(pb::OpenRunRequest {
        expert: "cartpole".into(),
        environment: String::new(),
        budget_cap: None,
        label: label.into(),
    })
    .await
    .unwrap()
    .into_inner()
    .run_id
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_page_shows_the_ledger_live_in_a_browser() {
    let ts = TestServer::start().await;
    let (alice, alice_key) = ts.account("alice", 10_000).await;
    let (bob, bob_key) = ts.account("bob", 500).await;
    let mut c = ts.client(Some(&alice_key)).await;
    let run = open_run(&mut c, "browser").await;
    // Twelve entries of 1..=12 states each: 78 interactive states.
    let states = cartpole_states(100, 3);
    for i in 0..12 {
        annotate(&mut c, &run, &format!("b-{i}"), &states[..=i])
            .await
            .unwrap();
    }
    let mut demo = c
        .demonstrate(crate::harness::demo_request(&run, "demo-1", 1, 5))
        .await
        .unwrap()
        .into_inner();
    while let Some(t) = demo.next().await {
        t.unwrap();
    }
    let mut bob_client = ts.client(Some(&bob_key)).await;
    let bob_run = open_run(&mut bob_client, "bob's").await;
    annotate(&mut bob_client, &bob_run, "bob-1", &states[..7])
        .await
        .unwrap();

    let driver = Driver::start();
    let b = browser(&driver).await;
    let page = format!("{}/dashboard?refresh=300&entries=5", ts.server().http_url());
    b.goto(&page).await.unwrap();

    // A wrong key is refused and shows nothing.
    sign_in(&b, "sk_not_a_key").await;
    let refused = text_of(&b, "#sign-in-error").await;
    assert!(refused.contains("refused"), "{refused}");
    assert!(!visible(&b, "board").await);
    assert_eq!(
        js(
            &b,
            "return document.querySelectorAll('#accounts tbody tr').length;"
        )
        .await,
        json!(0)
    );

    // Alice's key: her account only, with the ledger's numbers.
    sign_in(&b, &alice_key).await;
    let row = eventually("alice's row", || account_row(&b, &alice)).await;
    let u = usage(&mut c, "").await;
    assert_eq!(row["budget"], json!(u.budget));
    assert_eq!(row["spent"], json!(u.spent));
    assert_eq!(row["remaining"], json!(u.remaining));
    assert_eq!(row["offline_count"], json!(u.offline_count));
    assert_eq!(row["interactive_count"], json!(78));
    assert_eq!(row["interactive_cost"], json!(u.interactive_cost));
    assert_eq!(row["run_count"], json!(1));
    assert!(row["offline_count"].as_u64().unwrap() > 0);
    assert!(account_row(&b, &bob).await.is_none(), "alice sees bob");
    // The key is in the tab's session storage and in no URL.
    let url = b.current_url().await.unwrap();
    assert!(!url.as_str().contains(&alice_key), "{url}");
    assert_eq!(
        js(
            &b,
            "return sessionStorage.getItem('stagger.dashboard.key');"
        )
        .await,
        json!(alice_key)
    );
    // The run row and the chart.
    // (The runs load after the accounts: wait for the row.)
    let run_spent = eventually("the run's row", || async {
        js(
            &b,
            &format!(
                r#"const tr = document.querySelector('#runs tr[data-run="{run}"]');
                   return tr ? Number(tr.querySelector('td[data-field=spent]').dataset.value) : null;"#
            ),
        )
        .await
        .as_u64()
    })
    .await;
    assert_eq!(run_spent, usage(&mut c, &run).await.spent);
    let chart = eventually("the chart", || async {
        let v = js(
            &b,
            "const d = document.getElementById('chart'); \
             return d.querySelector('canvas') ? Number(d.dataset.total) : null;",
        )
        .await;
        v.as_u64()
    })
    .await;
    assert_eq!(chart, u.spent, "the chart's last cumulative point");

    // The latest entries, newest first, five per page, equal the ledger's.
    let ledger = ts
        .server()
        .service()
        .ledger()
        .entries(&run, 0, 1000)
        .await
        .unwrap();
    assert_eq!(ledger.len(), 13);
    let mut newest: Vec<u64> = ledger.iter().rev().map(|e| e.entry_id).collect();
    let first = eventually("the newest entries", || async {
        let shown = shown_entries(&b).await;
        (shown.len() == 5).then_some(shown)
    })
    .await;
    assert_eq!(first, newest[..5]);
    click(&b, "#entries-older").await;
    let second = eventually("the older page", || async {
        let shown = shown_entries(&b).await;
        (shown.first() != first.first()).then_some(shown)
    })
    .await;
    assert_eq!(second, newest[5..10]);
    click(&b, "#entries-older").await;
    let third = eventually("the oldest page", || async {
        let shown = shown_entries(&b).await;
        (shown.len() == 3).then_some(shown)
    })
    .await;
    assert_eq!(third, newest[10..]);
    assert_eq!(
        js(
            &b,
            "return document.getElementById('entries-older').disabled;"
        )
        .await,
        json!(true)
    );
    click(&b, "#entries-newer").await;
    click(&b, "#entries-newer").await;
    eventually("back to the newest page", || async {
        (shown_entries(&b).await == first).then_some(())
    })
    .await;

    // Spending while the page is open: the numbers follow.
    for i in 0..4 {
        annotate(&mut c, &run, &format!("live-{i}"), &states[20..30])
            .await
            .unwrap();
    }
    let after = usage(&mut c, "").await;
    assert_eq!(after.spent, u.spent + 40 * after_price(&ts, &run).await);
    let row = eventually("the new spending", || async {
        let r = account_row(&b, &alice).await?;
        (r["spent"] == json!(after.spent)).then_some(r)
    })
    .await;
    assert_eq!(row["remaining"], json!(after.remaining));
    assert_eq!(row["interactive_count"], json!(78 + 40));
    newest = ts
        .server()
        .service()
        .ledger()
        .entries(&run, 0, 1000)
        .await
        .unwrap()
        .iter()
        .rev()
        .map(|e| e.entry_id)
        .collect();
    eventually("the new entries on top", || async {
        (shown_entries(&b).await == newest[..5]).then_some(())
    })
    .await;
    eventually("the chart's new total", || async {
        let v = js(
            &b,
            "return Number(document.getElementById('chart').dataset.total);",
        )
        .await;
        (v == json!(after.spent)).then_some(())
    })
    .await;

    // The screenshot of a populated page.
    let png = b.screenshot().await.unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "a PNG");
    let (w, h) = (
        u32::from_be_bytes(png[16..20].try_into().unwrap()),
        u32::from_be_bytes(png[20..24].try_into().unwrap()),
    );
    assert!(w >= 800 && h >= 600, "{w}x{h}");
    let tmp = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    std::fs::write(&tmp, &png).unwrap();
    if std::env::var_os("STAGGER_UPDATE_SCREENSHOTS").is_some_and(|v| v == "1") {
        let docs = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/img/dashboard.png");
        std::fs::write(docs, &png).unwrap();
    }

    // Sign out, then the admin key sees both accounts.
    click(&b, "#sign-out").await;
    assert!(visible(&b, "sign-in").await);
    assert_eq!(
        js(
            &b,
            "return sessionStorage.getItem('stagger.dashboard.key');"
        )
        .await,
        json!(null)
    );
    sign_in(&b, ts.server().admin_key()).await;
    let bob_row = eventually("bob's row for the admin", || account_row(&b, &bob)).await;
    assert_eq!(bob_row["spent"], json!(7));
    assert!(account_row(&b, &alice).await.is_some());
    let who = b
        .find(Locator::Css("#who"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(who.contains("admin"), "{who}");

    b.close().await.unwrap();
}

/// The interactive price of `run`.
async fn after_price(ts: &TestServer, run: &str) -> u64 {
    ts.server()
        .service()
        .ledger()
        .run(run)
        .await
        .unwrap()
        .unwrap()
        .interactive_price
}
