//! Several algorithms over several seeds on one environment: every run in its own directory, then
//! the pooled curves, the plot with 80% bootstrap bands over seeds, and the summary table.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::annotator::Annotator;
use crate::config::{Algo, RunConfig};
use crate::error::LearnerError;
use crate::experiment::{self, RunSummary};
use crate::outputs::{self, files};
use crate::progress::Progress;
use crate::report::{self, BandOptions, CurvePoint, SummaryRow};

/// A comparison: `base` is the configuration of every run, with its algorithm and seed replaced.
#[derive(Debug, Clone, Serialize)]
pub struct CompareConfig {
    /// Algorithms, in table order.
    pub algos: Vec<Algo>,
    /// Seeds `first_seed .. first_seed + seeds`.
    pub seeds: u64,
    /// First seed.
    pub first_seed: u64,
    /// The settings shared by every run.
    pub base: RunConfig,
}

/// What a comparison produced.
pub struct CompareResult {
    /// Summaries of every run.
    pub runs: Vec<RunSummary>,
    /// One row per algorithm.
    pub rows: Vec<SummaryRow>,
    /// The table as printed.
    pub table: String,
    /// All curve points.
    pub curve: Vec<CurvePoint>,
    /// The plot's path.
    pub plot: PathBuf,
}

/// Runs every (algorithm, seed) pair against `annotator`, writing each run to `out/ALGO/seed-S` and
/// the pooled results to `out`. `progress` makes the progress sink of one run from its label.
pub fn compare(
    config: &CompareConfig,
    annotator: &mut dyn Annotator,
    out: &Path,
    server: &str,
    progress: &mut dyn FnMut(&str, u64) -> Box<dyn Progress>,
) -> Result<CompareResult, LearnerError> {
    if config.algos.is_empty() || config.seeds == 0 {
        return Err(LearnerError::Config(
            "a comparison needs at least one algorithm and one seed".into(),
        ));
    }
    // Check every configuration before the first run buys anything.
    for &algo in &config.algos {
        experiment::check(&RunConfig {
            algo,
            ..config.base.clone()
        })?;
    }
    outputs::create_dir(out)?;
    outputs::write_json(&out.join(files::CONFIG), config)?;
    let mut runs = Vec::new();
    let mut curve = Vec::new();
    let mut expert = Vec::new();
    for &algo in &config.algos {
        for seed in config.first_seed..config.first_seed + config.seeds {
            let rc = RunConfig {
                algo,
                seed,
                ..config.base.clone()
            };
            let mut sink = progress(&format!("{algo} seed {seed}"), rc.budget);
            let result = experiment::execute(&rc, annotator, sink.as_mut())?;
            outputs::write_run(
                &out.join(algo.name()).join(format!("seed-{seed}")),
                &result,
                server,
            )?;
            result.check_usage()?;
            expert.extend(result.expert_return);
            curve.extend(result.curve.iter().cloned());
            runs.push(result.summary());
        }
    }
    let err = |p: &Path, e: report::ReportError| LearnerError::Output {
        path: p.display().to_string(),
        message: e.to_string(),
    };
    let csv = out.join(files::CURVE_CSV);
    report::write_curve_csv(&csv, &curve).map_err(|e| err(&csv, e))?;
    let jsonl = out.join(files::CURVE_JSONL);
    report::write_curve_jsonl(&jsonl, &curve).map_err(|e| err(&jsonl, e))?;
    let rows =
        report::summarize_curves(&curve, &BandOptions::default()).map_err(|e| err(&csv, e))?;
    let table = report::summary_table(&rows);
    let expert_return =
        (!expert.is_empty()).then(|| expert.iter().sum::<f64>() / expert.len() as f64);
    let plot = out.join(files::PLOT);
    let title = format!(
        "{} on {}, {} seed(s), budget {}",
        config
            .algos
            .iter()
            .map(|a| a.name())
            .collect::<Vec<_>>()
            .join(" / "),
        config.base.env,
        config.seeds,
        config.base.budget
    );
    report::plot_curves(&plot, &title, &curve, expert_return).map_err(|e| err(&plot, e))?;
    #[derive(Serialize)]
    struct Summary<'a> {
        rows: &'a [SummaryRow],
        runs: &'a [RunSummary],
        expert_return: Option<f64>,
    }
    outputs::write_json(
        &out.join(files::SUMMARY),
        &Summary {
            rows: &rows,
            runs: &runs,
            expert_return,
        },
    )?;
    std::fs::write(out.join("table.txt"), &table).map_err(|e| LearnerError::Output {
        path: out.join("table.txt").display().to_string(),
        message: e.to_string(),
    })?;
    Ok(CompareResult {
        runs,
        rows,
        table,
        curve,
        plot,
    })
}
