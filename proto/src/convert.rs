//! Conversions between the `annotation.v1` messages and the domain values of `stagger-core`.
//!
//! Core values always fit a message (`From`); a message may lack a field that proto3 makes optional
//! but the domain requires, or carry an enum number this version does not know (`TryFrom`, failing
//! with [`ConversionError`]). Indices and sizes travel as `uint32`; the server's spaces are far smaller.

use stagger_core::market::{DemoMode, DemoStep, DemoTrajectory, Prices, Usage};
use stagger_core::{Action, Space};

use crate::v1;

/// Why a message is not a valid domain value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConversionError {
    /// A field the domain requires is absent (proto3 message fields are optional on the wire).
    #[error("{message} without {field}")]
    Missing {
        /// The message.
        message: &'static str,
        /// The absent field.
        field: &'static str,
    },
    /// A demonstration mode number this version does not know.
    #[error("unknown demonstration mode {0}")]
    UnknownMode(i32),
}

fn missing(message: &'static str, field: &'static str) -> ConversionError {
    ConversionError::Missing { message, field }
}

impl From<Vec<f32>> for v1::State {
    fn from(values: Vec<f32>) -> Self {
        v1::State { values }
    }
}

impl From<&[f32]> for v1::State {
    fn from(values: &[f32]) -> Self {
        v1::State {
            values: values.to_vec(),
        }
    }
}

impl From<v1::State> for Vec<f32> {
    fn from(s: v1::State) -> Self {
        s.values
    }
}

/// The state messages of `states`, in order (an annotate request's states).
pub fn states<S: AsRef<[f32]>>(states: &[S]) -> Vec<v1::State> {
    states.iter().map(|s| v1::State::from(s.as_ref())).collect()
}

impl From<&Space> for v1::Space {
    fn from(s: &Space) -> Self {
        let kind = match s {
            Space::Discrete { n } => v1::space::Kind::Discrete(v1::DiscreteSpace { n: *n as u32 }),
            Space::Box { low, high } => v1::space::Kind::Box(v1::BoxSpace {
                low: low.clone(),
                high: high.clone(),
            }),
        };
        v1::Space { kind: Some(kind) }
    }
}

impl TryFrom<v1::Space> for Space {
    type Error = ConversionError;

    fn try_from(s: v1::Space) -> Result<Self, Self::Error> {
        match s.kind.ok_or_else(|| missing("space", "a kind"))? {
            v1::space::Kind::Discrete(d) => Ok(Space::Discrete { n: d.n as usize }),
            v1::space::Kind::Box(b) => Ok(Space::Box {
                low: b.low,
                high: b.high,
            }),
        }
    }
}

impl From<Action> for v1::Action {
    fn from(a: Action) -> Self {
        let kind = match a {
            Action::Discrete(i) => v1::action::Kind::Discrete(i as u32),
            Action::Continuous(values) => {
                v1::action::Kind::Continuous(v1::ContinuousAction { values })
            }
        };
        v1::Action { kind: Some(kind) }
    }
}

impl TryFrom<v1::Action> for Action {
    type Error = ConversionError;

    fn try_from(a: v1::Action) -> Result<Self, Self::Error> {
        match a.kind.ok_or_else(|| missing("action", "a value"))? {
            v1::action::Kind::Discrete(i) => Ok(Action::Discrete(i as usize)),
            v1::action::Kind::Continuous(c) => Ok(Action::Continuous(c.values)),
        }
    }
}

impl From<Prices> for v1::Prices {
    fn from(p: Prices) -> Self {
        let Prices {
            offline,
            interactive,
        } = p;
        v1::Prices {
            offline,
            interactive,
        }
    }
}

impl From<v1::Prices> for Prices {
    fn from(p: v1::Prices) -> Self {
        Prices {
            offline: p.offline,
            interactive: p.interactive,
        }
    }
}

impl From<Usage> for v1::Usage {
    fn from(u: Usage) -> Self {
        // Destructured so that a field added to `Usage` fails to build here until it is carried.
        let Usage {
            budget,
            spent,
            remaining,
            offline_count,
            interactive_count,
            offline_cost,
            interactive_cost,
        } = u;
        v1::Usage {
            budget,
            spent,
            remaining,
            offline_count,
            interactive_count,
            offline_cost,
            interactive_cost,
        }
    }
}

impl From<v1::Usage> for Usage {
    fn from(u: v1::Usage) -> Self {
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
}

/// A demonstration mode as the request's `mode` and `every` fields.
pub fn demo_mode_fields(m: DemoMode) -> (v1::DemonstrationMode, u32) {
    match m {
        DemoMode::Full => (v1::DemonstrationMode::Full, 0),
        DemoMode::OneStatePerEpisode => (v1::DemonstrationMode::OneStatePerEpisode, 0),
        DemoMode::Subsampled { every } => (v1::DemonstrationMode::Subsampled, every),
    }
}

/// The demonstration mode of a request's `mode` field (prost keeps enum fields as `i32`) and its
/// `every` field (read by the subsampled mode only).
pub fn demo_mode(number: i32, every: u32) -> Result<DemoMode, ConversionError> {
    match v1::DemonstrationMode::try_from(number) {
        Ok(v1::DemonstrationMode::Full) => Ok(DemoMode::Full),
        Ok(v1::DemonstrationMode::OneStatePerEpisode) => Ok(DemoMode::OneStatePerEpisode),
        Ok(v1::DemonstrationMode::Subsampled) => Ok(DemoMode::Subsampled { every }),
        Err(_) => Err(ConversionError::UnknownMode(number)),
    }
}

impl From<DemoStep> for v1::DemoStep {
    fn from(s: DemoStep) -> Self {
        let DemoStep {
            t,
            state,
            action,
            reward,
            terminated,
            truncated,
        } = s;
        v1::DemoStep {
            t,
            state: Some(v1::State { values: state }),
            action: Some(action.into()),
            reward,
            terminated,
            truncated,
        }
    }
}

impl TryFrom<v1::DemoStep> for DemoStep {
    type Error = ConversionError;

    fn try_from(s: v1::DemoStep) -> Result<Self, Self::Error> {
        let state = s
            .state
            .ok_or_else(|| missing("demonstration step", "a state"))?;
        let action = s
            .action
            .ok_or_else(|| missing("demonstration step", "an action"))?;
        Ok(DemoStep {
            t: s.t,
            state: state.values,
            action: action.try_into()?,
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
        })
    }
}

impl From<DemoTrajectory> for v1::Trajectory {
    fn from(t: DemoTrajectory) -> Self {
        let DemoTrajectory {
            episode,
            env_seed,
            steps,
            episode_return,
            episode_length,
            charged,
            replayed,
        } = t;
        v1::Trajectory {
            episode,
            env_seed,
            steps: steps.into_iter().map(Into::into).collect(),
            episode_return,
            episode_length,
            charged,
            replayed,
        }
    }
}

impl TryFrom<v1::Trajectory> for DemoTrajectory {
    type Error = ConversionError;

    fn try_from(t: v1::Trajectory) -> Result<Self, Self::Error> {
        Ok(DemoTrajectory {
            episode: t.episode,
            env_seed: t.env_seed,
            steps: t
                .steps
                .into_iter()
                .map(DemoStep::try_from)
                .collect::<Result<_, _>>()?,
            episode_return: t.episode_return,
            episode_length: t.episode_length,
            charged: t.charged,
            replayed: t.replayed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_survive_the_round_trip() {
        for s in [
            Space::Discrete { n: 4 },
            Space::Box {
                low: vec![-1.0, f32::NEG_INFINITY],
                high: vec![1.0, f32::INFINITY],
            },
        ] {
            assert_eq!(Space::try_from(v1::Space::from(&s)), Ok(s));
        }
        let usage = Usage {
            budget: 9,
            spent: 7,
            remaining: 2,
            offline_count: 3,
            interactive_count: 2,
            offline_cost: 3,
            interactive_cost: 4,
        };
        assert_eq!(Usage::from(v1::Usage::from(usage)), usage);
        let prices = Prices {
            offline: 1,
            interactive: 5,
        };
        assert_eq!(Prices::from(v1::Prices::from(prices)), prices);
        for m in [
            DemoMode::Full,
            DemoMode::OneStatePerEpisode,
            DemoMode::Subsampled { every: 20 },
        ] {
            let (mode, every) = demo_mode_fields(m);
            assert_eq!(demo_mode(mode as i32, every), Ok(m));
        }
        let t = DemoTrajectory {
            episode: 2,
            env_seed: 11,
            steps: vec![
                DemoStep {
                    t: 0,
                    state: vec![0.5, -0.25],
                    action: Action::Discrete(1),
                    reward: 1.0,
                    terminated: false,
                    truncated: false,
                },
                DemoStep {
                    t: 1,
                    state: vec![0.75, 0.0],
                    action: Action::Continuous(vec![0.1, -0.2]),
                    reward: 0.5,
                    terminated: true,
                    truncated: false,
                },
            ],
            episode_return: 1.5,
            episode_length: 2,
            charged: 2,
            replayed: true,
        };
        assert_eq!(
            DemoTrajectory::try_from(v1::Trajectory::from(t.clone())),
            Ok(t)
        );
    }

    #[test]
    fn states_convert_both_ways() {
        let s = vec![vec![0.5f32, -1.0], vec![2.0, 0.25]];
        let m = states(&s);
        assert_eq!(
            m[1],
            v1::State {
                values: vec![2.0, 0.25]
            }
        );
        let back: Vec<Vec<f32>> = m.into_iter().map(Vec::from).collect();
        assert_eq!(back, s);
        assert_eq!(v1::State::from(&s[0][..]), v1::State::from(s[0].clone()));
    }

    #[test]
    fn incomplete_messages_are_refused() {
        assert_eq!(
            Action::try_from(v1::Action { kind: None }),
            Err(missing("action", "a value"))
        );
        let step = v1::DemoStep {
            state: Some(v1::State { values: vec![0.0] }),
            action: None,
            ..Default::default()
        };
        let e = DemoStep::try_from(step).unwrap_err();
        assert_eq!(e.to_string(), "demonstration step without an action");
        assert_eq!(demo_mode(7, 0), Err(ConversionError::UnknownMode(7)));
    }
}
