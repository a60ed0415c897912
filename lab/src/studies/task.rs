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
use crate::report::{self, AlgoCurve, BandOptions, PlotOptions, SummaryRow};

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
    /// Final rows per variant.
    pub rows: Vec<SummaryRow>,
    /// Per-run costs.
    pub records: Vec<RunCompute>,
    /// The mean curves against annotations, per variant.
    pub by_count: Vec<AlgoCurve>,
    /// The mean curves against cost, per variant.
    pub by_cost: Vec<AlgoCurve>,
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
    let result = lab.compare(&config, &dir.join(tag), &|r, cost| {
        records.lock().expect("records").push(RunCompute {
            algo: r.config.display_name(),
            seed: r.config.seed,
            cost: cost.clone(),
            fits: r.fits.clone(),
            annotations: r.tally.annotations(),
        });
    })?;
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
        rows,
        records,
        by_count,
        by_cost,
    })
}

/// The papers' two claims about a realizable comparison of `bc`, `stagger` and `warm-stagger` on
/// `env`: Stagger matches BC with half the annotations; at C = 2 Warm-Stagger is above both at some
/// cost.
pub fn realizable_claims(report: &mut StudyReport, env: &str, r: &TaskResult) {
    if let Some((needed, bc)) = annotations_to_match(&r.by_count, "stagger", "bc") {
        report.claims.push(Claim::new(
            &format!("{env}-stagger-half-of-bc"),
            format!(
                "{env}: Stagger reaches BC's final return with 50 % or fewer of BC's annotations"
            ),
            needed.is_some_and(|n| 2 * n <= bc),
            format!(
                "Stagger needs {}, BC used {bc}",
                needed.map_or("more than its budget".into(), |n| n.to_string())
            ),
        ));
    }
    let best = costs_where_best(&r.by_cost, "warm-stagger", &["bc", "stagger"]);
    report.claims.push(Claim::new(
        &format!("{env}-warm-cost-efficient"),
        format!("{env}: at C = 2 Warm-Stagger is above both BC and Stagger at some cost"),
        !best.is_empty(),
        if best.is_empty() {
            "at no evaluated cost".into()
        } else {
            format!(
                "at {} of its evaluated costs, first at {}",
                best.len(),
                best[0]
            )
        },
    ));
}

/// The papers' claim about a non-realizable comparison on `env`: each of `ensembles` ends above
/// both `dagger` and `bc`.
pub fn ensemble_claims(report: &mut StudyReport, env: &str, n: &TaskResult, ensembles: &[String]) {
    let fin = |a: &str| {
        curve(&n.by_cost, a)
            .and_then(|c| c.points.last())
            .map_or(f64::NAN, |p| p.mean)
    };
    for ens in ensembles {
        report.claims.push(Claim::new(
            &format!("{env}-{ens}-beats-dagger-bc"),
            format!("{env}: with the narrow learner {ens} ends above DAgger and BC"),
            fin(ens) > fin("dagger") && fin(ens) > fin("bc"),
            format!(
                "{ens} {:.1}, dagger {:.1}, bc {:.1}",
                fin(ens),
                fin("dagger"),
                fin("bc")
            ),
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

/// The mean curve of `algo` in `curves`.
pub fn curve<'a>(curves: &'a [AlgoCurve], algo: &str) -> Option<&'a AlgoCurve> {
    curves.iter().find(|c| c.algo == algo)
}

/// The mean of `curve` at `x` (step-wise: its latest point at or below `x`; None before its first).
pub fn at(curve: &AlgoCurve, x: u64) -> Option<f64> {
    curve
        .points
        .iter()
        .take_while(|p| p.cost <= x)
        .last()
        .map(|p| p.mean)
}

/// "Stagger matches BC with 50 % or fewer annotations": the fewest annotations at which `fast`'s
/// mean curve reaches `slow`'s final mean, against `slow`'s annotations. Returns (needed, slow's).
pub fn annotations_to_match(
    by_count: &[AlgoCurve],
    fast: &str,
    slow: &str,
) -> Option<(Option<u64>, u64)> {
    let (f, s) = (curve(by_count, fast)?, curve(by_count, slow)?);
    let last = s.points.last()?;
    let needed = f
        .points
        .iter()
        .find(|p| p.mean >= last.mean)
        .map(|p| p.cost);
    Some((needed, last.cost))
}

/// "Warm-Stagger is more cost-efficient than both somewhere": the costs on `warm`'s grid where its
/// mean is above every other's mean at that cost.
pub fn costs_where_best(by_cost: &[AlgoCurve], warm: &str, others: &[&str]) -> Vec<u64> {
    let Some(w) = curve(by_cost, warm) else {
        return Vec::new();
    };
    w.points
        .iter()
        .filter(|p| {
            others.iter().all(|o| {
                curve(by_cost, o)
                    .and_then(|c| at(c, p.cost))
                    .is_some_and(|m| p.mean > m)
            })
        })
        .map(|p| p.cost)
        .collect()
}
