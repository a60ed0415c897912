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
    /// DAgger: label every visited state of the previous policy's rollouts (seed 003, Algorithm 1).
    Dagger,
    /// DAgger updated with the log loss.
    LoglossDagger,
    /// Stagger: one interactive state per rollout at a uniformly drawn step.
    Stagger,
    /// Offline demonstrations first, then Stagger on the union.
    WarmStagger,
    /// Bootstrap-DAgger (BD-K): an ensemble of K policies on bootstrap resamples of the aggregate.
    BootstrapDagger,
    /// MFTPL-P (MP-K(m)): an ensemble of K policies, each on the aggregate plus Poisson(m) pool states.
    Mftpl,
    /// Forward Training: one policy per time step, step t trained at iteration t.
    Forward,
    /// SMILe: a mixture of per-iteration policies, the expert's share dropped at the end.
    Smile,
}

impl Algo {
    /// Every algorithm, in the order they are listed to users.
    pub const ALL: [Algo; 11] = [
        Algo::Bc,
        Algo::BcSampled,
        Algo::LoglossBc,
        Algo::Dagger,
        Algo::LoglossDagger,
        Algo::Stagger,
        Algo::WarmStagger,
        Algo::BootstrapDagger,
        Algo::Mftpl,
        Algo::Forward,
        Algo::Smile,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Bc => "bc",
            Algo::BcSampled => "bc-sampled",
            Algo::LoglossBc => "logloss-bc",
            Algo::Dagger => "dagger",
            Algo::LoglossDagger => "logloss-dagger",
            Algo::Stagger => "stagger",
            Algo::WarmStagger => "warm-stagger",
            Algo::BootstrapDagger => "bootstrap-dagger",
            Algo::Mftpl => "mftpl",
            Algo::Forward => "forward",
            Algo::Smile => "smile",
        }
    }

    /// True for the algorithms that always train with the log loss.
    pub fn forces_log_loss(self) -> bool {
        matches!(self, Algo::LoglossBc | Algo::LoglossDagger)
    }

    /// True for the ensemble algorithms (Bootstrap-DAgger, MFTPL-P).
    pub fn is_ensemble(self) -> bool {
        matches!(self, Algo::BootstrapDagger | Algo::Mftpl)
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
    /// Seed of the evaluation episodes. `None` (the default) derives them from the run's seed, so
    /// every seed of a comparison is evaluated on its own episodes and the band over seeds includes
    /// the episode-sampling noise; a fixed seed evaluates every run on the same episodes.
    #[serde(default)]
    pub seed: Option<u64>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            every: 50,
            episodes: 10,
            seed: None,
        }
    }
}

impl EvalConfig {
    /// The seed of the evaluation episodes of a run seeded with `run_seed`.
    pub fn episodes_seed(&self, run_seed: u64) -> u64 {
        self.seed
            .unwrap_or_else(|| crate::seeds::derive_seed(run_seed, crate::seeds::stream::EVAL, 0))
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
    /// `beta_j = 0`: every round rolls out the previous policy alone (seed 003, Algorithm 1; the
    /// default).
    None,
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
            BetaSchedule::None => 0.0,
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

    /// Parses `none`, `first`, `exp:P` or `linear:R`.
    pub fn parse(s: &str) -> Result<Self, LearnerError> {
        let bad = || {
            LearnerError::Config(format!(
                "unknown beta schedule {s:?}: use none, first, exp:P (0 <= P <= 1) or linear:R (R >= 1)"
            ))
        };
        match s.split_once(':') {
            None if s == "none" => Ok(BetaSchedule::None),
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

/// Which policy a run returns (`--select last|best`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Selection {
    /// The policy after the last update.
    Last,
    /// The checkpoint with the smallest imitation loss on held-out labelled states (the papers'
    /// 80/20 split): the learner never sees reward, so it selects on labels it bought and did not
    /// train on. Checkpoints are taken at every evaluation point.
    #[value(name = "best")]
    BestOnValidation,
}

/// DAgger's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerConfig {
    /// Mixing schedule (default none: round `j` rolls out `pi_{j-1}` alone, seed 003's Algorithm
    /// 1). With offline round 0, round 0 is the schedule's first round (`beta_1 = 1`, the expert's
    /// own trajectories), so the first interactive round uses `beta_2`.
    pub schedule: BetaSchedule,
    /// Full expert trajectories bought offline in round 0 (default 1; 0 skips round 0).
    pub initial_demos: u32,
    /// Rollouts per round, labelled together before the refit (the `m` of Algorithm 1; default 1).
    pub rollouts: u32,
    /// Label one state the learner acted in every this many steps of a rollout, from an offset
    /// drawn per rollout, as the Bootstrap-DAgger paper's code runs DAgger (20 on the PyBullet
    /// tasks, with no offline round and no mixing). `None` (the default): every visited state,
    /// Algorithm 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_every: Option<usize>,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        Self {
            schedule: BetaSchedule::None,
            initial_demos: 1,
            rollouts: 1,
            label_every: None,
        }
    }
}

/// How MFTPL-P sizes each member's perturbation set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PerturbationDraw {
    /// `Poisson(m)` states per member and fit, as the algorithm is stated (the default).
    #[default]
    Poisson,
    /// Exactly `round(m)` states per member and fit, as the Bootstrap-DAgger paper's code does
    /// (its `additional_sample_budget`).
    Fixed,
}

/// Where MFTPL-P's perturbation states come from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum PoolSource {
    /// A labelled-state file written by an earlier run (`labels.jsonl` of its run directory).
    File {
        /// Path of the file.
        path: std::path::PathBuf,
    },
    /// This many full expert trajectories bought at the start, at the offline price, used as the
    /// pool only.
    Demos {
        /// Number of trajectories.
        episodes: u32,
    },
}

impl std::str::FromStr for PoolSource {
    type Err = LearnerError;

    /// Parses `demos:N` or a file path (the `--pool` flag).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.strip_prefix("demos:") {
            Some(n) => match n.parse() {
                Ok(episodes) if episodes > 0 => Ok(PoolSource::Demos { episodes }),
                _ => Err(LearnerError::Config(format!(
                    "--pool {s:?}: demos:N needs N >= 1 expert trajectories"
                ))),
            },
            None if s.is_empty() => Err(LearnerError::Config("--pool needs a file".into())),
            None => Ok(PoolSource::File { path: s.into() }),
        }
    }
}

/// Bootstrap-DAgger's and MFTPL-P's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnsembleConfig {
    /// Members K (default 5; the papers use 1, 5 and 25).
    pub members: usize,
    /// Label one state every this many steps of a rollout, from a uniformly drawn offset. `None`
    /// (the default) scales the papers' 50 labels per 1000-step rollout to the horizon: every
    /// `max(1, H / 50)` steps.
    pub label_every: Option<usize>,
    /// MFTPL-P: size `m` of each member's perturbation set (its mean under
    /// [`PerturbationDraw::Poisson`]; default 100).
    pub perturbation: f64,
    /// MFTPL-P: how the size of a member's perturbation set is drawn.
    #[serde(default)]
    pub perturbation_draw: PerturbationDraw,
    /// MFTPL-P: where the perturbation states come from (required for mftpl).
    pub pool: Option<PoolSource>,
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        Self {
            members: 5,
            label_every: None,
            perturbation: 100.0,
            perturbation_draw: PerturbationDraw::default(),
            pool: None,
        }
    }
}

impl EnsembleConfig {
    /// The labelling interval for horizon `h`.
    pub fn interval(&self, h: usize) -> usize {
        self.label_every.unwrap_or(h / 50).max(1)
    }
}

/// The suffix of a built-in expert's sampled twin, as the embedded server serves it (and as a
/// server's operator can declare it, `kind = "sampled"`): `pendulum-sampled` labels with draws from
/// `pendulum`'s Gaussian (the papers' "noisy expert"), seeded per request.
pub const SAMPLED_SUFFIX: &str = "-sampled";

/// The name of `expert`'s sampled twin.
pub fn sampled_name(expert: &str) -> String {
    format!("{expert}{SAMPLED_SUFFIX}")
}

/// How the learner's policy acts in its rollouts and its evaluations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Acting {
    /// Its deterministic action: a Gaussian head's mean, a categorical head's argmax (the
    /// Bootstrap-DAgger code's choice, where an ensemble acts with its members' mean; the
    /// default).
    #[default]
    Mean,
    /// A draw from its action distribution (the Stagger code's choice: the Gaussian head sampled).
    Sample,
}

/// Stagger's returned policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum StaggerOutput {
    /// The last refit, as in the papers' code (the default).
    #[default]
    Last,
    /// The theory's output: the uniform mixture of every iterate `pi_1..pi_N`, one drawn per
    /// episode.
    Mixture,
}

/// Forward Training's and SMILe's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterativeConfig {
    /// Rollouts per iteration (default 1).
    pub rollouts: u32,
    /// SMILe's mixing weight alpha in (0, 1] (default 0.1).
    pub alpha: f64,
}

impl Default for IterativeConfig {
    fn default() -> Self {
        Self {
            rollouts: 1,
            alpha: 0.1,
        }
    }
}

/// Hyper-parameters of the learner's policy class given on the command line (the MLP's widths;
/// learning rate, batch size and epochs of the MLP and linear classes).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LearnerSettings {
    /// Start from the papers' learner (2x64 tanh, Adam lr 2.5e-4, batch 100); `hidden` then gives
    /// the papers' narrow learner.
    #[serde(default)]
    pub papers: bool,
    /// Hidden layer widths of the MLP (for example `[8]` for one tanh layer of 8 units).
    #[serde(default)]
    pub hidden: Option<Vec<usize>>,
    /// Adam learning rate.
    #[serde(default)]
    pub lr: Option<f64>,
    /// Minibatch size.
    #[serde(default)]
    pub batch_size: Option<usize>,
    /// Passes over the data in a from-scratch fit.
    #[serde(default)]
    pub epochs: Option<usize>,
}

impl LearnerSettings {
    /// Overrides a class's learning rate, batch size and epochs with the ones given.
    pub fn apply_optimiser(&self, lr: &mut f64, batch_size: &mut usize, epochs: &mut usize) {
        if let Some(v) = self.lr {
            *lr = v;
        }
        if let Some(v) = self.batch_size {
            *batch_size = v;
        }
        if let Some(v) = self.epochs {
            *epochs = v;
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
    /// "WSD (1/k)": the first 1/k of the run's annotations are offline states, one per expert
    /// trajectory, the rest interactive (the papers' meaning, and what the plots use). With prices
    /// `c_off`, `c_int` and budget `B` that is `floor(B / (c_off + (k - 1) c_int))` offline states.
    Fraction {
        /// The k of 1/k (>= 1).
        k: u32,
    },
    /// The first 1/k of the budget's credits buys offline states, one per expert trajectory (at
    /// `C = c_int / c_off = 2` the offline share of annotations is then `2 / (k + 1)`).
    CreditFraction {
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
    /// The run's name in tables and plots (default the algorithm's name; a comparison of variants
    /// of one algorithm names each).
    #[serde(default)]
    pub label: Option<String>,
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
    /// BC (and LogLossBC): buy every this many states of each expert trajectory, from a phase
    /// drawn per trajectory, instead of all of them (the Bootstrap-DAgger code's BC, 20; `None`:
    /// whole trajectories).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bc_label_every: Option<u32>,
    /// Largest number of states in one annotation or sampled-demonstration request (default 256).
    pub max_batch: usize,
    /// Training loss of the policy class (default: the class's own, log loss; `logloss-bc` always
    /// uses the log loss).
    pub loss: Option<stagger_core::LossKind>,
    /// Gradient steps of one warm refit (default: the class's own).
    pub refit_steps: Option<usize>,
    /// The policy class's hyper-parameters given on the command line.
    #[serde(default)]
    pub learner: LearnerSettings,
    /// Which policy the run returns (default the last; DAgger, Stagger and Warm-Stagger can select
    /// the best on held-out labels).
    pub selection: Selection,
    /// Share of bought labels held out for [`Selection::BestOnValidation`] (default 0.2).
    pub holdout: f64,
    /// Stagger's (and Warm-Stagger's) returned policy.
    #[serde(default)]
    pub stagger_output: StaggerOutput,
    /// Bootstrap-DAgger's and MFTPL-P's settings.
    #[serde(default)]
    pub ensemble: EnsembleConfig,
    /// Forward Training's and SMILe's settings.
    #[serde(default)]
    pub iterative: IterativeConfig,
    /// The learner's set error rate: with this probability each action of its rollouts and its
    /// evaluations is replaced by another one, drawn uniformly (discrete actions only; default 0).
    /// The lecture's argument about compounding errors assumes such a learner.
    #[serde(default)]
    pub action_noise: f64,
    /// How the learner's policy acts in rollouts and evaluations (default its mean).
    #[serde(default, skip_serializing_if = "is_mean")]
    pub acting: Acting,
}

fn is_mean(a: &Acting) -> bool {
    *a == Acting::Mean
}

impl RunConfig {
    /// A configuration with the documented defaults.
    pub fn new(algo: Algo, env: &str, policy: &str, budget: u64, seed: u64) -> Self {
        Self {
            algo,
            label: None,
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
            bc_label_every: None,
            max_batch: 256,
            loss: None,
            refit_steps: None,
            learner: LearnerSettings::default(),
            selection: Selection::Last,
            holdout: 0.2,
            stagger_output: StaggerOutput::Last,
            ensemble: EnsembleConfig::default(),
            iterative: IterativeConfig::default(),
            action_noise: 0.0,
            acting: Acting::Mean,
        }
    }

    /// The run's name: its label, else the algorithm's name.
    pub fn display_name(&self) -> String {
        self.label
            .clone()
            .unwrap_or_else(|| self.algo.name().to_string())
    }

    /// [`RunConfig::display_name`] as a directory name (`/` and spaces become `-`).
    pub fn dir_name(&self) -> String {
        self.display_name()
            .chars()
            .map(|c| {
                if c == '/' || c.is_whitespace() {
                    '-'
                } else {
                    c
                }
            })
            .collect()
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
        if !(0.0..1.0).contains(&self.action_noise) {
            return bad("--action-noise must lie in [0, 1)");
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
        if self.dagger.rollouts == 0 || self.iterative.rollouts == 0 {
            return bad("rollouts per round must be at least 1");
        }
        if self.selection == Selection::BestOnValidation {
            if !matches!(
                self.algo,
                Algo::Dagger | Algo::LoglossDagger | Algo::Stagger | Algo::WarmStagger
            ) {
                return bad(
                    "--select best is for dagger, logloss-dagger, stagger and warm-stagger",
                );
            }
            if !(self.holdout > 0.0 && self.holdout < 1.0) {
                return bad("--holdout must be strictly between 0 and 1");
            }
        }
        if matches!(self.algo, Algo::Dagger | Algo::LoglossDagger)
            && self.dagger.label_every == Some(0)
        {
            return bad("--label-every must be at least 1 step");
        }
        if matches!(self.algo, Algo::Bc | Algo::LoglossBc) && self.bc_label_every == Some(0) {
            return bad("--label-every must be at least 1 step");
        }
        if self.algo.is_ensemble() {
            if self.ensemble.members == 0 {
                return bad("--ensemble K must be at least 1 member");
            }
            if self.ensemble.label_every == Some(0) {
                return bad("--label-every must be at least 1 step");
            }
        }
        if self.algo == Algo::Mftpl {
            if self.ensemble.pool.is_none() {
                return bad("mftpl needs a perturbation pool: --pool FILE or --pool demos:N");
            }
            if !(self.ensemble.perturbation.is_finite() && self.ensemble.perturbation > 0.0) {
                return bad("--perturbation m must be a positive number");
            }
        }
        if self.algo == Algo::Smile && !(self.iterative.alpha > 0.0 && self.iterative.alpha <= 1.0)
        {
            return bad("--smile-alpha must be in (0, 1]");
        }
        match self.warm_start {
            WarmStart::Fraction { k: 0 } | WarmStart::CreditFraction { k: 0 } => {
                bad("--offline-fraction k must be at least 1")
            }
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

    #[test]
    fn evaluation_episodes_follow_the_run_seed_unless_fixed() {
        let e = EvalConfig::default();
        assert_ne!(e.episodes_seed(1), e.episodes_seed(2));
        assert_eq!(e.episodes_seed(1), e.episodes_seed(1));
        let fixed = EvalConfig {
            seed: Some(7),
            ..EvalConfig::default()
        };
        assert_eq!((fixed.episodes_seed(1), fixed.episodes_seed(2)), (7, 7));
    }

    #[test]
    fn ensemble_interval_scales_the_papers_fifty_labels_per_rollout() {
        let c = EnsembleConfig::default();
        assert_eq!(c.interval(1000), 20);
        assert_eq!(c.interval(500), 10);
        assert_eq!(c.interval(20), 1);
        let c = EnsembleConfig {
            label_every: Some(7),
            ..EnsembleConfig::default()
        };
        assert_eq!(c.interval(1000), 7);
        assert!("demos:0".parse::<PoolSource>().is_err());
        assert_eq!(
            "demos:3".parse::<PoolSource>().unwrap(),
            PoolSource::Demos { episodes: 3 }
        );
    }
}
