//! What the server offers: environments (as factories, since every demonstration needs a fresh one)
//! and loaded experts, by name.
//!
//! - `declared`: the `[[expert]]` tables of the configuration made into catalogue entries, each
//!   checked at start, and [`spaces_fit`], whether an expert may serve in an environment.

mod declared;

use std::collections::BTreeMap;
use std::fmt;
use std::sync::{Arc, OnceLock};

use stagger_core::{Env, EnvFault, Expert, FaultKind, Space};

use crate::config::ServerConfig;
use crate::experts::{DeskLimits, HumanDesk, Labeller};

pub use declared::spaces_fit;

/// Makes a fresh, time-limited environment (a bridged one can fail to start).
pub type EnvFactory = Arc<dyn Fn() -> Result<Box<dyn Env>, EnvFault> + Send + Sync>;

/// One environment the server can roll experts out in.
#[derive(Clone)]
pub struct EnvSpec {
    /// Name.
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Time limit `H`.
    pub horizon: usize,
    /// Observation space.
    pub observation_space: Space,
    /// Action space.
    pub action_space: Space,
    /// Makes a fresh instance.
    pub factory: EnvFactory,
    /// True when it runs through the environment bridge (a Python worker process per instance).
    pub bridged: bool,
}

impl EnvSpec {
    /// The spec of a registry environment, made by `registry::make_env`.
    pub fn from_registry(entry: stagger_core::registry::EnvEntry) -> Self {
        let name = entry.name.clone();
        let factory_name = name.clone();
        Self {
            bridged: stagger_core::registry::is_bridged(&name),
            name,
            description: entry.description,
            horizon: entry.horizon,
            observation_space: entry.observation_space,
            action_space: entry.action_space,
            factory: Arc::new(move || {
                stagger_core::registry::make_env(&factory_name).map_err(|e| match e {
                    stagger_core::RegistryError::Bridge(fault) => fault,
                    e => EnvFault::new(&factory_name, FaultKind::Unavailable, e.to_string()),
                })
            }),
        }
    }
}

/// One served expert.
#[derive(Clone)]
pub struct ExpertSpec {
    /// Name.
    pub name: String,
    /// The environment it acts in, if the server has it.
    pub environment: Option<String>,
    /// One-line description.
    pub description: String,
    /// Space of the states it labels (they are checked against it before it sees them).
    pub observation_space: Space,
    /// Space of its actions (every label is checked against it before it is charged).
    pub action_space: Space,
    /// Where its labels come from.
    pub labeller: Labeller,
    /// Its reference return, once computed (shared by clones).
    reference: Arc<OnceLock<Option<f64>>>,
}

impl ExpertSpec {
    /// An in-process expert acting in `environment` (if the server has it).
    pub fn new(
        name: impl Into<String>,
        environment: Option<String>,
        description: impl Into<String>,
        expert: Arc<dyn Expert>,
    ) -> Self {
        let (observation_space, action_space) = (
            expert.observation_space().clone(),
            expert.action_space().clone(),
        );
        Self::with_labeller(
            name,
            environment,
            description,
            observation_space,
            action_space,
            Labeller::InProcess(expert),
        )
    }

    /// An expert whose labels come from `labeller` (a worker process, people).
    pub fn with_labeller(
        name: impl Into<String>,
        environment: Option<String>,
        description: impl Into<String>,
        observation_space: Space,
        action_space: Space,
        labeller: Labeller,
    ) -> Self {
        let reference = Arc::new(OnceLock::new());
        if !matches!(labeller, Labeller::InProcess(_) | Labeller::Sampled(_)) {
            // Its return would take episodes of a worker's or a person's time: not measured.
            let _ = reference.set(None);
        }
        Self {
            name: name.into(),
            environment,
            description: description.into(),
            observation_space,
            action_space,
            labeller,
            reference,
        }
    }

    /// The expert as the server runs it, when it runs in process (which rollouts need; a sampled
    /// expert's deterministic base).
    pub fn in_process(&self) -> Option<&Arc<dyn Expert>> {
        match &self.labeller {
            Labeller::InProcess(e) | Labeller::Sampled(e) => Some(e),
            _ => None,
        }
    }

    /// The expert that acts in a rollout whose draws are seeded with `seed`: the in-process
    /// expert itself, or for a sampled one its draws from that seed.
    pub fn rollout_expert(&self, seed: u64) -> Option<Arc<dyn Expert>> {
        match &self.labeller {
            Labeller::InProcess(e) => Some(e.clone()),
            Labeller::Sampled(e) => {
                Some(Arc::new(stagger_core::SampledExpert::new(e.clone(), seed)))
            }
            _ => None,
        }
    }

    /// The expert's reference return in `env` ([`stagger_core::expert_reference`]: its mean
    /// return over 20 seeded episodes), computed on the first call (a rollout: call it off the
    /// async runtime) and kept. None if the environment cannot be made or the rollout fails, and
    /// for experts outside the process.
    pub fn reference_return(&self, env: &EnvSpec) -> Option<f64> {
        *self.reference.get_or_init(|| {
            let expert = self.rollout_expert(0)?;
            let mut env = (env.factory)().ok()?;
            match stagger_core::expert_reference(env.as_mut(), expert.as_ref()) {
                Ok(stats) => Some(stats.mean),
                Err(e) => {
                    tracing::warn!(expert = %self.name, error = %e, "no reference return");
                    None
                }
            }
        })
    }

    /// The same expert with its reference return given instead of computed (the bridged
    /// environments' experts publish their verified return: 20 episodes of a Python environment
    /// cost seconds of every core).
    pub fn with_reference_return(self, reference: Option<f64>) -> Self {
        let _ = self.reference.set(reference);
        self
    }

    /// The reference return if it was computed already (`None` if not yet).
    pub fn computed_reference_return(&self) -> Option<Option<f64>> {
        self.reference.get().copied()
    }
}

impl fmt::Debug for EnvSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("EnvSpec")
            .field("name", &self.name)
            .field("horizon", &self.horizon)
            .finish_non_exhaustive()
    }
}

impl fmt::Debug for ExpertSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExpertSpec")
            .field("name", &self.name)
            .field("environment", &self.environment)
            .finish_non_exhaustive()
    }
}

/// Why a catalogue could not be built.
#[derive(Debug, thiserror::Error)]
pub enum CatalogError {
    /// A configured expert name is unknown or failed to load.
    #[error("cannot load expert {name:?}: {message}")]
    Expert {
        /// The name.
        name: String,
        /// Why.
        message: String,
    },
    /// An environment could not be made.
    #[error("cannot make environment {name:?}: {message}")]
    Environment {
        /// The name.
        name: String,
        /// Why.
        message: String,
    },
}

/// Environments and experts by name, and the queue of the human experts.
#[derive(Debug, Clone, Default)]
pub struct Catalog {
    envs: BTreeMap<String, EnvSpec>,
    experts: BTreeMap<String, ExpertSpec>,
    desk: Arc<HumanDesk>,
}

impl Catalog {
    /// An empty catalogue.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) an environment.
    pub fn with_env(mut self, env: EnvSpec) -> Self {
        self.envs.insert(env.name.clone(), env);
        self
    }

    /// Adds (or replaces) an expert.
    pub fn with_expert(mut self, expert: ExpertSpec) -> Self {
        self.experts.insert(expert.name.clone(), expert);
        self
    }

    /// The environments, by name.
    pub fn envs(&self) -> impl Iterator<Item = &EnvSpec> {
        self.envs.values()
    }

    /// The experts, by name.
    pub fn experts(&self) -> impl Iterator<Item = &ExpertSpec> {
        self.experts.values()
    }

    /// One environment.
    pub fn env(&self, name: &str) -> Option<&EnvSpec> {
        self.envs.get(name)
    }

    /// One expert.
    pub fn expert(&self, name: &str) -> Option<&ExpertSpec> {
        self.experts.get(name)
    }

    /// Names of the environments, for error messages.
    pub fn env_names(&self) -> Vec<String> {
        self.envs.keys().cloned().collect()
    }

    /// Names of the experts, for error messages.
    pub fn expert_names(&self) -> Vec<String> {
        self.experts.keys().cloned().collect()
    }

    /// The queue of the human experts (empty when there are none).
    pub fn human_desk(&self) -> &Arc<HumanDesk> {
        &self.desk
    }

    /// True when some expert's labels come from people.
    pub fn has_human_experts(&self) -> bool {
        self.experts
            .values()
            .any(|e| matches!(e.labeller, Labeller::Human(_)))
    }
}

impl Catalog {
    /// The catalogue of a configuration: the built-in one ([`Catalog::builtin`], filtered by
    /// `experts`), the `gym:` environments (each started once now to read its spaces: an unknown id
    /// fails here), then the `[[expert]]` tables (ONNX models loaded and probed, workers connected
    /// and described, human experts queued on this catalogue's desk).
    pub async fn configured(config: &ServerConfig) -> Result<Self, CatalogError> {
        let mut catalog = Self::builtin(config.experts.as_deref())?;
        catalog.desk = HumanDesk::with_limits(DeskLimits {
            requests_per_account: config.limits.max_human_requests_per_account,
            states_per_account: config.limits.max_human_states_per_account,
        });
        for name in &config.environments {
            let toy = name.starts_with(stagger_core::registry::TOY_PREFIX);
            if !name.starts_with("gym:") && !toy {
                return Err(CatalogError::Environment {
                    name: name.clone(),
                    message:
                        "extra environments are Gymnasium ids (gym:<id>) or hybrid toy MDPs of \
                              other sizes (hybrid-toy:good=N,recovery=N,actions=N,horizon=N)"
                            .into(),
                });
            }
            let entry =
                stagger_core::registry::env_entry(name).map_err(|e| CatalogError::Environment {
                    name: name.clone(),
                    message: e.to_string(),
                })?;
            if toy {
                // A toy of other sizes comes with its own expert, of the same name.
                let expert = stagger_core::registry::make_expert(name).map_err(|e| {
                    CatalogError::Environment {
                        name: name.clone(),
                        message: e.to_string(),
                    }
                })?;
                catalog = catalog.with_expert(ExpertSpec::new(
                    name,
                    Some(name.clone()),
                    format!("tabular expert of the {}", entry.description),
                    expert,
                ));
            }
            catalog = catalog.with_env(EnvSpec::from_registry(entry));
        }
        for decl in &config.declared_experts {
            if stagger_core::registry::expert_names().contains(&decl.name.as_str()) {
                return Err(CatalogError::Expert {
                    name: decl.name.clone(),
                    message: "is the name of a built-in expert; choose another".into(),
                });
            }
            let env = match &decl.environment {
                None => None,
                Some(name) => Some(catalog.env(name).ok_or_else(|| CatalogError::Expert {
                    name: decl.name.clone(),
                    message: format!(
                        "unknown environment {name:?}; known environments: {}",
                        catalog.env_names().join(", ")
                    ),
                })?),
            };
            let spec = declared::declared_expert(
                decl,
                env,
                &catalog.desk,
                config.limits.max_message_bytes,
            )
            .await?;
            catalog = catalog.with_expert(spec);
        }
        for (annotator, a) in &config.annotators {
            for name in a.experts.iter().flatten() {
                let human = catalog
                    .expert(name)
                    .is_some_and(|e| matches!(e.labeller, Labeller::Human(_)));
                if !human {
                    return Err(CatalogError::Expert {
                        name: name.clone(),
                        message: format!(
                            "is listed for annotator {annotator:?} but is not a human expert \
                             ([[expert]] with kind = \"human\")"
                        ),
                    });
                }
            }
        }
        Ok(catalog)
    }

    /// The built-in environments and experts of `stagger_core::registry`; `only` keeps the named
    /// experts (and every environment), and an unknown name is an error listing the valid ones.
    pub fn builtin(only: Option<&[String]>) -> Result<Self, CatalogError> {
        use stagger_core::registry;
        let mut catalog = Catalog::new();
        for e in registry::environments()
            .into_iter()
            .chain(registry::bridged_environments())
        {
            catalog = catalog.with_env(EnvSpec::from_registry(e));
        }
        let entries = registry::experts();
        if let Some(names) = only {
            for n in names {
                if !entries.iter().any(|e| e.name == n) {
                    return Err(CatalogError::Expert {
                        name: n.clone(),
                        message: format!(
                            "unknown expert; known experts: {}",
                            entries
                                .iter()
                                .map(|e| e.name)
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    });
                }
            }
        }
        for e in entries {
            if only.is_some_and(|names| !names.iter().any(|n| n == e.name)) {
                continue;
            }
            let expert = registry::make_expert(e.name).map_err(|err| CatalogError::Expert {
                name: e.name.to_owned(),
                message: err.to_string(),
            })?;
            let mut spec = ExpertSpec::new(
                e.name,
                e.environment.map(str::to_owned),
                e.description,
                expert,
            );
            if e.environment.is_some_and(registry::is_bridged) {
                spec = spec.with_reference_return(e.verified_return);
            }
            catalog = catalog.with_expert(spec);
        }
        Ok(catalog)
    }
}
