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

    /// Writes one CSV row per step that pandas reads: `episode` (position in `trajectories`), `seed`,
    /// `t`, `reward`, `terminated`, `truncated`, then `action` (discrete) or `action_0..`, then
    /// `obs_0..`. Every step must have the first step's layout.
    pub fn write_csv(trajectories: &[Trajectory], mut w: impl Write) -> Result<(), DatasetError> {
        let first = trajectories.iter().find_map(|t| t.steps.first());
        let Some(first) = first else {
            writeln!(w, "episode,seed,t,reward,terminated,truncated,action")?;
            return Ok(());
        };
        let obs_dim = first.obs.len();
        let action_dim = match &first.action {
            Action::Discrete(_) => None,
            Action::Continuous(v) => Some(v.len()),
        };
        let mut header: Vec<String> = ["episode", "seed", "t", "reward", "terminated", "truncated"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        match action_dim {
            None => header.push("action".into()),
            Some(k) => header.extend((0..k).map(|i| format!("action_{i}"))),
        }
        header.extend((0..obs_dim).map(|i| format!("obs_{i}")));
        writeln!(w, "{}", header.join(","))?;
        let mut index = 0;
        for (episode, traj) in trajectories.iter().enumerate() {
            for (t, step) in traj.steps.iter().enumerate() {
                let inconsistent = |message: String| DatasetError::Inconsistent { index, message };
                if step.obs.len() != obs_dim {
                    return Err(inconsistent(format!(
                        "observation has {} values, the first step {obs_dim}",
                        step.obs.len()
                    )));
                }
                let mut row = vec![
                    episode.to_string(),
                    traj.seed.to_string(),
                    t.to_string(),
                    step.reward.to_string(),
                    step.terminated.to_string(),
                    step.truncated.to_string(),
                ];
                match (&step.action, action_dim) {
                    (Action::Discrete(a), None) => row.push(a.to_string()),
                    (Action::Continuous(v), Some(k)) if v.len() == k => {
                        row.extend(v.iter().map(|x| x.to_string()))
                    }
                    (a, _) => {
                        return Err(inconsistent(format!(
                            "action {a:?} differs in kind or length from the first step's"
                        )));
                    }
                }
                row.extend(step.obs.iter().map(|x| x.to_string()));
                writeln!(w, "{}", row.join(","))?;
                index += 1;
            }
        }
        w.flush()?;
        Ok(())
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
        let mut csv = Vec::new();
        Trajectory::write_csv(&ts, &mut csv).unwrap();
        let text = String::from_utf8(csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "episode,seed,t,reward,terminated,truncated,action,obs_0,obs_1"
        );
        assert_eq!(lines.len(), 7);
        assert_eq!(lines[6], "1,2,2,3,true,false,0,0.2,-0.3");
        buf.extend_from_slice(b"{\"seed\": -1}\n");
        let err = Trajectory::read_jsonl(&buf[..]).unwrap_err();
        assert!(err.to_string().starts_with("line 3:"), "{err}");
    }
}
