//! What the browser tests share: Debian's `chromedriver` on a free loopback port, a headless
//! Chromium session over WebDriver (`fantoccini`, plain HTTP), and small page helpers.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::{Client as Browser, ClientBuilder, Locator};
use serde_json::json;

/// Debian's chromium-driver.
pub const CHROMEDRIVER: &str = "chromedriver";
/// Debian's chromium.
pub const CHROMIUM: &str = "/usr/bin/chromium";

/// A chromedriver process on a free loopback port, killed on drop.
pub struct Driver {
    child: Child,
    url: String,
}

impl Driver {
    /// Starts chromedriver on a free port.
    pub fn start() -> Self {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let child = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "cannot start {CHROMEDRIVER} ({e}): the browser test needs Debian's chromium \
                     and chromium-driver; run scripts/browser-env (scripts/test does)"
                )
            });
        Self {
            child,
            url: format!("http://127.0.0.1:{port}"),
        }
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A headless Chromium session on `driver` (retried while chromedriver starts listening).
pub async fn browser(driver: &Driver) -> Browser {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": CHROMIUM,
            "args": [
                "--headless=new", "--no-sandbox", "--disable-gpu",
                "--disable-background-networking", "--disable-component-update",
                "--disable-dev-shm-usage", "--window-size=1400,1100", "--lang=en-US",
            ],
        }),
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        match ClientBuilder::new(connector)
            .capabilities(caps.clone())
            .connect(&driver.url)
            .await
        {
            Ok(b) => return b,
            Err(e) if Instant::now() < deadline => {
                let _ = e;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => panic!("no browser session on {}: {e}", driver.url),
        }
    }
}

/// Waits up to 15 s for `check` to return Some.
pub async fn eventually<T, F, Fut>(what: &str, mut check: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if let Some(v) = check().await {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Runs a script in the page and returns its JSON result.
pub async fn js(b: &Browser, script: &str) -> serde_json::Value {
    b.execute(script, vec![]).await.expect("script runs")
}

/// Types `key` into the sign-in form and submits it.
pub async fn sign_in(b: &Browser, key: &str) {
    let input = b.find(Locator::Css("#key")).await.expect("key input");
    input.clear().await.unwrap();
    input.send_keys(key).await.unwrap();
    click(b, "#sign-in-button").await;
}

/// Clicks the element of `css`.
pub async fn click(b: &Browser, css: &str) {
    b.find(Locator::Css(css))
        .await
        .unwrap_or_else(|e| panic!("no {css}: {e}"))
        .click()
        .await
        .unwrap_or_else(|e| panic!("cannot click {css}: {e}"));
}

/// Whether the element with id `id` is rendered (not hidden by its attribute, a style, or a
/// hidden parent).
pub async fn visible(b: &Browser, id: &str) -> bool {
    js(
        b,
        &format!("return document.getElementById('{id}').getClientRects().length > 0;"),
    )
    .await
    .as_bool()
    .unwrap()
}

/// The text of the element of `css` once it has some (waits up to 15 s).
pub async fn text_of(b: &Browser, css: &str) -> String {
    eventually(&format!("text in {css}"), || async {
        let t = b.find(Locator::Css(css)).await.ok()?.text().await.ok()?;
        (!t.is_empty()).then_some(t)
    })
    .await
}
