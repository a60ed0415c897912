//! A finished run as a comparison sees it, fresh from the learner or read back from its run
//! directory, so that a study run again keeps what an earlier sitting finished and runs the rest.
//!
//! A run directory holds a finished run when it has its `summary.json` (written last). It is kept
//! when the configuration in its `config.json` equals the one the comparison would run now, field
//! for field (seed included); any other directory is run again and overwritten. Everything the
//! studies read from a run is on disk: the summary, the curve, every bought state
//! (`dataset.jsonl`) and what the run cost the machine (`compute.json`, this module's file). The
//! trained policy is there only as `model.safetensors`, so a kept run has none in memory; a study
//! that needs the policies runs fresh.

use std::io::BufRead;
use std::path::Path;

use serde::{Deserialize, Serialize};

use stagger_core::Model;
use stagger_learner::config::RunConfig;
use stagger_learner::error::LearnerError;
use stagger_learner::experiment::{RunResult, RunSummary};
use stagger_learner::purchases::Purchase;
use stagger_learner::resources::RunCost;
use stagger_learner::run_loop::FitTime;

use crate::outputs::{self, files, output_err};
use crate::report::{self, CurvePoint};

/// One finished run.
pub struct FinishedRun {
    /// Its configuration.
    pub config: RunConfig,
    /// Its summary.
    pub summary: RunSummary,
    /// Its learning curve.
    pub curve: Vec<CurvePoint>,
    /// Every state it bought, in purchase order.
    pub purchases: Vec<Purchase>,
    /// Every policy update, timed.
    pub fits: Vec<FitTime>,
    /// Wall time and peak memory of the run when it ran.
    pub cost: RunCost,
    /// The trained policy: a run made now has it, a kept one does not (see the module's doc).
    pub model: Option<Box<dyn Model>>,
    /// True when the run was read back from an earlier sitting.
    pub kept: bool,
}

/// What a run cost the machine (`compute.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Compute {
    cost: RunCost,
    fits: Vec<FitTime>,
}

impl FinishedRun {
    /// The finished run `result`, which took `cost`.
    pub fn fresh(result: RunResult, cost: RunCost) -> Self {
        let summary = result.summary();
        Self {
            config: result.config,
            summary,
            curve: result.curve,
            purchases: result.purchases,
            fits: result.fits,
            cost,
            model: Some(result.model),
            kept: false,
        }
    }

    /// Writes what the run cost the machine into its directory `dir` (before its summary, so that
    /// a directory with a summary has it).
    pub fn write_compute(
        dir: &Path,
        result: &RunResult,
        cost: &RunCost,
    ) -> Result<(), LearnerError> {
        outputs::create_dir(dir)?;
        outputs::write_json(
            &dir.join(files::COMPUTE),
            &Compute {
                cost: cost.clone(),
                fits: result.fits.clone(),
            },
        )
    }

    /// The run in `dir` if it finished with exactly `config`; `None` when it did not finish or ran
    /// another configuration. A finished run whose files cannot be read is an error (nothing is
    /// overwritten on a guess).
    pub fn load(dir: &Path, config: &RunConfig) -> Result<Option<Self>, LearnerError> {
        let summary_file = dir.join(files::SUMMARY);
        if !summary_file.is_file() {
            return Ok(None);
        }
        #[derive(Deserialize)]
        struct Resolved {
            run: serde_json::Value,
        }
        let config_file = dir.join(files::CONFIG);
        let resolved: Resolved = read_json(&config_file)?;
        let wanted = serde_json::to_value(config).map_err(|e| output_err(&config_file, e))?;
        if resolved.run != wanted {
            return Ok(None);
        }
        let compute_file = dir.join(files::COMPUTE);
        if !compute_file.is_file() {
            // Finished before runs recorded their compute: run it again.
            return Ok(None);
        }
        let compute: Compute = read_json(&compute_file)?;
        let summary: RunSummary = read_json(&summary_file)?;
        let curve_file = dir.join(files::CURVE_JSONL);
        let curve =
            report::read_curve_jsonl(&curve_file).map_err(|e| output_err(&curve_file, e))?;
        let dataset = dir.join(files::DATASET_JSONL);
        let purchases = read_purchases(&dataset)?;
        Ok(Some(Self {
            config: config.clone(),
            summary,
            curve,
            purchases,
            fits: compute.fits,
            cost: compute.cost,
            model: None,
            kept: true,
        }))
    }
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, LearnerError> {
    let text = std::fs::read_to_string(path).map_err(|e| output_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| output_err(path, e))
}

fn read_purchases(path: &Path) -> Result<Vec<Purchase>, LearnerError> {
    let file = std::fs::File::open(path).map_err(|e| output_err(path, e))?;
    let mut rows = Vec::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|e| output_err(path, e))?;
        if line.trim().is_empty() {
            continue;
        }
        rows.push(
            serde_json::from_str(&line)
                .map_err(|e| output_err(path, format!("line {}: {e}", i + 1)))?,
        );
    }
    Ok(rows)
}
