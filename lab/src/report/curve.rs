//! Checks and atomic writes shared by the curve files; the point itself is the learner's
//! [`CurvePoint`].

use stagger_learner::curve::CurvePoint;

use super::ReportError;

/// Checks that a point can be written and plotted: a non-empty name and finite numbers.
pub fn validate_point(point: &CurvePoint) -> Result<(), ReportError> {
    if point.algo.trim().is_empty() {
        return Err(ReportError::Invalid(format!(
            "curve point (seed {}, cost {}) has an empty algorithm name",
            point.seed, point.cost
        )));
    }
    for (name, value) in point.evals() {
        if !value.is_finite() {
            return Err(ReportError::Invalid(format!(
                "curve point ({} seed {} cost {}) has non-finite {name} = {value}",
                point.algo, point.seed, point.cost
            )));
        }
    }
    Ok(())
}

/// Validates every point (see [`validate_point`]).
pub(crate) fn validate_all(points: &[CurvePoint]) -> Result<(), ReportError> {
    points.iter().try_for_each(validate_point)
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
