//! What the run-directory tests share: running the real `stagger-learner` binary against its
//! embedded server, and reading a run's files and ledger.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `stagger-learner` binary of this build.
pub fn learner() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stagger-learner"));
    c.env_remove("STAGGER_SERVER")
        .env_remove("STAGGER_API_KEY")
        .env_remove("STAGGER_CA_CERT");
    c
}

/// Runs `stagger-learner run ARGS --out OUT EXTRA` to its end.
pub fn run(args: &[&str], out: &Path, extra: &[&str]) -> Output {
    learner()
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("the stagger-learner binary starts")
}

/// Fails the test with the command's output unless it succeeded.
pub fn assert_ok(what: &str, o: &Output) {
    assert!(
        o.status.success(),
        "{what} failed ({}):\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A file of a run directory as text.
pub fn text(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A JSON file of a run directory.
pub fn json(dir: &Path, name: &str) -> serde_json::Value {
    serde_json::from_str(&text(dir, name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// The lines of a JSON-lines file of a run directory.
pub fn json_lines(dir: &Path, name: &str) -> Vec<serde_json::Value> {
    text(dir, name)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{name}: {e}: {l}")))
        .collect()
}

/// The embedded server's ledger file in run directory `dir` (the default data directory).
pub fn ledger_file(dir: &Path) -> PathBuf {
    dir.join("ledger").join("ledger.sqlite")
}

/// Credits charged and charge entries in the ledger at `path`, for every run in it (0, 0 while
/// the file or its tables do not exist yet).
pub fn ledger_charges(path: &Path) -> (u64, u64) {
    if !path.exists() {
        return (0, 0);
    }
    let flags = rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY;
    let Ok(conn) = rusqlite::Connection::open_with_flags(path, flags) else {
        return (0, 0);
    };
    conn.query_row(
        "SELECT COALESCE(SUM(amount), 0), COUNT(*) FROM charges",
        [],
        |r| Ok((r.get::<_, i64>(0)? as u64, r.get::<_, i64>(1)? as u64)),
    )
    .unwrap_or((0, 0))
}
