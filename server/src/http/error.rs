//! The one place where failures become HTTP responses: [`ServiceError`] categories, axum's
//! extractor rejections (malformed JSON, bad query strings, oversized bodies), unknown routes.
//!
//! Every error body has the shape `{"error": {"code": "...", "message": "..."}}`; `code` is a
//! stable snake_case name ([`crate::ErrorCategory::as_str`] for service errors).

use axum::Json;
use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::schema::{ErrorBody, ErrorDetail};
use crate::error::{ErrorCategory, ServiceError};

/// Code of a malformed request body or query string.
pub const MALFORMED: &str = "malformed_request";
/// Code of a body or batch over the configured limits.
pub const TOO_LARGE: &str = "payload_too_large";
/// Code of a body that is not `application/json`.
pub const UNSUPPORTED_MEDIA_TYPE: &str = "unsupported_media_type";
/// Code of an unknown route.
pub const NO_ROUTE: &str = "no_route";
/// Code of a known route with another method.
pub const METHOD_NOT_ALLOWED: &str = "method_not_allowed";

/// An HTTP error: status, stable code, human message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// Stable snake_case code.
    pub code: &'static str,
    /// What went wrong, for people.
    pub message: String,
    /// Seconds to wait before retrying (the `Retry-After` header), for rate-limited requests.
    pub retry_after_secs: Option<u64>,
}

/// The error code of a response, left in its extensions for the metrics middleware.
#[derive(Debug, Clone, Copy)]
pub struct ErrorCode(pub &'static str);

impl ApiError {
    /// An error with an explicit status and code.
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            retry_after_secs: None,
        }
    }

    /// 413 for a request over a limit.
    pub fn too_large(message: impl Into<String>) -> Self {
        Self::new(StatusCode::PAYLOAD_TOO_LARGE, TOO_LARGE, message)
    }

    /// 400 for a malformed request.
    pub fn malformed(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, MALFORMED, message)
    }
}

/// The HTTP status of an error category (see the service rules in docs/ARCHITECTURE.md).
pub fn status(category: ErrorCategory) -> StatusCode {
    match category {
        ErrorCategory::InvalidArgument => StatusCode::BAD_REQUEST,
        ErrorCategory::NotFound => StatusCode::NOT_FOUND,
        ErrorCategory::Unauthenticated => StatusCode::UNAUTHORIZED,
        ErrorCategory::PermissionDenied => StatusCode::FORBIDDEN,
        ErrorCategory::BudgetExhausted => StatusCode::PAYMENT_REQUIRED,
        ErrorCategory::RateLimited => StatusCode::TOO_MANY_REQUESTS,
        ErrorCategory::IdempotencyMismatch => StatusCode::UNPROCESSABLE_ENTITY,
        ErrorCategory::InFlight | ErrorCategory::RunClosed => StatusCode::CONFLICT,
        ErrorCategory::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
        ErrorCategory::Internal => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        let category = e.category();
        if category == ErrorCategory::Internal {
            tracing::error!(error = %e, "internal error");
        }
        Self {
            // Retry-After counts whole seconds: round up, so a client that waits that long passes.
            retry_after_secs: e.retry_after_ms().map(|ms| ms.div_ceil(1000).max(1)),
            ..Self::new(status(category), category.as_str(), e.to_string())
        }
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        let status = r.status();
        let code = match status {
            StatusCode::PAYLOAD_TOO_LARGE => TOO_LARGE,
            StatusCode::UNSUPPORTED_MEDIA_TYPE => UNSUPPORTED_MEDIA_TYPE,
            _ => MALFORMED,
        };
        // Syntax and data errors are both the client's: one status for every malformed body.
        let status = if code == MALFORMED {
            StatusCode::BAD_REQUEST
        } else {
            status
        };
        Self::new(status, code, r.body_text())
    }
}

impl From<QueryRejection> for ApiError {
    fn from(r: QueryRejection) -> Self {
        Self::malformed(r.body_text())
    }
}

impl From<PathRejection> for ApiError {
    fn from(r: PathRejection) -> Self {
        Self::malformed(r.body_text())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.to_owned(),
                message: self.message,
            },
        };
        let mut response = (self.status, Json(body)).into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        if let Some(secs) = self.retry_after_secs {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(secs));
        }
        response.extensions_mut().insert(ErrorCode(self.code));
        response
    }
}

/// Fallback of unknown routes.
pub async fn no_route() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, NO_ROUTE, "no such route")
}

/// Fallback of known routes called with another method.
pub async fn method_not_allowed() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        METHOD_NOT_ALLOWED,
        "this route does not accept this method",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_category_has_the_documented_status() {
        use ErrorCategory as C;
        let expected = [
            (C::InvalidArgument, 400),
            (C::NotFound, 404),
            (C::Unauthenticated, 401),
            (C::PermissionDenied, 403),
            (C::BudgetExhausted, 402),
            (C::IdempotencyMismatch, 422),
            (C::InFlight, 409),
            (C::RunClosed, 409),
            (C::RateLimited, 429),
            (C::Unavailable, 503),
            (C::Internal, 500),
        ];
        for (c, s) in expected {
            assert_eq!(status(c).as_u16(), s, "{c:?}");
        }
    }

    #[test]
    fn service_errors_keep_their_code_and_message() {
        let e = ApiError::from(ServiceError::BudgetExhausted {
            scope: "account",
            remaining: 3,
            requested: 5,
        });
        assert_eq!(e.status, StatusCode::PAYMENT_REQUIRED);
        assert_eq!(e.code, "budget_exhausted");
        assert!(e.message.contains("3 credits left"), "{}", e.message);
        assert_eq!(e.into_response().headers().get(header::RETRY_AFTER), None);
    }

    #[test]
    fn a_rate_limited_request_says_when_to_retry_in_whole_seconds() {
        for (ms, secs) in [(1u64, 1u64), (1000, 1), (1001, 2), (0, 1)] {
            let e = ApiError::from(ServiceError::RateLimited {
                what: "x".into(),
                retry_after_ms: ms,
            });
            assert_eq!((e.status.as_u16(), e.code), (429, "rate_limited"));
            let r = e.into_response();
            assert_eq!(r.headers()[header::RETRY_AFTER], secs.to_string(), "{ms}");
        }
    }
}
