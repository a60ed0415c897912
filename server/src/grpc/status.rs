//! The one place where [`ServiceError`] becomes a `tonic::Status`.

use tonic::{Code, Status};

use crate::error::{ErrorCategory, ServiceError};

/// The gRPC code of an error category (DESIGN.md rules 2-4).
pub fn code(category: ErrorCategory) -> Code {
    match category {
        ErrorCategory::InvalidArgument => Code::InvalidArgument,
        ErrorCategory::NotFound => Code::NotFound,
        ErrorCategory::Unauthenticated => Code::Unauthenticated,
        ErrorCategory::PermissionDenied => Code::PermissionDenied,
        ErrorCategory::BudgetExhausted => Code::ResourceExhausted,
        ErrorCategory::IdempotencyMismatch | ErrorCategory::RunClosed => Code::FailedPrecondition,
        ErrorCategory::InFlight => Code::Aborted,
        ErrorCategory::Unavailable => Code::Unavailable,
        ErrorCategory::Internal => Code::Internal,
    }
}

/// Converts a service error; the message is the error's text, and the category travels in the
/// `x-stagger-error` metadata so clients need not parse messages.
pub fn to_status(e: &ServiceError) -> Status {
    let mut s = Status::new(code(e.category()), e.to_string());
    if let Ok(v) = e.category().as_str().parse() {
        s.metadata_mut().insert("x-stagger-error", v);
    }
    s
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
    fn every_category_has_the_code_of_design_rules_2_to_4() {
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
        }
    }
}
