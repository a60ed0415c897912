//! [`Hold`]: credits reserved for a request in flight, before its work is done ("reserve before
//! work", docs/reliability.md).
//!
//! Work that costs someone else's time (a person labelling on the annotation page, an expert
//! worker process) is asked for only once the ledger has set aside what the request will cost at
//! least. A hold counts against the account's budget and the run's cap for every other charge and
//! hold, so concurrent requests cannot all pass a budget that pays for one of them. The request's
//! own charge turns its hold into the charge (the ledger removes the hold in the charge's
//! transaction); a request that ends otherwise (its deadline passes, its caller leaves, the work
//! fails) releases the hold when its [`Hold`] is dropped.

/// What releases a hold.
type Release = Box<dyn FnOnce() + Send>;

/// A request for a hold: `amount` credits of `account_id` and its run `run_id`, for the key in
/// flight.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HoldRequest {
    /// The account paying.
    pub account_id: String,
    /// The run charged (its cap binds too).
    pub run_id: String,
    /// The idempotency key in flight (its charge consumes the hold).
    pub idempotency_key: String,
    /// Credits to set aside.
    pub amount: u64,
}

/// Credits held for a request in flight; dropping it releases them.
#[must_use = "dropping a hold releases it"]
pub struct Hold {
    /// Credits this request may still spend, its own hold included (the least of what the
    /// account and the run's cap leave after every other charge and hold).
    pub left: u64,
    /// Which budget leaves `left`: `"account"` or `"run"`.
    pub scope: &'static str,
    release: Option<Release>,
}

impl std::fmt::Debug for Hold {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hold")
            .field("left", &self.left)
            .field("scope", &self.scope)
            .finish_non_exhaustive()
    }
}

impl Hold {
    /// A hold that `release` gives back when dropped.
    pub fn new(left: u64, scope: &'static str, release: impl FnOnce() + Send + 'static) -> Self {
        Self {
            left,
            scope,
            release: Some(Box::new(release)),
        }
    }

    /// A hold released with something else (the key's claim, whose row carries it).
    pub fn carried(left: u64, scope: &'static str) -> Self {
        Self {
            left,
            scope,
            release: None,
        }
    }
}

impl Drop for Hold {
    fn drop(&mut self) {
        if let Some(release) = self.release.take() {
            release();
        }
    }
}
