//! Curves as CSV: a header row and one row per point, readable by pandas (`pd.read_csv`).

use std::fmt::Write as _;
use std::path::Path;

use super::curve::{validate_all, write_atomically};
use super::{CurvePoint, ReportError};

/// The CSV header, in column order.
pub const CSV_HEADER: [&str; 9] = [
    "algo",
    "seed",
    "offline",
    "interactive",
    "cost",
    "eval_mean",
    "eval_std",
    "eval_lo",
    "eval_hi",
];

/// Writes the points as CSV with a header row (RFC 4180 quoting for names that need it).
pub fn write_curve_csv(path: &Path, points: &[CurvePoint]) -> Result<(), ReportError> {
    validate_all(points)?;
    let mut out = CSV_HEADER.join(",");
    out.push('\n');
    for p in points {
        // f64's Debug is the shortest string that parses back to the same value (exact round trip) and
        // always has a `.` or an exponent, so pandas reads the evaluation columns as floats even when
        // every return is whole.
        let _ = writeln!(
            out,
            "{},{},{},{},{},{:?},{:?},{:?},{:?}",
            quote(&p.algo),
            p.seed,
            p.offline,
            p.interactive,
            p.cost,
            p.eval_mean,
            p.eval_std,
            p.eval_lo,
            p.eval_hi
        );
    }
    write_atomically(path, out.as_bytes())
}

/// Reads a file written by [`write_curve_csv`]; columns are found by their header names.
pub fn read_curve_csv(path: &Path) -> Result<Vec<CurvePoint>, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReportError::io(path, e))?;
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let (_, header) = lines.next().ok_or(ReportError::Parse {
        line: 1,
        message: "empty file, expected a header row".into(),
    })?;
    let header = split_row(header).map_err(|message| ReportError::Parse { line: 1, message })?;
    let mut index = [0usize; CSV_HEADER.len()];
    for (slot, name) in index.iter_mut().zip(CSV_HEADER) {
        *slot = header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| ReportError::Parse {
                line: 1,
                message: format!("header has no column `{name}`"),
            })?;
    }
    let mut points = Vec::new();
    for (line, row) in lines {
        if row.trim().is_empty() {
            continue;
        }
        let parse_err = |message: String| ReportError::Parse { line, message };
        let fields = split_row(row).map_err(parse_err)?;
        if fields.len() != header.len() {
            return Err(parse_err(format!(
                "{} fields, the header has {}",
                fields.len(),
                header.len()
            )));
        }
        let field = |k: usize| fields[index[k]].as_str();
        let int = |k: usize| {
            field(k)
                .parse::<u64>()
                .map_err(|e| parse_err(format!("column `{}`: {e}: {:?}", CSV_HEADER[k], field(k))))
        };
        let float = |k: usize| {
            field(k)
                .parse::<f64>()
                .map_err(|e| parse_err(format!("column `{}`: {e}: {:?}", CSV_HEADER[k], field(k))))
        };
        points.push(CurvePoint {
            algo: field(0).to_string(),
            seed: int(1)?,
            offline: int(2)?,
            interactive: int(3)?,
            cost: int(4)?,
            eval_mean: float(5)?,
            eval_std: float(6)?,
            eval_lo: float(7)?,
            eval_hi: float(8)?,
        });
    }
    Ok(points)
}

/// Quotes a field if it contains a separator, a quote or a line break.
fn quote(field: &str) -> String {
    if field.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", field.replace('"', "\"\""))
    } else {
        field.to_string()
    }
}

/// Splits one CSV row into fields, undoing [`quote`].
fn split_row(row: &str) -> Result<Vec<String>, String> {
    let mut fields = Vec::new();
    let mut field = String::new();
    let mut chars = row.chars().peekable();
    let mut quoted = false;
    loop {
        match chars.next() {
            None => {
                if quoted {
                    return Err("unterminated quoted field".into());
                }
                fields.push(field);
                return Ok(fields);
            }
            Some('"') if quoted => {
                if chars.peek() == Some(&'"') {
                    chars.next();
                    field.push('"');
                } else {
                    quoted = false;
                }
            }
            Some('"') if field.is_empty() => quoted = true,
            Some(',') if !quoted => fields.push(std::mem::take(&mut field)),
            Some(c) => field.push(c),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::test_dir::{TestDir, point};

    #[test]
    fn quoting_round_trips() {
        for name in ["plain", "with,comma", "with \"quotes\"", ""] {
            let row = format!("{},1", quote(name));
            assert_eq!(split_row(&row).unwrap(), vec![name.to_string(), "1".into()]);
        }
        assert!(split_row("\"open,1").is_err());
    }

    fn awkward_points() -> Vec<CurvePoint> {
        let mut a = point("stagger", 7, 0, 0.1 + 0.2);
        a.eval_std = 1e-12;
        let mut b = point("warm-stagger, WSD (1/4)", u64::MAX, 123_456, -17.25);
        b.eval_lo = -1e300;
        let c = point("dagger \"beta\"", 3, 40, 500.0);
        vec![a, b, c]
    }

    #[test]
    fn round_trip_is_exact_and_header_comes_first() {
        let dir = TestDir::new("csv-round-trip");
        let path = dir.path("curve.csv");
        let points = awkward_points();
        write_curve_csv(&path, &points).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(
            text.lines().next().unwrap(),
            "algo,seed,offline,interactive,cost,eval_mean,eval_std,eval_lo,eval_hi"
        );
        assert_eq!(text.lines().count(), points.len() + 1);
        assert_eq!(read_curve_csv(&path).unwrap(), points);
        // Whole returns are still written as floats.
        assert!(
            text.lines()
                .nth(3)
                .unwrap()
                .ends_with(",500.0,2.5,495.0,505.0"),
            "{text}"
        );
    }

    #[test]
    fn columns_are_found_by_name() {
        let dir = TestDir::new("csv-by-name");
        let path = dir.path("curve.csv");
        std::fs::write(
            &path,
            "cost,algo,seed,offline,interactive,eval_mean,eval_std,eval_lo,eval_hi,extra\n\
             40,bc,1,40,0,12.5,1,11,14,ignored\n",
        )
        .unwrap();
        let points = read_curve_csv(&path).unwrap();
        assert_eq!(points.len(), 1);
        assert_eq!((points[0].algo.as_str(), points[0].cost), ("bc", 40));
        assert_eq!(points[0].eval_mean, 12.5);
    }

    #[test]
    fn bad_rows_name_their_line() {
        let dir = TestDir::new("csv-bad");
        let path = dir.path("curve.csv");
        let header = CSV_HEADER.join(",");
        std::fs::write(
            &path,
            format!("{header}\nbc,1,0,0,0,1,1,1,1\nbc,x,0,0,0,1,1,1,1\n"),
        )
        .unwrap();
        match read_curve_csv(&path) {
            Err(ReportError::Parse { line, message }) => {
                assert_eq!(line, 3);
                assert!(message.contains("seed"), "{message}");
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
        std::fs::write(&path, "algo,seed\nbc,1\n").unwrap();
        assert!(matches!(
            read_curve_csv(&path),
            Err(ReportError::Parse { line: 1, .. })
        ));
        std::fs::write(&path, format!("{header}\nbc,1,0\n")).unwrap();
        assert!(matches!(
            read_curve_csv(&path),
            Err(ReportError::Parse { line: 2, .. })
        ));
    }

    #[test]
    fn non_finite_values_are_refused_and_nothing_is_written() {
        let dir = TestDir::new("csv-nan");
        let path = dir.path("curve.csv");
        let mut p = point("bc", 1, 10, 1.0);
        p.eval_std = f64::NAN;
        let err = write_curve_csv(&path, &[p]).unwrap_err();
        assert!(matches!(err, ReportError::Invalid(_)), "{err}");
        assert!(err.to_string().contains("eval_std"), "{err}");
        assert!(!path.exists());
    }

    #[test]
    fn a_missing_file_is_an_io_error_naming_it() {
        let dir = TestDir::new("csv-missing");
        let path = dir.path("nope.csv");
        let err = read_curve_csv(&path).unwrap_err();
        assert!(matches!(err, ReportError::Io(_)));
        assert!(err.to_string().contains("nope.csv"), "{err}");
    }
}
