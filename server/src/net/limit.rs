//! The cap on open connections of one listener.
//!
//! Each admitted connection holds a slot (a semaphore permit) until its socket is closed, lingering
//! included (`super::linger`). Over the cap a new connection is accepted and closed at once rather
//! than left in the listen backlog: the client learns immediately that it was refused and can retry
//! with backoff, whereas a connection parked in the backlog looks established to the client, which
//! then waits for its own timeout, and a full backlog would hide the listener from every client,
//! the health checks included. Accepting to refuse needs one file descriptor for an instant, which
//! the cap leaves free as long as it is set below the open-file limit.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

/// The open-connection cap of one listener.
#[derive(Debug, Clone)]
pub struct ConnectionLimit {
    slots: Arc<Semaphore>,
    max: usize,
    /// Set while connections are being refused, so the warning is logged once per burst.
    refusing: Arc<AtomicBool>,
}

impl ConnectionLimit {
    /// A cap of `max` open connections.
    pub fn new(max: usize) -> Self {
        Self {
            slots: Arc::new(Semaphore::new(max.min(Semaphore::MAX_PERMITS))),
            max,
            refusing: Arc::new(AtomicBool::new(false)),
        }
    }

    /// A slot for a new connection, or `None` at the cap (logged once until a slot is free again).
    pub fn admit(&self, listener: &'static str) -> Option<OwnedSemaphorePermit> {
        match self.slots.clone().try_acquire_owned() {
            Ok(slot) => {
                if self.refusing.swap(false, Ordering::Relaxed) {
                    tracing::info!(listener, "below the connection cap again");
                }
                Some(slot)
            }
            Err(_) => {
                if !self.refusing.swap(true, Ordering::Relaxed) {
                    tracing::warn!(
                        listener,
                        max_connections = self.max,
                        "connection cap reached: new connections are closed until one ends"
                    );
                }
                None
            }
        }
    }

    /// Connections open now.
    pub fn open(&self) -> usize {
        self.max
            .min(Semaphore::MAX_PERMITS)
            .saturating_sub(self.slots.available_permits())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cap_refuses_until_a_slot_is_returned() {
        let limit = ConnectionLimit::new(2);
        let a = limit.admit("t").unwrap();
        let _b = limit.admit("t").unwrap();
        assert!(limit.admit("t").is_none());
        assert_eq!(limit.open(), 2);
        drop(a);
        assert!(limit.admit("t").is_some());
    }
}
