//! Files only the server's own user may read: the data directory, the ledger and the admin key hold
//! balances, key hashes and a secret, so they are created private (directory 0700, files 0600 on
//! Unix), and an existing one that others can read is reported once with the command that fixes it.

use std::io;
use std::path::Path;

/// Creates `dir` and its missing parents; the directory itself is created mode 0700.
pub fn create_dir(dir: &Path) -> io::Result<()> {
    let mut builder = std::fs::DirBuilder::new();
    builder.recursive(true);
    #[cfg(unix)]
    std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
    builder.create(dir)
}

/// Creates an empty file at `path`, mode 0600, unless one exists (SQLite takes an empty file as an
/// empty database and gives its WAL and shared-memory files the same permissions).
pub fn create_file(path: &Path) -> io::Result<()> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    match options.open(path) {
        Ok(_) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Ok(()),
        Err(e) => Err(e),
    }
}

/// True when users other than the owner may read or enter `path` (always false off Unix).
pub fn readable_by_others(path: &Path) -> io::Result<bool> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        Ok(std::fs::metadata(path)?.permissions().mode() & 0o077 != 0)
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        Ok(false)
    }
}

/// Logs a warning when `path` (a `what`) is open to other users.
pub fn warn_if_shared(path: &Path, what: &str) {
    if let Ok(true) = readable_by_others(path) {
        tracing::warn!(
            path = %path.display(),
            "the {what} is readable by other users; run `chmod go-rwx {}`",
            path.display()
        );
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn mode(p: &Path) -> u32 {
        std::fs::metadata(p).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn directories_and_files_are_created_private() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("a/data");
        create_dir(&dir).unwrap();
        assert_eq!(mode(&dir), 0o700);
        assert!(!readable_by_others(&dir).unwrap());
        let file = dir.join("ledger.sqlite");
        create_file(&file).unwrap();
        assert_eq!(mode(&file), 0o600);
        // An existing file is left as it is, and reported as shared when it is.
        std::fs::write(&file, b"x").unwrap();
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o644)).unwrap();
        create_file(&file).unwrap();
        assert_eq!(std::fs::read(&file).unwrap(), b"x");
        assert!(readable_by_others(&file).unwrap());
    }
}
