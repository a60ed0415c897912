//! Study 3: the four classic-control tasks with the real zoo experts, at `C = 2`, against
//! annotations and against cost, with the papers' baselines ([`papers_baselines`]).
//! Realizable: the default 2x64 tanh learner with BC, DAgger, Stagger and Warm-Stagger (WSD 1/4),
//! and the variants full-trajectory BC (`bc-full`) and Algorithm 1's warm, dense DAgger
//! (`dagger-dense`). Non-realizable: a learner with one hidden tanh unit, with BC, DAgger,
//! Bootstrap-DAgger of 1 and 5 members and MFTPL-P of 5 members, judged on annotations; MFTPL-P's
//! perturbation pool is the labels of an earlier DAgger run of another seed, not charged to it.

use std::path::Path;

use stagger_learner::config::{Algo, RunConfig};
use stagger_learner::error::LearnerError;

use super::baselines::{papers_non_realizable, papers_realizable, pool_run};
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
                budget: 400,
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
         (the class's defaults), non-realizable: one tanh layer of {NARROW} units; {}",
        super::baselines::BASELINES_NOTE
    ));
    for task in &tasks {
        report
            .notes
            .push(format!("{}: {} credits per run", task.env, task.budget));
        let mut base = RunConfig::new(Algo::Bc, task.env, "mlp", task.budget, lab.seed);
        // About 20 evaluations whatever the algorithm's price mix.
        base.eval.every = (task.budget / 30).max(1);
        base.eval.episodes = episodes;
        // The named variants beside the papers' baselines run at full scale only.
        let realizable = papers_realizable(&base, lab.scale == Scale::Full);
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
        let pool = pool_run(lab, dir, task.env, &narrow)?;
        // The study's prices: 2 credits per annotation.
        let labels = task.budget / 2;
        let non_realizable =
            papers_non_realizable(&narrow, 5, pool, labels, lab.scale == Scale::Full);
        let n = compare_task(
            lab,
            dir,
            &format!("{}-narrow", task.env),
            &format!("{} (1x{NARROW} learner)", task.env),
            non_realizable,
            seeds,
            &mut report,
        )?;
        let mut ensembles = vec!["bd-1".to_string(), "bd-5".to_string(), "mp-5".to_string()];
        if lab.scale == Scale::Full {
            ensembles.push("mp-5-poisson".to_string());
        }
        ensemble_claims(&mut report, task.env, &n, &ensembles);
    }
    Ok(report)
}
