//! Latency of answered requests: a histogram per client (HdrHistogram, microseconds, three
//! significant digits, so percentiles are exact to 0.1 % and memory does not grow with the run),
//! merged at the end into a [`LatencySummary`] of count, mean, p50, p90, p99 and max.

use std::time::Duration;

use hdrhistogram::Histogram;
use serde::Serialize;

/// Recorded latencies of one client, or of several merged.
#[derive(Debug, Clone)]
pub struct Latency {
    hist: Histogram<u64>,
}

impl Default for Latency {
    fn default() -> Self {
        Self::new()
    }
}

impl Latency {
    /// An empty recorder (1 us to about an hour; longer values are clamped to the top).
    pub fn new() -> Self {
        Self {
            hist: Histogram::new_with_bounds(1, 3_600_000_000, 3).expect("valid histogram bounds"),
        }
    }

    /// Records one request that took `d`.
    pub fn record(&mut self, d: Duration) {
        let us = u64::try_from(d.as_micros()).unwrap_or(u64::MAX).max(1);
        self.hist.saturating_record(us);
    }

    /// Adds another recorder's values.
    pub fn merge(&mut self, other: &Latency) {
        self.hist
            .add(&other.hist)
            .expect("histograms of the same bounds merge");
    }

    /// Number of recorded requests.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// The summary of the recorded values.
    pub fn summary(&self) -> LatencySummary {
        let ms = |us: u64| us as f64 / 1000.0;
        if self.hist.is_empty() {
            return LatencySummary::default();
        }
        LatencySummary {
            count: self.hist.len(),
            mean_ms: self.hist.mean() / 1000.0,
            p50_ms: ms(self.hist.value_at_quantile(0.50)),
            p90_ms: ms(self.hist.value_at_quantile(0.90)),
            p99_ms: ms(self.hist.value_at_quantile(0.99)),
            max_ms: ms(self.hist.max()),
        }
    }
}

/// Latency percentiles in milliseconds (all zero when nothing was recorded).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Requests recorded.
    pub count: u64,
    /// Mean.
    pub mean_ms: f64,
    /// Median.
    pub p50_ms: f64,
    /// 90th percentile.
    pub p90_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Largest value.
    pub max_ms: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= b * 0.002 + 0.001
    }

    #[test]
    fn percentiles_of_a_known_distribution() {
        // 1..=1000 ms, one request each.
        let mut l = Latency::new();
        for ms in 1..=1000u64 {
            l.record(Duration::from_millis(ms));
        }
        let s = l.summary();
        assert_eq!(s.count, 1000);
        assert!(close(s.p50_ms, 500.0), "p50 {}", s.p50_ms);
        assert!(close(s.p90_ms, 900.0), "p90 {}", s.p90_ms);
        assert!(close(s.p99_ms, 990.0), "p99 {}", s.p99_ms);
        assert!(close(s.max_ms, 1000.0), "max {}", s.max_ms);
        assert!(close(s.mean_ms, 500.5), "mean {}", s.mean_ms);
    }

    #[test]
    fn merged_recorders_equal_one_recorder() {
        let (mut a, mut b, mut all) = (Latency::new(), Latency::new(), Latency::new());
        for us in 1..=5000u64 {
            let d = Duration::from_micros(us * 7 % 4001 + 1);
            if us % 3 == 0 { &mut a } else { &mut b }.record(d);
            all.record(d);
        }
        a.merge(&b);
        assert_eq!(a.summary(), all.summary());
        assert_eq!(a.count(), 5000);
    }

    #[test]
    fn a_slow_outlier_shows_in_max_and_not_in_the_median() {
        let mut l = Latency::new();
        for _ in 0..999 {
            l.record(Duration::from_micros(200));
        }
        l.record(Duration::from_secs(2));
        let s = l.summary();
        assert!(close(s.p50_ms, 0.2), "p50 {}", s.p50_ms);
        assert!(close(s.p99_ms, 0.2), "p99 {}", s.p99_ms);
        assert!(close(s.max_ms, 2000.0), "max {}", s.max_ms);
    }

    #[test]
    fn empty_and_sub_microsecond() {
        assert_eq!(Latency::new().summary(), LatencySummary::default());
        let mut l = Latency::new();
        l.record(Duration::from_nanos(10));
        assert_eq!(l.summary().count, 1);
        assert!(close(l.summary().max_ms, 0.001));
    }
}
