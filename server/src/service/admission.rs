//! Admission control: what one account may make the server do before any of it is done.
//!
//! - A request rate per account (a token bucket from `governor`: `rate_per_sec`, refilled
//!   continuously, holding at most `rate_burst`). Every authenticated call of an account counts,
//!   and so does every message of an annotation stream. Over it, the request is refused as
//!   [`ServiceError::RateLimited`] with the time until a request would pass.
//! - A cap on the demonstrations one account has in progress (`max_demos_per_account`, replays
//!   included, as a replay rolls the episodes out again): over it, refused at once, as rate
//!   limited.
//! - A cap on rollouts running on the whole server (`max_rollouts`, by default one per core):
//!   more wait their turn, so demonstrations never take every core from the annotation requests
//!   behind them.
//!
//! The admin key is never rate limited.

use std::collections::HashMap;
use std::num::NonZeroU32;
use std::sync::Arc;

use governor::clock::{Clock, DefaultClock};
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};
use parking_lot::Mutex;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::config::Limits;
use crate::error::ServiceError;

/// How long a client refused for too many demonstrations in progress is told to wait.
const DEMO_RETRY_MS: u64 = 1000;

/// The admission state of a service.
pub(super) struct Admission {
    rate: Option<DefaultKeyedRateLimiter<String>>,
    clock: DefaultClock,
    demos_per_account: u32,
    demos: Mutex<HashMap<String, u32>>,
    rollouts: Arc<Semaphore>,
}

impl Admission {
    /// The admission rules of `limits`.
    pub(super) fn new(limits: &Limits) -> Self {
        let rate = NonZeroU32::new(limits.rate_per_sec).map(|per_sec| {
            let burst = NonZeroU32::new(limits.rate_burst).unwrap_or(per_sec);
            RateLimiter::keyed(Quota::per_second(per_sec).allow_burst(burst))
        });
        let rollouts = match limits.max_rollouts {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n as usize,
        };
        Self {
            rate,
            clock: DefaultClock::default(),
            demos_per_account: limits.max_demos_per_account,
            demos: Mutex::new(HashMap::new()),
            rollouts: Arc::new(Semaphore::new(rollouts)),
        }
    }

    /// Counts one request of `account` against its rate; refuses it when over.
    pub(super) fn admit(&self, account: &str) -> Result<(), ServiceError> {
        let Some(rate) = &self.rate else {
            return Ok(());
        };
        rate.check_key(&account.to_owned()).map_err(|not_until| {
            let wait = not_until.wait_time_from(self.clock.now());
            ServiceError::RateLimited {
                what: "this account's request rate is over its limit".into(),
                retry_after_ms: u64::try_from(wait.as_millis()).unwrap_or(u64::MAX).max(1),
            }
        })
    }

    /// Takes one of `account`'s demonstration slots, or refuses when they are all in use.
    pub(super) fn enter_demo(&self, account: &str) -> Result<DemoSlot<'_>, ServiceError> {
        let mut demos = self.demos.lock();
        let n = demos.entry(account.to_owned()).or_insert(0);
        if *n >= self.demos_per_account {
            return Err(ServiceError::RateLimited {
                what: format!(
                    "this account has {} demonstrations in progress, the most it may",
                    self.demos_per_account
                ),
                retry_after_ms: DEMO_RETRY_MS,
            });
        }
        *n += 1;
        Ok(DemoSlot {
            admission: self,
            account: account.to_owned(),
        })
    }

    /// Waits for a turn to roll out; the turn lasts as long as the permit.
    pub(super) async fn rollout_turn(&self) -> Result<OwnedSemaphorePermit, ServiceError> {
        self.rollouts
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| ServiceError::Unavailable("the server is shutting down".into()))
    }

    /// Demonstrations in progress of `account` (for tests).
    #[cfg(test)]
    pub(super) fn demos_of(&self, account: &str) -> u32 {
        self.demos.lock().get(account).copied().unwrap_or(0)
    }
}

/// One demonstration in progress of an account; frees its slot when dropped.
pub(super) struct DemoSlot<'a> {
    admission: &'a Admission,
    account: String,
}

impl Drop for DemoSlot<'_> {
    fn drop(&mut self) {
        let mut demos = self.admission.demos.lock();
        if let Some(n) = demos.get_mut(&self.account) {
            *n -= 1;
            if *n == 0 {
                demos.remove(&self.account);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(rate_per_sec: u32, rate_burst: u32, max_demos_per_account: u32) -> Limits {
        Limits {
            rate_per_sec,
            rate_burst,
            max_demos_per_account,
            ..Limits::default()
        }
    }

    #[test]
    fn the_rate_allows_a_burst_then_refuses_with_a_retry_delay_per_account() {
        let a = Admission::new(&limits(2, 3, 1));
        for _ in 0..3 {
            a.admit("acc_a").unwrap();
        }
        let Err(ServiceError::RateLimited { retry_after_ms, .. }) = a.admit("acc_a") else {
            panic!("the fourth request of a burst of three passed");
        };
        // Two per second: the next token is at most half a second away.
        assert!((1..=500).contains(&retry_after_ms), "{retry_after_ms}");
        // Another account has its own bucket.
        a.admit("acc_b").unwrap();
    }

    #[test]
    fn no_rate_means_no_limit() {
        let a = Admission::new(&limits(0, 0, 1));
        for _ in 0..10_000 {
            a.admit("acc_a").unwrap();
        }
    }

    #[test]
    fn demonstration_slots_are_per_account_and_freed_on_drop() {
        let a = Admission::new(&limits(0, 0, 2));
        let one = a.enter_demo("acc_a").unwrap();
        let two = a.enter_demo("acc_a").unwrap();
        assert!(matches!(
            a.enter_demo("acc_a"),
            Err(ServiceError::RateLimited { .. })
        ));
        let other = a.enter_demo("acc_b").unwrap();
        drop(one);
        let three = a.enter_demo("acc_a").unwrap();
        assert_eq!(a.demos_of("acc_a"), 2);
        drop((two, three, other));
        assert_eq!((a.demos_of("acc_a"), a.demos_of("acc_b")), (0, 0));
        assert!(a.demos.lock().is_empty(), "idle accounts are forgotten");
    }
}
