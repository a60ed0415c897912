//! The open-file budget of the process: how many connections the listeners may hold.
//!
//! Every open connection holds one file descriptor, and so does refusing one over the cap (it is
//! accepted, then closed). A cap above what the open-file limit leaves free means that, before the
//! cap is reached, `accept` fails with EMFILE: the refused client then waits in the listen backlog
//! until its own timeout instead of learning at once, and the ledger or a worker pipe may fail to
//! open a file. So at start, before the listeners accept anything, [`fit`]:
//!
//! 1. counts the **reserve**, the descriptors the process needs besides connections
//!    ([`Reserve::total`]):
//!    - the descriptors open now (standard streams, the runtime, the two listeners, the ledger's
//!      files with SQLite's WAL, shared memory and lock file, anything inherited);
//!    - [`HEADROOM`] (32) for what opens later: a refused connection for an instant on each
//!      listener, SQLite's temporary files, log files, name lookups;
//!    - on a PostgreSQL ledger, its pool and its claims connection (16 + 1);
//!    - [`PER_WORKER_EXPERT`] (2) per expert worker (its channel, and one while it reconnects);
//!    - [`PER_BRIDGE_WORKER`] (4: three pipes and a spare) per environment-bridge worker the
//!      server can hold: for each bridged environment some served expert can demonstrate in, one
//!      idle worker per core, plus one per rollout running at once (`limits.max_rollouts`);
//! 2. raises the soft limit toward the hard limit, as far as `listeners * max_connections +
//!    reserve` needs (never lowering it, never above the hard limit);
//! 3. clamps the cap of each listener to `(soft limit - reserve) / listeners` when
//!    `network.max_connections` is more than that, logging the figures. A limit that leaves no
//!    connection at all stops the start with an error.
//!
//! With the caps fitted, a client over a cap is refused at once whatever the limit; EMFILE is left
//! to descriptors nobody foresaw (a limit lowered under the running process, say), where the
//! accept loops back off (`super::accept`).

/// Descriptors kept for what the server opens after start besides connections.
pub const HEADROOM: u64 = 32;
/// Descriptors kept per expert worker.
pub const PER_WORKER_EXPERT: u64 = 2;
/// Descriptors kept per environment-bridge worker process.
pub const PER_BRIDGE_WORKER: u64 = 4;

/// What the process needs besides connections, by source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Reserve {
    /// Descriptors open when the caps are fitted.
    pub open: u64,
    /// Connections of a PostgreSQL ledger (0 for SQLite, whose files are open already).
    pub ledger_connections: u64,
    /// Expert workers in the catalogue.
    pub worker_experts: u64,
    /// Environment-bridge workers the server can hold at once.
    pub bridge_workers: u64,
}

impl Reserve {
    /// The descriptors to keep free of connections.
    pub fn total(&self) -> u64 {
        self.open
            .saturating_add(HEADROOM)
            .saturating_add(self.ledger_connections)
            .saturating_add(PER_WORKER_EXPERT.saturating_mul(self.worker_experts))
            .saturating_add(PER_BRIDGE_WORKER.saturating_mul(self.bridge_workers))
    }
}

/// The soft limit to ask for: what `listeners` caps of `max_connections` and the reserve need,
/// never below the current soft limit nor above the hard one.
pub fn wanted_soft_limit(
    soft: u64,
    hard: u64,
    max_connections: usize,
    listeners: usize,
    reserve: u64,
) -> u64 {
    let needed = (max_connections as u64)
        .saturating_mul(listeners as u64)
        .saturating_add(reserve);
    needed.min(hard).max(soft)
}

/// The cap of each of `listeners` listeners under a soft limit of `soft`: `max_connections`, or
/// less when that does not fit. `None` when the limit leaves no connection at all.
pub fn fitted_cap(
    max_connections: usize,
    listeners: usize,
    soft: u64,
    reserve: u64,
) -> Option<usize> {
    let fits = soft.saturating_sub(reserve) / (listeners.max(1) as u64);
    let cap = (max_connections as u64).min(fits);
    (cap > 0).then_some(cap as usize)
}

/// The figures of a fit, as logged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fit {
    /// The configured cap (`network.max_connections`).
    pub configured: usize,
    /// The cap of each listener.
    pub per_listener: usize,
    /// The soft limit at start.
    pub soft_before: u64,
    /// The soft limit now (raised when it could be).
    pub soft: u64,
    /// The hard limit.
    pub hard: u64,
    /// The reserve.
    pub reserve: Reserve,
}

/// Why the caps cannot be fitted.
#[derive(Debug, Clone, thiserror::Error)]
#[error(
    "the open-file limit ({soft}, hard {hard}) leaves no descriptor for connections: the server \
     keeps {reserve} for itself (see network.max_connections); raise `ulimit -n`"
)]
pub struct NoDescriptors {
    /// The soft limit.
    pub soft: u64,
    /// The hard limit.
    pub hard: u64,
    /// The reserve.
    pub reserve: u64,
}

/// Descriptors open in this process now, where the system tells it (`None` elsewhere).
pub fn open_descriptors() -> Option<u64> {
    for dir in ["/proc/self/fd", "/dev/fd"] {
        if let Ok(entries) = std::fs::read_dir(dir) {
            // The directory being read is one of them.
            return Some((entries.count() as u64).saturating_sub(1));
        }
    }
    None
}

/// The soft and hard open-file limits (`None` where the system has none).
pub fn file_limits() -> Option<(u64, u64)> {
    let nofile = rlimit::Resource::NOFILE;
    if !nofile.is_supported() {
        return None;
    }
    nofile.get().ok()
}

/// Raises the soft limit as far as the caps need and the hard limit allows, then fits the cap of
/// each of `listeners` listeners (see the module's rule), logging the figures. `reserve.open` is
/// filled in here. Without limits to read (not a Unix system) the caps are left as configured.
pub fn fit(
    max_connections: usize,
    listeners: usize,
    mut reserve: Reserve,
) -> Result<Fit, NoDescriptors> {
    reserve.open = open_descriptors().unwrap_or(0);
    let Some((soft_before, hard)) = file_limits() else {
        return Ok(Fit {
            configured: max_connections,
            per_listener: max_connections,
            soft_before: u64::MAX,
            soft: u64::MAX,
            hard: u64::MAX,
            reserve,
        });
    };
    let total = reserve.total();
    let needed = (max_connections as u64)
        .saturating_mul(listeners as u64)
        .saturating_add(total);
    let wanted = wanted_soft_limit(soft_before, hard, max_connections, listeners, total);
    let mut soft = soft_before;
    if wanted > soft_before {
        match rlimit::Resource::NOFILE.set(wanted, hard) {
            Ok(()) => soft = file_limits().map_or(wanted, |(s, _)| s),
            Err(e) => tracing::warn!(
                soft_limit = soft_before,
                hard_limit = hard,
                wanted,
                error = %e,
                "could not raise the open-file limit"
            ),
        }
    }
    let per_listener =
        fitted_cap(max_connections, listeners, soft, total).ok_or(NoDescriptors {
            soft,
            hard,
            reserve: total,
        })?;
    let fit = Fit {
        configured: max_connections,
        per_listener,
        soft_before,
        soft,
        hard,
        reserve,
    };
    if per_listener < max_connections {
        tracing::warn!(
            max_connections,
            per_listener,
            soft_limit = soft,
            soft_limit_at_start = soft_before,
            hard_limit = hard,
            needed,
            reserve = total,
            open = reserve.open,
            ledger_connections = reserve.ledger_connections,
            worker_experts = reserve.worker_experts,
            bridge_workers = reserve.bridge_workers,
            "network.max_connections lowered to fit the open-file limit (each listener's cap is \
             (soft limit - reserve) / {listeners}); raise the hard limit to `needed` to keep it"
        );
    } else {
        tracing::info!(
            max_connections,
            soft_limit = soft,
            soft_limit_at_start = soft_before,
            hard_limit = hard,
            needed,
            reserve = total,
            "the connection caps fit the open-file limit"
        );
    }
    Ok(fit)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reserve_adds_its_sources() {
        let r = Reserve {
            open: 20,
            ledger_connections: 17,
            worker_experts: 3,
            bridge_workers: 5,
        };
        assert_eq!(r.total(), 20 + HEADROOM + 17 + 3 * 2 + 5 * 4);
        assert_eq!(Reserve::default().total(), HEADROOM);
    }

    #[test]
    fn the_caps_are_clamped_to_what_the_limit_leaves() {
        // The default of 400 per listener under a soft limit of 256 (common in containers).
        let reserve = Reserve {
            open: 20,
            ..Reserve::default()
        }
        .total();
        assert_eq!(reserve, 52);
        assert_eq!(fitted_cap(400, 2, 256, reserve), Some(102));
        // Both listeners at their cap, and the reserve, fit the limit.
        assert!(2 * 102 + reserve <= 256);
        // The documented default under 1024 fits as configured.
        assert_eq!(fitted_cap(400, 2, 1024, reserve), Some(400));
        // A smaller configured cap is kept.
        assert_eq!(fitted_cap(50, 2, 256, reserve), Some(50));
        // An odd remainder rounds down.
        assert_eq!(fitted_cap(400, 2, 255, reserve), Some(101));
        // Nothing left: no cap at all.
        assert_eq!(fitted_cap(400, 2, 53, reserve), None);
        assert_eq!(fitted_cap(400, 2, 10, reserve), None);
        assert_eq!(fitted_cap(400, 2, 54, reserve), Some(1));
    }

    #[test]
    fn the_soft_limit_is_raised_as_far_as_needed_and_allowed() {
        // Room under the hard limit: as much as the caps need.
        assert_eq!(wanted_soft_limit(256, 4096, 400, 2, 52), 852);
        // Not above the hard limit.
        assert_eq!(wanted_soft_limit(256, 512, 400, 2, 52), 512);
        // Never lowered.
        assert_eq!(wanted_soft_limit(4096, 8192, 400, 2, 52), 4096);
        // An unlimited hard limit.
        assert_eq!(wanted_soft_limit(1024, u64::MAX, 1 << 20, 2, 52), 2_097_204);
        // Raising impossible (hard = soft): unchanged, and then clamped.
        assert_eq!(wanted_soft_limit(256, 256, 400, 2, 52), 256);
    }

    #[test]
    fn the_limits_and_open_descriptors_are_read_here() {
        if cfg!(target_os = "linux") {
            let (soft, hard) = file_limits().expect("limits");
            assert!(soft > 0 && soft <= hard);
            // The test harness's output at least.
            assert!(open_descriptors().is_some_and(|n| n >= 2));
        }
    }
}
