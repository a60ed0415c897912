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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::test_dir::{TestDir, point};

    #[test]
    fn round_trip_with_one_object_per_line() {
        let dir = TestDir::new("jsonl-round-trip");
        let path = dir.path("curve.jsonl");
        let points = vec![
            point("stagger", 1, 0, 9.5),
            point("stagger", 1, 25, 0.1 + 0.2),
            point("bc", u64::MAX, 1 << 40, -3.0),
        ];
        write_curve_jsonl(&path, &points).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), points.len());
        for line in text.lines() {
            let value: serde_json::Value = serde_json::from_str(line).unwrap();
            let object = value.as_object().expect("one object per line");
            for key in [
                "algo",
                "seed",
                "offline",
                "interactive",
                "cost",
                "eval_mean",
                "eval_std",
                "eval_lo",
                "eval_hi",
            ] {
                assert!(object.contains_key(key), "missing {key} in {line}");
            }
        }
        assert_eq!(read_curve_jsonl(&path).unwrap(), points);
    }

    #[test]
    fn a_malformed_line_is_reported_with_its_number() {
        let dir = TestDir::new("jsonl-bad");
        let path = dir.path("curve.jsonl");
        let good = serde_json::to_string(&point("bc", 1, 0, 1.0)).unwrap();
        // Line 2 is blank (skipped, still counted); line 4 is cut off.
        std::fs::write(
            &path,
            format!("{good}\n\n{good}\n{{\"algo\": \"bc\", \"seed\"\n{good}\n"),
        )
        .unwrap();
        match read_curve_jsonl(&path) {
            Err(ReportError::Parse { line, .. }) => assert_eq!(line, 4),
            other => panic!("expected a parse error, got {other:?}"),
        }
        std::fs::write(&path, format!("{good}\n{{\"algo\": \"bc\"}}\n")).unwrap();
        match read_curve_jsonl(&path) {
            Err(ReportError::Parse { line, message }) => {
                assert_eq!(line, 2);
                assert!(message.contains("missing field"), "{message}");
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn non_finite_values_are_refused() {
        let dir = TestDir::new("jsonl-nan");
        let mut p = point("bc", 1, 0, 1.0);
        p.eval_mean = f64::INFINITY;
        assert!(matches!(
            write_curve_jsonl(&dir.path("c.jsonl"), &[p]),
            Err(ReportError::Invalid(_))
        ));
    }
}
