//! Validated run configuration: algorithm names, evaluation, refit and per-algorithm settings.

use serde::{Deserialize, Serialize};

use crate::error::LearnerError;

/// The learning algorithms, by their command-line names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Behaviour cloning on full expert trajectories.
    Bc,
    /// Behaviour cloning on one uniformly drawn state per expert trajectory.
    BcSampled,
    /// Behaviour cloning with the log loss on a stochastic policy.
    LoglossBc,
    /// DAgger: label every visited state of mixture rollouts.
    Dagger,
    /// Stagger: one interactive state per rollout at a uniformly drawn step.
    Stagger,
    /// Offline demonstrations first, then Stagger on the union.
    WarmStagger,
}

impl Algo {
    /// Every algorithm, in the order they are listed to users.
    pub const ALL: [Algo; 6] = [
        Algo::Bc,
        Algo::BcSampled,
        Algo::LoglossBc,
        Algo::Dagger,
        Algo::Stagger,
        Algo::WarmStagger,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Bc => "bc",
            Algo::BcSampled => "bc-sampled",
            Algo::LoglossBc => "logloss-bc",
            Algo::Dagger => "dagger",
            Algo::Stagger => "stagger",
            Algo::WarmStagger => "warm-stagger",
        }
    }

    /// Parses a command-line name; an unknown one is refused with the list of valid names.
    pub fn parse(name: &str) -> Result<Self, LearnerError> {
        Self::ALL
            .into_iter()
            .find(|a| a.name() == name)
            .ok_or_else(|| LearnerError::UnknownName {
                what: "algorithm",
                name: name.to_string(),
                valid: Self::ALL.iter().map(|a| a.name().to_string()).collect(),
            })
    }
}

// By hand rather than derived, so `name` stays the one spelling of each algorithm.
impl clap::ValueEnum for Algo {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()))
    }
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// When and how the current policy is evaluated (environment reward only; never buys labels).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Evaluate every time the number of bought annotations crosses a multiple of this (default 50).
    pub every: u64,
    /// Episodes per evaluation (default 10).
    pub episodes: usize,
    /// Seed of the evaluation episodes, the same for every run so runs are compared on the same
    /// episodes (default 1_000_003).
    pub seed: u64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            every: 50,
            episodes: 10,
            seed: 1_000_003,
        }
    }
}

/// When the policy is refitted from scratch (besides the first fit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum FullFit {
    /// Never again: warm refits only.
    Never,
    /// Every this many annotations.
    Every {
        /// Annotations between full fits.
        annotations: u64,
    },
    /// Whenever the aggregate has doubled since the last full fit. A full fit costs O(dataset), so
    /// these add up to at most twice the last one: the total stays linear in the annotations, and
    /// the input normaliser (set at a full fit) keeps up with the data.
    Doubling,
}

impl std::str::FromStr for FullFit {
    type Err = LearnerError;

    /// Parses `doubling`, `never` or a number of annotations (the `--full-fit` flag).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "doubling" => Ok(FullFit::Doubling),
            "never" => Ok(FullFit::Never),
            n => n
                .parse()
                .map(|annotations| FullFit::Every { annotations })
                .map_err(|_| {
                    LearnerError::Config(format!(
                        "{n:?}: use doubling, never or a number of annotations"
                    ))
                }),
        }
    }
}

/// How the policy is updated as labels arrive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefitConfig {
    /// One warm-started `Model::refit` (bounded work) per this many new annotations (default 1).
    pub refit_every: u64,
    /// From-scratch fits besides the first (default [`FullFit::Doubling`]).
    pub full_fit: FullFit,
}

impl Default for RefitConfig {
    fn default() -> Self {
        Self {
            refit_every: 1,
            full_fit: FullFit::Doubling,
        }
    }
}

/// DAgger's mixing schedule: the probability `beta_j` that the expert acts at a step of round `j >= 1`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum BetaSchedule {
    /// `beta_1 = 1`, then 0.
    FirstRound,
    /// `beta_j = p^(j-1)`.
    Exponential {
        /// Decay factor in [0, 1].
        p: f64,
    },
    /// `beta_j = max(0, 1 - (j-1)/R)`: a linear ramp down to 0 over `R` rounds.
    Linear {
        /// Rounds of the ramp.
        rounds: u32,
    },
}

impl BetaSchedule {
    /// `beta_j` for round `j >= 1`.
    pub fn beta(&self, j: u32) -> f64 {
        let j = j.max(1);
        match *self {
            BetaSchedule::FirstRound => {
                if j == 1 {
                    1.0
                } else {
                    0.0
                }
            }
            BetaSchedule::Exponential { p } => p.powi(j as i32 - 1),
            BetaSchedule::Linear { rounds } => {
                (1.0 - f64::from(j - 1) / f64::from(rounds.max(1))).max(0.0)
            }
        }
    }

    /// Parses `first`, `exp:P` or `linear:R`.
    pub fn parse(s: &str) -> Result<Self, LearnerError> {
        let bad = || {
            LearnerError::Config(format!(
                "unknown beta schedule {s:?}: use first, exp:P (0 <= P <= 1) or linear:R (R >= 1)"
            ))
        };
        match s.split_once(':') {
            None if s == "first" => Ok(BetaSchedule::FirstRound),
            Some(("exp", p)) => {
                let p: f64 = p.parse().map_err(|_| bad())?;
                if (0.0..=1.0).contains(&p) {
                    Ok(BetaSchedule::Exponential { p })
                } else {
                    Err(bad())
                }
            }
            Some(("linear", r)) => {
                let rounds: u32 = r.parse().map_err(|_| bad())?;
                if rounds >= 1 {
                    Ok(BetaSchedule::Linear { rounds })
                } else {
                    Err(bad())
                }
            }
            _ => Err(bad()),
        }
    }
}

impl std::str::FromStr for BetaSchedule {
    type Err = LearnerError;

    /// Same as [`BetaSchedule::parse`].
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

/// Which DAgger policy is returned (`--dagger-select last|best`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Selection {
    /// The policy after the last round.
    Last,
    /// The round's policy with the best return on held-out validation rollouts.
    #[value(name = "best")]
    BestOnValidation,
}

/// DAgger's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerConfig {
    /// Mixing schedule (default `beta_1 = 1` then 0).
    pub schedule: BetaSchedule,
    /// Full expert trajectories bought offline in round 0 (default 1; 0 skips round 0).
    pub initial_demos: u32,
    /// Returned policy (default the last).
    pub selection: Selection,
    /// Validation episodes per round for [`Selection::BestOnValidation`] (default 5).
    pub validation_episodes: usize,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        Self {
            schedule: BetaSchedule::FirstRound,
            initial_demos: 1,
            selection: Selection::Last,
            validation_episodes: 5,
        }
    }
}

/// Warm-Stagger's offline start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum WarmStart {
    /// This many full expert trajectories.
    Episodes {
        /// Number of trajectories.
        episodes: u32,
    },
    /// "WSD (1/k)": the first 1/k of the budget buys offline states, one per expert trajectory.
    Fraction {
        /// The k of 1/k (>= 1).
        k: u32,
    },
}

impl Default for WarmStart {
    fn default() -> Self {
        WarmStart::Fraction { k: 4 }
    }
}

/// Everything one run needs, validated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// Algorithm.
    pub algo: Algo,
    /// Environment name.
    pub env: String,
    /// Expert to buy labels from (default: the one named like the environment; a `gym:` environment
    /// needs one named here, for example `cartpole` for `gym:CartPole-v1`).
    #[serde(default)]
    pub expert: Option<String>,
    /// Policy class name (`tabular`, `linear`, `mlp`).
    pub policy: String,
    /// Credits the run may spend (also the run's budget cap on the server).
    pub budget: u64,
    /// Seed of everything the learner draws.
    pub seed: u64,
    /// Evaluation.
    pub eval: EvalConfig,
    /// Policy updates.
    pub refit: RefitConfig,
    /// DAgger's settings.
    pub dagger: DaggerConfig,
    /// Warm-Stagger's offline start.
    pub warm_start: WarmStart,
    /// Expert trajectories per demonstration request for BC (default 1: one round per trajectory).
    pub bc_episodes_per_request: u32,
    /// Largest number of states in one annotation or sampled-demonstration request (default 256).
    pub max_batch: usize,
    /// Training loss of the policy class (default: the class's own, log loss; `logloss-bc` always
    /// uses the log loss).
    pub loss: Option<stagger_core::LossKind>,
    /// Gradient steps of one warm refit (default: the class's own).
    pub refit_steps: Option<usize>,
}

impl RunConfig {
    /// A configuration with the documented defaults.
    pub fn new(algo: Algo, env: &str, policy: &str, budget: u64, seed: u64) -> Self {
        Self {
            algo,
            env: env.to_string(),
            expert: None,
            policy: policy.to_string(),
            budget,
            seed,
            eval: EvalConfig::default(),
            refit: RefitConfig::default(),
            dagger: DaggerConfig::default(),
            warm_start: WarmStart::default(),
            bc_episodes_per_request: 1,
            max_batch: 256,
            loss: None,
            refit_steps: None,
        }
    }

    /// The expert of the run: [`RunConfig::expert`], else the environment's name.
    pub fn expert_name(&self) -> &str {
        self.expert.as_deref().unwrap_or(&self.env)
    }

    /// Checks the values that do not depend on the server.
    pub fn validate(&self) -> Result<(), LearnerError> {
        let bad = |m: &str| Err(LearnerError::Config(m.to_string()));
        if self.budget == 0 {
            return bad("the budget must be at least 1 credit");
        }
        if self.eval.every == 0 {
            return bad("--eval-every must be at least 1");
        }
        if self.eval.episodes == 0 {
            return bad("--eval-episodes must be at least 1");
        }
        if self.refit.refit_every == 0 {
            return bad("refit_every must be at least 1");
        }
        if self.refit.full_fit == (FullFit::Every { annotations: 0 }) {
            return bad("--full-fit must be at least 1 annotation");
        }
        if self.max_batch == 0 || self.bc_episodes_per_request == 0 {
            return bad("batch sizes must be at least 1");
        }
        match self.warm_start {
            WarmStart::Fraction { k: 0 } => bad("--offline-fraction k must be at least 1"),
            WarmStart::Episodes { episodes: 0 } if self.algo == Algo::WarmStagger => {
                bad("--offline-episodes must be at least 1 for warm-stagger")
            }
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn algorithm_names_round_trip_and_unknown_lists_valid() {
        for a in Algo::ALL {
            assert_eq!(Algo::parse(a.name()).unwrap(), a);
        }
        let err = Algo::parse("dager").unwrap_err().to_string();
        assert!(
            err.contains("dager") && err.contains("warm-stagger") && err.contains("bc-sampled")
        );
    }

    #[test]
    fn flag_values_parse_with_their_documented_spellings() {
        use clap::ValueEnum;
        for a in Algo::ALL {
            assert_eq!(Algo::from_str(a.name(), false).unwrap(), a);
        }
        assert_eq!(
            Selection::from_str("best", false).unwrap(),
            Selection::BestOnValidation
        );
        assert_eq!(Selection::from_str("last", false).unwrap(), Selection::Last);
        assert!(Selection::from_str("best-on-validation", false).is_err());
        assert_eq!("doubling".parse::<FullFit>().unwrap(), FullFit::Doubling);
        assert_eq!("never".parse::<FullFit>().unwrap(), FullFit::Never);
        assert_eq!(
            "40".parse::<FullFit>().unwrap(),
            FullFit::Every { annotations: 40 }
        );
        let e = "often".parse::<FullFit>().unwrap_err().to_string();
        assert!(e.contains("often") && e.contains("doubling"), "{e}");
    }

    #[test]
    fn beta_schedules_follow_their_formulas() {
        let f = BetaSchedule::parse("first").unwrap();
        assert_eq!((f.beta(1), f.beta(2), f.beta(9)), (1.0, 0.0, 0.0));
        let e = BetaSchedule::parse("exp:0.5").unwrap();
        assert_eq!((e.beta(1), e.beta(2), e.beta(3)), (1.0, 0.5, 0.25));
        let l = BetaSchedule::parse("linear:4").unwrap();
        assert_eq!(
            (l.beta(1), l.beta(2), l.beta(5), l.beta(7)),
            (1.0, 0.75, 0.0, 0.0)
        );
        assert!(BetaSchedule::parse("exp:1.5").is_err());
        assert!(BetaSchedule::parse("linear:0").is_err());
        assert!(BetaSchedule::parse("cosine").is_err());
    }

    #[test]
    fn validation_refuses_zero_settings() {
        let mut c = RunConfig::new(Algo::Stagger, "cartpole", "mlp", 100, 0);
        assert!(c.validate().is_ok());
        c.eval.every = 0;
        assert!(c.validate().is_err());
        let mut c = RunConfig::new(Algo::WarmStagger, "cartpole", "mlp", 100, 0);
        c.warm_start = WarmStart::Fraction { k: 0 };
        assert!(c.validate().is_err());
    }
}
