//! What the hand-timed core benches share.

use std::time::Instant;

/// Seconds per call of `f`: after one warm-up call, doubling the calls until a round lasts at least
/// `min_seconds`.
pub fn seconds_per_call(min_seconds: f64, mut f: impl FnMut()) -> f64 {
    f();
    let mut iters = 1u64;
    loop {
        let t = Instant::now();
        for _ in 0..iters {
            f();
        }
        let s = t.elapsed().as_secs_f64();
        if s >= min_seconds {
            return s / iters as f64;
        }
        iters *= 2;
    }
}
