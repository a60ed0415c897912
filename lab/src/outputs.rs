//! The output directory of a run: resolved config (JSON), curve (CSV and JSON lines), summary (JSON,
//! written last: a directory with it holds a finished run), final policy (`model.safetensors`), the
//! labelled states (`labels.jsonl`), every bought state (`dataset.jsonl`, `dataset.parquet`) and a
//! plot; besides, from the start of the run, what resuming it needs (`resume.json`, and the embedded
//! server's ledger in `ledger/`).

use std::path::Path;

use serde::Serialize;

use stagger_learner::error::LearnerError;
use stagger_learner::experiment::RunResult;

use crate::{export, report};

/// File names inside a run directory.
pub mod files {
    /// Resolved configuration.
    pub const CONFIG: &str = "config.json";
    /// Curve as CSV.
    pub const CURVE_CSV: &str = "curve.csv";
    /// Curve as JSON lines.
    pub const CURVE_JSONL: &str = "curve.jsonl";
    /// Summary.
    pub const SUMMARY: &str = "summary.json";
    /// A comparison's paired statistics: every variant against the first, as text.
    pub const PAIRED: &str = "paired.txt";
    /// A comparison's summary table, as printed.
    pub const TABLE: &str = "table.txt";
    /// Final policy.
    pub const MODEL: &str = "model.safetensors";
    /// Plot of return vs cost.
    pub const PLOT: &str = "plot.png";
    /// The labelled states the policy was trained on, one JSON object per line (usable as
    /// MFTPL-P's `--pool`).
    pub const LABELS: &str = "labels.jsonl";
    /// Every state the run bought, one row each (see [`crate::export`]), as JSON lines.
    pub const DATASET_JSONL: &str = "dataset.jsonl";
    /// The same rows as Parquet.
    pub const DATASET_PARQUET: &str = "dataset.parquet";
    /// What resuming the run needs, written when it starts ([`crate::resume::ResumeRecord`]).
    pub const RESUME: &str = "resume.json";
    /// What the run cost the machine: wall time, peak memory, every policy update timed (written
    /// by a comparison, read back when a study keeps the run; see [`crate::kept`]).
    pub const COMPUTE: &str = "compute.json";
    /// The embedded server's ledger (its data directory), unless `--data-dir` names another.
    pub const LEDGER_DIR: &str = "ledger";
}

/// A failure to write or read `path` as a learner error.
pub(crate) fn output_err(path: &Path, e: impl std::fmt::Display) -> LearnerError {
    LearnerError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), LearnerError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| output_err(path, e))?;
    std::fs::write(path, text + "\n").map_err(|e| output_err(path, e))
}

/// Writes `text` to `path`.
pub fn write_text(path: &Path, text: &str) -> Result<(), LearnerError> {
    std::fs::write(path, text).map_err(|e| output_err(path, e))
}

/// Creates `dir` (and its parents).
pub fn create_dir(dir: &Path) -> Result<(), LearnerError> {
    std::fs::create_dir_all(dir).map_err(|e| output_err(dir, e))
}

#[derive(Serialize)]
struct ResolvedConfig<'a> {
    run: &'a stagger_learner::config::RunConfig,
    policy_class: &'a stagger_core::PolicyClass,
    run_id: &'a str,
    prices: stagger_learner::annotator::Prices,
    server: &'a str,
}

/// Writes every file of one run into `dir`; `server` says where the labels came from.
pub fn write_run(dir: &Path, result: &RunResult, server: &str) -> Result<(), LearnerError> {
    create_dir(dir)?;
    write_json(
        &dir.join(files::CONFIG),
        &ResolvedConfig {
            run: &result.config,
            policy_class: &result.policy_class,
            run_id: &result.run_id,
            prices: result.prices,
            server,
        },
    )?;
    let csv = dir.join(files::CURVE_CSV);
    report::write_curve_csv(&csv, &result.curve).map_err(|e| output_err(&csv, e))?;
    let jsonl = dir.join(files::CURVE_JSONL);
    report::write_curve_jsonl(&jsonl, &result.curve).map_err(|e| output_err(&jsonl, e))?;
    let labels = dir.join(files::LABELS);
    let file = std::fs::File::create(&labels).map_err(|e| output_err(&labels, e))?;
    result
        .data
        .write_jsonl(std::io::BufWriter::new(file))
        .map_err(|e| output_err(&labels, e))?;
    let model = dir.join(files::MODEL);
    let bytes = result.model.to_safetensors()?;
    std::fs::write(&model, bytes).map_err(|e| output_err(&model, e))?;
    let jsonl = dir.join(files::DATASET_JSONL);
    let file = std::fs::File::create(&jsonl).map_err(|e| output_err(&jsonl, e))?;
    export::write_jsonl(&result.purchases, std::io::BufWriter::new(file))
        .map_err(|e| output_err(&jsonl, e))?;
    let parquet = dir.join(files::DATASET_PARQUET);
    export::write_parquet(&parquet, &result.purchases, &result.action_space)
        .map_err(|e| output_err(&parquet, e))?;
    if !result.curve.is_empty() {
        let plot = dir.join(files::PLOT);
        let title = format!(
            "{} on {} (seed {})",
            result.config.algo, result.config.env, result.config.seed
        );
        report::plot_curves(&plot, &title, &result.curve, result.expert_return)
            .map_err(|e| output_err(&plot, e))?;
    }
    // Last, so that a directory with a summary holds a finished run.
    write_json(&dir.join(files::SUMMARY), &result.summary())
}
