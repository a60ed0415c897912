//! The Gymnasium-shaped environment trait and the one error an environment can fail with.

use crate::space::{Action, Space};

/// What one environment step returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Vec<f32>,
    /// Reward of the step (evaluation only: learners never see it while learning).
    pub reward: f64,
    /// The episode ended inside the MDP (goal reached, pole fell, ...).
    pub terminated: bool,
    /// The episode was cut by a time limit.
    pub truncated: bool,
}

impl Step {
    /// True when the episode is over for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// What went wrong in an environment that runs outside this process (the Python bridge). The
/// built-in environments never fail.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("environment `{env}` {kind}: {message}")]
pub struct EnvFault {
    /// The environment's name.
    pub env: String,
    /// What kind of failure.
    pub kind: FaultKind,
    /// What happened, for a person.
    pub message: String,
}

/// The kinds of [`EnvFault`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// It cannot be started (no Python environment, an unknown id, a failed import).
    Unavailable,
    /// Its process exited or closed its pipe.
    Died,
    /// It did not answer within the timeout (its process is then killed).
    Timeout,
    /// It answered with something that is not a valid reply: a wrong length, a NaN observation.
    Malformed,
    /// It refused a request (an exception in the environment, for example on a bad action).
    Failed,
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            FaultKind::Unavailable => "is unavailable",
            FaultKind::Died => "died",
            FaultKind::Timeout => "timed out",
            FaultKind::Malformed => "sent malformed data",
            FaultKind::Failed => "failed",
        })
    }
}

impl EnvFault {
    /// A fault of `kind` in environment `env`.
    pub fn new(env: impl Into<String>, kind: FaultKind, message: impl Into<String>) -> Self {
        Self {
            env: env.into(),
            kind,
            message: message.into(),
        }
    }
}

/// A Gymnasium-shaped environment that owns its seeded random number generator.
///
/// `reset` and `step` return an [`EnvFault`] only for environments that live in another process;
/// whoever drives an environment stops the episode at the first fault and reports it.
pub trait Env: Send {
    /// Space of the observations `reset` and `step` return.
    fn observation_space(&self) -> &Space;
    /// Space of the actions `step` accepts.
    fn action_space(&self) -> &Space;
    /// Starts a new episode; the same seed gives the same episode.
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault>;
    /// Applies an action (already checked against the action space).
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault>;
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn observation_space(&self) -> &Space {
        (**self).observation_space()
    }
    fn action_space(&self) -> &Space {
        (**self).action_space()
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        (**self).step(action)
    }
}
