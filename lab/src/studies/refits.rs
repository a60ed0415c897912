//! Study 7: warm refits against from-scratch refits after every label. The papers' code refits
//! its policy from scratch every round, which makes a run's training quadratic in its labels;
//! this project's learners fit from scratch when the aggregate has doubled and otherwise make one
//! warm-started refit of bounded work per label, which is linear. The claim behind that choice is
//! that it changes nothing a curve shows: here Stagger and the papers' DAgger run both ways on
//! cartpole and pendulum over the same seeds (`stagger` against `stagger-scratch`, `dagger`
//! against `dagger-scratch`), and the paired difference of their normalised areas under the
//! return-annotations curve must lie within [`EQUIVALENCE_MARGIN`] on both sides, at 95 %. The
//! optimiser steps and fit time of each are reported beside it.
//!
//! A from-scratch fit here is the learner's own schedule (at least 500 steps or 50 epochs), not the
//! papers' 2,000 epochs; the question is whether warm refits between full fits cost anything,
//! not what 2,000 epochs buy.

use std::path::Path;

use stagger_learner::config::{Algo, FullFit, RunConfig};
use stagger_learner::error::LearnerError;

use super::baselines::papers_dagger;
use super::reach::by_annotations;
use super::task::{TaskResult, compare_task};
use super::{Claim, Lab, Scale, Study, StudyReport, md_table};
use crate::report;

/// The largest normalised area difference (a share of the expert's return, averaged over the
/// budget) the two refit procedures may differ by for the claim to hold.
pub const EQUIVALENCE_MARGIN: f64 = 0.05;

/// The tasks (environment, credits per run), seeds and evaluation episodes at `scale`.
pub fn settings(scale: Scale) -> (Vec<(&'static str, u64)>, u64, usize) {
    match scale {
        Scale::Full => (vec![("cartpole", 800), ("pendulum", 1_200)], 10, 10),
        Scale::Ci => (vec![("cartpole", 200)], 2, 5),
    }
}

/// `config` refitted from scratch after every label, named `<name>-scratch`.
fn from_scratch(config: &RunConfig) -> RunConfig {
    let mut c = config.clone();
    c.refit.full_fit = FullFit::Every { annotations: 1 };
    c.label = Some(format!("{}-scratch", config.display_name()));
    c
}

/// Runs the study into `dir`.
pub fn run(lab: &Lab<'_>, dir: &Path) -> Result<StudyReport, LearnerError> {
    let (mut tasks, seeds, episodes) = settings(lab.scale);
    let seeds = lab.seeds.unwrap_or(seeds);
    if let Some(names) = &lab.tasks {
        tasks.retain(|(env, _)| names.iter().any(|n| n == env));
    }
    let mut report = StudyReport::new(Study::Refits, lab.scale);
    report.notes.push(format!(
        "{seeds} seeds per variant; offline 1 / interactive 2 credits per state; MLP 2x64 tanh; \
         evaluation about 30 times per run on {episodes} episodes; warm = the learner's default \
         (a from-scratch fit whenever the aggregate doubled, one warm refit per label between), \
         scratch = a from-scratch fit after every label (the papers' procedure); dagger = the \
         papers' DAgger (cold, one label every 20 steps); equivalence margin +-{EQUIVALENCE_MARGIN} \
         of the expert's return"
    ));
    for &(env, budget) in &tasks {
        let mut base = RunConfig::new(Algo::Stagger, env, "mlp", budget, lab.seed);
        base.eval.every = (budget / 30).max(1);
        base.eval.episodes = episodes;
        let stagger = RunConfig {
            label: Some("stagger".into()),
            ..base.clone()
        };
        let dagger = papers_dagger(&base);
        let variants = vec![
            stagger.clone(),
            from_scratch(&stagger),
            dagger.clone(),
            from_scratch(&dagger),
        ];
        let r = compare_task(
            lab,
            dir,
            env,
            &format!("{env} (2x64 learner), warm and from-scratch refits"),
            variants,
            seeds,
            &mut report,
        )?;
        for algo in ["stagger", "dagger"] {
            same_curve_claim(&mut report, env, algo, &r);
        }
        report.tables.push((
            format!("{env}: what the refits cost (means over seeds)"),
            compute_table(&r),
        ));
    }
    Ok(report)
}

/// The claim that `algo`'s warm refits give the curve of its from-scratch refits on `env`.
fn same_curve_claim(report: &mut StudyReport, env: &str, algo: &str, r: &TaskResult) {
    let scratch = format!("{algo}-scratch");
    let by_count = by_annotations(&r.result.curve);
    let scale = r.expert.abs().max(f64::MIN_POSITIVE);
    let d = report::paired_between(
        &by_count,
        algo,
        &scratch,
        41,
        &report::area_difference(scale),
    )
    .ok()
    .flatten();
    let (holds, figures) = match d {
        None => (false, "no paired seed".to_owned()),
        Some(d) => (
            d.pairs >= 2 && d.lo > -EQUIVALENCE_MARGIN && d.hi < EQUIVALENCE_MARGIN,
            format!(
                "{algo} - {scratch}: {:+.3} [{:+.3}, {:+.3}] over {} seeds",
                d.mean, d.lo, d.hi, d.pairs
            ),
        ),
    };
    report.claims.push(Claim::new(
        &format!("{env}-{algo}-warm-as-scratch"),
        format!(
            "{env}: {algo}'s warm refits give the return-annotations curve of its from-scratch \
             refits after every label (paired area difference within +-{EQUIVALENCE_MARGIN})"
        ),
        holds,
        figures,
    ));
}

/// Per variant: from-scratch fits, optimiser steps and fit seconds per run (means over seeds).
fn compute_table(r: &TaskResult) -> String {
    let mut names: Vec<&str> = r.records.iter().map(|c| c.algo.as_str()).collect();
    names.dedup();
    let rows = names
        .iter()
        .map(|name| {
            let runs: Vec<_> = r.records.iter().filter(|c| c.algo == *name).collect();
            let n = runs.len().max(1) as f64;
            let sum = |f: &dyn Fn(&stagger_learner::run_loop::FitTime) -> f64| {
                runs.iter()
                    .map(|c| c.fits.iter().map(f).sum::<f64>())
                    .sum::<f64>()
                    / n
            };
            let full = sum(&|f| f64::from(u8::from(f.from_scratch)));
            let steps = sum(&|f| f.steps as f64);
            let seconds = sum(&|f| f.seconds);
            vec![
                (*name).to_owned(),
                runs.len().to_string(),
                format!("{full:.0}"),
                format!("{steps:.0}"),
                format!("{seconds:.2}"),
            ]
        })
        .collect::<Vec<_>>();
    md_table(
        &[
            "variant",
            "seeds",
            "from-scratch fits",
            "optimiser steps",
            "fit seconds",
        ],
        &rows,
    )
}
