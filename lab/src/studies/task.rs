//! One task's comparison, as studies 3 and 4 run it: every variant over the seeds, the figures
//! against cost and against annotations, the final-return and first-reach tables, and the papers'
//! claims about the curves checked on the pooled means.

use std::path::Path;
use std::sync::Mutex;

use stagger_learner::config::RunConfig;
use stagger_learner::error::LearnerError;
use stagger_learner::resources::RunCost;
use stagger_learner::run_loop::FitTime;

use crate::compare::{CompareConfig, CompareResult};
use crate::report::{self, BandOptions, PairedDifference, PlotOptions, SummaryRow};

use super::reach::{self, by_annotations};
use super::{Claim, Lab, StudyReport, md_table, output_err};

/// What one run cost and how its fits grew (study 6 reads these).
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunCompute {
    /// Variant name.
    pub algo: String,
    /// Seed.
    pub seed: u64,
    /// Wall time and peak memory.
    pub cost: RunCost,
    /// Every policy update, timed.
    pub fits: Vec<FitTime>,
    /// Annotations bought.
    pub annotations: u64,
}

/// A finished task comparison.
pub struct TaskResult {
    /// The comparison's own result.
    pub result: CompareResult,
    /// The expert's return (mean over the runs' reference returns).
    pub expert: f64,
    /// Per-run costs.
    pub records: Vec<RunCompute>,
}

/// Runs `variants` over `seeds` seeds into `dir/<tag>`, adds the figures (into `dir`) and tables
/// to `report`, and returns the pooled results for the caller's claims.
pub fn compare_task(
    lab: &Lab<'_>,
    dir: &Path,
    tag: &str,
    title: &str,
    variants: Vec<RunConfig>,
    seeds: u64,
    report: &mut StudyReport,
) -> Result<TaskResult, LearnerError> {
    let config = CompareConfig {
        variants,
        seeds,
        first_seed: lab.seed,
    };
    let records: Mutex<Vec<RunCompute>> = Mutex::new(Vec::new());
    let result = lab.compare(&config, &dir.join(tag), &|r| {
        records.lock().expect("records").push(RunCompute {
            algo: r.config.display_name(),
            seed: r.config.seed,
            cost: r.cost.clone(),
            fits: r.fits.clone(),
            annotations: r.summary.tally.annotations(),
        });
    })?;
    if result.kept > 0 {
        report.notes.push(format!(
            "{title}: {} of the {} runs were kept from an earlier sitting (finished with the same \
             configuration), the rest ran now",
            result.kept,
            result.runs.len()
        ));
    }
    let expert = result.expert_return.ok_or_else(|| {
        LearnerError::Setup(format!(
            "{tag}: the server published no reference return for the expert"
        ))
    })?;
    let by_count_file = format!("{tag}-return-by-annotations.png");
    report::plot_curves_with(
        &dir.join(&by_count_file),
        &format!("{title}: return against annotations"),
        &by_annotations(&result.curve),
        Some(expert),
        &PlotOptions {
            x_label: "annotations".into(),
            ..PlotOptions::default()
        },
    )
    .map_err(|e| output_err(dir, e))?;
    let by_cost_file = format!("{tag}-return-by-cost.png");
    report::plot_curves_with(
        &dir.join(&by_cost_file),
        &format!("{title}: return against cost (interactive = 2 x offline)"),
        &result.curve,
        Some(expert),
        &PlotOptions::default(),
    )
    .map_err(|e| output_err(dir, e))?;
    report.figures.push(by_cost_file);
    report.figures.push(by_count_file);
    let rows = report::summarize_curves(&result.curve, &BandOptions::default(), Some(expert))
        .map_err(|e| output_err(dir, e))?;
    report.tables.push((
        format!("{title}: final return (expert {expert:.1})"),
        final_table(&rows),
    ));
    let by_cost = report::aggregate_curves(&result.curve, &BandOptions::default())
        .map_err(|e| output_err(dir, e))?;
    let by_count =
        report::aggregate_curves(&by_annotations(&result.curve), &BandOptions::default())
            .map_err(|e| output_err(dir, e))?;
    report.tables.push((
        format!("{title}: first reaching 95 % of the expert"),
        reach::table(&reach::from_curves(&by_cost, &by_count, expert), expert),
    ));
    let mut records = records.into_inner().expect("records");
    records.sort_by(|a, b| (a.algo.as_str(), a.seed).cmp(&(b.algo.as_str(), b.seed)));
    Ok(TaskResult {
        result,
        expert,
        records,
    })
}

/// The share of the expert's return the claims' first reach is taken at.
pub const CLAIM_FRACTION: f64 = 0.9;

/// `d` as `mean [lo, hi] over n seeds`.
fn shown(d: &PairedDifference) -> String {
    format!(
        "{:+.3} [{:+.3}, {:+.3}] over {} seeds",
        d.mean, d.lo, d.hi, d.pairs
    )
}

/// The verdict and figures of a paired difference that must be below zero (`below`) or above it:
/// it holds only when its 95 % interval over two or more paired seeds excludes zero on that side.
fn paired_verdict(d: &Option<PairedDifference>, below: bool) -> (bool, String) {
    match d {
        None => (false, "no paired seed".into()),
        Some(d) if d.pairs < 2 => (false, format!("{}: one seed, no interval", shown(d))),
        Some(d) => ((if below { d.hi < 0.0 } else { d.lo > 0.0 }), shown(d)),
    }
}

/// Whether `variant`'s normalised area under `points`' curves is above each of `others`' (paired
/// 95 % intervals above zero), and the figures; `seed` seeds the first bootstrap.
pub(crate) fn area_above_all(
    points: &[report::CurvePoint],
    scale: f64,
    variant: &str,
    others: &[&str],
    seed: u64,
) -> (bool, String) {
    let area = report::area_difference(scale);
    let verdicts: Vec<(bool, String)> = others
        .iter()
        .enumerate()
        .map(|(k, other)| {
            let d = report::paired_between(points, variant, other, seed + k as u64, &area)
                .ok()
                .flatten();
            let (h, f) = paired_verdict(&d, false);
            (h, format!("{variant} - {other}: {f}"))
        })
        .collect();
    (
        verdicts.iter().all(|v| v.0),
        verdicts
            .into_iter()
            .map(|v| v.1)
            .collect::<Vec<_>>()
            .join("; "),
    )
}

/// The papers' two claims about a realizable comparison of `bc`, `stagger` and `warm-stagger` on
/// `env`, each judged on its paired 95 % interval over seeds (a claim holds only when the interval
/// excludes zero): Stagger reaches 90 % of the expert's return with at most half of BC's
/// annotations (the per-seed difference `stagger - bc / 2` of the annotations at the first reach,
/// over the seeds where both reached it, below zero, and Stagger reaching it in as many seeds as
/// BC); at C = 2 Warm-Stagger is more cost-efficient than both (its normalised area under the
/// return-cost curve above BC's and above Stagger's).
pub fn realizable_claims(report: &mut StudyReport, env: &str, r: &TaskResult) {
    let points = &r.result.curve;
    let by_count = by_annotations(points);
    let threshold = r.expert - (1.0 - CLAIM_FRACTION) * r.expert.abs();
    let half = report::reach_difference(threshold, 0.5);
    let d = report::paired_between(&by_count, "stagger", "bc", 11, &half)
        .ok()
        .flatten();
    let (mut holds, figures) = paired_verdict(&d, true);
    let (s_hit, s_n) = report::reached(points, "stagger", threshold);
    let (b_hit, b_n) = report::reached(points, "bc", threshold);
    holds &= s_hit >= b_hit;
    report.claims.push(Claim::new(
        &format!("{env}-stagger-half-of-bc"),
        format!(
            "{env}: Stagger reaches 90 % of the expert's return ({threshold:.1}) with at most \
             half of BC's annotations (paired: stagger - bc / 2, annotations)"
        ),
        holds,
        format!("{figures}; reached by stagger in {s_hit} of {s_n} seeds, bc in {b_hit} of {b_n}"),
    ));
    let scale = r.expert.abs().max(f64::MIN_POSITIVE);
    let (holds, figures) = area_above_all(points, scale, "warm-stagger", &["bc", "stagger"], 21);
    report.claims.push(Claim::new(
        &format!("{env}-warm-cost-efficient"),
        format!(
            "{env}: at C = 2 Warm-Stagger's normalised area under the return-cost curve is above \
             BC's and above Stagger's (paired)"
        ),
        holds,
        figures,
    ));
}

/// The papers' claim about a non-realizable comparison on `env`, judged on annotations as the
/// papers plot it: each of `ensembles` has a larger normalised area under the return-annotations
/// curve than `dagger` and than `bc`, each paired difference's 95 % interval above zero.
pub fn ensemble_claims(report: &mut StudyReport, env: &str, n: &TaskResult, ensembles: &[String]) {
    let by_count = by_annotations(&n.result.curve);
    let scale = n.expert.abs().max(f64::MIN_POSITIVE);
    for (i, ens) in ensembles.iter().enumerate() {
        let seed = 31 + 2 * i as u64;
        let (holds, figures) = area_above_all(&by_count, scale, ens, &["dagger", "bc"], seed);
        report.claims.push(Claim::new(
            &format!("{env}-{ens}-beats-dagger-bc"),
            format!(
                "{env}: with the narrow learner {ens}'s normalised area under the \
                 return-annotations curve is above DAgger's and BC's (paired)"
            ),
            holds,
            figures,
        ));
    }
}

/// The final-return table.
pub fn final_table(rows: &[SummaryRow]) -> String {
    md_table(
        &[
            "algorithm",
            "seeds",
            "final mean",
            "80 % band",
            "offline",
            "interactive",
            "cost",
        ],
        &rows
            .iter()
            .map(|r| {
                vec![
                    r.algo.clone(),
                    r.seeds.to_string(),
                    format!("{:.1}", r.final_mean),
                    format!("[{:.1}, {:.1}]", r.final_lo, r.final_hi),
                    r.offline.to_string(),
                    r.interactive.to_string(),
                    r.cost.to_string(),
                ]
            })
            .collect::<Vec<_>>(),
    )
}
