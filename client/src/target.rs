//! Where the server is and how to connect to it.

use std::path::PathBuf;
use std::time::Duration;

use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::error::{ClientError, error_chain};

/// A server's address and the connection settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Target {
    /// `http://host:port`, or `https://host:port` for TLS.
    pub url: String,
    /// PEM file of the certificate authorities an `https://` server's certificate is checked
    /// against (required for `https://`: no system roots are built in).
    pub ca_cert: Option<PathBuf>,
    /// Time allowed to establish a connection (default 5 s).
    pub connect_timeout: Duration,
    /// Time allowed for one request (default 60 s; gRPC: `DEADLINE_EXCEEDED` after it).
    pub request_timeout: Duration,
}

impl Target {
    /// The server at `url` with the default timeouts and no CA.
    pub fn new(url: impl Into<String>) -> Self {
        Self {
            url: url.into(),
            ca_cert: None,
            connect_timeout: Duration::from_secs(5),
            request_timeout: Duration::from_secs(60),
        }
    }

    /// The gRPC endpoint: the address, the timeouts and, for `https://`, TLS trusting
    /// [`Target::ca_cert`].
    pub fn endpoint(&self) -> Result<Endpoint, ClientError> {
        let url = &self.url;
        let mut endpoint = Endpoint::from_shared(url.clone())
            .map_err(|e| ClientError::local(format!("bad server URL {url:?}: {e}")))?
            .connect_timeout(self.connect_timeout)
            .timeout(self.request_timeout)
            .tcp_nodelay(true);
        if url.starts_with("https://") {
            let Some(ca) = &self.ca_cert else {
                return Err(ClientError::local(format!(
                    "{url} is TLS: name the CA certificate that signed its certificate (--ca-cert)"
                )));
            };
            let pem = std::fs::read(ca).map_err(|e| {
                ClientError::local(format!(
                    "cannot read the CA certificate {}: {e}",
                    ca.display()
                ))
            })?;
            endpoint = endpoint
                .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))
                .map_err(|e| ClientError::local(format!("TLS configuration: {e}")))?;
        }
        Ok(endpoint)
    }

    /// One HTTP/2 connection to the gRPC server.
    pub async fn channel(&self) -> Result<Channel, ClientError> {
        self.endpoint()?.connect().await.map_err(|e| {
            ClientError::transport(format!(
                "cannot connect to {}: {}",
                self.url,
                error_chain(&e)
            ))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tls_server_needs_a_readable_ca() {
        let e = Target::new("https://127.0.0.1:1").endpoint().unwrap_err();
        assert!(e.message.contains("--ca-cert"), "{e}");
        let t = Target {
            ca_cert: Some("/nonexistent/ca.pem".into()),
            ..Target::new("https://127.0.0.1:1")
        };
        let e = t.endpoint().unwrap_err();
        assert!(e.message.contains("/nonexistent/ca.pem"), "{e}");
        assert!(Target::new("not a url").endpoint().is_err());
        assert!(Target::new("http://127.0.0.1:1").endpoint().is_ok());
    }
}
