//! One run from configuration to results: resolve names, open the run, build the policy and the
//! learner's environments, run the algorithm in a [`Session`], and check the learner's tally against
//! the server's usage.

use serde::{Deserialize, Serialize};
use stagger_core::registry::{self, EnvEntry};
use std::sync::Arc;

use stagger_core::{AnnotationKind, Dataset, LossKind, Model, PolicyClass, Space};

use crate::algos;
use crate::annotator::{Annotator, Prices, RunInfo, RunSpec, Usage};
use crate::config::{Algo, FullFit, PoolSource, RunConfig, Selection, StaggerOutput};
use crate::curve::CurvePoint;
use crate::error::LearnerError;
use crate::policies::{Combine, Ensemble, PerStep, Resample};
use crate::progress::Progress;
use crate::purchases::Purchase;
use crate::run_loop::{EnvMaker, FitTime, Session, SessionParts, SetError, StopReason, Tally};
use crate::seeds::{derive_seed, stream};
use stagger_core::EvalSummary;

/// The registry entry of an environment (a `gym:` id is started once to read its spaces); an
/// unknown name is refused with the list of valid ones.
pub fn env_entry(name: &str) -> Result<EnvEntry, LearnerError> {
    Ok(registry::env_entry(name)?)
}

/// How many environments evaluate in parallel: one per core for a bridged environment (each is a
/// Python process stepping on its own), one for a native port (microseconds per step).
pub fn eval_workers(env: &str) -> usize {
    if registry::is_bridged(env) {
        std::thread::available_parallelism().map_or(2, |n| n.get())
    } else {
        1
    }
}

/// The default policy class of an environment: tabular for discrete states, an MLP otherwise.
pub fn default_policy(env: &EnvEntry) -> &'static str {
    match env.observation_space {
        Space::Discrete { .. } => "tabular",
        Space::Box { .. } => "mlp",
    }
}

/// The policy class of a run, with its hyper-parameters, loss and refit settings.
pub fn policy_class(config: &RunConfig) -> Result<PolicyClass, LearnerError> {
    let mut class = PolicyClass::parse(&config.policy).map_err(|_| LearnerError::UnknownName {
        what: "policy class",
        name: config.policy.clone(),
        valid: PolicyClass::NAMES.iter().map(|s| s.to_string()).collect(),
    })?;
    let l = &config.learner;
    let only = |what: &str, classes: &str| {
        Err(LearnerError::Config(format!(
            "{what} applies to the {classes} class, not {}",
            config.policy
        )))
    };
    match &mut class {
        PolicyClass::Mlp(c) => {
            if l.papers {
                *c = stagger_core::MlpConfig::papers();
            }
            if let Some(hidden) = &l.hidden {
                c.hidden = hidden.clone();
            }
            l.apply_optimiser(&mut c.lr, &mut c.batch_size, &mut c.fit_epochs);
        }
        PolicyClass::Linear(c) => {
            if l.papers || l.hidden.is_some() {
                return only("--hidden / --papers-learner", "mlp");
            }
            l.apply_optimiser(&mut c.lr, &mut c.batch_size, &mut c.fit_epochs);
        }
        _ => {
            if l != &crate::config::LearnerSettings::default() {
                return only("--hidden, --lr, --batch-size, --epochs", "mlp and linear");
            }
        }
    }
    if config.loss.is_some() && matches!(class, PolicyClass::Tabular(_) | PolicyClass::Tree(_)) {
        return Err(LearnerError::Config(format!(
            "--loss applies to the mlp and linear classes; {} has no training loss to choose",
            config.policy
        )));
    }
    if config.algo.forces_log_loss() {
        class = class.with_loss(LossKind::Log);
    } else if let Some(loss) = config.loss {
        class = class.with_loss(loss);
    }
    if let Some(steps) = config.refit_steps {
        class = class.with_refit_steps(steps);
    }
    Ok(class)
}

/// Everything a finished run produced.
pub struct RunResult {
    /// The configuration it ran with.
    pub config: RunConfig,
    /// The resolved policy class.
    pub policy_class: PolicyClass,
    /// The server's run identifier.
    pub run_id: String,
    /// The run's prices.
    pub prices: Prices,
    /// Learning curve.
    pub curve: Vec<CurvePoint>,
    /// What the learner counted.
    pub tally: Tally,
    /// What the server's ledger reports for the run.
    pub server_usage: Usage,
    /// Evaluation of the returned policy.
    pub final_eval: EvalSummary,
    /// The expert's return (the plots' reference line and the summary's "to expert" target): the
    /// reference return the server publishes with the expert, or else the mean return of the
    /// demonstrations the run bought; `None` when neither is known (the learner never calls the
    /// expert except through the annotator).
    pub expert_return: Option<f64>,
    /// Why the run stopped.
    pub stop: StopReason,
    /// The returned policy.
    pub model: Box<dyn Model>,
    /// Labelled states in the aggregate.
    pub dataset_size: usize,
    /// The aggregate the policy was trained on.
    pub data: Dataset,
    /// Every state the run bought, in purchase order (held-out and pool states included).
    pub purchases: Vec<Purchase>,
    /// The environment's action space (the type of the exported actions).
    pub action_space: Space,
    /// Every policy update of the run, timed.
    pub fits: Vec<FitTime>,
    /// MFTPL-P's perturbation pool when it was read from a file: labelled states not bought by
    /// this run and not charged to it.
    pub free_pool: Option<FreePool>,
}

/// A perturbation pool the run did not pay for (an earlier run's labels, read from a file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FreePool {
    /// The file it was read from.
    pub file: std::path::PathBuf,
    /// Its labelled states.
    pub states: usize,
    /// Always false: none of them is charged to this run (nor in its tally).
    pub charged: bool,
}

/// The machine-readable summary of a run (`summary.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    /// Algorithm.
    pub algo: String,
    /// Environment.
    pub env: String,
    /// Seed.
    pub seed: u64,
    /// Server run id.
    pub run_id: String,
    /// Prices of the run.
    pub prices: Prices,
    /// Learner's tally.
    pub tally: Tally,
    /// Credits spent.
    pub cost: u64,
    /// The server's usage of the run.
    pub server_usage: Usage,
    /// True when the tally equals the server's usage exactly.
    pub usage_matches: bool,
    /// Evaluation of the returned policy.
    pub final_eval: EvalSummary,
    /// The expert's return on the same episodes.
    pub expert_return: Option<f64>,
    /// Why the run stopped.
    pub stop: StopReason,
    /// Labelled states the policy was trained on.
    pub dataset_size: usize,
    /// MFTPL-P's pool read from an earlier run's labels, not charged to this run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub free_pool: Option<FreePool>,
}

impl RunResult {
    /// The summary of this run.
    pub fn summary(&self) -> RunSummary {
        RunSummary {
            algo: self.config.algo.name().to_string(),
            env: self.config.env.clone(),
            seed: self.config.seed,
            run_id: self.run_id.clone(),
            prices: self.prices,
            tally: self.tally,
            cost: self.tally.cost(),
            server_usage: self.server_usage,
            usage_matches: self.tally.matches(&self.server_usage),
            final_eval: self.final_eval.clone(),
            expert_return: self.expert_return,
            stop: self.stop.clone(),
            dataset_size: self.dataset_size,
            free_pool: self.free_pool.clone(),
        }
    }

    /// Fails with [`LearnerError::UsageMismatch`] unless the learner's tally equals the server's usage.
    pub fn check_usage(&self) -> Result<(), LearnerError> {
        if self.tally.matches(&self.server_usage) {
            Ok(())
        } else {
            Err(LearnerError::UsageMismatch {
                learner: Box::new(self.tally.as_usage(self.server_usage.budget)),
                server: Box::new(self.server_usage),
            })
        }
    }
}

/// Checks names and settings without contacting the server (an MFTPL-P pool file is read and
/// checked against the environment's spaces here).
pub fn check(config: &RunConfig) -> Result<(EnvEntry, PolicyClass), LearnerError> {
    let (entry, class, _) = prepare(config)?;
    Ok((entry, class))
}

/// [`check`], keeping the MFTPL-P pool file it read.
fn prepare(
    config: &RunConfig,
) -> Result<(EnvEntry, PolicyClass, Option<Arc<Dataset>>), LearnerError> {
    config.validate()?;
    let entry = env_entry(&config.env)?;
    let class = policy_class(config)?;
    if config.action_noise > 0.0 && !matches!(entry.action_space, Space::Discrete { .. }) {
        return Err(LearnerError::Config(format!(
            "--action-noise needs discrete actions; {} has {:?}",
            config.env, entry.action_space
        )));
    }
    // Builds one model now so a class that does not fit the spaces is refused before any run opens.
    class.build(&entry.observation_space, &entry.action_space, 0)?;
    let pool = match (&config.ensemble.pool, config.algo) {
        (Some(PoolSource::File { path }), Algo::Mftpl) => Some(Arc::new(read_pool(path, &entry)?)),
        _ => None,
    };
    Ok((entry, class, pool))
}

/// An MFTPL-P pool file (a `labels.jsonl` of an earlier run), checked against the spaces.
pub fn read_pool(path: &std::path::Path, entry: &EnvEntry) -> Result<Dataset, LearnerError> {
    let bad = |m: String| LearnerError::Config(format!("pool {}: {m}", path.display()));
    let file = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let pool =
        Dataset::read_jsonl(std::io::BufReader::new(file)).map_err(|e| bad(e.to_string()))?;
    if pool.is_empty() {
        return Err(bad("holds no labelled state".into()));
    }
    let dim = entry.observation_space.dim();
    for (i, item) in pool.items.iter().enumerate() {
        if item.state.len() != dim {
            return Err(bad(format!(
                "state {i} has {} numbers, {} observes {dim}",
                item.state.len(),
                entry.name
            )));
        }
        entry
            .action_space
            .check_action(&item.action)
            .map_err(|e| bad(format!("action {i} does not fit {}: {e}", entry.name)))?;
    }
    Ok(pool)
}

/// The model a run starts from: one of the class, an ensemble of K of them (Bootstrap-DAgger,
/// MFTPL-P) or one per time step (Forward Training). `pool` is MFTPL-P's perturbation pool.
pub fn build_model(
    config: &RunConfig,
    class: &PolicyClass,
    entry: &EnvEntry,
    pool: Option<Arc<Dataset>>,
) -> Result<Box<dyn Model>, LearnerError> {
    let one = |index| member(config, class, entry, index);
    Ok(match config.algo {
        Algo::BootstrapDagger | Algo::Mftpl => {
            let members = (0..config.ensemble.members as u64)
                .map(one)
                .collect::<Result<Vec<_>, _>>()?;
            let (resample, combine) = match pool {
                Some(pool) => (
                    Resample::Perturb {
                        pool,
                        m: config.ensemble.perturbation,
                        draw: config.ensemble.perturbation_draw,
                    },
                    Combine::Mixture,
                ),
                None => (Resample::Bootstrap, Combine::Mean),
            };
            let seed = derive_seed(config.seed, stream::ENSEMBLE, u64::MAX);
            Box::new(Ensemble::new(members, resample, combine, seed)?)
        }
        Algo::Forward => Box::new(PerStep::new(one(0)?, entry.horizon)),
        _ => one(0)?,
    })
}

/// A fresh model of the run's class, the `index`-th the run makes (its own initialisation seed).
pub fn member(
    config: &RunConfig,
    class: &PolicyClass,
    entry: &EnvEntry,
    index: u64,
) -> Result<Box<dyn Model>, LearnerError> {
    Ok(class.build(
        &entry.observation_space,
        &entry.action_space,
        derive_seed(config.seed, stream::MODEL, index),
    )?)
}

/// How a run binds to the server's run.
pub enum RunStart<'a> {
    /// Opens a new run; `opened` learns it before anything is bought (so that a run directory can
    /// record it and the run be resumed).
    Open {
        /// Called once with the opened run.
        opened: &'a mut dyn FnMut(&RunInfo) -> Result<(), LearnerError>,
    },
    /// Takes up the server's run `run_id`, opened by an earlier process with the same
    /// configuration, and reruns it from the start: what it bought is replayed free.
    Resume {
        /// The server's run id.
        run_id: String,
    },
}

/// Runs one configuration against `annotator`: opens a run (budget cap = the budget), learns, reads
/// the server's usage, closes the run. Budget exhaustion ends the run cleanly with its results.
pub fn execute(
    config: &RunConfig,
    annotator: &mut dyn Annotator,
    progress: &mut dyn Progress,
) -> Result<RunResult, LearnerError> {
    execute_from(
        config,
        annotator,
        progress,
        RunStart::Open {
            opened: &mut |_| Ok(()),
        },
    )
}

/// [`execute`], opening a run or taking one up again as `start` says. A run that fails stays open
/// on the server, so that it can be resumed.
pub fn execute_from(
    config: &RunConfig,
    annotator: &mut dyn Annotator,
    progress: &mut dyn Progress,
    start: RunStart<'_>,
) -> Result<RunResult, LearnerError> {
    let (entry, class, pool) = prepare(config)?;
    let free_pool = match (&config.ensemble.pool, &pool) {
        (Some(PoolSource::File { path }), Some(pool)) => Some(FreePool {
            file: path.clone(),
            states: pool.len(),
            charged: false,
        }),
        _ => None,
    };
    let name = config.env.clone();
    let make_env: EnvMaker = Box::new(move || Ok(registry::make_env(&name)?));
    // Made once now, so that an environment that cannot start fails the run before it opens.
    drop(make_env()?);
    // Bought first when MFTPL-P's pool is demonstrations, so the model is made in the session.
    let pool_demos = match (&config.ensemble.pool, config.algo) {
        (Some(PoolSource::Demos { episodes }), Algo::Mftpl) => Some(*episodes),
        _ => None,
    };
    let model = build_model(config, &class, &entry, pool)?;
    let spec = RunSpec {
        expert: config.expert_name().to_owned(),
        environment: config.env.clone(),
        budget_cap: Some(config.budget),
        label: format!("{} seed {}", config.display_name(), config.seed),
    };
    let run = match start {
        RunStart::Open { opened } => {
            let run = annotator.open_run(&spec)?;
            opened(&run)?;
            run
        }
        RunStart::Resume { run_id } => annotator.resume_run(&run_id, &spec)?,
    };
    let run_id = run.run_id.clone();
    let prices = run.prices;
    let reference_return = run.reference_return;
    let result = run_session(
        config,
        annotator,
        progress,
        SessionInputs {
            run,
            make_env,
            eval_workers: eval_workers(&config.env),
            horizon: entry.horizon,
            model,
            class: &class,
            entry: &entry,
            pool_demos,
        },
    );
    // A failed run is left open: resuming it replays what it bought and continues.
    let outcome = result?;
    let server_usage = annotator.usage()?;
    annotator.close_run()?;
    let curve = outcome
        .curve
        .iter()
        .map(|p| CurvePoint {
            algo: config.display_name(),
            seed: config.seed,
            offline: p.offline,
            interactive: p.interactive,
            cost: p.cost,
            eval_mean: p.eval.mean,
            eval_std: p.eval.std,
            eval_lo: p.eval.lo,
            eval_hi: p.eval.hi,
        })
        .collect();
    Ok(RunResult {
        config: config.clone(),
        policy_class: class,
        run_id,
        prices,
        curve,
        tally: outcome.tally,
        server_usage,
        final_eval: outcome.final_eval,
        expert_return: reference_return.or_else(|| mean(&outcome.demo_returns)),
        stop: outcome.stop,
        model: outcome.model,
        dataset_size: outcome.data.len(),
        data: outcome.data,
        purchases: outcome.purchases,
        fits: outcome.fits,
        action_space: entry.action_space.clone(),
        free_pool,
    })
}

struct SessionInputs<'a> {
    run: crate::annotator::RunInfo,
    make_env: EnvMaker,
    eval_workers: usize,
    horizon: usize,
    model: Box<dyn Model>,
    class: &'a PolicyClass,
    entry: &'a EnvEntry,
    pool_demos: Option<u32>,
}

fn run_session(
    config: &RunConfig,
    annotator: &mut dyn Annotator,
    progress: &mut dyn Progress,
    inputs: SessionInputs<'_>,
) -> Result<crate::run_loop::SessionOutcome, LearnerError> {
    let chunk = config.eval.every.min(config.max_batch as u64).max(1);
    if config.algo == Algo::WarmStagger {
        // Refused here, before anything is bought, when the offline part cannot be paid.
        algos::warm_stagger::check_budget(
            config.warm_start,
            config.budget,
            inputs.run.prices,
            inputs.horizon,
        )?;
    }
    if let Some(episodes) = inputs.pool_demos {
        let needed = inputs.run.prices.cost(
            AnnotationKind::Offline,
            u64::from(episodes) * inputs.horizon as u64,
        );
        if needed >= config.budget {
            return Err(LearnerError::BudgetTooSmall {
                what: format!(
                    "a pool of {episodes} expert trajectories of up to {} states, and labels after",
                    inputs.horizon
                ),
                needed: needed + 1,
                budget: config.budget,
            });
        }
    }
    let mut refit = config.refit.clone();
    if config.algo == Algo::Forward {
        // Each step's policy is refitted from scratch when its own labels change; a periodic
        // full fit would only refit every step on the same labels again.
        refit.full_fit = FullFit::Never;
    }
    let mut s = Session::new(SessionParts {
        annotator,
        run: inputs.run,
        make_env: inputs.make_env,
        eval_workers: inputs.eval_workers,
        horizon: inputs.horizon,
        model: inputs.model,
        budget: config.budget,
        seed: config.seed,
        eval: config.eval.clone(),
        refit,
        max_batch: config.max_batch,
        holdout: (config.selection == Selection::BestOnValidation).then_some(config.holdout),
        mixture_of_iterates: config.stagger_output == StaggerOutput::Mixture
            && matches!(config.algo, Algo::Stagger | Algo::WarmStagger),
        set_error: SetError {
            acting: config.acting,
            epsilon: config.action_noise,
            actions: match inputs.entry.action_space {
                Space::Discrete { n } => n,
                _ => 0,
            },
        },
        progress,
    });
    let ran = match config.algo {
        Algo::Bc => algos::bc::run(
            &mut s,
            config.bc_episodes_per_request,
            config.bc_label_every,
        ),
        Algo::LoglossBc => algos::logloss_bc::run(
            &mut s,
            config.bc_episodes_per_request,
            config.bc_label_every,
        ),
        Algo::BcSampled => algos::bc_sampled::run(&mut s, chunk),
        Algo::Dagger => algos::dagger::run(&mut s, &config.dagger),
        Algo::LoglossDagger => algos::logloss_dagger::run(&mut s, &config.dagger),
        Algo::Stagger => algos::stagger::run(&mut s),
        Algo::WarmStagger => algos::warm_stagger::run(&mut s, config.warm_start, chunk),
        Algo::BootstrapDagger => {
            algos::ensemble_dagger::run(&mut s, config.ensemble.interval(inputs.horizon))
        }
        Algo::Mftpl => run_mftpl(
            &mut s,
            config,
            inputs.class,
            inputs.entry,
            inputs.pool_demos,
        ),
        Algo::Forward => algos::forward::run(&mut s, config.iterative.rollouts),
        Algo::Smile => {
            let make = |i| member(config, inputs.class, inputs.entry, i);
            algos::smile::run(&mut s, &config.iterative, &make)
        }
    };
    match ran {
        Ok(()) => {}
        // A failed environment ends the run with what it has, like a spent budget.
        Err(LearnerError::Environment(fault)) => s.stop(StopReason::EnvironmentFailed {
            message: fault.to_string(),
        }),
        Err(e) => return Err(e),
    }
    s.finish()
}

/// MFTPL-P: with a bought pool (`demos:N`), buys it first and makes the ensemble over it, then runs
/// the rounds.
fn run_mftpl(
    s: &mut Session<'_>,
    config: &RunConfig,
    class: &PolicyClass,
    entry: &EnvEntry,
    pool_demos: Option<u32>,
) -> Result<(), LearnerError> {
    if let Some(episodes) = pool_demos {
        let Some(pool) = s.demonstrate_pool(episodes)? else {
            return Ok(());
        };
        s.replace_unfitted(build_model(config, class, entry, Some(Arc::new(pool)))?);
    }
    algos::ensemble_dagger::run(s, config.ensemble.interval(entry.horizon))
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::annotator::Prices;
    use crate::in_process::InProcessAnnotator;
    use crate::progress::NoProgress;

    fn cartpole_annotator(budget: u64) -> InProcessAnnotator {
        InProcessAnnotator::new(
            registry::make_env("cartpole").unwrap(),
            registry::make_expert("cartpole").unwrap(),
            Prices {
                offline: 1,
                interactive: 1,
            },
            budget,
        )
    }

    #[test]
    fn unknown_names_are_refused_with_the_valid_ones() {
        let mut c = RunConfig::new(Algo::Stagger, "cartpol", "mlp", 10, 0);
        let e = check(&c).unwrap_err().to_string();
        assert!(
            e.contains("cartpol") && e.contains("cartpole") && e.contains("hybrid-toy"),
            "{e}"
        );
        c.env = "cartpole".into();
        c.policy = "forest".into();
        let e = check(&c).unwrap_err().to_string();
        assert!(
            e.contains("forest") && e.contains("tabular") && e.contains("mlp"),
            "{e}"
        );
        c.policy = "tabular".into();
        assert!(check(&c).unwrap_err().to_string().contains("discrete"));
    }

    #[test]
    fn stagger_on_cartpole_in_process_learns_and_its_tally_matches() {
        let mut c = RunConfig::new(Algo::Stagger, "cartpole", "mlp", 150, 1);
        c.eval.every = 50;
        c.eval.episodes = 3;
        let mut ann = cartpole_annotator(10_000);
        let t = std::time::Instant::now();
        let r = execute(&c, &mut ann, &mut NoProgress).unwrap();
        eprintln!(
            "stagger cartpole 150: {:?} final {:?}",
            t.elapsed(),
            r.final_eval
        );
        r.check_usage().unwrap();
        assert_eq!(r.tally.interactive, 150);
        assert_eq!(r.curve.len(), 3);
    }
}
