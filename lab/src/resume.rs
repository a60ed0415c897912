//! What a run directory records when its run starts (`resume.json`, written before the first label
//! is bought), so that an interrupted run can be resumed: the configuration, the server's run id and
//! where the server is (the embedded one's ledger and account, or a remote address).
//!
//! A resumed run opens nothing new: it takes up the recorded server run again and reruns from the
//! start with the same seed, so its requests repeat with the same idempotency keys and payloads,
//! the server replays what was bought before free of charge, and the run ends with the result
//! (curve, summary, model) an uninterrupted run would have had, having paid the same.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use stagger_learner::config::RunConfig;
use stagger_learner::error::LearnerError;

use crate::outputs::files;

/// The server a run buys from, as recorded.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RecordedServer {
    /// The embedded server, with its ledger kept on disk.
    Embedded {
        /// The ledger's data directory; `None`: `ledger/` inside the run directory (the default,
        /// which moves with the directory).
        data_dir: Option<PathBuf>,
        /// The learner's account in that ledger.
        account_id: String,
        /// The account's offline price, if set (`--offline-price`).
        offline_price: Option<u64>,
        /// The account's interactive price, if set (`--interactive-price`).
        interactive_price: Option<u64>,
    },
    /// A remote server (`--server`); resuming needs the same account's API key.
    Remote {
        /// The address the run started with.
        url: String,
    },
}

impl RecordedServer {
    /// The embedded server's data directory for run directory `dir`.
    pub fn data_dir(&self, dir: &Path) -> Option<PathBuf> {
        match self {
            RecordedServer::Embedded { data_dir, .. } => Some(
                data_dir
                    .clone()
                    .unwrap_or_else(|| dir.join(files::LEDGER_DIR)),
            ),
            RecordedServer::Remote { .. } => None,
        }
    }
}

/// The record of a started run (`resume.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResumeRecord {
    /// The configuration the run started with.
    pub config: RunConfig,
    /// The server's run id.
    pub run_id: String,
    /// Where the server is.
    pub server: RecordedServer,
}

fn output_err(path: &Path, e: impl std::fmt::Display) -> LearnerError {
    LearnerError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

impl ResumeRecord {
    /// Writes the record into run directory `dir` (a whole file or none: written aside, synced,
    /// then renamed).
    pub fn write(&self, dir: &Path) -> Result<(), LearnerError> {
        crate::outputs::create_dir(dir)?;
        let path = dir.join(files::RESUME);
        let tmp = dir.join(format!("{}.tmp", files::RESUME));
        let text = serde_json::to_string_pretty(self).map_err(|e| output_err(&path, e))? + "\n";
        let write = || -> std::io::Result<()> {
            use std::io::Write;
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(text.as_bytes())?;
            f.sync_all()?;
            std::fs::rename(&tmp, &path)
        };
        write().map_err(|e| output_err(&path, e))
    }

    /// The record of run directory `dir`, `None` when it has none.
    pub fn read(dir: &Path) -> Result<Option<Self>, LearnerError> {
        let path = dir.join(files::RESUME);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(output_err(&path, e)),
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| output_err(&path, format!("not a run record: {e}")))
    }

    /// Refuses to resume the run in `dir` with `config` and `server` unless both are the recorded
    /// ones; the error names every setting that differs.
    pub fn check_same(
        &self,
        dir: &Path,
        config: &RunConfig,
        server: &RecordedServer,
    ) -> Result<(), LearnerError> {
        let mut diffs = Vec::new();
        let json = |c: &RunConfig| {
            serde_json::to_value(c).map_err(|e| LearnerError::Config(format!("config: {e}")))
        };
        differences("", &json(&self.config)?, &json(config)?, &mut diffs);
        match (&self.server, server) {
            (RecordedServer::Remote { .. }, RecordedServer::Remote { .. }) => {}
            (RecordedServer::Embedded { .. }, RecordedServer::Remote { .. }) => diffs.push(
                "server: the run started with the embedded server (resume without --server)".into(),
            ),
            (RecordedServer::Remote { url }, RecordedServer::Embedded { .. }) => {
                diffs.push(format!(
                    "server: the run started with --server {url} (resume with it and its --api-key)"
                ))
            }
            (
                RecordedServer::Embedded {
                    data_dir: d1,
                    offline_price: o1,
                    interactive_price: i1,
                    ..
                },
                RecordedServer::Embedded {
                    data_dir: d2,
                    offline_price: o2,
                    interactive_price: i2,
                    ..
                },
            ) => {
                if d2.is_some() && d1 != d2 {
                    diffs.push(format!("data-dir: recorded {d1:?}, given {d2:?}"));
                }
                if o1 != o2 {
                    diffs.push(format!("offline-price: recorded {o1:?}, given {o2:?}"));
                }
                if i1 != i2 {
                    diffs.push(format!("interactive-price: recorded {i1:?}, given {i2:?}"));
                }
            }
        }
        if diffs.is_empty() {
            return Ok(());
        }
        Err(LearnerError::Config(format!(
            "cannot resume the run in {}: it started with other settings ({}); resume it with the \
             command line it started with, or start a new run in another --out directory",
            dir.display(),
            diffs.join("; ")
        )))
    }
}

/// Appends `path: recorded X, given Y` for every leaf where `a` and `b` differ.
fn differences(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let sub = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                differences(
                    &sub,
                    x.get(k).unwrap_or(&Value::Null),
                    y.get(k).unwrap_or(&Value::Null),
                    out,
                );
            }
        }
        _ if a != b => out.push(format!("{path}: recorded {a}, given {b}")),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stagger_learner::config::Algo;

    fn embedded() -> RecordedServer {
        RecordedServer::Embedded {
            data_dir: None,
            account_id: "acc".into(),
            offline_price: None,
            interactive_price: Some(2),
        }
    }

    #[test]
    fn a_record_round_trips_and_refuses_other_settings_by_name() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(ResumeRecord::read(dir.path()).unwrap(), None);
        let config = RunConfig::new(Algo::Stagger, "cartpole", "mlp", 300, 4);
        let record = ResumeRecord {
            config: config.clone(),
            run_id: "run-1".into(),
            server: embedded(),
        };
        record.write(dir.path()).unwrap();
        let read = ResumeRecord::read(dir.path()).unwrap().unwrap();
        assert_eq!(read, record);
        read.check_same(dir.path(), &config, &embedded()).unwrap();
        let mut other = config.clone();
        other.budget = 400;
        other.eval.every = 7;
        let e = read
            .check_same(dir.path(), &other, &embedded())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("budget: recorded 300, given 400") && e.contains("eval.every"),
            "{e}"
        );
        let remote = RecordedServer::Remote { url: "x".into() };
        let e = read
            .check_same(dir.path(), &config, &remote)
            .unwrap_err()
            .to_string();
        assert!(e.contains("embedded server"), "{e}");
        let cheaper = RecordedServer::Embedded {
            data_dir: None,
            account_id: "acc".into(),
            offline_price: None,
            interactive_price: None,
        };
        let e = read
            .check_same(dir.path(), &config, &cheaper)
            .unwrap_err()
            .to_string();
        assert!(e.contains("interactive-price"), "{e}");
    }
}
