//! The `[network]` section: connection hygiene of both listeners (timeouts, the connection cap,
//! HTTP/2 keep-alive) and optional TLS.
//!
//! Durations are whole milliseconds. Zero is refused for every one of them (a timeout of zero would
//! cut every connection at once; to make one effectively unlimited, set it high), and so is anything
//! over a day, which no timeout here needs.

use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// Longest duration any network setting accepts (one day), in milliseconds.
pub const MAX_DURATION_MS: u64 = 24 * 60 * 60 * 1000;

/// Connection settings of the gRPC and the HTTP listener (each has its own connection cap).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetworkConfig {
    /// Time an HTTP/1 client has to send a request's complete headers, and any client to finish
    /// the TLS handshake. Default 10 000 ms.
    pub header_read_timeout_ms: u64,
    /// A connection that reads and writes nothing for this long is closed. HTTP/2 keep-alive pings
    /// count as traffic, so a live gRPC client that sits silent between calls is kept; must be
    /// longer than `http2_keepalive_interval_ms`. Default 120 000 ms.
    pub idle_timeout_ms: u64,
    /// Most open connections per listener; over the cap a new connection is accepted and closed at
    /// once. Each connection holds a file descriptor and both listeners together can hold twice
    /// this, so at start the server raises its soft open-file limit toward the hard limit as far
    /// as `2 * max_connections` plus its own descriptors need, and lowers the cap of each listener
    /// to what the limit leaves when that is less (logged; the rule is in
    /// `crate::net::descriptors`). Default 400, which fits a soft limit of 1024 unchanged.
    pub max_connections: usize,
    /// Interval of the HTTP/2 pings the server sends on an open connection (both listeners).
    /// Default 30 000 ms.
    pub http2_keepalive_interval_ms: u64,
    /// A connection whose peer does not answer a ping within this is closed. Default 20 000 ms.
    pub http2_keepalive_timeout_ms: u64,
    /// Most concurrent HTTP/2 streams (calls) per connection. Default 256.
    pub max_concurrent_streams: u32,
    /// Time a request has to produce its response (HTTP: the whole response; gRPC: the response
    /// head, so open streams are not cut). Default 60 000 ms.
    pub request_timeout_ms: u64,
    /// PEM certificate chain; with `tls_key`, both listeners serve TLS only.
    pub tls_cert: Option<PathBuf>,
    /// PEM private key (PKCS#8, PKCS#1 or SEC1) of `tls_cert`.
    pub tls_key: Option<PathBuf>,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            header_read_timeout_ms: 10_000,
            idle_timeout_ms: 120_000,
            max_connections: 400,
            http2_keepalive_interval_ms: 30_000,
            http2_keepalive_timeout_ms: 20_000,
            max_concurrent_streams: 256,
            request_timeout_ms: 60_000,
            tls_cert: None,
            tls_key: None,
        }
    }
}

impl NetworkConfig {
    /// See [`NetworkConfig::header_read_timeout_ms`].
    pub fn header_read_timeout(&self) -> Duration {
        Duration::from_millis(self.header_read_timeout_ms)
    }

    /// See [`NetworkConfig::idle_timeout_ms`].
    pub fn idle_timeout(&self) -> Duration {
        Duration::from_millis(self.idle_timeout_ms)
    }

    /// See [`NetworkConfig::http2_keepalive_interval_ms`].
    pub fn http2_keepalive_interval(&self) -> Duration {
        Duration::from_millis(self.http2_keepalive_interval_ms)
    }

    /// See [`NetworkConfig::http2_keepalive_timeout_ms`].
    pub fn http2_keepalive_timeout(&self) -> Duration {
        Duration::from_millis(self.http2_keepalive_timeout_ms)
    }

    /// See [`NetworkConfig::request_timeout_ms`].
    pub fn request_timeout(&self) -> Duration {
        Duration::from_millis(self.request_timeout_ms)
    }

    /// The certificate and key files when TLS is on.
    pub fn tls(&self) -> Option<(&std::path::Path, &std::path::Path)> {
        match (&self.tls_cert, &self.tls_key) {
            (Some(c), Some(k)) => Some((c, k)),
            _ => None,
        }
    }

    /// Checks ranges (called by [`super::ServerConfig::validate`]).
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (name, ms) in [
            ("header_read_timeout_ms", self.header_read_timeout_ms),
            ("idle_timeout_ms", self.idle_timeout_ms),
            (
                "http2_keepalive_interval_ms",
                self.http2_keepalive_interval_ms,
            ),
            (
                "http2_keepalive_timeout_ms",
                self.http2_keepalive_timeout_ms,
            ),
            ("request_timeout_ms", self.request_timeout_ms),
        ] {
            if ms == 0 || ms > MAX_DURATION_MS {
                return Err(ConfigError::Invalid(format!(
                    "network.{name} must be between 1 and {MAX_DURATION_MS} ms, got {ms}"
                )));
            }
        }
        if self.idle_timeout_ms <= self.http2_keepalive_interval_ms {
            return Err(ConfigError::Invalid(format!(
                "network.idle_timeout_ms ({}) must be longer than network.http2_keepalive_interval_ms \
                 ({}), or a live client that only answers pings is cut",
                self.idle_timeout_ms, self.http2_keepalive_interval_ms
            )));
        }
        if self.max_connections == 0 || self.max_connections > 1 << 20 {
            return Err(ConfigError::Invalid(format!(
                "network.max_connections must be between 1 and {}, got {}",
                1 << 20,
                self.max_connections
            )));
        }
        if self.max_concurrent_streams == 0 {
            return Err(ConfigError::Invalid(
                "network.max_concurrent_streams must be at least 1".into(),
            ));
        }
        match (&self.tls_cert, &self.tls_key) {
            (Some(_), None) | (None, Some(_)) => Err(ConfigError::Invalid(
                "network.tls_cert and network.tls_key must be set together".into(),
            )),
            (Some(c), Some(k)) if c.as_os_str().is_empty() || k.as_os_str().is_empty() => {
                Err(ConfigError::Invalid(
                    "network.tls_cert and network.tls_key must not be empty".into(),
                ))
            }
            _ => Ok(()),
        }
    }
}

/// Raw `[network]` layer; every field optional so layers merge.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawNetwork {
    /// See [`NetworkConfig::header_read_timeout_ms`].
    pub header_read_timeout_ms: Option<u64>,
    /// See [`NetworkConfig::idle_timeout_ms`].
    pub idle_timeout_ms: Option<u64>,
    /// See [`NetworkConfig::max_connections`].
    pub max_connections: Option<usize>,
    /// See [`NetworkConfig::http2_keepalive_interval_ms`].
    pub http2_keepalive_interval_ms: Option<u64>,
    /// See [`NetworkConfig::http2_keepalive_timeout_ms`].
    pub http2_keepalive_timeout_ms: Option<u64>,
    /// See [`NetworkConfig::max_concurrent_streams`].
    pub max_concurrent_streams: Option<u32>,
    /// See [`NetworkConfig::request_timeout_ms`].
    pub request_timeout_ms: Option<u64>,
    /// See [`NetworkConfig::tls_cert`].
    pub tls_cert: Option<PathBuf>,
    /// See [`NetworkConfig::tls_key`].
    pub tls_key: Option<PathBuf>,
}

impl RawNetwork {
    /// Sets the field of the `STAGGER_*` variable `name`, if it is one of this section's.
    pub(super) fn set_from_env(&mut self, name: &str, value: &str) -> Result<(), ConfigError> {
        fn parse<T: std::str::FromStr>(name: &str, value: &str) -> Result<Option<T>, ConfigError>
        where
            T::Err: std::fmt::Display,
        {
            value
                .trim()
                .parse()
                .map(Some)
                .map_err(|e: T::Err| ConfigError::Env {
                    name: name.into(),
                    value: value.into(),
                    message: e.to_string(),
                })
        }
        match name {
            "STAGGER_HEADER_READ_TIMEOUT_MS" => self.header_read_timeout_ms = parse(name, value)?,
            "STAGGER_IDLE_TIMEOUT_MS" => self.idle_timeout_ms = parse(name, value)?,
            "STAGGER_MAX_CONNECTIONS" => self.max_connections = parse(name, value)?,
            "STAGGER_HTTP2_KEEPALIVE_INTERVAL_MS" => {
                self.http2_keepalive_interval_ms = parse(name, value)?
            }
            "STAGGER_HTTP2_KEEPALIVE_TIMEOUT_MS" => {
                self.http2_keepalive_timeout_ms = parse(name, value)?
            }
            "STAGGER_MAX_CONCURRENT_STREAMS" => self.max_concurrent_streams = parse(name, value)?,
            "STAGGER_REQUEST_TIMEOUT_MS" => self.request_timeout_ms = parse(name, value)?,
            "STAGGER_TLS_CERT" => self.tls_cert = Some(PathBuf::from(value)),
            "STAGGER_TLS_KEY" => self.tls_key = Some(PathBuf::from(value)),
            _ => {}
        }
        Ok(())
    }

    /// Overlays `other` on `self`: fields set in `other` win.
    pub(super) fn merge(&mut self, other: RawNetwork) {
        fn over<T>(a: &mut Option<T>, b: Option<T>) {
            if b.is_some() {
                *a = b;
            }
        }
        over(
            &mut self.header_read_timeout_ms,
            other.header_read_timeout_ms,
        );
        over(&mut self.idle_timeout_ms, other.idle_timeout_ms);
        over(&mut self.max_connections, other.max_connections);
        over(
            &mut self.http2_keepalive_interval_ms,
            other.http2_keepalive_interval_ms,
        );
        over(
            &mut self.http2_keepalive_timeout_ms,
            other.http2_keepalive_timeout_ms,
        );
        over(
            &mut self.max_concurrent_streams,
            other.max_concurrent_streams,
        );
        over(&mut self.request_timeout_ms, other.request_timeout_ms);
        over(&mut self.tls_cert, other.tls_cert);
        over(&mut self.tls_key, other.tls_key);
    }

    /// Fills defaults (validated with the whole configuration).
    pub(super) fn into_config(self) -> NetworkConfig {
        let d = NetworkConfig::default();
        NetworkConfig {
            header_read_timeout_ms: self
                .header_read_timeout_ms
                .unwrap_or(d.header_read_timeout_ms),
            idle_timeout_ms: self.idle_timeout_ms.unwrap_or(d.idle_timeout_ms),
            max_connections: self.max_connections.unwrap_or(d.max_connections),
            http2_keepalive_interval_ms: self
                .http2_keepalive_interval_ms
                .unwrap_or(d.http2_keepalive_interval_ms),
            http2_keepalive_timeout_ms: self
                .http2_keepalive_timeout_ms
                .unwrap_or(d.http2_keepalive_timeout_ms),
            max_concurrent_streams: self
                .max_concurrent_streams
                .unwrap_or(d.max_concurrent_streams),
            request_timeout_ms: self.request_timeout_ms.unwrap_or(d.request_timeout_ms),
            tls_cert: self.tls_cert,
            tls_key: self.tls_key,
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::super::{CliArgs, RawConfig};
    use super::*;

    #[test]
    fn defaults_are_valid_and_idle_outlasts_the_keepalive_interval() {
        let d = NetworkConfig::default();
        d.validate().unwrap();
        assert!(d.idle_timeout() > d.http2_keepalive_interval());
        assert!(d.tls().is_none());
    }

    #[test]
    fn the_example_file_shows_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("stagger-server.example.toml");
        let c = RawConfig::from_file(&path).unwrap().into_config().unwrap();
        assert_eq!(c.network, NetworkConfig::default());
    }

    #[test]
    fn layers_merge_and_flags_set_the_tls_files() {
        let mut raw = RawConfig::from_toml(
            "[network]\nidle_timeout_ms = 5000\nhttp2_keepalive_interval_ms = 1000\nmax_connections = 7\n",
            Path::new("x.toml"),
        )
        .unwrap();
        raw.merge(
            RawConfig::from_env([
                ("STAGGER_MAX_CONNECTIONS".to_string(), "9".to_string()),
                ("STAGGER_REQUEST_TIMEOUT_MS".to_string(), "1500".to_string()),
            ])
            .unwrap(),
        );
        let flags = CliArgs {
            tls_cert: Some(PathBuf::from("/c.pem")),
            tls_key: Some(PathBuf::from("/k.pem")),
            ..CliArgs::default()
        };
        raw.merge(flags.to_raw());
        let n = raw.into_config().unwrap().network;
        assert_eq!(n.idle_timeout_ms, 5000);
        assert_eq!(n.max_connections, 9);
        assert_eq!(n.request_timeout(), Duration::from_millis(1500));
        assert_eq!(n.header_read_timeout_ms, 10_000);
        assert_eq!(n.tls(), Some((Path::new("/c.pem"), Path::new("/k.pem"))));
    }

    #[test]
    fn bad_values_are_refused_with_the_key_named() {
        let refused = |toml: &str, needle: &str| {
            let e = RawConfig::from_toml(toml, Path::new("x.toml"))
                .unwrap()
                .into_config()
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{toml}: {e}");
        };
        refused(
            "[network]\nheader_read_timeout_ms = 0\n",
            "header_read_timeout_ms",
        );
        refused("[network]\nrequest_timeout_ms = 0\n", "request_timeout_ms");
        refused(
            "[network]\nidle_timeout_ms = 999999999999\n",
            "idle_timeout_ms",
        );
        refused(
            "[network]\nidle_timeout_ms = 1000\nhttp2_keepalive_interval_ms = 1000\n",
            "longer than",
        );
        refused("[network]\nmax_connections = 0\n", "max_connections");
        refused(
            "[network]\nmax_concurrent_streams = 0\n",
            "max_concurrent_streams",
        );
        refused("[network]\ntls_cert = \"/c.pem\"\n", "set together");
        let e = RawConfig::from_env([("STAGGER_IDLE_TIMEOUT_MS".to_string(), "soon".to_string())])
            .unwrap_err();
        assert!(e.to_string().contains("STAGGER_IDLE_TIMEOUT_MS"), "{e}");
        let e = RawConfig::from_toml("[network]\ntimeout = 3\n", Path::new("x.toml")).unwrap_err();
        assert!(e.to_string().contains("timeout"), "{e}");
    }
}
