//! Trajectories: the seeded record of one episode, with JSON-lines save/load.

use std::io::{BufRead, Write};

use serde::{Deserialize, Serialize};

use crate::dataset::{
    AnnotationKind, DatasetError, LabeledState, read_json_lines, write_json_lines,
};
use crate::space::Action;

/// One step of an episode: the state acted in, the action, and what the environment returned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryStep {
    /// State in which the action was taken.
    pub obs: Vec<f32>,
    /// The action taken.
    pub action: Action,
    /// Reward of the step.
    pub reward: f64,
    /// The episode ended inside the MDP after this step.
    pub terminated: bool,
    /// The episode was cut by a time limit after this step.
    pub truncated: bool,
}

/// One episode from `reset(seed)` to its end.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Seed given to `reset`.
    pub seed: u64,
    /// The steps, in order.
    pub steps: Vec<TrajectoryStep>,
    /// The observation after the last step (the reset observation for an empty trajectory).
    pub final_obs: Vec<f32>,
}

impl Trajectory {
    /// Undiscounted total reward.
    pub fn total_return(&self) -> f64 {
        self.steps.iter().map(|s| s.reward).sum()
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// True when no step was taken.
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// True when the episode ended inside the MDP (not by a time limit or a step cap).
    pub fn terminated(&self) -> bool {
        self.steps.last().is_some_and(|s| s.terminated)
    }

    /// The visited states with the actions taken in them, as labelled states of one kind and episode
    /// (for an expert trajectory, these are the demonstration's annotations).
    pub fn labeled_states(&self, kind: AnnotationKind, episode: u64) -> Vec<LabeledState> {
        self.steps
            .iter()
            .enumerate()
            .map(|(t, s)| LabeledState {
                state: s.obs.clone(),
                action: s.action.clone(),
                kind,
                t: t as u32,
                episode,
            })
            .collect()
    }

    /// Writes trajectories one per line as JSON.
    pub fn write_jsonl(trajectories: &[Trajectory], w: impl Write) -> Result<(), DatasetError> {
        write_json_lines(trajectories, w)
    }

    /// Reads what [`Trajectory::write_jsonl`] wrote; a malformed line is an error naming its number.
    pub fn read_jsonl(r: impl BufRead) -> Result<Vec<Trajectory>, DatasetError> {
        read_json_lines(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(seed: u64) -> Trajectory {
        Trajectory {
            seed,
            steps: (0..3)
                .map(|t| TrajectoryStep {
                    obs: vec![t as f32 * 0.1, -0.3],
                    action: Action::Discrete(t % 2),
                    reward: 1.0 + t as f64,
                    terminated: t == 2,
                    truncated: false,
                })
                .collect(),
            final_obs: vec![0.3, -0.3],
        }
    }

    #[test]
    fn summary_and_labelled_states() {
        let t = traj(4);
        assert_eq!(t.len(), 3);
        assert_eq!(t.total_return(), 6.0);
        assert!(t.terminated());
        let items = t.labeled_states(AnnotationKind::Offline, 9);
        assert_eq!(items.len(), 3);
        assert_eq!(items[2].t, 2);
        assert_eq!(items[1].action, Action::Discrete(1));
        assert!(items.iter().all(|i| i.episode == 9));
    }

    #[test]
    fn json_lines_round_trip_and_errors() {
        let ts = vec![traj(1), traj(2)];
        let mut buf = Vec::new();
        Trajectory::write_jsonl(&ts, &mut buf).unwrap();
        assert_eq!(Trajectory::read_jsonl(&buf[..]).unwrap(), ts);
        buf.extend_from_slice(b"{\"seed\": -1}\n");
        let err = Trajectory::read_jsonl(&buf[..]).unwrap_err();
        assert!(err.to_string().starts_with("line 3:"), "{err}");
    }
}
