//! Experts declared in the configuration, beside the built-in ones: an ONNX file run in process, an
//! expert worker process reached over gRPC (`expert.v1`), or people answering on the annotation
//! page. One `[[expert]]` table each:
//!
//! ```toml
//! [[expert]]
//! name = "cartpole-onnx"
//! kind = "onnx"
//! file = "experts/CartPole-v1.onnx"
//! environment = "cartpole"          # its spaces are the environment's
//! prices = { interactive = 2 }
//!
//! [[expert]]
//! name = "cartpole-worker"
//! kind = "worker"
//! address = "http://127.0.0.1:50061"
//! environment = "cartpole"
//! deadline_ms = 2000                # an answer later than this is UNAVAILABLE, not charged
//!
//! [[expert]]
//! name = "hopper-bullet-sampled"
//! kind = "sampled"
//! of = "hopper-bullet"              # a built-in expert with a Gaussian or softmax head
//!                                   # (environment: the built-in's unless given)
//!
//! [[expert]]
//! name = "cartpole-human"
//! kind = "human"
//! environment = "cartpole"          # the page draws the state when it can
//! deadline_ms = 50000              # under network.request_timeout_ms
//!
//! [annotators]                      # who may answer on the annotation page
//! alice = "<sha256 hex of alice's key>"                  # every human expert
//! bob = { key_sha256 = "<sha256 hex>", experts = ["cartpole-human"] }  # these only
//! ```
//!
//! Without an environment an expert labels submitted states only, and declares its spaces
//! (`observation_space = { type = "box", low = [-inf, -inf], high = [inf, inf] }`,
//! `action_space = { type = "discrete", n = 2 }`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use stagger_core::Space;

use super::{ConfigError, MAX_DURATION_MS, PriceOverride};

/// Default deadline of a worker's answer.
pub const DEFAULT_WORKER_DEADLINE_MS: u64 = 5_000;
/// Default time a request to a human expert waits for its labels (under the default
/// `network.request_timeout_ms` of 60 s, which cuts any longer request).
pub const DEFAULT_HUMAN_DEADLINE_MS: u64 = 50_000;

/// Where a declared expert's labels come from (`sampled` is the papers' "noisy expert": a
/// built-in expert's labels and demonstrations drawn from its action distribution, each request's
/// draws seeded from its run and idempotency key so that a retry draws the same).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ExpertSource {
    /// An ONNX model, run in process (needs the server's `onnx` feature).
    Onnx {
        /// The model file.
        file: PathBuf,
    },
    /// An expert worker process serving `expert.v1`.
    Worker {
        /// Its URL, `http://host:port` (plain HTTP/2).
        address: String,
        /// How long one answer may take.
        deadline_ms: u64,
    },
    /// People, on the annotation page.
    Human {
        /// How long a request waits for all its labels.
        deadline_ms: u64,
    },
    /// A built-in expert whose actions are draws from its action distribution.
    Sampled {
        /// The built-in expert.
        of: String,
    },
}

impl ExpertSource {
    /// The kind's name, as the configuration spells it.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Onnx { .. } => "onnx",
            Self::Worker { .. } => "worker",
            Self::Human { .. } => "human",
            Self::Sampled { .. } => "sampled",
        }
    }
}

/// A validated `[[expert]]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeclaredExpert {
    /// Its name in the catalogue (not a built-in expert's).
    pub name: String,
    /// The environment it acts in; its spaces are then the environment's.
    pub environment: Option<String>,
    /// One line for the catalogue.
    pub description: Option<String>,
    /// Spaces, required without an environment.
    pub observation_space: Option<Space>,
    /// See `observation_space`.
    pub action_space: Option<Space>,
    /// Where its labels come from.
    pub source: ExpertSource,
}

/// One raw `[[expert]]` table (every field optional, checked by [`RawExpert::validate`]).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawExpert {
    /// See [`DeclaredExpert::name`].
    pub name: Option<String>,
    /// `onnx`, `worker`, `human` or `sampled`.
    pub kind: Option<String>,
    /// The ONNX file (`onnx`).
    pub file: Option<PathBuf>,
    /// The worker's URL (`worker`).
    pub address: Option<String>,
    /// The built-in expert sampled (`sampled`).
    pub of: Option<String>,
    /// Deadline in milliseconds (`worker`, `human`).
    pub deadline_ms: Option<u64>,
    /// See [`DeclaredExpert::environment`].
    pub environment: Option<String>,
    /// See [`DeclaredExpert::description`].
    pub description: Option<String>,
    /// See [`DeclaredExpert::observation_space`].
    pub observation_space: Option<Space>,
    /// See [`DeclaredExpert::action_space`].
    pub action_space: Option<Space>,
    /// Its prices (defaults: the server's).
    pub prices: Option<PriceOverride>,
}

impl RawExpert {
    /// Checks the table: the fields its kind needs, none it does not take.
    pub fn validate(
        self,
        index: usize,
    ) -> Result<(DeclaredExpert, Option<PriceOverride>), ConfigError> {
        let at = |m: String| ConfigError::Invalid(format!("expert[{index}]: {m}"));
        let name = self
            .name
            .filter(|n| !n.trim().is_empty())
            .ok_or_else(|| at("needs a name".into()))?;
        if name.len() > 128 || name.chars().any(|c| c.is_whitespace() || c.is_control()) {
            return Err(at(format!(
                "name {name:?} must be at most 128 characters without whitespace"
            )));
        }
        let at = |m: String| ConfigError::Invalid(format!("expert {name:?}: {m}"));
        let kind = self.kind.as_deref().unwrap_or("");
        let unexpected = |field: &str, set: bool| -> Result<(), ConfigError> {
            if set {
                Err(at(format!("`{field}` does not apply to kind = {kind:?}")))
            } else {
                Ok(())
            }
        };
        let deadline = |default: u64| -> Result<u64, ConfigError> {
            let d = self.deadline_ms.unwrap_or(default);
            if d == 0 || d > MAX_DURATION_MS {
                return Err(at(format!(
                    "deadline_ms must be between 1 and {MAX_DURATION_MS}, got {d}"
                )));
            }
            Ok(d)
        };
        let source = match kind {
            "onnx" | "worker" | "human" if self.of.is_some() => {
                return Err(at(format!("`of` does not apply to kind = {kind:?}")));
            }
            "sampled" => {
                unexpected("file", self.file.is_some())?;
                unexpected("address", self.address.is_some())?;
                unexpected("deadline_ms", self.deadline_ms.is_some())?;
                if self.observation_space.is_some() || self.action_space.is_some() {
                    return Err(at(
                        "a sampled expert's spaces are its built-in expert's; drop \
                         observation_space and action_space"
                            .into(),
                    ));
                }
                let of = self
                    .of
                    .clone()
                    .filter(|o| !o.trim().is_empty())
                    .ok_or_else(|| at("kind = \"sampled\" needs `of`, a built-in expert".into()))?;
                ExpertSource::Sampled { of }
            }
            "onnx" => {
                unexpected("address", self.address.is_some())?;
                unexpected("deadline_ms", self.deadline_ms.is_some())?;
                let file = self
                    .file
                    .clone()
                    .ok_or_else(|| at("kind = \"onnx\" needs `file`".into()))?;
                ExpertSource::Onnx { file }
            }
            "worker" => {
                unexpected("file", self.file.is_some())?;
                let address = self
                    .address
                    .clone()
                    .ok_or_else(|| at("kind = \"worker\" needs `address`".into()))?;
                // Plain HTTP/2 only: the server's gRPC client has no TLS of its own (a worker
                // runs beside the server, or behind a TLS-terminating proxy).
                if !address.starts_with("http://") {
                    return Err(at(format!(
                        "address {address:?} must be an http:// URL (workers are reached over \
                         plain HTTP/2)"
                    )));
                }
                ExpertSource::Worker {
                    address,
                    deadline_ms: deadline(DEFAULT_WORKER_DEADLINE_MS)?,
                }
            }
            "human" => {
                unexpected("file", self.file.is_some())?;
                unexpected("address", self.address.is_some())?;
                ExpertSource::Human {
                    deadline_ms: deadline(DEFAULT_HUMAN_DEADLINE_MS)?,
                }
            }
            other => {
                return Err(at(format!(
                    "kind must be \"onnx\", \"worker\", \"human\" or \"sampled\", got {other:?}"
                )));
            }
        };
        let environment = self.environment.filter(|e| !e.is_empty());
        match (&environment, &self.observation_space, &self.action_space) {
            (Some(_), None, None) | (None, Some(_), Some(_)) => {}
            // The built-in expert's environment, unless another is named.
            (None, None, None) if matches!(source, ExpertSource::Sampled { .. }) => {}
            (Some(_), _, _) => {
                return Err(at(
                    "with an environment the spaces are the environment's; drop \
                     observation_space and action_space"
                        .into(),
                ));
            }
            (None, _, _) => {
                return Err(at(
                    "needs an environment, or both observation_space and action_space".into(),
                ));
            }
        }
        for space in [&self.observation_space, &self.action_space]
            .into_iter()
            .flatten()
        {
            check_space(space).map_err(&at)?;
        }
        Ok((
            DeclaredExpert {
                name,
                environment,
                description: self.description,
                observation_space: self.observation_space,
                action_space: self.action_space,
                source,
            },
            self.prices,
        ))
    }
}

fn check_space(space: &Space) -> Result<(), String> {
    match space {
        Space::Discrete { n } if *n == 0 => Err("a discrete space needs n >= 1".into()),
        Space::Box { low, high } if low.is_empty() || low.len() != high.len() => {
            Err("a box space needs as many low as high bounds, at least one".into())
        }
        Space::Box { low, high }
            if low
                .iter()
                .zip(high)
                .any(|(l, h)| l.is_nan() || h.is_nan() || l > h) =>
        {
            Err("a box space needs low <= high in every dimension".into())
        }
        _ => Ok(()),
    }
}

/// Validates the `[[expert]]` tables: each on its own, names unique, prices merged into the
/// per-expert overrides (one price per expert, not in both places).
pub fn validate_declared(
    raw: Vec<RawExpert>,
    price_overrides: &mut BTreeMap<String, PriceOverride>,
) -> Result<Vec<DeclaredExpert>, ConfigError> {
    let mut out: Vec<DeclaredExpert> = Vec::with_capacity(raw.len());
    for (i, r) in raw.into_iter().enumerate() {
        let (decl, prices) = r.validate(i)?;
        if out.iter().any(|d| d.name == decl.name) {
            return Err(ConfigError::Invalid(format!(
                "expert {:?} is declared twice",
                decl.name
            )));
        }
        if let Some(p) = prices {
            if price_overrides.contains_key(&decl.name) {
                return Err(ConfigError::Invalid(format!(
                    "expert {:?} has prices in its [[expert]] table and in [prices.experts]; \
                     give them in one place",
                    decl.name
                )));
            }
            price_overrides.insert(decl.name.clone(), p);
        }
        out.push(decl);
    }
    Ok(out)
}

/// One `[annotators]` entry as written: the key's hash alone (every human expert), or a table
/// with the hash and the human experts the annotator answers for.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum RawAnnotator {
    /// `name = "<sha256>"`.
    Hash(String),
    /// `name = { key_sha256 = "<sha256>", experts = ["..."] }`.
    Scoped {
        /// SHA-256 hex of the key.
        key_sha256: String,
        /// The human experts they answer for.
        experts: Vec<String>,
    },
}

impl From<String> for RawAnnotator {
    fn from(hash: String) -> Self {
        Self::Hash(hash)
    }
}

/// A validated annotator: who may answer on the annotation page, and for which experts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AnnotatorConfig {
    /// SHA-256 hex of the key (64 lowercase digits).
    pub key_sha256: String,
    /// The human experts they see and label; `None`: every one.
    pub experts: Option<Vec<String>>,
}

impl AnnotatorConfig {
    /// An annotator of every human expert, by the hash of their key.
    pub fn for_every_expert(key_sha256: impl Into<String>) -> Self {
        Self {
            key_sha256: key_sha256.into(),
            experts: None,
        }
    }
}

/// Validates `[annotators]`: name -> SHA-256 of the key (64 lowercase hex digits), optionally with
/// the experts the annotator answers for (checked against the catalogue at start).
pub fn validate_annotators(
    raw: BTreeMap<String, RawAnnotator>,
) -> Result<BTreeMap<String, AnnotatorConfig>, ConfigError> {
    let mut out = BTreeMap::new();
    for (name, entry) in raw {
        let (hash, experts) = match entry {
            RawAnnotator::Hash(h) => (h, None),
            RawAnnotator::Scoped {
                key_sha256,
                experts,
            } => {
                if experts.is_empty() {
                    return Err(ConfigError::Invalid(format!(
                        "annotators.{name}.experts is empty: list the human experts they \
                         answer for, or give the key's hash alone for every one"
                    )));
                }
                (key_sha256, Some(experts))
            }
        };
        if name.is_empty() || name.len() > 64 || name.chars().any(|c| c.is_whitespace()) {
            return Err(ConfigError::Invalid(format!(
                "annotator name {name:?} must be 1 to 64 characters without whitespace"
            )));
        }
        let hash = hash.trim().to_ascii_lowercase();
        if hash.len() != 64 || !hash.chars().all(|c| c.is_ascii_hexdigit()) {
            return Err(ConfigError::Invalid(format!(
                "annotators.{name} must be the SHA-256 of the key in hex (64 digits; \
                 `printf %s KEY | sha256sum`), not the key itself"
            )));
        }
        out.insert(
            name,
            AnnotatorConfig {
                key_sha256: hash,
                experts,
            },
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RawConfig;
    use std::path::Path;

    fn load(toml: &str) -> Result<crate::ServerConfig, ConfigError> {
        RawConfig::from_toml(toml, Path::new("x.toml"))?.into_config()
    }

    #[test]
    fn each_kind_reads_with_its_fields_and_defaults() {
        let c = load(
            r#"
[[expert]]
name = "a"
kind = "onnx"
file = "a.onnx"
environment = "cartpole"
prices = { interactive = 3 }

[[expert]]
name = "b"
kind = "worker"
address = "http://127.0.0.1:9"
observation_space = { type = "box", low = [-inf, -1.0], high = [inf, 1.0] }
action_space = { type = "discrete", n = 2 }

[[expert]]
name = "c"
kind = "human"
environment = "pendulum"
deadline_ms = 1500

[annotators]
alice = "2CF24DBA5FB0A30E26E83B2AC5B9E29E1B161E5C1FA7425E73043362938B9824"
bob = { key_sha256 = "2cf24dba5fb0a30e26e83b2ac5b9e29e1b161e5c1fa7425e73043362938b9824", experts = ["c"] }
"#,
        )
        .unwrap();
        assert_eq!(c.declared_experts.len(), 3);
        assert_eq!(
            c.declared_experts[0].source,
            ExpertSource::Onnx {
                file: "a.onnx".into()
            }
        );
        assert_eq!(c.prices.for_expert("a"), (1, 3));
        assert_eq!(
            c.declared_experts[1].source,
            ExpertSource::Worker {
                address: "http://127.0.0.1:9".into(),
                deadline_ms: DEFAULT_WORKER_DEADLINE_MS
            }
        );
        assert_eq!(
            c.declared_experts[1].observation_space,
            Some(Space::Box {
                low: vec![f32::NEG_INFINITY, -1.0],
                high: vec![f32::INFINITY, 1.0]
            })
        );
        assert_eq!(
            c.declared_experts[2].source,
            ExpertSource::Human { deadline_ms: 1500 }
        );
        assert_eq!(
            c.annotators["alice"],
            AnnotatorConfig::for_every_expert(
                "2cf24dba5fb0a30e26e83b2ac5b9e29e1b161e5c1fa7425e73043362938b9824"
            )
        );
        assert_eq!(c.annotators["bob"].experts, Some(vec!["c".to_owned()]));
    }

    #[test]
    fn a_table_that_does_not_fit_its_kind_is_a_clear_error() {
        let cases = [
            (
                "name = \"x\"\nkind = \"onnx\"\nenvironment = \"cartpole\"",
                "needs `file`",
            ),
            (
                "name = \"x\"\nkind = \"worker\"\nenvironment = \"cartpole\"",
                "needs `address`",
            ),
            (
                "name = \"x\"\nkind = \"worker\"\naddress = \"127.0.0.1:9\"\nenvironment = \"cartpole\"",
                "http://",
            ),
            (
                "name = \"x\"\nkind = \"robot\"\nenvironment = \"cartpole\"",
                "kind must be",
            ),
            (
                "name = \"x\"\nkind = \"human\"\nfile = \"a.onnx\"\nenvironment = \"cartpole\"",
                "does not apply",
            ),
            ("name = \"x\"\nkind = \"human\"", "needs an environment"),
            (
                "name = \"x\"\nkind = \"human\"\nenvironment = \"cartpole\"\naction_space = { type = \"discrete\", n = 2 }",
                "drop",
            ),
            (
                "name = \"x\"\nkind = \"human\"\nenvironment = \"cartpole\"\ndeadline_ms = 0",
                "deadline_ms",
            ),
            (
                "name = \"x\"\nkind = \"human\"\nobservation_space = { type = \"discrete\", n = 0 }\naction_space = { type = \"discrete\", n = 2 }",
                "n >= 1",
            ),
            (
                "kind = \"human\"\nenvironment = \"cartpole\"",
                "needs a name",
            ),
            (
                "name = \"x\"\nkind = \"human\"\nenvironment = \"cartpole\"\ncolour = 1",
                "unknown field",
            ),
        ];
        for (table, want) in cases {
            let e = load(&format!("[[expert]]\n{table}\n"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{table}: {e}");
        }
        let long = "[[expert]]\nname = \"x\"\nkind = \"human\"\nenvironment = \"cartpole\"\ndeadline_ms = 60000\n";
        assert!(
            load(long)
                .unwrap_err()
                .to_string()
                .contains("request_timeout_ms")
        );
        let raised = format!("{long}[network]\nrequest_timeout_ms = 600000\n");
        assert!(load(&raised).is_ok());
        let twice = "[[expert]]\nname = \"x\"\nkind = \"human\"\nenvironment = \"cartpole\"\n";
        let e = load(&format!("{twice}{twice}")).unwrap_err().to_string();
        assert!(e.contains("declared twice"), "{e}");
        let both = "[prices.experts.x]\ninteractive = 2\n[[expert]]\nname = \"x\"\nkind = \"human\"\nenvironment = \"cartpole\"\nprices = { interactive = 3 }\n";
        assert!(load(both).unwrap_err().to_string().contains("one place"));
        let plain_key = "[annotators]\nalice = \"not-a-hash-but-the-key\"\n";
        assert!(load(plain_key).unwrap_err().to_string().contains("SHA-256"));
        let no_experts = format!(
            "[annotators]\nbob = {{ key_sha256 = \"{}\", experts = [] }}\n",
            "0".repeat(64)
        );
        assert!(load(&no_experts).unwrap_err().to_string().contains("empty"));
    }
}
