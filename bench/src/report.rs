//! The outcome of one invocation: throughput, latency, errors by status and the usage check, as
//! text for people or as JSON (`--json`).

use std::fmt::Write as _;

use serde::Serialize;

use crate::load::{Kind, LoadResult};
use crate::options::Transport;
use crate::usage::UsageCheck;

/// What one invocation measured and checked.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The server.
    pub url: String,
    /// How the clients reached it.
    pub transport: Transport,
    /// What the requests asked for.
    pub kind: Kind,
    /// The run charged.
    pub run_id: String,
    /// Its expert.
    pub expert: String,
    /// Concurrent clients.
    pub clients: usize,
    /// States (or episodes) per request.
    pub batch: usize,
    /// Throughput, latency, errors.
    pub load: LoadResult,
    /// The run's usage before and after, against what was received.
    pub usage: UsageCheck,
}

impl Report {
    /// True when the server's usage grew by exactly the labels received.
    pub fn passed(&self) -> bool {
        self.usage.passed()
    }

    /// The report as one JSON object (with `passed`).
    pub fn json(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).expect("a report serializes");
        v["passed"] = serde_json::Value::Bool(self.passed());
        v["requests_per_sec"] = finite(self.load.requests_per_sec());
        v["labels_per_sec"] = finite(self.load.labels_per_sec());
        v
    }

    /// The report for people, several lines.
    pub fn text(&self) -> String {
        let l = &self.load;
        let mut s = String::new();
        let kind = match self.kind {
            Kind::Interactive => "states per request",
            Kind::Offline => "episodes per request",
        };
        let _ = writeln!(
            s,
            "{} {} run {} (expert {}), {} clients, {} {kind}, {:.2} s",
            self.transport.name(),
            self.url,
            self.run_id,
            self.expert,
            self.clients,
            self.batch,
            l.elapsed_secs
        );
        let _ = writeln!(
            s,
            "requests    {} sent, {} answered, {} failed; {:.1} requests/s, {:.1} labels/s",
            l.requests,
            l.answered,
            l.failed(),
            l.requests_per_sec(),
            l.labels_per_sec()
        );
        let t = &l.latency;
        let _ = writeln!(
            s,
            "latency ms  p50 {:.2}  p90 {:.2}  p99 {:.2}  max {:.2}  (mean {:.2}, answered requests)",
            t.p50_ms, t.p90_ms, t.p99_ms, t.max_ms, t.mean_ms
        );
        if l.errors.is_empty() {
            let _ = writeln!(s, "errors      none");
        } else {
            let _ = writeln!(s, "errors by status:");
            for (group, e) in &l.errors {
                let _ = writeln!(s, "  {group:<40} {:>10}  e.g. {}", e.count, e.example);
            }
        }
        if l.replayed > 0 {
            let _ = writeln!(
                s,
                "replays     {} answers were replays (every key was new: the server replayed anyway)",
                l.replayed
            );
        }
        let u = &self.usage;
        let _ = writeln!(
            s,
            "received    {} interactive labels, {} offline labels, {} credits charged",
            u.received.interactive, u.received.offline, u.received.charged
        );
        if u.passed() {
            let _ = writeln!(
                s,
                "usage       OK: the run's usage grew by exactly that (spent {} -> {})",
                u.before.spent, u.after.spent
            );
        } else {
            let _ = writeln!(
                s,
                "usage       MISMATCH: the run's usage did not grow by the labels received"
            );
            for m in &u.mismatches {
                let _ = writeln!(s, "  {m}");
            }
        }
        s
    }
}

fn finite(x: f64) -> serde_json::Value {
    serde_json::Number::from_f64(x).map_or(serde_json::Value::Null, serde_json::Value::Number)
}
