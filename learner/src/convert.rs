//! The learner's side of the `annotation.v1` wire: the core values convert with the impls of
//! `stagger_proto::convert`; what is left here is the learner's error reporting around them.

use stagger_core::Action;
use stagger_proto::v1;

use crate::annotator::{AnnotatorError, DemoMode, DemoTrajectory, Prices, Usage};

/// A core action from its wire form.
pub fn action_from_proto(a: v1::Action) -> Result<Action, AnnotatorError> {
    Ok(a.try_into()?)
}

/// The wire form of a state.
pub fn state_to_proto(s: &[f32]) -> v1::State {
    v1::State { values: s.to_vec() }
}

/// The wire form of a demonstration mode.
pub fn mode_to_proto(m: DemoMode) -> v1::DemonstrationMode {
    m.into()
}

/// Prices from their wire form (absent prices are malformed: a run always has them).
pub fn prices_from_proto(p: Option<v1::Prices>) -> Result<Prices, AnnotatorError> {
    p.map(Prices::from)
        .ok_or_else(|| AnnotatorError::Malformed("run without prices".into()))
}

/// Usage from its wire form.
pub fn usage_from_proto(u: v1::Usage) -> Usage {
    u.into()
}

/// A demonstration trajectory from its wire form.
pub fn trajectory_from_proto(t: v1::Trajectory) -> Result<DemoTrajectory, AnnotatorError> {
    Ok(t.try_into()?)
}
