//! What the transport adapters share: the service, the configuration and the readiness flag.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::config::ServerConfig;
use crate::service::Service;

/// Shared state of the HTTP and gRPC adapters. Cheap to clone.
#[derive(Debug, Clone)]
pub struct AppState {
    /// The transport-free service.
    pub service: Arc<Service>,
    /// The configuration the server runs with.
    pub config: Arc<ServerConfig>,
    ready: Arc<AtomicBool>,
}

impl AppState {
    /// State over a service; starts ready.
    pub fn new(service: Arc<Service>) -> Self {
        let config = service.config().clone();
        Self {
            service,
            config,
            ready: Arc::new(AtomicBool::new(true)),
        }
    }

    /// True while the server accepts new work (false once shutdown began).
    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::SeqCst)
    }

    /// Marks the server ready or draining.
    pub fn set_ready(&self, ready: bool) {
        self.ready.store(ready, Ordering::SeqCst);
    }
}
