//! The one error type of the service, with the category of each failure (the service rules of
//! docs/ARCHITECTURE.md: hard budgets, safe retries, clear errors).

use stagger_core::SpaceError;

/// Everything the service can refuse or fail with. Each variant names its category; the gRPC
/// adapter (`grpc/status.rs`) and the HTTP adapter map categories to codes in one place each.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServiceError {
    /// A state of a batch is not an element of the expert's observation space.
    #[error("state {index} of the batch is invalid: {source}")]
    InvalidState {
        /// Position of the state in the batch.
        index: usize,
        /// Why the state is not in the space.
        source: SpaceError,
    },
    /// Any other malformed request (empty key, oversized batch, zero episodes, ...).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// An unknown run, account, expert or environment.
    #[error("not found: {0}")]
    NotFound(String),
    /// No API key, or a key the server does not know.
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    /// A valid key that may not do this (another account's run, a non-admin calling admin).
    #[error("permission denied: {0}")]
    PermissionDenied(String),
    /// The request would overspend the account budget or the run's cap; nothing was charged.
    #[error(
        "budget exhausted: {scope} has {remaining} credits left, the request costs {requested}"
    )]
    BudgetExhausted {
        /// "account" or "run".
        scope: &'static str,
        /// Credits still available in that scope.
        remaining: u64,
        /// Credits the request would cost.
        requested: u64,
    },
    /// The idempotency key was used before with a different payload.
    #[error("idempotency key {key:?} was already used with a different request")]
    IdempotencyMismatch {
        /// The reused key.
        key: String,
    },
    /// A request with the same idempotency key is still being processed.
    #[error("a request with idempotency key {key:?} is still in flight")]
    InFlight {
        /// The key in flight.
        key: String,
    },
    /// The run is closed; charging requests on it are refused.
    #[error("run {run_id} is closed")]
    RunClosed {
        /// The closed run.
        run_id: String,
    },
    /// The account sends requests faster than its rate limit, or has too much expensive work in
    /// progress; nothing was done or charged. Retry after `retry_after_ms`.
    #[error("rate limited: {what}; retry after {retry_after_ms} ms")]
    RateLimited {
        /// Which limit.
        what: String,
        /// How long to wait before the next attempt can pass.
        retry_after_ms: u64,
    },
    /// The server cannot serve now (shutting down, ledger writer gone).
    #[error("unavailable: {0}")]
    Unavailable(String),
    /// A bug or a storage failure.
    #[error("internal error: {0}")]
    Internal(String),
}

/// The category of a [`ServiceError`], for transport mapping and metrics labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCategory {
    /// Bad input (gRPC INVALID_ARGUMENT, HTTP 400).
    InvalidArgument,
    /// Unknown entity (NOT_FOUND, 404).
    NotFound,
    /// Missing or wrong key (UNAUTHENTICATED, 401).
    Unauthenticated,
    /// Not allowed (PERMISSION_DENIED, 403).
    PermissionDenied,
    /// Budget refusal (RESOURCE_EXHAUSTED, 402).
    BudgetExhausted,
    /// Same key, other payload (FAILED_PRECONDITION, 422).
    IdempotencyMismatch,
    /// Same key still running (ABORTED, 409).
    InFlight,
    /// Charging a closed run (FAILED_PRECONDITION, 409).
    RunClosed,
    /// Too many requests or too much work in progress (RESOURCE_EXHAUSTED, 429, with a retry
    /// delay).
    RateLimited,
    /// Try again later (UNAVAILABLE, 503).
    Unavailable,
    /// Server bug or storage failure (INTERNAL, 500).
    Internal,
}

impl ErrorCategory {
    /// A stable snake_case name, used as a metrics label and in JSON error bodies.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCategory::InvalidArgument => "invalid_argument",
            ErrorCategory::NotFound => "not_found",
            ErrorCategory::Unauthenticated => "unauthenticated",
            ErrorCategory::PermissionDenied => "permission_denied",
            ErrorCategory::BudgetExhausted => "budget_exhausted",
            ErrorCategory::IdempotencyMismatch => "idempotency_mismatch",
            ErrorCategory::InFlight => "in_flight",
            ErrorCategory::RunClosed => "run_closed",
            ErrorCategory::RateLimited => "rate_limited",
            ErrorCategory::Unavailable => "unavailable",
            ErrorCategory::Internal => "internal",
        }
    }
}

impl ServiceError {
    /// The category of this error.
    pub fn category(&self) -> ErrorCategory {
        match self {
            ServiceError::InvalidState { .. } | ServiceError::InvalidArgument(_) => {
                ErrorCategory::InvalidArgument
            }
            ServiceError::NotFound(_) => ErrorCategory::NotFound,
            ServiceError::Unauthenticated(_) => ErrorCategory::Unauthenticated,
            ServiceError::PermissionDenied(_) => ErrorCategory::PermissionDenied,
            ServiceError::BudgetExhausted { .. } => ErrorCategory::BudgetExhausted,
            ServiceError::IdempotencyMismatch { .. } => ErrorCategory::IdempotencyMismatch,
            ServiceError::InFlight { .. } => ErrorCategory::InFlight,
            ServiceError::RunClosed { .. } => ErrorCategory::RunClosed,
            ServiceError::RateLimited { .. } => ErrorCategory::RateLimited,
            ServiceError::Unavailable(_) => ErrorCategory::Unavailable,
            ServiceError::Internal(_) => ErrorCategory::Internal,
        }
    }
}

impl ServiceError {
    /// How long the client should wait before retrying, for errors that say so.
    pub fn retry_after_ms(&self) -> Option<u64> {
        match self {
            ServiceError::RateLimited { retry_after_ms, .. } => Some(*retry_after_ms),
            _ => None,
        }
    }
}

impl From<crate::ledger::LedgerError> for ServiceError {
    fn from(e: crate::ledger::LedgerError) -> Self {
        use crate::ledger::LedgerError as L;
        match e {
            L::NotFound(what) => ServiceError::NotFound(what),
            L::BudgetExhausted {
                scope,
                remaining,
                requested,
            } => ServiceError::BudgetExhausted {
                scope,
                remaining,
                requested,
            },
            L::IdempotencyMismatch { key } => ServiceError::IdempotencyMismatch { key },
            L::RunClosed { run_id } => ServiceError::RunClosed { run_id },
            L::Invalid(msg) => ServiceError::InvalidArgument(msg),
            L::Closed => ServiceError::Unavailable("the ledger is shut down".into()),
            L::Unavailable(msg) => ServiceError::Unavailable(format!("ledger: {msg}")),
            L::Storage(msg) => ServiceError::Internal(format!("ledger: {msg}")),
        }
    }
}
