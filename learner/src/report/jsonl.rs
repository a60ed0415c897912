//! Curves as JSON lines: one JSON object per point and line.

use std::path::Path;

use super::curve::{validate_all, write_atomically};
use super::{CurvePoint, ReportError};

/// Writes one JSON object per point and line.
pub fn write_curve_jsonl(path: &Path, points: &[CurvePoint]) -> Result<(), ReportError> {
    validate_all(points)?;
    let mut out = Vec::new();
    for p in points {
        serde_json::to_writer(&mut out, p).map_err(|e| ReportError::Invalid(e.to_string()))?;
        out.push(b'\n');
    }
    write_atomically(path, &out)
}

/// Reads a JSON lines curve file; blank lines are skipped, a bad line is reported with its 1-based number.
pub fn read_curve_jsonl(path: &Path) -> Result<Vec<CurvePoint>, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReportError::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| ReportError::Parse {
                line: i + 1,
                message: e.to_string(),
            })
        })
        .collect()
}
