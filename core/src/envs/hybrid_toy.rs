//! The hybrid toy MDP of the Warm-Stagger theorem (Li & Zhang, NeurIPS 2025; the construction
//! follows the paper's public experiment code), with its tabular expert.
//!
//! States are indices: good states `E = 0..|E|`, recovery states `E' = |E|..|E|+|E'|`, the recoverable
//! bad state `b' = |E|+|E'|` and the absorbing bad state `b = |E|+|E'|+1`. The expert's action in each
//! state is drawn once from `expert_seed`:
//! - from `E`, the expert action leads to a uniform `E` state with probability `1 - gamma` and to a
//!   uniform `E'` state with probability `gamma`; any other action leads to `b`;
//! - from `E'`, the expert action leads to a uniform `E` state, any other to `b'`;
//! - from `b'`, the expert action leads to a uniform `E'` state, any other stays in `b'`;
//! - `b` is absorbing.
//!
//! The reward is 1 for every step taken from a state of `E` and 0 otherwise, so the return is
//! `H - cost` with the seeds' cost of 1 per step outside `E`.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::EnvError;
use crate::env::{Env, EnvFault, Step};
use crate::expert::Expert;
use crate::space::{Action, Space};

/// Parameters of the hybrid toy MDP; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct HybridToyConfig {
    /// `|E|`, number of good states (default 200).
    pub num_good: usize,
    /// `|E'|`, number of recovery states (default 1000).
    pub num_recovery: usize,
    /// `|A|`, number of actions (default 100).
    pub num_actions: usize,
    /// Horizon `H` (default 100).
    pub horizon: usize,
    /// Slip probability `gamma` from `E` to `E'` under the expert action (default `8 / H` = 0.08).
    pub gamma: f64,
    /// Seed of the expert's action table (default 0).
    pub expert_seed: u64,
}

impl Default for HybridToyConfig {
    fn default() -> Self {
        Self::with_horizon(100)
    }
}

impl HybridToyConfig {
    /// The defaults with horizon `h` and `gamma = 8 / h`.
    pub fn with_horizon(horizon: usize) -> Self {
        Self {
            num_good: 200,
            num_recovery: 1000,
            num_actions: 100,
            horizon,
            gamma: 8.0 / horizon as f64,
            expert_seed: 0,
        }
    }

    /// Checks the parameters: nonempty state sets, at least two actions, `H >= 1`, `gamma` in `[0, 1]`.
    pub fn validate(&self) -> Result<(), EnvError> {
        let fail = |m: &str| Err(EnvError::Config(format!("hybrid-toy: {m}")));
        if self.num_good == 0 || self.num_recovery == 0 {
            return fail("num_good and num_recovery must be at least 1");
        }
        if self.num_actions < 2 {
            return fail("num_actions must be at least 2");
        }
        if self.horizon == 0 {
            return fail("horizon must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return fail("gamma must lie in [0, 1]");
        }
        Ok(())
    }

    /// Total number of states `|E| + |E'| + 2`.
    pub fn num_states(&self) -> usize {
        self.num_good + self.num_recovery + 2
    }

    /// Index of the recoverable bad state `b'`.
    pub fn recoverable_bad(&self) -> usize {
        self.num_good + self.num_recovery
    }

    /// Index of the absorbing bad state `b`.
    pub fn absorbing_bad(&self) -> usize {
        self.num_good + self.num_recovery + 1
    }

    /// The expert's action table (one action per state), drawn from `expert_seed`.
    pub fn expert_table(&self) -> Vec<usize> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.expert_seed);
        (0..self.num_states())
            .map(|_| rng.random_range(0..self.num_actions))
            .collect()
    }
}

/// The hybrid toy MDP. Observation: the discrete state index; actions `0..|A|`. It never terminates:
/// wrap it in a time limit of `horizon` steps.
#[derive(Debug, Clone)]
pub struct HybridToy {
    config: HybridToyConfig,
    table: Arc<[usize]>,
    state: usize,
    rng: ChaCha8Rng,
    observation_space: Space,
    action_space: Space,
}

impl HybridToy {
    /// Builds the MDP (and its expert table) from a validated configuration.
    pub fn new(config: HybridToyConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let table: Arc<[usize]> = config.expert_table().into();
        Ok(Self {
            observation_space: Space::Discrete {
                n: config.num_states(),
            },
            action_space: Space::Discrete {
                n: config.num_actions,
            },
            config,
            table,
            state: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &HybridToyConfig {
        &self.config
    }

    /// The expert of this MDP (sharing its action table).
    pub fn expert(&self) -> HybridToyExpert {
        HybridToyExpert {
            table: self.table.clone(),
            observation_space: self.observation_space.clone(),
            action_space: self.action_space.clone(),
        }
    }

    /// The current state index.
    pub fn state_index(&self) -> usize {
        self.state
    }

    /// Puts the MDP in state `s` (an index below `num_states`).
    pub fn set_state_index(&mut self, s: usize) -> Result<(), EnvError> {
        if s >= self.config.num_states() {
            return Err(EnvError::Config(format!(
                "hybrid-toy: state {s} is not below {}",
                self.config.num_states()
            )));
        }
        self.state = s;
        Ok(())
    }

    fn uniform_good(&mut self) -> usize {
        self.rng.random_range(0..self.config.num_good)
    }

    fn uniform_recovery(&mut self) -> usize {
        self.config.num_good + self.rng.random_range(0..self.config.num_recovery)
    }
}

impl Env for HybridToy {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.state = self.uniform_good();
        Ok(vec![self.state as f32])
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let c = &self.config;
        let s = self.state;
        let (good_end, bad_rec, bad_abs) = (c.num_good, c.recoverable_bad(), c.absorbing_bad());
        let expert = action.index() == self.table[s];
        let reward = if s < good_end { 1.0 } else { 0.0 };
        let gamma = c.gamma;
        self.state = if s < good_end {
            if !expert {
                bad_abs
            } else if self.rng.random_bool(gamma) {
                self.uniform_recovery()
            } else {
                self.uniform_good()
            }
        } else if s < bad_rec {
            if expert { self.uniform_good() } else { bad_rec }
        } else if s == bad_rec {
            if expert {
                self.uniform_recovery()
            } else {
                bad_rec
            }
        } else {
            bad_abs
        };
        Ok(Step {
            obs: vec![self.state as f32],
            reward,
            terminated: false,
            truncated: false,
        })
    }
}

/// The hybrid toy MDP's expert: a fixed action per state (tabular, deterministic).
#[derive(Debug, Clone)]
pub struct HybridToyExpert {
    table: Arc<[usize]>,
    observation_space: Space,
    action_space: Space,
}

impl HybridToyExpert {
    /// The expert of the MDP built from `config`.
    pub fn new(config: &HybridToyConfig) -> Result<Self, EnvError> {
        Ok(HybridToy::new(config.clone())?.expert())
    }

    /// The action table, indexed by state.
    pub fn table(&self) -> &[usize] {
        &self.table
    }
}

impl Expert for HybridToyExpert {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn act(&self, obs: &[f32]) -> Action {
        let s = (obs[0].max(0.0) as usize).min(self.table.len() - 1);
        Action::Discrete(self.table[s])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers() {
        let c = HybridToyConfig::default();
        assert_eq!(
            (c.num_good, c.num_recovery, c.num_actions, c.horizon),
            (200, 1000, 100, 100)
        );
        assert_eq!(c.gamma, 0.08);
        assert_eq!(
            (c.num_states(), c.recoverable_bad(), c.absorbing_bad()),
            (1202, 1200, 1201)
        );
        assert_eq!(HybridToyConfig::with_horizon(50).gamma, 8.0 / 50.0);
    }

    #[test]
    fn expert_shares_the_env_table_and_starts_in_e() {
        let mut env = HybridToy::new(HybridToyConfig::default()).expect("valid");
        let expert = env.expert();
        for seed in 0..50 {
            let obs = env.reset(seed).unwrap();
            let s = obs[0] as usize;
            assert!(s < 200);
            assert_eq!(expert.act(&obs), Action::Discrete(expert.table()[s]));
        }
        assert!(
            HybridToy::new(HybridToyConfig {
                num_actions: 1,
                ..HybridToyConfig::default()
            })
            .is_err()
        );
    }
}
