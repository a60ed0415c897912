//! API keys: generation, hashing, `authorization: Bearer <key>` parsing, and the admin key
//! (configured, or generated at first start and saved in the data directory with mode 0600).

use std::io;
use std::path::Path;

use rand::RngCore;
use sha2::{Digest, Sha256};

use crate::error::ServiceError;

/// Prefix of account API keys.
pub const ACCOUNT_KEY_PREFIX: &str = "stg_";
/// Prefix of generated admin keys.
pub const ADMIN_KEY_PREFIX: &str = "stgadmin_";

/// A fresh random key (32 bytes from the OS-seeded CSPRNG, hex) with a prefix.
pub fn generate_key(prefix: &str) -> String {
    let mut bytes = [0u8; 32];
    rand::rng().fill_bytes(&mut bytes);
    format!("{prefix}{}", hex::encode(bytes))
}

/// SHA-256 of a key, hex; the only form in which keys are stored.
pub fn hash_key(key: &str) -> String {
    hex::encode(Sha256::digest(key.as_bytes()))
}

/// Extracts the key of an `authorization` header value (`Bearer <key>`, scheme case-insensitive).
pub fn parse_bearer(header: Option<&str>) -> Result<&str, ServiceError> {
    let value = header.ok_or_else(|| {
        ServiceError::Unauthenticated("missing authorization: Bearer <api key>".into())
    })?;
    let (scheme, key) = value.trim().split_once(' ').ok_or_else(|| {
        ServiceError::Unauthenticated("authorization must be `Bearer <api key>`".into())
    })?;
    let key = key.trim();
    if !scheme.eq_ignore_ascii_case("bearer") || key.is_empty() {
        return Err(ServiceError::Unauthenticated(
            "authorization must be `Bearer <api key>`".into(),
        ));
    }
    Ok(key)
}

/// Where the admin key came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdminKeySource {
    /// From the configuration (file, `STAGGER_ADMIN_KEY`).
    Configured,
    /// Read from the data directory's key file.
    File,
    /// Generated now and saved to the key file.
    Generated,
}

/// The admin key: the configured one, else the saved one, else a new one saved with mode 0600.
pub fn load_or_create_admin_key(
    configured: Option<&str>,
    path: &Path,
) -> io::Result<(String, AdminKeySource)> {
    if let Some(k) = configured {
        return Ok((k.to_owned(), AdminKeySource::Configured));
    }
    match std::fs::read_to_string(path) {
        Ok(text) if !text.trim().is_empty() => {
            crate::private_files::warn_if_shared(path, "admin key file");
            return Ok((text.trim().to_owned(), AdminKeySource::File));
        }
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    let key = generate_key(ADMIN_KEY_PREFIX);
    write_private(path, &format!("{key}\n"))?;
    Ok((key, AdminKeySource::Generated))
}

#[cfg(unix)]
fn write_private(path: &Path, text: &str) -> io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    f.write_all(text.as_bytes())?;
    f.sync_all()
}

#[cfg(not(unix))]
fn write_private(path: &Path, text: &str) -> io::Result<()> {
    std::fs::write(path, text)
}

/// Compares two secrets in time independent of where they differ (on their hashes).
pub fn same_secret(a_hash: &str, b_hash: &str) -> bool {
    let (a, b) = (a_hash.as_bytes(), b_hash.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bearer_parsing() {
        assert_eq!(parse_bearer(Some("Bearer abc")).unwrap(), "abc");
        assert_eq!(parse_bearer(Some("bearer  abc ")).unwrap(), "abc");
        for bad in [
            None,
            Some(""),
            Some("abc"),
            Some("Basic abc"),
            Some("Bearer  "),
        ] {
            assert!(
                matches!(parse_bearer(bad), Err(ServiceError::Unauthenticated(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn keys_are_random_and_hashed() {
        let a = generate_key(ACCOUNT_KEY_PREFIX);
        let b = generate_key(ACCOUNT_KEY_PREFIX);
        assert_ne!(a, b);
        assert!(a.starts_with(ACCOUNT_KEY_PREFIX));
        assert_eq!(hash_key(&a).len(), 64);
        assert!(same_secret(&hash_key(&a), &hash_key(&a)));
        assert!(!same_secret(&hash_key(&a), &hash_key(&b)));
    }

    #[test]
    fn admin_key_is_generated_once_and_private() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("admin.key");
        let (k1, s1) = load_or_create_admin_key(None, &path).unwrap();
        let (k2, s2) = load_or_create_admin_key(None, &path).unwrap();
        assert_eq!((s1, s2), (AdminKeySource::Generated, AdminKeySource::File));
        assert_eq!(k1, k2);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        let (k3, s3) = load_or_create_admin_key(Some("configured-key-123456"), &path).unwrap();
        assert_eq!(
            (k3.as_str(), s3),
            ("configured-key-123456", AdminKeySource::Configured)
        );
    }
}
