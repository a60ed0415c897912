//! [`KeyClaim`]: an idempotency key held in flight on the ledger, released when dropped.

/// What releases a claim.
type Release = Box<dyn FnOnce() + Send>;

/// An idempotency key claimed in flight (see [`Ledger::claim_key`](super::Ledger::claim_key)).
/// Dropping it releases the key, unless [`KeyClaim::settled`] said that the key's charge already
/// did.
#[must_use = "dropping a claim releases it"]
pub struct KeyClaim {
    release: Option<Release>,
}

impl std::fmt::Debug for KeyClaim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KeyClaim")
            .field("shared", &self.release.is_some())
            .finish()
    }
}

impl KeyClaim {
    /// A claim with nothing to release (a ledger with one process, whose in-flight set is enough).
    pub fn local() -> Self {
        Self { release: None }
    }

    /// A claim that `release` gives back.
    pub fn shared(release: impl FnOnce() + Send + 'static) -> Self {
        Self {
            release: Some(Box::new(release)),
        }
    }

    /// The key's charge was decided by the ledger, which released the claim with it.
    pub fn settled(mut self) {
        self.release = None;
    }
}

impl Drop for KeyClaim {
    fn drop(&mut self) {
        if let Some(release) = self.release.take() {
            release();
        }
    }
}
