//! How the load tool connects to a server: the transport and the connection settings.

use std::path::PathBuf;
use std::time::Duration;

use serde::Serialize;
use stagger_client::Target;

/// How to connect.
#[derive(Debug, Clone)]
pub struct ConnectOptions {
    /// gRPC: HTTP/2 connections the clients share (client `i` uses connection `i % n`).
    pub connections: usize,
    /// Time a request may take before it counts as a `transport` failure (gRPC: `DEADLINE_EXCEEDED`).
    pub timeout: Duration,
    /// PEM file of the CA that signed an `https://` gRPC server's certificate.
    pub ca_cert: Option<PathBuf>,
}

impl ConnectOptions {
    /// The server at `url` with these settings: requests time out after [`Self::timeout`],
    /// connections after the same or 10 s, whichever is less.
    pub fn target(&self, url: &str) -> Target {
        Target {
            ca_cert: self.ca_cert.clone(),
            connect_timeout: self.timeout.min(Duration::from_secs(10)),
            request_timeout: self.timeout,
            ..Target::new(url)
        }
    }
}

impl Default for ConnectOptions {
    fn default() -> Self {
        Self {
            connections: 8,
            timeout: Duration::from_secs(60),
            ca_cert: None,
        }
    }
}

/// How the clients reach the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// Unary gRPC calls.
    Grpc,
    /// One gRPC `AnnotateStream` per client.
    GrpcStream,
    /// HTTP/JSON.
    Http,
}

impl Transport {
    /// A name for people.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Grpc => "gRPC unary",
            Transport::GrpcStream => "gRPC stream",
            Transport::Http => "HTTP/JSON",
        }
    }
}
