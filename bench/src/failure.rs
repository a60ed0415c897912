//! What a refused or failed request is, transport-neutral: the status a gRPC or HTTP server
//! answered (or that the request never got an answer), with the server's stable error code when it
//! sent one, so that failures can be counted by status.

use std::fmt;

use serde::Serialize;

/// Why one request got no labels.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Failure {
    /// The status: a gRPC code name (`RESOURCE_EXHAUSTED`), `HTTP 402`, or `transport` when no
    /// answer arrived (connection refused or reset, timeout, malformed response).
    pub status: String,
    /// The server's stable error code, when it sent one (`x-stagger-error` metadata over gRPC,
    /// `error.code` of the JSON error body over HTTP), for example `budget_exhausted`.
    pub code: Option<String>,
    /// The message, for people.
    pub message: String,
}

impl Failure {
    /// A failure with no answer from the server.
    pub fn transport(message: impl Into<String>) -> Self {
        Self {
            status: "transport".into(),
            code: None,
            message: message.into(),
        }
    }

    /// The failure of a gRPC call.
    pub fn grpc(status: &tonic::Status) -> Self {
        let code = status
            .metadata()
            .get("x-stagger-error")
            .and_then(|v| v.to_str().ok())
            .map(str::to_owned);
        // tonic reports connection failures as UNAVAILABLE or UNKNOWN without a server code;
        // keep the code name, the message says the rest.
        Self {
            status: grpc_code_name(status.code()).into(),
            code,
            message: status.message().to_owned(),
        }
    }

    /// The failure of an HTTP request answered with a non-success `status` and `body`.
    pub fn http(status: u16, body: &[u8]) -> Self {
        #[derive(serde::Deserialize)]
        struct ErrorBody {
            error: ErrorDetail,
        }
        #[derive(serde::Deserialize)]
        struct ErrorDetail {
            code: String,
            message: String,
        }
        match serde_json::from_slice::<ErrorBody>(body) {
            Ok(b) => Self {
                status: format!("HTTP {status}"),
                code: Some(b.error.code),
                message: b.error.message,
            },
            Err(_) => Self {
                status: format!("HTTP {status}"),
                code: None,
                message: String::from_utf8_lossy(body).chars().take(200).collect(),
            },
        }
    }

    /// The key failures are counted under: the status, then the server's code if any
    /// (`RESOURCE_EXHAUSTED budget_exhausted`, `HTTP 402 budget_exhausted`).
    pub fn group(&self) -> String {
        match &self.code {
            Some(c) => format!("{} {c}", self.status),
            None => self.status.clone(),
        }
    }

    /// True when the server refused the API key (UNAUTHENTICATED / 401).
    pub fn is_unauthenticated(&self) -> bool {
        self.status == "UNAUTHENTICATED" || self.status == "HTTP 401"
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.group(), self.message)
    }
}

impl std::error::Error for Failure {}

/// The canonical name of a gRPC status code, as the gRPC specification spells it.
pub fn grpc_code_name(code: tonic::Code) -> &'static str {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn http_error_bodies_are_grouped_by_status_and_code() {
        let f = Failure::http(
            402,
            br#"{"error":{"code":"budget_exhausted","message":"over budget"}}"#,
        );
        assert_eq!(f.group(), "HTTP 402 budget_exhausted");
        assert_eq!(f.message, "over budget");
        let f = Failure::http(502, b"<html>bad gateway</html>");
        assert_eq!(f.group(), "HTTP 502");
        assert!(f.message.contains("bad gateway"));
        assert!(Failure::http(401, b"{}").is_unauthenticated());
    }

    #[test]
    fn grpc_statuses_carry_the_server_code() {
        let mut s = tonic::Status::resource_exhausted("over budget");
        s.metadata_mut()
            .insert("x-stagger-error", "budget_exhausted".parse().unwrap());
        let f = Failure::grpc(&s);
        assert_eq!(f.group(), "RESOURCE_EXHAUSTED budget_exhausted");
        let f = Failure::grpc(&tonic::Status::unauthenticated("unknown key"));
        assert_eq!(f.group(), "UNAUTHENTICATED");
        assert!(f.is_unauthenticated());
    }
}
