//! The one place where [`ServiceError`] becomes a `tonic::Status`, and where a response's
//! outcome is read back as a metrics label.
//!
//! Every error status carries the `x-stagger-error` metadata entry: the [`ErrorCategory`] name
//! (`not_found`, `budget_exhausted`, `unauthenticated`, ...). It is a stable, machine-readable
//! error code, the gRPC counterpart of the HTTP body's `error.code`, so clients need not parse
//! messages.

use http::HeaderMap;
use tonic::{Code, Status};

use crate::error::{ErrorCategory, ServiceError};

/// The gRPC code of an error category.
pub fn code(category: ErrorCategory) -> Code {
    match category {
        ErrorCategory::InvalidArgument => Code::InvalidArgument,
        ErrorCategory::NotFound => Code::NotFound,
        ErrorCategory::Unauthenticated => Code::Unauthenticated,
        ErrorCategory::PermissionDenied => Code::PermissionDenied,
        ErrorCategory::BudgetExhausted | ErrorCategory::RateLimited => Code::ResourceExhausted,
        ErrorCategory::IdempotencyMismatch | ErrorCategory::RunClosed => Code::FailedPrecondition,
        ErrorCategory::InFlight => Code::Aborted,
        ErrorCategory::Unavailable => Code::Unavailable,
        ErrorCategory::Internal => Code::Internal,
    }
}

/// The metadata key of the error category.
pub const ERROR_KEY: &str = "x-stagger-error";

/// Every category, to read a category name back (`code` above is exhaustive: a new category
/// fails to compile there first).
const CATEGORIES: [ErrorCategory; 11] = [
    ErrorCategory::InvalidArgument,
    ErrorCategory::NotFound,
    ErrorCategory::Unauthenticated,
    ErrorCategory::PermissionDenied,
    ErrorCategory::BudgetExhausted,
    ErrorCategory::IdempotencyMismatch,
    ErrorCategory::InFlight,
    ErrorCategory::RunClosed,
    ErrorCategory::RateLimited,
    ErrorCategory::Unavailable,
    ErrorCategory::Internal,
];

/// Metadata key of the retry delay of a rate-limited call, in milliseconds.
pub const RETRY_AFTER_MS_KEY: &str = "x-stagger-retry-after-ms";

/// Converts a service error; the message is the error's text, the category travels in the
/// `x-stagger-error` metadata, and a retry delay in `x-stagger-retry-after-ms`.
pub fn to_status(e: &ServiceError) -> Status {
    let mut s = Status::new(code(e.category()), e.to_string());
    if let Ok(v) = e.category().as_str().parse() {
        s.metadata_mut().insert(ERROR_KEY, v);
    }
    if let Some(ms) = e.retry_after_ms()
        && let Ok(v) = ms.to_string().parse()
    {
        s.metadata_mut().insert(RETRY_AFTER_MS_KEY, v);
    }
    s
}

/// The snake_case name of a gRPC code, the label of errors that did not come from a
/// [`ServiceError`] (a malformed message, an unknown method, a cancelled call).
pub fn code_name(code: Code) -> &'static str {
    match code {
        Code::Ok => "ok",
        Code::Cancelled => "cancelled",
        Code::Unknown => "unknown",
        Code::InvalidArgument => "invalid_argument",
        Code::DeadlineExceeded => "deadline_exceeded",
        Code::NotFound => "not_found",
        Code::AlreadyExists => "already_exists",
        Code::PermissionDenied => "permission_denied",
        Code::ResourceExhausted => "resource_exhausted",
        Code::FailedPrecondition => "failed_precondition",
        Code::Aborted => "aborted",
        Code::OutOfRange => "out_of_range",
        Code::Unimplemented => "unimplemented",
        Code::Internal => "internal",
        Code::Unavailable => "unavailable",
        Code::DataLoss => "data_loss",
        Code::Unauthenticated => "unauthenticated",
    }
}

/// The outcome label of a response from its headers or trailers: `ok`, the error category
/// (HTTP's vocabulary), or else the gRPC code's name; `None` when they carry no `grpc-status`.
pub fn outcome(headers: &HeaderMap) -> Option<&'static str> {
    let status = Code::from_bytes(headers.get("grpc-status")?.as_bytes());
    if status == Code::Ok {
        return Some("ok");
    }
    let category = headers.get(ERROR_KEY).and_then(|v| {
        CATEGORIES
            .iter()
            .find(|c| c.as_str().as_bytes() == v.as_bytes())
    });
    Some(match category {
        Some(c) => c.as_str(),
        None => code_name(status),
    })
}

/// Rewrites tonic's answer to a request message that does not decode (INTERNAL, "failed to decode
/// Protobuf message: ...") as what it is, the client's malformed input: INVALID_ARGUMENT with the
/// `invalid_argument` category. Tonic decodes before the handler runs and offers no hook, so this
/// runs on the response head, where such a refusal is the whole answer.
pub fn decode_failure_as_invalid_argument(headers: &mut HeaderMap) {
    let Some(status) = Status::from_header_map(headers) else {
        return;
    };
    if status.code() != Code::Internal
        || !status
            .message()
            .starts_with("failed to decode Protobuf message")
    {
        return;
    }
    let refused = to_status(&ServiceError::InvalidArgument(status.message().to_owned()));
    if refused.add_header(headers).is_err() {
        tracing::warn!("could not rewrite a decode failure's status");
    }
}

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Self {
        to_status(&e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_category_has_the_code_the_service_rules_give() {
        let cases = [
            (
                ServiceError::InvalidArgument("x".into()),
                Code::InvalidArgument,
            ),
            (ServiceError::NotFound("x".into()), Code::NotFound),
            (
                ServiceError::Unauthenticated("x".into()),
                Code::Unauthenticated,
            ),
            (
                ServiceError::PermissionDenied("x".into()),
                Code::PermissionDenied,
            ),
            (
                ServiceError::BudgetExhausted {
                    scope: "account",
                    remaining: 1,
                    requested: 2,
                },
                Code::ResourceExhausted,
            ),
            (
                ServiceError::IdempotencyMismatch { key: "k".into() },
                Code::FailedPrecondition,
            ),
            (ServiceError::InFlight { key: "k".into() }, Code::Aborted),
            (
                ServiceError::RunClosed { run_id: "r".into() },
                Code::FailedPrecondition,
            ),
            (
                ServiceError::RateLimited {
                    what: "x".into(),
                    retry_after_ms: 1500,
                },
                Code::ResourceExhausted,
            ),
            (ServiceError::Unavailable("x".into()), Code::Unavailable),
            (ServiceError::Internal("x".into()), Code::Internal),
        ];
        for (e, want) in cases {
            let s = to_status(&e);
            assert_eq!(s.code(), want, "{e}");
            assert_eq!(s.message(), e.to_string());
            assert_eq!(
                s.metadata().get("x-stagger-error").unwrap(),
                e.category().as_str()
            );
            // The label read back from the wire form is the category, as HTTP labels it.
            let wire = s.clone().into_http::<tonic::body::Body>();
            assert_eq!(outcome(wire.headers()), Some(e.category().as_str()));
        }
    }

    #[test]
    fn outcome_falls_back_to_the_grpc_code_name() {
        let wire = |s: Status| s.into_http::<tonic::body::Body>();
        assert_eq!(outcome(wire(Status::ok("")).headers()), Some("ok"));
        let plain = Status::invalid_argument("unknown demonstration mode 7");
        assert_eq!(outcome(wire(plain).headers()), Some("invalid_argument"));
        assert_eq!(
            outcome(wire(Status::unimplemented("")).headers()),
            Some("unimplemented")
        );
        let mut forged = Status::internal("x");
        forged
            .metadata_mut()
            .insert(ERROR_KEY, "no_such_category".parse().unwrap());
        assert_eq!(outcome(wire(forged).headers()), Some("internal"));
        assert_eq!(outcome(&HeaderMap::new()), None);
    }
}
