//! TLS of both listeners: rustls with the ring provider, a PEM certificate chain and key from the
//! configuration, the handshake under a timeout.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio::io::{AsyncRead, AsyncWrite};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::server::TlsStream;

/// Why TLS could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// The certificate file could not be read or holds no PEM certificate.
    #[error("TLS certificate file {path}: {message}")]
    Certificate {
        /// The file.
        path: String,
        /// What is wrong with it.
        message: String,
    },
    /// The key file could not be read or holds no PEM private key.
    #[error("TLS key file {path}: {message}")]
    Key {
        /// The file.
        path: String,
        /// What is wrong with it.
        message: String,
    },
    /// rustls refused the pair (a key that does not match the certificate, say).
    #[error("TLS certificate {cert} with key {key}: {message}")]
    Config {
        /// The certificate file.
        cert: String,
        /// The key file.
        key: String,
        /// rustls's message.
        message: String,
    },
}

/// The TLS set-up of the two listeners, from one certificate and key.
#[derive(Clone)]
pub struct Tls {
    /// The gRPC listener's: ALPN `h2` only.
    pub grpc: TlsAcceptor,
    /// The HTTP listener's: ALPN `h2` and `http/1.1`.
    pub http: TlsAcceptor,
}

impl std::fmt::Debug for Tls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Tls { .. }")
    }
}

impl Tls {
    /// Reads the PEM certificate chain and key and builds both acceptors.
    pub fn load(cert: &Path, key: &Path) -> Result<Self, TlsError> {
        let cert_err = |message: String| TlsError::Certificate {
            path: cert.display().to_string(),
            message,
        };
        let chain = CertificateDer::pem_file_iter(cert)
            .map_err(|e| cert_err(e.to_string()))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| cert_err(e.to_string()))?;
        if chain.is_empty() {
            return Err(cert_err("no PEM certificate in the file".into()));
        }
        let private_key = PrivateKeyDer::from_pem_file(key).map_err(|e| TlsError::Key {
            path: key.display().to_string(),
            message: e.to_string(),
        })?;
        let config = rustls::ServerConfig::builder_with_provider(provider())
            .with_safe_default_protocol_versions()
            .and_then(|b| b.with_no_client_auth().with_single_cert(chain, private_key))
            .map_err(|e| TlsError::Config {
                cert: cert.display().to_string(),
                key: key.display().to_string(),
                message: e.to_string(),
            })?;
        let with_alpn = |protocols: &[&[u8]]| {
            let mut c = config.clone();
            c.alpn_protocols = protocols.iter().map(|p| p.to_vec()).collect();
            TlsAcceptor::from(Arc::new(c))
        };
        Ok(Self {
            grpc: with_alpn(&[b"h2"]),
            http: with_alpn(&[b"h2", b"http/1.1"]),
        })
    }
}

/// The rustls provider of both listeners: *ring*.
///
/// rustls 0.23.48 deprecated it because it has no post-quantum key exchange; the alternative,
/// aws-lc-rs, needs a C toolchain with CMake to build. The classical suites it offers (TLS 1.3
/// and 1.2 with ECDHE) are what the clients of this server use.
#[allow(deprecated)]
pub fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

/// The server side of the handshake on `io`, or `None` (logged at debug) when the client fails it or
/// does not finish within `timeout`.
pub async fn handshake<IO>(
    acceptor: &TlsAcceptor,
    io: IO,
    timeout: Duration,
) -> Option<TlsStream<IO>>
where
    IO: AsyncRead + AsyncWrite + Unpin,
{
    match tokio::time::timeout(timeout, acceptor.accept(io)).await {
        Ok(Ok(tls)) => Some(tls),
        Ok(Err(e)) => {
            tracing::debug!(error = %e, "TLS handshake failed");
            None
        }
        Err(_) => {
            tracing::debug!(
                timeout_ms = timeout.as_millis() as u64,
                "TLS handshake timed out"
            );
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_empty_and_mismatched_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let cert_path = dir.path().join("cert.pem");
        let key_path = dir.path().join("key.pem");
        let e = Tls::load(&cert_path, &key_path).unwrap_err().to_string();
        assert!(
            e.contains("certificate file") && e.contains("cert.pem"),
            "{e}"
        );

        let c = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
        std::fs::write(&cert_path, c.cert.pem()).unwrap();
        std::fs::write(&key_path, "not a key").unwrap();
        let e = Tls::load(&cert_path, &key_path).unwrap_err().to_string();
        assert!(e.contains("key file") && e.contains("key.pem"), "{e}");

        std::fs::write(&key_path, c.signing_key.serialize_pem()).unwrap();
        Tls::load(&cert_path, &key_path).unwrap();

        let other = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
        std::fs::write(&key_path, other.signing_key.serialize_pem()).unwrap();
        let e = Tls::load(&cert_path, &key_path).unwrap_err().to_string();
        assert!(e.contains("with key"), "{e}");

        std::fs::write(&cert_path, "").unwrap();
        let e = Tls::load(&cert_path, &key_path).unwrap_err().to_string();
        assert!(e.contains("no PEM certificate"), "{e}");
    }
}
