//! The XOR buttons example (seed 003, Example 1): behaviour cloning's worst case.
//!
//! At step `t` the learner sees a picture `x_t` in {0, 1} (uniform, from the environment's RNG) and
//! its own previous button `a_{t-1}` (with `a_0 = 0`). The correct button is `c_t = XOR(x_t, c_{t-1})`
//! with `c_0 = 0` (so `c_1 = x_1`): while the learner has pressed only correct buttons, `a_{t-1} =
//! c_{t-1}` and the expert's rule `XOR(x_t, a_{t-1})` is right. After one wrong press the observed
//! `a_{t-1}` differs from `c_{t-1}`, and applying the XOR rule is wrong at every later step until the
//! learner makes a second "mistake": this is how the example makes behaviour cloning pay `T^2 eps`.
//! Reward 1 for the correct button, 0 otherwise.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::EnvError;
use crate::env::{Env, EnvFault, Step};
use crate::expert::Expert;
use crate::space::{Action, Space};

/// Configuration of the XOR environment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct XorConfig {
    /// Episode length `T` (default 10).
    pub horizon: usize,
}

impl Default for XorConfig {
    fn default() -> Self {
        Self { horizon: 10 }
    }
}

impl XorConfig {
    /// Checks the configuration (the horizon must be at least 1).
    pub fn validate(&self) -> Result<(), EnvError> {
        if self.horizon == 0 {
            return Err(EnvError::Config("xor: horizon must be at least 1".into()));
        }
        Ok(())
    }
}

/// Observation index of `(picture, previous button)`: `2 * x + a_prev`.
pub fn encode(picture: usize, previous: usize) -> usize {
    2 * picture + previous
}

/// Inverse of [`encode`].
pub fn decode(index: usize) -> (usize, usize) {
    (index / 2, index % 2)
}

/// The XOR buttons environment. Observation: discrete index `2 * x_t + a_{t-1}` (4 states; the
/// correct previous button is hidden state);
/// actions: buttons 0 and 1. It never terminates: wrap it in a time limit of `horizon` steps.
#[derive(Debug, Clone)]
pub struct Xor {
    picture: usize,
    previous: usize,
    /// The correct previous button `c_{t-1}` (hidden from the learner).
    correct_previous: usize,
    rng: ChaCha8Rng,
    observation_space: Space,
    action_space: Space,
}

impl Default for Xor {
    fn default() -> Self {
        Self::new()
    }
}

impl Xor {
    /// A new environment (call `reset` before stepping).
    pub fn new() -> Self {
        Self {
            picture: 0,
            previous: 0,
            correct_previous: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            observation_space: Space::Discrete { n: 4 },
            action_space: Space::Discrete { n: 2 },
        }
    }

    fn obs(&self) -> Vec<f32> {
        vec![encode(self.picture, self.previous) as f32]
    }
}

impl Env for Xor {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.previous = 0;
        self.correct_previous = 0;
        self.picture = self.rng.random_range(0..2);
        Ok(self.obs())
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let a = action.index();
        let correct = self.picture ^ self.correct_previous;
        let reward = if a == correct { 1.0 } else { 0.0 };
        self.correct_previous = correct;
        self.previous = a.min(1);
        self.picture = self.rng.random_range(0..2);
        Ok(Step {
            obs: self.obs(),
            reward,
            terminated: false,
            truncated: false,
        })
    }
}

/// The XOR expert: presses `XOR(x_t, a_{t-1})`; never wrong on the states its own rollouts reach.
#[derive(Debug, Clone)]
pub struct XorExpert {
    observation_space: Space,
    action_space: Space,
}

impl Default for XorExpert {
    fn default() -> Self {
        Self::new()
    }
}

impl XorExpert {
    /// The expert.
    pub fn new() -> Self {
        Self {
            observation_space: Space::Discrete { n: 4 },
            action_space: Space::Discrete { n: 2 },
        }
    }
}

impl Expert for XorExpert {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn act(&self, obs: &[f32]) -> Action {
        let (picture, previous) = decode(obs[0] as usize);
        Action::Discrete((picture ^ previous) & 1)
    }
}

/// The XOR buttons with feedback: the same task, but the learner is also shown which button was
/// right at the previous step, so that a recovering policy exists and the expert recovers after a
/// mistake.
///
/// Observation: the box `[x_t, a_{t-1}, c_{t-1}]` with entries in {0, 1} (`c_0 = 0`). On every
/// state the expert's own rollouts reach, `a_{t-1} = c_{t-1}`, so its demonstrations fit two rules
/// equally well: `XOR(x_t, a_{t-1})` and `XOR(x_t, c_{t-1})`; a learner that errs reaches the
/// states where they differ. The expert presses the correct button `XOR(x_t, c_{t-1})` on every
/// state, so one mistake costs it nothing more: the recoverable case of the lecture's Forward
/// Training bound (`u = 1`), beside [`Xor`], where the expert's rule never recovers (`u = T`).
/// Reward 1 for the correct button, 0 otherwise.
#[derive(Debug, Clone)]
pub struct XorFeedback {
    inner: Xor,
    observation_space: Space,
}

impl Default for XorFeedback {
    fn default() -> Self {
        Self::new()
    }
}

impl XorFeedback {
    /// A new environment (call `reset` before stepping).
    pub fn new() -> Self {
        Self {
            inner: Xor::new(),
            observation_space: feedback_space(),
        }
    }

    fn obs(&self) -> Vec<f32> {
        let x = &self.inner;
        vec![
            x.picture as f32,
            x.previous as f32,
            x.correct_previous as f32,
        ]
    }
}

fn feedback_space() -> Space {
    Space::Box {
        low: vec![0.0; 3],
        high: vec![1.0; 3],
    }
}

impl Env for XorFeedback {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.inner.action_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.inner.reset(seed)?;
        Ok(self.obs())
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let step = self.inner.step(action)?;
        Ok(Step {
            obs: self.obs(),
            ..step
        })
    }
}

/// The expert of [`XorFeedback`]: presses the correct button `XOR(x_t, c_{t-1})` on every state.
#[derive(Debug, Clone)]
pub struct XorFeedbackExpert {
    observation_space: Space,
    action_space: Space,
}

impl Default for XorFeedbackExpert {
    fn default() -> Self {
        Self::new()
    }
}

impl XorFeedbackExpert {
    /// The expert.
    pub fn new() -> Self {
        Self {
            observation_space: feedback_space(),
            action_space: Space::Discrete { n: 2 },
        }
    }
}

impl Expert for XorFeedbackExpert {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn act(&self, obs: &[f32]) -> Action {
        let bit = |v: f32| usize::from(v >= 0.5);
        Action::Discrete(bit(obs[0]) ^ bit(obs[2]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoding_round_trips_and_the_first_answer_is_the_picture() {
        for x in 0..2 {
            for a in 0..2 {
                assert_eq!(decode(encode(x, a)), (x, a));
            }
        }
        let mut env = Xor::new();
        let expert = XorExpert::new();
        for seed in 0..20 {
            let obs = env.reset(seed).unwrap();
            let (picture, previous) = decode(obs[0] as usize);
            assert_eq!(previous, 0);
            assert_eq!(expert.act(&obs), Action::Discrete(picture));
            assert_eq!(env.step(&Action::Discrete(picture)).unwrap().reward, 1.0);
        }
    }

    #[test]
    fn with_feedback_the_expert_recovers_after_a_mistake_and_the_plain_rule_does_not() {
        let mut env = XorFeedback::new();
        let expert = XorFeedbackExpert::new();
        for seed in 0..20 {
            let mut obs = env.reset(seed).unwrap();
            assert_eq!(obs[1..], [0.0, 0.0]);
            // A wrong first press, then the expert: wrong once, right ever after.
            let wrong = 1 - expert.act(&obs).index();
            let first = env.step(&Action::Discrete(wrong)).unwrap();
            assert_eq!(first.reward, 0.0);
            obs = first.obs;
            assert_ne!(
                obs[1], obs[2],
                "the learner sees it pressed the wrong button"
            );
            for _ in 0..10 {
                let step = env.step(&expert.act(&obs)).unwrap();
                assert_eq!(step.reward, 1.0);
                obs = step.obs;
                assert_eq!(obs[1], obs[2]);
            }
            // The plain rule XOR(x, a_prev) after the same mistake is wrong at every step.
            let mut obs = env.reset(seed).unwrap();
            obs = env
                .step(&Action::Discrete(1 - expert.act(&obs).index()))
                .unwrap()
                .obs;
            for _ in 0..10 {
                let rule = (obs[0] as usize) ^ (obs[1] as usize);
                let step = env.step(&Action::Discrete(rule)).unwrap();
                assert_eq!(step.reward, 0.0);
                obs = step.obs;
            }
        }
    }
}
