//! A failed call, transport-neutral: the status a gRPC or HTTP server answered, or that no answer
//! arrived, with the server's stable error code when it sent one (`x-stagger-error` metadata over
//! gRPC, `error.code` of the JSON error body over HTTP) and the wait a rate limit asks for.

use std::fmt;
use std::time::Duration;

use serde::{Serialize, Serializer};
use tonic::Code;

/// What kind of answer a failed call got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// A gRPC status: the server's, or tonic's for a connection lost under the call.
    Grpc(Code),
    /// An HTTP status other than a success.
    Http(u16),
    /// No answer arrived: connection refused or reset, timeout, TLS failure.
    Transport,
    /// The server answered something the API does not allow.
    BadResponse,
    /// Refused before anything was sent: a bad URL or key, a missing CA file, an expert the
    /// catalogue does not have.
    Local,
}

impl fmt::Display for Status {
    /// A gRPC code as the gRPC specification spells it (`RESOURCE_EXHAUSTED`), `HTTP 402`,
    /// `transport`, `bad response`, `local`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Status::Grpc(code) => f.write_str(grpc_code_name(*code)),
            Status::Http(status) => write!(f, "HTTP {status}"),
            Status::Transport => f.write_str("transport"),
            Status::BadResponse => f.write_str("bad response"),
            Status::Local => f.write_str("local"),
        }
    }
}

impl Serialize for Status {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// A failed call of either transport.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ClientError {
    /// What answered, or that nothing did.
    pub status: Status,
    /// The server's stable error code, when it sent one (`budget_exhausted`, `rate_limited`).
    pub code: Option<String>,
    /// The message, for people.
    pub message: String,
    /// How long a rate-limited refusal asks the client to wait before it sends again.
    #[serde(skip)]
    pub retry_after: Option<Duration>,
    /// Set when [`crate::retry`] gave up: the attempts it made, every one failing transiently;
    /// this is the last failure.
    #[serde(skip)]
    pub gave_up_after: Option<u32>,
}

impl ClientError {
    fn new(status: Status, message: impl Into<String>) -> Self {
        Self {
            status,
            code: None,
            message: message.into(),
            retry_after: None,
            gave_up_after: None,
        }
    }

    /// No answer from the server.
    pub fn transport(message: impl Into<String>) -> Self {
        Self::new(Status::Transport, message)
    }

    /// An answer the API does not allow.
    pub fn bad_response(message: impl Into<String>) -> Self {
        Self::new(Status::BadResponse, message)
    }

    /// Refused before anything was sent.
    pub fn local(message: impl Into<String>) -> Self {
        Self::new(Status::Local, message)
    }

    /// The failure of a gRPC call.
    pub fn grpc(status: &tonic::Status) -> Self {
        let md = status.metadata();
        let code = md
            .get("x-stagger-error")
            .and_then(|v| v.to_str().ok())
            .map(str::to_owned);
        let retry_after = if status.code() == Code::ResourceExhausted
            && code.as_deref() == Some("rate_limited")
        {
            let ms = md
                .get("x-stagger-retry-after-ms")
                .and_then(|v| v.to_str().ok()?.parse().ok())
                .unwrap_or(1000);
            Some(Duration::from_millis(ms))
        } else {
            None
        };
        Self {
            code,
            retry_after,
            ..Self::new(Status::Grpc(status.code()), status.message())
        }
    }

    /// The failure of an HTTP request answered with the non-success `status`, the body `body`
    /// and, if it sent one, a `Retry-After` header of `retry_after` seconds.
    pub fn http(status: u16, body: &[u8], retry_after: Option<&str>) -> Self {
        #[derive(serde::Deserialize)]
        struct ErrorBody {
            error: ErrorDetail,
        }
        #[derive(serde::Deserialize)]
        struct ErrorDetail {
            code: String,
            message: String,
        }
        let (code, message) = match serde_json::from_slice::<ErrorBody>(body) {
            Ok(b) => (Some(b.error.code), b.error.message),
            Err(_) => (
                None,
                String::from_utf8_lossy(body).chars().take(200).collect(),
            ),
        };
        let retry_after = (status == 429)
            .then(|| retry_after?.trim().parse::<f64>().ok())
            .flatten()
            .filter(|s| s.is_finite() && *s >= 0.0)
            .map(Duration::from_secs_f64);
        Self {
            code,
            retry_after,
            ..Self::new(Status::Http(status), message)
        }
    }

    /// The key failures are counted under: the status, then the server's code if any
    /// (`RESOURCE_EXHAUSTED budget_exhausted`, `HTTP 402 budget_exhausted`).
    pub fn group(&self) -> String {
        match &self.code {
            Some(c) => format!("{} {c}", self.status),
            None => self.status.to_string(),
        }
    }

    /// The server refused the API key (UNAUTHENTICATED / 401).
    pub fn is_unauthenticated(&self) -> bool {
        matches!(
            self.status,
            Status::Grpc(Code::Unauthenticated) | Status::Http(401)
        )
    }

    /// The budget cannot pay for the request (nothing was charged): RESOURCE_EXHAUSTED that is
    /// not a rate limit, or HTTP 402.
    pub fn is_budget_exhausted(&self) -> bool {
        match self.status {
            Status::Grpc(Code::ResourceExhausted) => self.retry_after.is_none(),
            Status::Http(402) => true,
            _ => false,
        }
    }

    /// Worth another attempt with the same request (the same idempotency key): besides the
    /// server's own UNAVAILABLE and ABORTED (a key in flight) and a missed deadline, a connection
    /// lost under a call surfaces in tonic as CANCELLED ("operation was canceled") or UNKNOWN
    /// ("transport error", "h2 protocol error"), which the server never answers itself; over
    /// HTTP, 503, 409 `in_flight` and no answer at all. A rate limit is retried too, after its
    /// delay ([`ClientError::retry_after`]).
    pub fn is_transient(&self) -> bool {
        let transient = match self.status {
            Status::Grpc(code) => matches!(
                code,
                Code::Unavailable
                    | Code::DeadlineExceeded
                    | Code::Aborted
                    | Code::Cancelled
                    | Code::Unknown
            ),
            Status::Http(503) => true,
            Status::Http(409) => self.code.as_deref() == Some("in_flight"),
            Status::Transport => true,
            _ => false,
        };
        transient || self.retry_after.is_some()
    }
}

impl fmt::Display for ClientError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.group(), self.message)
    }
}

impl std::error::Error for ClientError {}

impl From<tonic::Status> for ClientError {
    fn from(s: tonic::Status) -> Self {
        Self::grpc(&s)
    }
}

/// The canonical name of a gRPC status code, as the gRPC specification spells it.
pub fn grpc_code_name(code: Code) -> &'static str {
    use tonic::Code::*;
    match code {
        Ok => "OK",
        Cancelled => "CANCELLED",
        Unknown => "UNKNOWN",
        InvalidArgument => "INVALID_ARGUMENT",
        DeadlineExceeded => "DEADLINE_EXCEEDED",
        NotFound => "NOT_FOUND",
        AlreadyExists => "ALREADY_EXISTS",
        PermissionDenied => "PERMISSION_DENIED",
        ResourceExhausted => "RESOURCE_EXHAUSTED",
        FailedPrecondition => "FAILED_PRECONDITION",
        Aborted => "ABORTED",
        OutOfRange => "OUT_OF_RANGE",
        Unimplemented => "UNIMPLEMENTED",
        Internal => "INTERNAL",
        Unavailable => "UNAVAILABLE",
        DataLoss => "DATA_LOSS",
        Unauthenticated => "UNAUTHENTICATED",
    }
}

/// An error with its chain of sources on one line.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut source = e.source();
    while let Some(c) = source {
        let m = c.to_string();
        if !s.contains(&m) {
            s.push_str(": ");
            s.push_str(&m);
        }
        source = c.source();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn http_error_bodies_are_grouped_by_status_and_code() {
        let f = ClientError::http(
            402,
            br#"{"error":{"code":"budget_exhausted","message":"over budget"}}"#,
            None,
        );
        assert_eq!(f.group(), "HTTP 402 budget_exhausted");
        assert_eq!(f.message, "over budget");
        assert!(f.is_budget_exhausted() && !f.is_transient());
        let f = ClientError::http(502, b"<html>bad gateway</html>", None);
        assert_eq!(f.group(), "HTTP 502");
        assert!(f.message.contains("bad gateway"));
        assert!(ClientError::http(401, b"{}", None).is_unauthenticated());
        let limited = ClientError::http(
            429,
            br#"{"error":{"code":"rate_limited","message":"slow down"}}"#,
            Some("2"),
        );
        assert_eq!(limited.retry_after, Some(Duration::from_secs(2)));
        assert!(limited.is_transient() && !limited.is_budget_exhausted());
        let in_flight = ClientError::http(
            409,
            br#"{"error":{"code":"in_flight","message":"wait"}}"#,
            None,
        );
        assert!(in_flight.is_transient());
    }

    #[test]
    fn grpc_statuses_carry_the_server_code_and_the_rate_limit_delay() {
        let mut s = tonic::Status::resource_exhausted("over budget");
        s.metadata_mut()
            .insert("x-stagger-error", "budget_exhausted".parse().unwrap());
        let f = ClientError::grpc(&s);
        assert_eq!(f.group(), "RESOURCE_EXHAUSTED budget_exhausted");
        assert!(f.is_budget_exhausted() && !f.is_transient());
        assert_eq!(f.retry_after, None);
        let f = ClientError::grpc(&tonic::Status::unauthenticated("unknown key"));
        assert_eq!(f.group(), "UNAUTHENTICATED");
        assert!(f.is_unauthenticated());
        let mut s = tonic::Status::resource_exhausted("rate limited");
        s.metadata_mut()
            .insert("x-stagger-error", "rate_limited".parse().unwrap());
        s.metadata_mut()
            .insert("x-stagger-retry-after-ms", "30".parse().unwrap());
        let f = ClientError::grpc(&s);
        assert_eq!(f.retry_after, Some(Duration::from_millis(30)));
        assert!(f.is_transient() && !f.is_budget_exhausted());
        for code in [
            Code::Unavailable,
            Code::Aborted,
            Code::Cancelled,
            Code::Unknown,
        ] {
            assert!(ClientError::grpc(&tonic::Status::new(code, "x")).is_transient());
        }
        assert!(!ClientError::grpc(&tonic::Status::invalid_argument("x")).is_transient());
    }
}
