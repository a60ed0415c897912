//! The time-limit wrapper: truncates an episode after `H` steps, as Gymnasium's `TimeLimit` does.

use crate::env::{Env, EnvFault, Step};
use crate::space::{Action, Space};

/// Wraps an environment and sets `truncated` on the step that reaches `max_steps`.
///
/// As in Gymnasium, `truncated` is set on that step even when the inner environment also terminates.
#[derive(Debug, Clone)]
pub struct TimeLimit<E> {
    inner: E,
    max_steps: usize,
    elapsed: usize,
}

impl<E: Env> TimeLimit<E> {
    /// Wraps `inner` with a limit of `max_steps` steps per episode.
    pub fn new(inner: E, max_steps: usize) -> Self {
        Self {
            inner,
            max_steps,
            elapsed: 0,
        }
    }

    /// The episode length limit `H`.
    pub fn max_steps(&self) -> usize {
        self.max_steps
    }

    /// Steps taken since the last reset.
    pub fn elapsed(&self) -> usize {
        self.elapsed
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// The wrapped environment, mutably (for example to set its internal state; the step count is kept).
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.inner
    }

    /// Unwraps the environment.
    pub fn into_inner(self) -> E {
        self.inner
    }
}

impl<E: Env> Env for TimeLimit<E> {
    fn observation_space(&self) -> &Space {
        self.inner.observation_space()
    }
    fn action_space(&self) -> &Space {
        self.inner.action_space()
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.elapsed = 0;
        self.inner.reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let mut step = self.inner.step(action)?;
        self.elapsed += 1;
        if self.elapsed >= self.max_steps {
            step.truncated = true;
        }
        Ok(step)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::CartPole;

    #[test]
    fn truncates_on_the_limit_and_restarts_on_reset() {
        let mut env = TimeLimit::new(CartPole::new(), 3);
        for _ in 0..2 {
            env.reset(0).unwrap();
            // Alternate pushes keep the pole up for a few steps.
            let flags: Vec<bool> = (0..3)
                .map(|t| env.step(&Action::Discrete(t % 2)).unwrap().truncated)
                .collect();
            assert_eq!(flags, [false, false, true]);
            assert_eq!(env.elapsed(), 3);
        }
        assert_eq!(env.max_steps(), 3);
    }
}
