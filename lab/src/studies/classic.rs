//! Study 3: the four classic-control tasks with the real zoo experts, at `C = 2`, against
//! annotations and against cost. Realizable: the default 2x64 tanh learner with BC, DAgger,
//! Stagger and Warm-Stagger (WSD 1/4). Non-realizable: a learner with one hidden tanh unit, with BC, DAgger, Bootstrap-DAgger and MFTPL-P (5 members each).

use std::path::Path;

use stagger_learner::config::{Algo, EnsembleConfig, PoolSource, RunConfig};
use stagger_learner::error::LearnerError;

use super::task::{compare_task, ensemble_claims, realizable_claims};
use super::{Lab, Scale, Study, StudyReport};

/// One task's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassicTask {
    /// Environment (and expert).
    pub env: &'static str,
    /// Credits per run.
    pub budget: u64,
}

/// Tasks, seeds and evaluation episodes at `scale`.
pub fn settings(scale: Scale) -> (Vec<ClassicTask>, u64, usize) {
    match scale {
        Scale::Full => (
            vec![
                ClassicTask {
                    env: "cartpole",
                    budget: 800,
                },
                ClassicTask {
                    env: "acrobot",
                    budget: 800,
                },
                ClassicTask {
                    env: "mountain-car-continuous",
                    budget: 1_200,
                },
                ClassicTask {
                    env: "pendulum",
                    budget: 1_200,
                },
            ],
            10,
            10,
        ),
        Scale::Ci => (
            vec![ClassicTask {
                env: "cartpole",
                budget: 1_000,
            }],
            2,
            5,
        ),
    }
}

/// The narrow learner's hidden width.
pub const NARROW: usize = 1;

/// Runs the study into `dir`.
pub fn run(lab: &Lab<'_>, dir: &Path) -> Result<StudyReport, LearnerError> {
    let (mut tasks, seeds, episodes) = settings(lab.scale);
    let seeds = lab.seeds.unwrap_or(seeds);
    if let Some(names) = &lab.tasks {
        tasks.retain(|t| names.iter().any(|n| n == t.env));
    }
    let mut report = StudyReport::new(Study::Classic, lab.scale);
    report.notes.push(format!(
        "{seeds} seeds per algorithm; offline 1 / interactive 2 credits per state; evaluation \
         about 30 times per run on {episodes} episodes; realizable learner: MLP 2x64 tanh \
         (the class's defaults), non-realizable: one tanh layer of {NARROW} units"
    ));
    for task in &tasks {
        report
            .notes
            .push(format!("{}: {} credits per run", task.env, task.budget));
        let mut base = RunConfig::new(Algo::Bc, task.env, "mlp", task.budget, lab.seed);
        // About 20 evaluations whatever the algorithm's price mix.
        base.eval.every = (task.budget / 30).max(1);
        base.eval.episodes = episodes;
        let realizable: Vec<RunConfig> = [Algo::Bc, Algo::Dagger, Algo::Stagger, Algo::WarmStagger]
            .iter()
            .map(|&algo| RunConfig {
                algo,
                ..base.clone()
            })
            .collect();
        let r = compare_task(
            lab,
            dir,
            &format!("{}-realizable", task.env),
            &format!("{} (2x64 learner)", task.env),
            realizable,
            seeds,
            &mut report,
        )?;
        realizable_claims(&mut report, task.env, &r);
        let mut narrow = base.clone();
        narrow.learner.hidden = Some(vec![NARROW]);
        narrow.ensemble = EnsembleConfig {
            members: 5,
            pool: Some(PoolSource::Demos { episodes: 1 }),
            ..EnsembleConfig::default()
        };
        let non_realizable: Vec<RunConfig> =
            [Algo::Bc, Algo::Dagger, Algo::BootstrapDagger, Algo::Mftpl]
                .iter()
                .map(|&algo| RunConfig {
                    algo,
                    ..narrow.clone()
                })
                .collect();
        let n = compare_task(
            lab,
            dir,
            &format!("{}-narrow", task.env),
            &format!("{} (1x{NARROW} learner)", task.env),
            non_realizable,
            seeds,
            &mut report,
        )?;
        ensemble_claims(
            &mut report,
            task.env,
            &n,
            &["bootstrap-dagger".to_string(), "mftpl".to_string()],
        );
    }
    Ok(report)
}
