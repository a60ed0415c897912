//! Conversions between the wire messages of `annotation.v1` and the learner's and core's types.

use stagger_core::Action;
use stagger_proto::v1;

use crate::annotator::{AnnotatorError, DemoMode, DemoStep, DemoTrajectory, Prices, Usage};

/// A core action from its wire form.
pub fn action_from_proto(a: v1::Action) -> Result<Action, AnnotatorError> {
    match a.kind {
        Some(v1::action::Kind::Discrete(i)) => Ok(Action::Discrete(i as usize)),
        Some(v1::action::Kind::Continuous(c)) => Ok(Action::Continuous(c.values)),
        None => Err(AnnotatorError::Malformed("action without a value".into())),
    }
}

/// The wire form of a state.
pub fn state_to_proto(s: &[f32]) -> v1::State {
    v1::State { values: s.to_vec() }
}

/// The wire form of a demonstration mode.
pub fn mode_to_proto(m: DemoMode) -> v1::DemonstrationMode {
    match m {
        DemoMode::Full => v1::DemonstrationMode::Full,
        DemoMode::OneStatePerEpisode => v1::DemonstrationMode::OneStatePerEpisode,
    }
}

/// Prices from their wire form (absent prices are malformed: a run always has them).
pub fn prices_from_proto(p: Option<v1::Prices>) -> Result<Prices, AnnotatorError> {
    let p = p.ok_or_else(|| AnnotatorError::Malformed("run without prices".into()))?;
    Ok(Prices {
        offline: p.offline,
        interactive: p.interactive,
    })
}

/// Usage from its wire form.
pub fn usage_from_proto(u: v1::Usage) -> Usage {
    Usage {
        budget: u.budget,
        spent: u.spent,
        remaining: u.remaining,
        offline_count: u.offline_count,
        interactive_count: u.interactive_count,
        offline_cost: u.offline_cost,
        interactive_cost: u.interactive_cost,
    }
}

/// A demonstration trajectory from its wire form.
pub fn trajectory_from_proto(t: v1::Trajectory) -> Result<DemoTrajectory, AnnotatorError> {
    let steps = t
        .steps
        .into_iter()
        .map(|s| {
            let state = s
                .state
                .ok_or_else(|| {
                    AnnotatorError::Malformed("demonstration step without a state".into())
                })?
                .values;
            let action = action_from_proto(s.action.ok_or_else(|| {
                AnnotatorError::Malformed("demonstration step without an action".into())
            })?)?;
            Ok(DemoStep {
                t: s.t,
                state,
                action,
                reward: s.reward,
                terminated: s.terminated,
                truncated: s.truncated,
            })
        })
        .collect::<Result<Vec<_>, AnnotatorError>>()?;
    Ok(DemoTrajectory {
        episode: t.episode,
        env_seed: t.env_seed,
        steps,
        episode_return: t.episode_return,
        episode_length: t.episode_length,
    })
}
