//! Study 4: the papers' PyBullet tasks through the environment bridge, with the papers' settings
//! and baselines ([`super::baselines`]): the MLP 2x64 tanh learner with lr 2.5e-4 and batch 100;
//! evaluation every 50 annotations on 25 episodes; realizable as the Stagger paper (1000
//! annotations on Hopper and Ant, 5000 on HalfCheetah and Walker2D, the learner's actions drawn from
//! its Gaussian head, at `C = 2`: twice the papers' annotations in credits, so that an interactive
//! learner buys the papers' number of queries); non-realizable as the Bootstrap-DAgger paper (the
//! narrow learners of widths 4, 8, 12 and 24, 2000 labels on Hopper and Ant and 2500 on the others,
//! BC, DAgger, BD-1, BD-5, BD-25 and MP-25, the expert's labels drawn from its Gaussian, judged on
//! annotations).
//!
//! Study 6 is measured on the same runs: the wall time and peak memory of each run (runs go one at
//! a time), beside the Bootstrap-DAgger paper's own table for Hopper, and the learner's fit time
//! per annotation as its data grows.

use std::path::Path;

use stagger_learner::config::{Acting, Algo, PerturbationDraw, RunConfig, sampled_name};
use stagger_learner::error::LearnerError;

use super::baselines::{
    papers_bc, papers_bd, papers_dagger, papers_mp, papers_perturbation, papers_realizable,
    pool_run,
};
use super::figure::{self, Axes, Series};
use super::task::{RunCompute, compare_task, ensemble_claims, realizable_claims};
use super::{Lab, Scale, Study, StudyReport, md_table};

/// One PyBullet task's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct BulletTask {
    /// Environment (and expert).
    pub env: &'static str,
    /// The papers' annotation budget.
    pub annotations: u64,
    /// The papers' narrow learner width.
    pub narrow: usize,
    /// The Bootstrap-DAgger paper's annotation budget with the narrow learner.
    pub narrow_annotations: u64,
}

/// The papers' four tasks.
pub const TASKS: [BulletTask; 4] = [
    BulletTask {
        env: "hopper-bullet",
        annotations: 1000,
        narrow: 4,
        narrow_annotations: 2000,
    },
    BulletTask {
        env: "ant-bullet",
        annotations: 1000,
        narrow: 8,
        narrow_annotations: 2000,
    },
    BulletTask {
        env: "half-cheetah-bullet",
        annotations: 5000,
        narrow: 12,
        narrow_annotations: 2500,
    },
    BulletTask {
        env: "walker2d-bullet",
        annotations: 5000,
        narrow: 24,
        narrow_annotations: 2500,
    },
];

/// The settings at `scale`: tasks, seeds, evaluation interval and episodes, budget divisor.
#[derive(Debug, Clone, PartialEq)]
pub struct BulletSettings {
    /// Tasks run.
    pub tasks: Vec<BulletTask>,
    /// Seeds per variant.
    pub seeds: u64,
    /// Evaluate every this many annotations.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Annotations of every run at a reduced scale instead of the papers' budgets.
    pub annotations: Option<u64>,
    /// States the papers' BC buys at a reduced scale (each is one expert episode through the
    /// bridge, about a second on Hopper) instead of its runs' budgets.
    pub bc_states: Option<u64>,
    /// Whether the named variants beside the papers' baselines (`bc-full`, `dagger-dense`) run.
    pub variants: bool,
    /// Ensemble sizes of the non-realizable runs (Bootstrap-DAgger; MFTPL-P takes the largest).
    pub members: Vec<usize>,
    /// Whether MFTPL-P runs (its pool is an earlier DAgger run's labels: one run more).
    pub mftpl: bool,
}

/// The settings of `scale`; `tasks` keeps only the named tasks, `seeds` replaces the seed count.
pub fn settings(scale: Scale, tasks: Option<&[String]>, seeds: Option<u64>) -> BulletSettings {
    let mut s = match scale {
        Scale::Full => BulletSettings {
            tasks: TASKS.to_vec(),
            seeds: 10,
            eval_every: 50,
            eval_episodes: 25,
            annotations: None,
            bc_states: None,
            variants: true,
            members: vec![1, 5, 25],
            mftpl: true,
        },
        Scale::Ci => BulletSettings {
            tasks: TASKS[..1].to_vec(),
            seeds: 1,
            eval_every: 20,
            eval_episodes: 1,
            annotations: Some(40),
            // The papers' BC rolls out one expert episode per state: 20 of them, not 2000.
            bc_states: Some(20),
            variants: false,
            members: vec![3],
            mftpl: false,
        },
    };
    if let Some(names) = tasks {
        s.tasks.retain(|t| names.iter().any(|n| n == t.env));
    }
    if let Some(n) = seeds {
        s.seeds = n;
    }
    s
}

/// The Bootstrap-DAgger paper's compute table for Hopper (seconds per run on an i9 with four RTX
/// 2080 Ti; about 1.4 GB of memory each), by this project's variant names.
pub const PAPER_HOPPER_SECONDS: [(&str, f64); 5] = [
    ("bc", 442.0),
    ("dagger", 498.0),
    ("bd-5", 937.0),
    ("bd-25", 2508.0),
    ("mp-25", 2089.0),
];

/// Runs the study into `dir`.
pub fn run(lab: &Lab<'_>, dir: &Path) -> Result<StudyReport, LearnerError> {
    let s = settings(lab.scale, lab.tasks.as_deref(), lab.seeds);
    // One run at a time, so that each run's peak memory is its own.
    let mut one = lab.clone();
    one.jobs = 1;
    let lab = &one;
    let mut report = StudyReport::new(Study::Bullet, lab.scale);
    let budget = s
        .annotations
        .map_or("the papers'".to_string(), |a| a.to_string());
    report.notes.push(format!(
        "tasks {}; {} seed(s) per variant; papers' learner (2x64 tanh, lr 2.5e-4, batch 100; \
         warm refits instead of 2000 epochs from scratch per round); evaluation every {} \
         annotations on {} episodes; offline 1, interactive 2 credits per state. Realizable, as \
         the Stagger paper: {} annotations' worth of interactive credits for every run (BC buys \
         that many credits of states), the learner's actions drawn from its Gaussian head in \
         rollouts and evaluations. Non-realizable, as the Bootstrap-DAgger paper: {} annotations \
         for every run (BC at the offline price), judged on annotations, the expert's labels \
         drawn from its Gaussian (the sampled expert {}), the learner acting by its mean \
         (an ensemble by its members' mean). {}{}; runs one at a time (for study 6's memory \
         figures)",
        s.tasks.iter().map(|t| t.env).collect::<Vec<_>>().join(", "),
        s.seeds,
        s.eval_every,
        s.eval_episodes,
        budget,
        budget,
        sampled_name("<task>"),
        super::baselines::BASELINES_NOTE,
        if s.mftpl {
            ""
        } else {
            "; no MFTPL-P run at this scale (its pool is one run more)"
        },
    ));
    if let Some(b) = s.bc_states {
        report.notes.push(format!(
            "at this scale the papers' BC buys {b} states (one expert episode each), not its runs' \
             budgets"
        ));
    }
    let mut compute: Vec<(String, String, Vec<RunCompute>)> = Vec::new();
    for task in &s.tasks {
        let annotations = s.annotations.unwrap_or(task.annotations);
        let mut base = RunConfig::new(Algo::Bc, task.env, "mlp", 2 * annotations, lab.seed);
        base.learner.papers = true;
        base.eval.every = s.eval_every;
        base.eval.episodes = s.eval_episodes;
        let sampling = RunConfig {
            acting: Acting::Sample,
            ..base.clone()
        };
        let mut realizable = papers_realizable(&sampling, s.variants);
        if let Some(states) = s.bc_states {
            // The first is the papers' BC.
            realizable[0].budget = states;
        }
        let r = compare_task(
            lab,
            dir,
            &format!("{}-realizable", task.env),
            &format!("{} (2x64 learner)", task.env),
            realizable,
            s.seeds,
            &mut report,
        )?;
        realizable_claims(&mut report, task.env, &r);
        compute.push((task.env.to_owned(), "2x64".into(), r.records));
        let labels = s.annotations.unwrap_or(task.narrow_annotations);
        let mut narrow = RunConfig {
            budget: 2 * labels,
            expert: Some(sampled_name(task.env)),
            ..base.clone()
        };
        narrow.learner.hidden = Some(vec![task.narrow]);
        let mut variants = vec![
            RunConfig {
                budget: s.bc_states.unwrap_or(labels),
                ..papers_bc(&narrow)
            },
            papers_dagger(&narrow),
        ];
        for &k in &s.members {
            variants.push(papers_bd(&narrow, k));
        }
        if s.mftpl {
            let k = *s.members.iter().max().expect("members");
            let pool = pool_run(lab, dir, task.env, &narrow)?;
            variants.push(papers_mp(
                &narrow,
                k,
                pool,
                papers_perturbation(labels),
                PerturbationDraw::Fixed,
            ));
        }
        let names: Vec<String> = variants.iter().map(RunConfig::display_name).collect();
        let n = compare_task(
            lab,
            dir,
            &format!("{}-narrow", task.env),
            &format!("{} (1x{} learner)", task.env, task.narrow),
            variants,
            s.seeds,
            &mut report,
        )?;
        let ensembles: Vec<String> = names
            .into_iter()
            .filter(|n| n.starts_with("bd-") || n.starts_with("mp-"))
            .collect();
        ensemble_claims(&mut report, task.env, &n, &ensembles);
        compute.push((task.env.to_owned(), format!("1x{}", task.narrow), n.records));
    }
    compute_section(dir, &compute, &mut report)?;
    Ok(report)
}

/// Study 6: per-variant wall time and peak memory (means over seeds) beside the paper's Hopper
/// table, and the learner's fit time per annotation at quarters of the budget.
fn compute_section(
    dir: &Path,
    compute: &[(String, String, Vec<RunCompute>)],
    report: &mut StudyReport,
) -> Result<(), LearnerError> {
    let mut rows = Vec::new();
    let mut growth_rows = Vec::new();
    let mut series = Vec::new();
    let mut json = Vec::new();
    for (env, learner, records) in compute {
        let mut names: Vec<&str> = records.iter().map(|r| r.algo.as_str()).collect();
        names.dedup();
        for name in names {
            let runs: Vec<&RunCompute> = records.iter().filter(|r| r.algo == name).collect();
            let n = runs.len() as f64;
            let wall = runs.iter().map(|r| r.cost.wall_seconds).sum::<f64>() / n;
            let peak = runs
                .iter()
                .filter_map(|r| r.cost.peak_rss_bytes)
                .max()
                .map_or("-".to_string(), |b| format!("{:.0} MB", b as f64 / 1e6));
            let fit = runs
                .iter()
                .map(|r| r.fits.iter().map(|f| f.seconds).sum::<f64>())
                .sum::<f64>()
                / n;
            // The paper's table is of its non-realizable Hopper runs.
            let paper = (env == "hopper-bullet" && learner != "2x64")
                .then(|| PAPER_HOPPER_SECONDS.iter().find(|(a, _)| *a == name))
                .flatten();
            rows.push(vec![
                env.clone(),
                learner.clone(),
                name.to_owned(),
                runs.len().to_string(),
                format!("{wall:.1}"),
                format!("{fit:.1}"),
                peak,
                paper.map_or("-".into(), |(_, s)| format!("{s:.0}")),
                paper.map_or("-".into(), |(_, s)| format!("{:.1}x", s / wall)),
            ]);
            // Fit seconds per annotation between quarters of the run's annotations.
            let total = runs.iter().map(|r| r.annotations).max().unwrap_or(0);
            let quarters: Vec<u64> = (1..=4).map(|q| total * q / 4).collect();
            let mut per = Vec::new();
            let mut prev = 0u64;
            for &q in &quarters {
                let secs: f64 = runs
                    .iter()
                    .flat_map(|r| r.fits.iter())
                    .filter(|f| f.annotations > prev && f.annotations <= q)
                    .map(|f| f.seconds)
                    .sum::<f64>()
                    / n;
                let per_annotation = if q > prev {
                    secs / (q - prev) as f64
                } else {
                    f64::NAN
                };
                // `+ 0.0` turns the empty sum's -0.0 into 0.
                per.push((q as f64, per_annotation * 1e3 + 0.0));
                prev = q;
            }
            growth_rows.push(
                [env.clone(), learner.clone(), name.to_owned()]
                    .into_iter()
                    .chain(per.iter().map(|(q, ms)| format!("{ms:.2} ms ({q:.0})")))
                    .collect::<Vec<_>>(),
            );
            json.push(serde_json::json!({
                "env": env, "learner": learner, "algo": name, "runs": runs,
            }));
            series.push(Series {
                name: format!("{env} {learner} {name}"),
                points: per,
            });
        }
    }
    crate::outputs::write_json(&dir.join("compute.json"), &json)?;
    report.tables.push((
        "Study 6: compute per run (means over seeds), beside the Bootstrap-DAgger paper's Hopper table \
         (non-realizable runs; i9 + four RTX 2080 Ti, about 1.4 GB each)"
            .into(),
        md_table(
            &[
                "task",
                "learner",
                "variant",
                "runs",
                "wall s",
                "of which fitting s",
                "peak memory",
                "paper s",
                "paper / ours",
            ],
            &rows,
        ),
    ));
    report.tables.push((
        "Study 6: the learner's fit time per annotation, by quarter of the run (annotations at the \
         quarter's end in brackets)"
            .into(),
        md_table(&["task", "learner", "variant", "q1", "q2", "q3", "q4"], &growth_rows),
    ));
    if !series.is_empty() {
        let f = "compute-fit-per-annotation.png".to_string();
        figure::lines(
            &dir.join(&f),
            &Axes {
                title: "learner fit time per annotation as the data grows",
                x: "annotations",
                y: "fit ms per annotation",
                log_log: false,
            },
            &series,
        )?;
        report.figures.push(f);
    }
    Ok(())
}
