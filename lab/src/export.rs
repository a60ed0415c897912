//! The dataset a run bought, for other tools: one row per bought state ([`Purchase`]) as JSON lines
//! (`dataset.jsonl`) and as Parquet (`dataset.parquet`, Snappy), both readable by pandas and
//! Hugging Face `datasets`.
//!
//! Columns, in order: `run_id` (string), `request` (uint64, the paid request, from 1),
//! `idempotency_key` (string, null when the seller takes none), `index` (uint32, position in the
//! request), `kind` (`offline` or `interactive`), `unit_cost` (uint64 credits), `t` (uint32 time
//! step), `episode` (uint64), `round` (uint64 policy updates before the purchase), `split`
//! (`train`, `held_out` or `pool`), `state` (list of float32), `action` (int64 for a discrete
//! action space, list of float32 for a box).

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{Float32Builder, ListBuilder};
use arrow_array::{ArrayRef, Int64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use stagger_core::{Action, Space};

use stagger_learner::purchases::Purchase;

/// Why the dataset could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// Writing the file failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// Encoding a row failed.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    /// Building the columns failed.
    #[error("arrow: {0}")]
    Arrow(#[from] arrow_schema::ArrowError),
    /// Writing Parquet failed.
    #[error("parquet: {0}")]
    Parquet(#[from] parquet::errors::ParquetError),
    /// An action does not fit the action space.
    #[error("row {row}: the action does not fit the {space} action space")]
    Action {
        /// Row of the action.
        row: usize,
        /// `discrete` or `box`.
        space: &'static str,
    },
}

/// Writes `purchases` as JSON lines, one object per row with the columns above.
pub fn write_jsonl(purchases: &[Purchase], mut w: impl Write) -> Result<(), ExportError> {
    for p in purchases {
        serde_json::to_writer(&mut w, p)?;
        w.write_all(b"\n")?;
    }
    w.flush()?;
    Ok(())
}

fn list_f32<'a>(rows: impl Iterator<Item = &'a [f32]>) -> ArrayRef {
    let mut b = ListBuilder::new(Float32Builder::new());
    for values in rows {
        b.values().append_slice(values);
        b.append(true);
    }
    Arc::new(b.finish())
}

/// The columns of `purchases` as one record batch; `action_space` decides the `action` column's
/// type (so that an empty dataset has it too).
pub fn record_batch(
    purchases: &[Purchase],
    action_space: &Space,
) -> Result<RecordBatch, ExportError> {
    let strings = |f: fn(&Purchase) -> Option<&str>| -> ArrayRef {
        Arc::new(purchases.iter().map(f).collect::<StringArray>())
    };
    let u64s = |f: fn(&Purchase) -> u64| -> ArrayRef {
        Arc::new(purchases.iter().map(f).collect::<UInt64Array>())
    };
    let u32s = |f: fn(&Purchase) -> u32| -> ArrayRef {
        Arc::new(purchases.iter().map(f).collect::<UInt32Array>())
    };
    let action: ArrayRef = match action_space {
        Space::Discrete { .. } => {
            let values = purchases
                .iter()
                .enumerate()
                .map(|(row, p)| match p.action {
                    Action::Discrete(a) => Ok(a as i64),
                    Action::Continuous(_) => Err(ExportError::Action {
                        row,
                        space: "discrete",
                    }),
                })
                .collect::<Result<Vec<_>, _>>()?;
            Arc::new(Int64Array::from(values))
        }
        Space::Box { .. } => {
            let values = purchases
                .iter()
                .enumerate()
                .map(|(row, p)| match &p.action {
                    Action::Continuous(v) => Ok(v.as_slice()),
                    Action::Discrete(_) => Err(ExportError::Action { row, space: "box" }),
                })
                .collect::<Result<Vec<_>, _>>()?;
            list_f32(values.into_iter())
        }
    };
    Ok(RecordBatch::try_from_iter([
        ("run_id", strings(|p| Some(&p.run_id))),
        ("request", u64s(|p| p.request)),
        ("idempotency_key", strings(|p| p.idempotency_key.as_deref())),
        ("index", u32s(|p| p.index)),
        ("kind", strings(|p| Some(p.kind.as_str()))),
        ("unit_cost", u64s(|p| p.unit_cost)),
        ("t", u32s(|p| p.t)),
        ("episode", u64s(|p| p.episode)),
        ("round", u64s(|p| p.round)),
        ("split", strings(|p| Some(p.split.name()))),
        (
            "state",
            list_f32(purchases.iter().map(|p| p.state.as_slice())),
        ),
        ("action", action),
    ])?)
}

/// Writes `purchases` as a Parquet file (one row group, Snappy) at `path`.
pub fn write_parquet(
    path: &Path,
    purchases: &[Purchase],
    action_space: &Space,
) -> Result<(), ExportError> {
    let batch = record_batch(purchases, action_space)?;
    let file = std::fs::File::create(path)?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut writer = ArrowWriter::try_new(file, batch.schema(), Some(props))?;
    writer.write(&batch)?;
    writer.close()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use stagger_core::AnnotationKind;

    use super::*;
    use stagger_learner::purchases::Split;

    fn purchase(i: u32, action: Action) -> Purchase {
        Purchase {
            run_id: "r".into(),
            request: 1,
            idempotency_key: (i > 0).then(|| format!("r:{i}")),
            index: i,
            kind: AnnotationKind::Interactive,
            unit_cost: 3,
            t: i,
            episode: 7,
            round: 2,
            split: Split::HeldOut,
            state: vec![0.5, -1.25],
            action,
        }
    }

    #[test]
    fn rows_become_typed_columns_and_json_objects() {
        let rows = [
            purchase(0, Action::Discrete(1)),
            purchase(1, Action::Discrete(0)),
        ];
        let batch = record_batch(&rows, &Space::Discrete { n: 2 }).unwrap();
        assert_eq!(batch.num_rows(), 2);
        let names: Vec<_> = batch
            .schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect();
        assert_eq!(
            names,
            [
                "run_id",
                "request",
                "idempotency_key",
                "index",
                "kind",
                "unit_cost",
                "t",
                "episode",
                "round",
                "split",
                "state",
                "action"
            ]
        );
        assert_eq!(batch.column(2).null_count(), 1);
        let mut out = Vec::new();
        write_jsonl(&rows, &mut out).unwrap();
        let first: serde_json::Value =
            serde_json::from_slice(out.split(|&b| b == b'\n').next().unwrap()).unwrap();
        assert_eq!(first["kind"], "interactive");
        assert_eq!(first["split"], "held_out");
        assert_eq!(first["action"], 1);
        assert_eq!(first["idempotency_key"], serde_json::Value::Null);
        assert_eq!(first["state"], serde_json::json!([0.5, -1.25]));
    }

    #[test]
    fn an_action_off_the_space_is_refused() {
        let rows = [purchase(0, Action::Continuous(vec![0.1]))];
        let e = record_batch(&rows, &Space::Discrete { n: 2 }).unwrap_err();
        assert!(e.to_string().contains("row 0"), "{e}");
        let batch = record_batch(
            &rows,
            &Space::Box {
                low: vec![-1.0],
                high: vec![1.0],
            },
        )
        .unwrap();
        assert_eq!(batch.num_columns(), 12);
    }
}
