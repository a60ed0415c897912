//! Datasets of labelled states and of trajectories.

use serde::{Deserialize, Serialize};

use crate::space::Action;

/// How a state annotation was bought: inside an offline expert demonstration, or asked interactively.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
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
}
