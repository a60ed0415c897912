//! The rollout DAgger-style algorithms share: one episode in which, at every step, either the expert
//! acts (its label is needed at once, so that state is bought then, one interactive annotation) or
//! the learner acts; the learner's states chosen for labelling are bought together when the episode
//! ends. Each state is paid at most once.

use stagger_core::{Action, AnnotationKind};

use crate::error::LearnerError;
use crate::run_loop::{Session, StopReason};

/// Who acts at a step.
pub enum Actor {
    /// The expert (the state is bought now and its label is the action).
    Expert,
    /// The learner, with this action.
    Learner(Action),
}

/// One episode; `actor(s, t, obs)` picks who acts at step `t`, `label(t)` says whether a step the
/// learner acted at is bought. Returns how many states were bought; stops the run when the budget
/// cannot pay for every chosen state (the affordable ones are bought).
pub fn labelled_rollout(
    s: &mut Session<'_>,
    mut actor: impl FnMut(&mut Session<'_>, usize, &[f32]) -> Actor,
    label: impl Fn(usize) -> bool,
) -> Result<u64, LearnerError> {
    let (episode, mut obs) = s.reset_episode()?;
    let mut pending = Vec::new();
    let mut bought = 0u64;
    for t in 0..s.horizon() {
        let action = match actor(s, t, &obs) {
            Actor::Expert => match s.annotate(vec![(obs.clone(), t as u32, episode)])? {
                Some(mut a) => {
                    bought += 1;
                    a.remove(0)
                }
                None => return Ok(bought),
            },
            Actor::Learner(action) => {
                if label(t) {
                    pending.push((obs.clone(), t as u32, episode));
                }
                action
            }
        };
        let step = s.env_step(&action)?;
        if step.done() {
            break;
        }
        obs = step.obs;
    }
    let affordable = s.affordable(AnnotationKind::Interactive) as usize;
    let truncated = pending.len() > affordable;
    pending.truncate(affordable);
    let n = pending.len() as u64;
    if n > 0 && s.annotate(pending)?.is_some() {
        bought += n;
    }
    if truncated {
        s.stop(StopReason::BudgetSpent);
    }
    Ok(bought)
}
