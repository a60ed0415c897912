//! State-sampled behaviour cloning: one uniformly drawn state per expert trajectory (the server's
//! ONE_STATE_PER_EPISODE demonstrations), so every state bought is an i.i.d. draw from `d_{pi_E}`.

use stagger_core::AnnotationKind;

use crate::annotator::DemoMode;
use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Buys sampled states in requests of at most `chunk` episodes and updates the policy after each.
pub fn run(s: &mut Session<'_>, chunk: u64) -> Result<(), LearnerError> {
    while !s.stopped() {
        let affordable = s.affordable(AnnotationKind::Offline);
        if affordable == 0 {
            s.stop(StopReason::BudgetSpent);
            break;
        }
        let episodes = chunk.min(affordable).max(1) as u32;
        match s.demonstrate(episodes, DemoMode::OneStatePerEpisode)? {
            Some(trajectories) => {
                let new: usize = trajectories.iter().map(|t| t.steps.len()).sum();
                s.learn(new as u64)?;
            }
            None => break,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::super::testkit::{self, UNIT};
    use crate::annotator::Annotator;

    #[test]
    fn buys_one_state_per_expert_trajectory() {
        let mut ann = testkit::annotator(UNIT, 1_000);
        let out = testkit::run_with(&mut ann, 23, 2, |s| super::run(s, 5)).unwrap();
        assert_eq!(out.tally.offline, 23);
        assert_eq!(out.data.len(), 23);
        // One state per episode: all episodes distinct.
        let episodes: HashSet<u64> = out.data.items.iter().map(|i| i.episode).collect();
        assert_eq!(episodes.len(), 23);
        // Requests of 5 episodes, the last one of 3.
        assert_eq!(ann.requests(), 5);
        assert!(out.tally.matches(&ann.usage().unwrap()));
    }
}
