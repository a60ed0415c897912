//! What a run costs the machine: its wall time and the process's peak resident memory (Linux:
//! `VmHWM` of `/proc/self/status`, reset between runs through `/proc/self/clear_refs`).

use std::time::Instant;

use serde::{Deserialize, Serialize};

/// Wall time and peak memory of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunCost {
    /// Wall time of the run, in seconds.
    pub wall_seconds: f64,
    /// Peak resident memory of the process during the run, in bytes: only when runs go one at a
    /// time (otherwise the process's peak mixes runs) and the system reports it.
    pub peak_rss_bytes: Option<u64>,
}

/// Measures one run: [`Meter::start`] before, [`Meter::finish`] after.
pub struct Meter {
    started: Instant,
    peak: bool,
}

impl Meter {
    /// Starts measuring; with `peak`, resets the process's peak memory to its current size first
    /// (so the reading after is this run's peak).
    pub fn start(peak: bool) -> Self {
        let peak = peak && reset_peak();
        Self {
            started: Instant::now(),
            peak,
        }
    }

    /// The run's cost.
    pub fn finish(self) -> RunCost {
        RunCost {
            wall_seconds: self.started.elapsed().as_secs_f64(),
            peak_rss_bytes: if self.peak { peak_rss_bytes() } else { None },
        }
    }
}

/// Resets the peak resident memory of the process to its current size; false when the system
/// does not allow it.
fn reset_peak() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The process's peak resident memory since the start or the last reset.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_that_allocates_has_a_higher_peak_than_one_that_does_not() {
        if !cfg!(target_os = "linux") {
            return;
        }
        let quiet = Meter::start(true);
        let q = quiet.finish();
        let loud = Meter::start(true);
        let v = vec![1u8; 256 << 20];
        std::hint::black_box(&v);
        drop(v);
        let l = loud.finish();
        let (q, l) = (q.peak_rss_bytes.unwrap(), l.peak_rss_bytes.unwrap());
        assert!(l >= q + (200 << 20), "quiet {q}, loud {l}");
        assert!(Meter::start(false).finish().peak_rss_bytes.is_none());
    }
}
