//! Datasets of labelled states and of trajectories.

use std::io::{BufRead, Write};

use serde::{Deserialize, Serialize};

use crate::space::Action;

/// Why a dataset or trajectory file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// Reading or writing failed.
    #[error("i/o error: {0}")]
    Io(#[from] std::io::Error),
    /// A line is not a valid record.
    #[error("line {line}: {message}")]
    Malformed {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// The records do not share one layout (for columnar export).
    #[error("item {index}: {message}")]
    Inconsistent {
        /// 0-based index of the offending record.
        index: usize,
        /// What differs.
        message: String,
    },
}

/// Writes one JSON document per line.
pub(crate) fn write_json_lines<T: Serialize>(
    items: &[T],
    mut w: impl Write,
) -> Result<(), DatasetError> {
    for item in items {
        serde_json::to_writer(&mut w, item).map_err(std::io::Error::other)?;
        w.write_all(b"\n")?;
    }
    w.flush()?;
    Ok(())
}

/// Reads one JSON document per line; blank lines are skipped.
pub(crate) fn read_json_lines<T: serde::de::DeserializeOwned>(
    r: impl BufRead,
) -> Result<Vec<T>, DatasetError> {
    let mut out = Vec::new();
    for (i, line) in r.lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let item = serde_json::from_str(&line).map_err(|e| DatasetError::Malformed {
            line: i + 1,
            message: e.to_string(),
        })?;
        out.push(item);
    }
    Ok(out)
}

/// How a state annotation was bought: inside an offline expert demonstration, or asked interactively.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum AnnotationKind {
    /// A state inside a full expert demonstration trajectory.
    Offline,
    /// One state the learner chose and asked the expert about.
    Interactive,
}

impl AnnotationKind {
    /// The lower-case name used in ledgers, files and APIs.
    pub fn as_str(self) -> &'static str {
        match self {
            AnnotationKind::Offline => "offline",
            AnnotationKind::Interactive => "interactive",
        }
    }
}

/// One state labelled by the expert.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabeledState {
    /// The state (policy input).
    pub state: Vec<f32>,
    /// The expert's action on it.
    pub action: Action,
    /// Offline or interactive.
    pub kind: AnnotationKind,
    /// Time step within its episode (0 for the reset state).
    pub t: u32,
    /// Episode the state came from.
    pub episode: u64,
}

/// An aggregate of labelled states, in the order they were added.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// The labelled states.
    pub items: Vec<LabeledState>,
}

impl Dataset {
    /// An empty dataset.
    pub fn new() -> Self {
        Self::default()
    }
    /// Number of labelled states.
    pub fn len(&self) -> usize {
        self.items.len()
    }
    /// True when there is no labelled state.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
    /// Appends one labelled state.
    pub fn push(&mut self, item: LabeledState) {
        self.items.push(item);
    }
    /// Appends labelled states.
    pub fn extend(&mut self, items: impl IntoIterator<Item = LabeledState>) {
        self.items.extend(items);
    }
    /// Number of labelled states of one kind.
    pub fn count(&self, kind: AnnotationKind) -> usize {
        self.items.iter().filter(|it| it.kind == kind).count()
    }

    /// Writes one labelled state per line as JSON.
    pub fn write_jsonl(&self, w: impl Write) -> Result<(), DatasetError> {
        write_json_lines(&self.items, w)
    }

    /// Reads what [`Dataset::write_jsonl`] wrote; a malformed line is an error naming its number.
    pub fn read_jsonl(r: impl BufRead) -> Result<Self, DatasetError> {
        Ok(Self {
            items: read_json_lines(r)?,
        })
    }

    /// Writes a CSV table that pandas reads: columns `t, episode, kind`, then `action` (discrete) or
    /// `action_0..` (continuous), then `state_0..`. Every item must have the first item's layout.
    pub fn write_csv(&self, mut w: impl Write) -> Result<(), DatasetError> {
        let Some(first) = self.items.first() else {
            writeln!(w, "t,episode,kind,action")?;
            return Ok(());
        };
        let state_dim = first.state.len();
        let action_dim = match &first.action {
            Action::Discrete(_) => None,
            Action::Continuous(v) => Some(v.len()),
        };
        let mut header = vec!["t".to_string(), "episode".into(), "kind".into()];
        match action_dim {
            None => header.push("action".into()),
            Some(k) => header.extend((0..k).map(|i| format!("action_{i}"))),
        }
        header.extend((0..state_dim).map(|i| format!("state_{i}")));
        writeln!(w, "{}", header.join(","))?;
        for (index, it) in self.items.iter().enumerate() {
            let inconsistent = |message: String| DatasetError::Inconsistent { index, message };
            if it.state.len() != state_dim {
                return Err(inconsistent(format!(
                    "state has {} values, the first item {state_dim}",
                    it.state.len()
                )));
            }
            let mut row = vec![
                it.t.to_string(),
                it.episode.to_string(),
                it.kind.as_str().into(),
            ];
            match (&it.action, action_dim) {
                (Action::Discrete(a), None) => row.push(a.to_string()),
                (Action::Continuous(v), Some(k)) if v.len() == k => {
                    row.extend(v.iter().map(|x| x.to_string()))
                }
                (a, _) => {
                    return Err(inconsistent(format!(
                        "action {a:?} differs in kind or length from the first item's"
                    )));
                }
            }
            row.extend(it.state.iter().map(|x| x.to_string()));
            writeln!(w, "{}", row.join(","))?;
        }
        w.flush()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Dataset {
        let mut d = Dataset::new();
        d.push(LabeledState {
            state: vec![0.25, -1.5e-7, 3.0],
            action: Action::Continuous(vec![0.5, -0.125]),
            kind: AnnotationKind::Offline,
            t: 0,
            episode: 7,
        });
        d.push(LabeledState {
            state: vec![1.0, 2.0, f32::MAX],
            action: Action::Continuous(vec![1.0, 0.0]),
            kind: AnnotationKind::Interactive,
            t: 12,
            episode: 8,
        });
        d
    }

    #[test]
    fn json_lines_round_trip() {
        let d = sample();
        let mut buf = Vec::new();
        d.write_jsonl(&mut buf).unwrap();
        assert_eq!(buf.iter().filter(|&&b| b == b'\n').count(), 2);
        let back = Dataset::read_jsonl(&buf[..]).unwrap();
        assert_eq!(back, d);
        assert_eq!(back.count(AnnotationKind::Interactive), 1);
        let mut discrete = Dataset::new();
        discrete.push(LabeledState {
            state: vec![3.0],
            action: Action::Discrete(2),
            kind: AnnotationKind::Offline,
            t: 1,
            episode: 0,
        });
        let mut buf = Vec::new();
        discrete.write_jsonl(&mut buf).unwrap();
        assert_eq!(Dataset::read_jsonl(&buf[..]).unwrap(), discrete);
    }

    #[test]
    fn malformed_line_names_its_number() {
        let mut buf = Vec::new();
        sample().write_jsonl(&mut buf).unwrap();
        buf.extend_from_slice(b"\n{\"state\": [1.0], \"action\": 0}\n");
        let err = Dataset::read_jsonl(&buf[..]).unwrap_err();
        match &err {
            DatasetError::Malformed { line, .. } => assert_eq!(*line, 4),
            other => panic!("{other:?}"),
        }
        assert!(err.to_string().starts_with("line 4:"), "{err}");
        let err = Dataset::read_jsonl(&b"not json\n"[..]).unwrap_err();
        assert!(err.to_string().contains("line 1"), "{err}");
    }

    #[test]
    fn csv_has_header_and_one_row_per_item() {
        let mut buf = Vec::new();
        sample().write_csv(&mut buf).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "t,episode,kind,action_0,action_1,state_0,state_1,state_2"
        );
        assert_eq!(lines.len(), 3);
        assert!(lines[2].starts_with("12,8,interactive,1,0,1,2,"));
        let parsed: Vec<f32> = lines[1]
            .split(',')
            .skip(3)
            .map(|x| x.parse().unwrap())
            .collect();
        assert_eq!(parsed, vec![0.5, -0.125, 0.25, -1.5e-7, 3.0]);
        let mut bad = sample();
        bad.items[1].state.pop();
        let err = bad.write_csv(Vec::new()).unwrap_err();
        assert!(
            matches!(err, DatasetError::Inconsistent { index: 1, .. }),
            "{err}"
        );
    }
}
