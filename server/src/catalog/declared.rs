//! The `[[expert]]` tables of the configuration made into catalogue entries, each checked at start:
//! an ONNX model's input and output against the spaces, a worker's described spaces against the
//! configured ones. A mismatch stops the server with an error naming the expert, never the first
//! paid request.
//!
//! What the catalogue shows of them is the operator's: the name and, when the table has one, its
//! `description`. Without one the description says what kind of expert it is (and for a worker,
//! the line its `Describe` answered), never the model's file path or the worker's address, which
//! any account key can read there; those are logged at start, for the operator.

use std::sync::Arc;
use std::time::Duration;

use stagger_core::Space;

use super::{CatalogError, EnvSpec, ExpertSpec};
use crate::config::{DeclaredExpert, ExpertSource};
use crate::experts::{HumanDesk, HumanExpert, Labeller, WorkerExpert};

/// Whether an expert with spaces `got` may serve where `want` is expected: the same kind and
/// length of observations (bounds may differ: the states are checked against the expert's own
/// space when it labels them) and the same action space.
pub fn spaces_fit(want: (&Space, &Space), got: (&Space, &Space)) -> bool {
    let observations = match (want.0, got.0) {
        (Space::Discrete { n: a }, Space::Discrete { n: b }) => a == b,
        (Space::Box { low: a, .. }, Space::Box { low: b, .. }) => a.len() == b.len(),
        _ => false,
    };
    observations && want.1 == got.1
}

fn describe(space: &Space) -> String {
    match space {
        Space::Discrete { n } => format!("Discrete({n})"),
        Space::Box { low, .. } => format!("Box({})", low.len()),
    }
}

/// The catalogue entry of one declared expert. `env` is its environment (already looked up),
/// `desk` the queue of the human experts.
pub async fn declared_expert(
    decl: &DeclaredExpert,
    env: Option<&EnvSpec>,
    desk: &Arc<HumanDesk>,
    max_message_bytes: usize,
) -> Result<ExpertSpec, CatalogError> {
    let fail = |message: String| CatalogError::Expert {
        name: decl.name.clone(),
        message,
    };
    if let ExpertSource::Sampled { of } = &decl.source {
        return sampled_expert(decl, of, env).map_err(fail);
    }
    let (observation_space, action_space) = match (env, &decl.observation_space, &decl.action_space)
    {
        (Some(env), _, _) => (env.observation_space.clone(), env.action_space.clone()),
        (None, Some(o), Some(a)) => (o.clone(), a.clone()),
        (None, _, _) => {
            return Err(fail(
                "needs an environment, or both observation_space and action_space".into(),
            ));
        }
    };
    let environment = env.map(|e| e.name.clone());
    let spec = match &decl.source {
        ExpertSource::Onnx { file } => {
            let expert =
                load_onnx(file, observation_space.clone(), action_space.clone()).map_err(&fail)?;
            tracing::info!(expert = %decl.name, file = %file.display(), "ONNX expert loaded");
            let description = decl
                .description
                .clone()
                .unwrap_or_else(|| "ONNX model run in the server".to_owned());
            ExpertSpec::new(&decl.name, environment, description, expert)
        }
        ExpertSource::Worker {
            address,
            deadline_ms,
        } => {
            let worker = WorkerExpert::connect(
                &decl.name,
                address,
                Duration::from_millis(*deadline_ms),
                max_message_bytes,
            )
            .await
            .map_err(&fail)?;
            if !spaces_fit(
                (&observation_space, &action_space),
                (worker.observation_space(), worker.action_space()),
            ) {
                return Err(fail(format!(
                    "the worker at {address} serves observations {} and actions {}, but the \
                     expert needs {} and {}{}",
                    describe(worker.observation_space()),
                    describe(worker.action_space()),
                    describe(&observation_space),
                    describe(&action_space),
                    environment
                        .as_deref()
                        .map(|e| format!(" (the spaces of environment {e})"))
                        .unwrap_or_default(),
                )));
            }
            tracing::info!(
                expert = %decl.name,
                %address,
                described = worker.description(),
                "expert worker connected"
            );
            let description = decl.description.clone().unwrap_or_else(|| {
                let own = worker.description();
                if own.is_empty() {
                    "expert worker".to_owned()
                } else {
                    format!("expert worker: {own}")
                }
            });
            // The worker's own observation space (its bounds) checks the states it is sent.
            let observations = worker.observation_space().clone();
            ExpertSpec::with_labeller(
                &decl.name,
                environment,
                description,
                observations,
                action_space,
                Labeller::Worker(Arc::new(worker)),
            )
        }
        ExpertSource::Sampled { .. } => unreachable!("answered above"),
        ExpertSource::Human { deadline_ms } => {
            let deadline = Duration::from_millis(*deadline_ms);
            let description = decl.description.clone().unwrap_or_else(|| {
                format!(
                    "people on the annotation page (/annotate); a request waits up to {} s",
                    deadline.as_secs()
                )
            });
            let people = HumanExpert::new(
                &decl.name,
                environment.clone(),
                observation_space.clone(),
                action_space.clone(),
                deadline,
                desk.clone(),
            );
            ExpertSpec::with_labeller(
                &decl.name,
                environment,
                description,
                observation_space,
                action_space,
                Labeller::Human(Arc::new(people)),
            )
        }
    };
    Ok(spec)
}

/// The entry of a `sampled` expert: the built-in expert `of`, its labels drawn from its action
/// distribution, acting in `env` (default: the built-in's environment).
fn sampled_expert(
    decl: &DeclaredExpert,
    of: &str,
    env: Option<&EnvSpec>,
) -> Result<ExpertSpec, String> {
    use stagger_core::registry;
    let base = registry::make_expert(of).map_err(|_| {
        format!(
            "`of = {of:?}` is not a built-in expert; built-in experts: {}",
            registry::expert_names().join(", ")
        )
    })?;
    if !stagger_core::expert::has_distribution(base.as_ref()) {
        return Err(format!(
            "built-in expert {of:?} has no action distribution to draw from (a rule, not a \
             model with a Gaussian or softmax head)"
        ));
    }
    let entry = registry::experts().into_iter().find(|e| e.name == of);
    let environment = match env {
        Some(env) => {
            if !spaces_fit(
                (&env.observation_space, &env.action_space),
                (base.observation_space(), base.action_space()),
            ) {
                return Err(format!(
                    "built-in expert {of:?} does not act in environment {}",
                    env.name
                ));
            }
            Some(env.name.clone())
        }
        None => entry
            .as_ref()
            .and_then(|e| e.environment.map(str::to_owned)),
    };
    let description = decl.description.clone().unwrap_or_else(|| {
        format!("{of}, its actions drawn from its action distribution (seeded per request)")
    });
    tracing::info!(expert = %decl.name, %of, "sampled expert declared");
    let bridged = environment.as_deref().is_some_and(registry::is_bridged);
    let spec = ExpertSpec::with_labeller(
        &decl.name,
        environment,
        description,
        base.observation_space().clone(),
        base.action_space().clone(),
        Labeller::Sampled(base),
    );
    // In a bridged environment 20 reference episodes cost seconds of every core (and every
    // catalogue listing would wait for them): the twin publishes its built-in's verified
    // (deterministic) return instead, as the built-in does.
    Ok(if bridged {
        spec.with_reference_return(entry.and_then(|e| e.verified_return))
    } else {
        spec
    })
}

#[cfg(feature = "onnx")]
fn load_onnx(
    file: &std::path::Path,
    observation_space: Space,
    action_space: Space,
) -> Result<Arc<dyn stagger_core::Expert>, String> {
    stagger_core::OnnxExpert::from_path(file, observation_space, action_space)
        .map(|e| Arc::new(e) as Arc<dyn stagger_core::Expert>)
        .map_err(|e| format!("ONNX model {}: {e}", file.display()))
}

#[cfg(not(feature = "onnx"))]
fn load_onnx(
    file: &std::path::Path,
    _observation_space: Space,
    _action_space: Space,
) -> Result<Arc<dyn stagger_core::Expert>, String> {
    Err(format!(
        "ONNX model {}: this server was built without the `onnx` feature",
        file.display()
    ))
}
