//! Prometheus metrics: one process-wide recorder, installed on first use and shared by every server
//! of the process (tests start several), rendered by `GET /metrics`.
//!
//! Names (labels):
//! - `stagger_requests_total` (`transport`, `method`, `code`): requests by outcome (`ok` or an
//!   [`crate::ErrorCategory`] name; for failures that are no service error, gRPC uses the gRPC
//!   code's snake_case name, e.g. `cancelled` for a call the client abandoned).
//! - `stagger_errors_total` (`transport`, `code`): failed requests by error code.
//! - `stagger_request_duration_seconds` (`transport`, `method`): latency histogram.
//! - `stagger_annotations_total` (`kind`): states charged, by `offline` / `interactive`.
//! - `stagger_credits_total` (`kind`): credits charged, by kind.
//! - `stagger_auth_key_lookups_total` (`result`: `live`, `revoked`, `unknown`): ledger reads made
//!   to authenticate an API key; keys answered from the key caches do not count.

use std::sync::OnceLock;
use std::time::Duration;

use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

/// Name of the request counter.
pub const REQUESTS: &str = "stagger_requests_total";
/// Name of the error counter.
pub const ERRORS: &str = "stagger_errors_total";
/// Name of the latency histogram.
pub const DURATION: &str = "stagger_request_duration_seconds";
/// Name of the charged-states counter.
pub const ANNOTATIONS: &str = "stagger_annotations_total";
/// Name of the charged-credits counter.
pub const CREDITS: &str = "stagger_credits_total";
/// Name of the counter of ledger reads made to authenticate a key.
pub const KEY_LOOKUPS: &str = "stagger_auth_key_lookups_total";

/// Upper bounds of the latency histogram, in seconds (explicit, so it renders as a histogram and
/// not as a summary).
pub const LATENCY_BUCKETS: [f64; 16] = [
    0.000_1, 0.000_25, 0.000_5, 0.001, 0.002_5, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
    5.0, 10.0,
];

/// How often histogram samples are folded into buckets between scrapes (bounds memory under load).
const UPKEEP_EVERY: Duration = Duration::from_secs(5);

static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();

/// The process-wide handle; installs the recorder the first time. If another global recorder was
/// installed first (by an embedding program), ours is built uninstalled and renders only its
/// descriptions, and a warning says so.
pub fn handle() -> &'static PrometheusHandle {
    HANDLE.get_or_init(|| {
        let builder = PrometheusBuilder::new()
            .set_buckets_for_metric(Matcher::Full(DURATION.to_owned()), &LATENCY_BUCKETS)
            .expect("the latency buckets are a non-empty constant");
        let recorder = builder.build_recorder();
        let handle = recorder.handle();
        if let Err(e) = metrics::set_global_recorder(recorder) {
            tracing::warn!(error = %e, "a metrics recorder was already installed; /metrics will be empty");
        }
        describe();
        let upkeep = handle.clone();
        let spawned = std::thread::Builder::new()
            .name("metrics-upkeep".into())
            .spawn(move || {
                loop {
                    std::thread::sleep(UPKEEP_EVERY);
                    upkeep.run_upkeep();
                }
            });
        if let Err(e) = spawned {
            tracing::warn!(error = %e, "cannot start the metrics upkeep thread");
        }
        handle
    })
}

/// Installs the recorder now (idempotent), so that metrics recorded before the first scrape count.
pub fn init() {
    let _ = handle();
}

/// The current metrics in Prometheus text format.
pub fn render() -> String {
    handle().render()
}

fn describe() {
    metrics::describe_counter!(REQUESTS, "Requests by transport, method and outcome code.");
    metrics::describe_counter!(ERRORS, "Failed requests by transport and error code.");
    metrics::describe_histogram!(
        DURATION,
        metrics::Unit::Seconds,
        "Request latency by transport and method."
    );
    metrics::describe_counter!(ANNOTATIONS, "Annotated states charged, by kind.");
    metrics::describe_counter!(CREDITS, "Credits charged, by kind.");
    metrics::describe_counter!(
        KEY_LOOKUPS,
        "Ledger reads made to authenticate an API key, by result (live, revoked, unknown)."
    );
}

/// Records one finished request: the request counter, the latency, and the error counter when
/// `code` is not `"ok"`. `method` is a static name (gRPC) or an owned one (HTTP's route templates); a static one is
/// never copied.
pub fn record_request(
    transport: &'static str,
    method: impl Into<metrics::SharedString>,
    code: &'static str,
    secs: f64,
) {
    let method = method.into();
    metrics::histogram!(DURATION, "transport" => transport, "method" => method.clone())
        .record(secs);
    metrics::counter!(REQUESTS, "transport" => transport, "method" => method, "code" => code)
        .increment(1);
    if code != "ok" {
        metrics::counter!(ERRORS, "transport" => transport, "code" => code).increment(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_render_as_counters_and_a_histogram() {
        init();
        let method = "GET /unit-test/metrics".to_owned();
        record_request("http", method.clone(), "ok", 0.002);
        record_request("http", method, "not_found", 0.02);
        let text = render();
        let line = |needle: &str| {
            text.lines()
                .find(|l| l.starts_with(needle))
                .unwrap_or_else(|| panic!("no line {needle} in\n{text}"))
                .to_owned()
        };
        let ok = line(
            r#"stagger_requests_total{transport="http",method="GET /unit-test/metrics",code="ok"}"#,
        );
        assert!(ok.ends_with(" 1"), "{ok}");
        let count = line(
            r#"stagger_request_duration_seconds_count{transport="http",method="GET /unit-test/metrics"}"#,
        );
        assert!(count.ends_with(" 2"), "{count}");
        // 0.002 s falls in the 0.0025 bucket, 0.02 s only from 0.025 on.
        let b = line(
            r#"stagger_request_duration_seconds_bucket{transport="http",method="GET /unit-test/metrics",le="0.0025"}"#,
        );
        assert!(b.ends_with(" 1"), "{b}");
        assert!(text.contains("# TYPE stagger_request_duration_seconds histogram"));
        assert!(text.contains(r#"stagger_errors_total{transport="http",code="not_found"}"#));
    }
}
