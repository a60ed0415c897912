//! The catalogue as the service shows and uses it: the public view, the lookups by name of a new
//! run's expert and environment, and the lookups of what an open run is served by.

use super::Service;
use super::types::*;
use crate::catalog::{EnvSpec, ExpertSpec};
use crate::error::ServiceError;
use crate::ledger::RunRecord;

impl Service {
    /// The experts and environments, with default prices and each expert's reference return
    /// (computed by rolling it out on the first call, in the blocking pool).
    pub async fn catalog(&self) -> CatalogView {
        let pending: Vec<_> = self
            .catalog
            .experts()
            .filter(|e| e.computed_reference_return().is_none())
            .filter_map(|e| {
                let env = self.catalog.env(e.environment.as_deref()?)?;
                Some((e.clone(), env.clone()))
            })
            .collect();
        if !pending.is_empty() {
            let computed = tokio::task::spawn_blocking(move || {
                for (e, env) in &pending {
                    e.reference_return(env);
                }
            })
            .await;
            if let Err(e) = computed {
                tracing::warn!(error = %e, "computing reference returns failed");
            }
        }
        let prices = &self.config.prices;
        CatalogView {
            experts: self
                .catalog
                .experts()
                .map(|e| {
                    let (offline, interactive) = prices.for_expert(&e.name);
                    ExpertInfo {
                        name: e.name.clone(),
                        environment: e.environment.clone(),
                        description: e.description.clone(),
                        observation_space: e.observation_space.clone(),
                        action_space: e.action_space.clone(),
                        default_prices: Prices {
                            offline,
                            interactive,
                        },
                        reference_return: e.computed_reference_return().flatten(),
                    }
                })
                .collect(),
            environments: self
                .catalog
                .envs()
                .map(|e| EnvironmentInfo {
                    name: e.name.clone(),
                    description: e.description.clone(),
                    observation_space: e.observation_space.clone(),
                    action_space: e.action_space.clone(),
                    horizon: e.horizon as u32,
                })
                .collect(),
        }
    }

    /// The expert a client names for a new run; an unknown name is the client's mistake.
    pub(super) fn expert_named(&self, name: &str) -> Result<&ExpertSpec, ServiceError> {
        self.catalog.expert(name).ok_or_else(|| {
            ServiceError::NotFound(format!(
                "expert {name:?}; known experts: {}",
                self.catalog.expert_names().join(", ")
            ))
        })
    }

    /// The environment a client names for a new run; an unknown name is the client's mistake.
    pub(super) fn environment_named(&self, name: &str) -> Result<&EnvSpec, ServiceError> {
        self.catalog.env(name).ok_or_else(|| {
            ServiceError::NotFound(format!(
                "environment {name:?}; known environments: {}",
                self.catalog.env_names().join(", ")
            ))
        })
    }

    /// The expert serving an open run. The run was opened against it, so a missing one is the
    /// server's state (started with another catalogue), not the client's mistake.
    pub(super) fn served_expert(&self, run: &RunRecord) -> Result<&ExpertSpec, ServiceError> {
        self.catalog.expert(&run.expert).ok_or_else(|| {
            ServiceError::Unavailable(format!("expert {} is not served now", run.expert))
        })
    }

    /// The environment of an open run, for operations that need one; a run whose expert has no
    /// environment is refused as the client's mistake, a missing one as the server's state.
    pub(super) fn served_environment(&self, run: &RunRecord) -> Result<&EnvSpec, ServiceError> {
        if run.environment.is_empty() {
            return Err(ServiceError::InvalidArgument(format!(
                "expert {} has no environment on this server: demonstrations need one",
                run.expert
            )));
        }
        self.catalog.env(&run.environment).ok_or_else(|| {
            ServiceError::Unavailable(format!("environment {} is not served now", run.environment))
        })
    }
}
