//! One evaluation point of a learning curve, as the learner records it.

use serde::{Deserialize, Serialize};

use super::ReportError;

/// One evaluation of one run: where it stood (annotations and credits spent) and how well its policy did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Algorithm name as given on the command line (`stagger`, `bc`, ...).
    pub algo: String,
    /// The run's seed.
    pub seed: u64,
    /// Offline (demonstration) states annotated so far.
    pub offline: u64,
    /// Interactive states annotated so far.
    pub interactive: u64,
    /// Cumulative cost in credits, as charged by the server.
    pub cost: u64,
    /// Mean evaluation return over the fixed evaluation episodes.
    pub eval_mean: f64,
    /// Standard deviation of the evaluation returns.
    pub eval_std: f64,
    /// Lower end of the evaluation's interval (used as the band when there is a single seed).
    pub eval_lo: f64,
    /// Upper end of the evaluation's interval (used as the band when there is a single seed).
    pub eval_hi: f64,
}

impl CurvePoint {
    /// The four evaluation numbers with their names, for validation messages.
    fn evals(&self) -> [(&'static str, f64); 4] {
        [
            ("eval_mean", self.eval_mean),
            ("eval_std", self.eval_std),
            ("eval_lo", self.eval_lo),
            ("eval_hi", self.eval_hi),
        ]
    }

    /// Checks that the point can be written and plotted: a non-empty name and finite numbers.
    pub fn validate(&self) -> Result<(), ReportError> {
        if self.algo.trim().is_empty() {
            return Err(ReportError::Invalid(format!(
                "curve point (seed {}, cost {}) has an empty algorithm name",
                self.seed, self.cost
            )));
        }
        for (name, value) in self.evals() {
            if !value.is_finite() {
                return Err(ReportError::Invalid(format!(
                    "curve point ({} seed {} cost {}) has non-finite {name} = {value}",
                    self.algo, self.seed, self.cost
                )));
            }
        }
        Ok(())
    }
}

/// Validates every point (see [`CurvePoint::validate`]).
pub(crate) fn validate_all(points: &[CurvePoint]) -> Result<(), ReportError> {
    points.iter().try_for_each(CurvePoint::validate)
}

/// Writes `bytes` to `path` through a sibling temporary file and a rename, so readers never see half a file.
pub(crate) fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<(), ReportError> {
    let file_name = path
        .file_name()
        .ok_or_else(|| ReportError::Invalid(format!("{} is not a file path", path.display())))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(".tmp");
    let tmp = path.with_file_name(tmp_name);
    std::fs::write(&tmp, bytes).map_err(|e| ReportError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        ReportError::io(path, e)
    })
}
