//! The command line of `stagger-learner`: its subcommands and flags, and the run configurations
//! they give (shared flags, comparison variants, environment names).
//!
//! The flags' doc comments are their `--help` text, written for a terminal (`[FLAGS]`, `gym:<id>`),
//! not for rustdoc.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

use std::path::PathBuf;

use anyhow::Result;
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::{Args, Parser, Subcommand};
use stagger_core::registry::BRIDGED_ENVIRONMENTS;
use stagger_core::registry::ENVIRONMENTS;
use stagger_core::{LossKind, PolicyClass};
use stagger_learner::experiment::{self, env_entry};
use stagger_learner::{
    Acting, Algo, BetaSchedule, EnsembleConfig, FullFit, IterativeConfig, LearnerSettings,
    PerturbationDraw, PoolSource, RunConfig, Selection, StaggerOutput, WarmStart,
};

use crate::compare::CompareConfig;
use crate::studies::{Scale, Study};

// No doc comment on the clap types: clap takes one for help text, and the help is the flags' own.
#[allow(missing_docs)]
#[derive(Parser)]
#[command(
    name = "stagger-learner",
    version,
    about = "Stagger, Warm-Stagger, BC, DAgger, Bootstrap-DAgger, MFTPL-P, Forward Training and SMILe \
             against the annotation server. Without a command: \
             a short comparison of bc, stagger and warm-stagger on cartpole with an embedded server."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[allow(missing_docs)]
#[derive(Subcommand)]
pub enum Command {
    /// Runs one algorithm with one seed.
    ///
    /// Writes into --out the results, every bought state as a dataset (dataset.parquet and
    /// dataset.jsonl: run id, request and idempotency key, kind, unit cost, time step, episode,
    /// round, split, state, expert action; readable by pandas and Hugging Face datasets), and,
    /// before the first label is bought, resume.json (with the embedded server also its ledger, in
    /// ledger/). An interrupted run continues with the same command plus --resume: what it bought
    /// is replayed free and it ends as an uninterrupted run would have.
    Run(RunArgs),
    /// Runs several algorithms over several seeds and prints a table.
    Compare(CompareArgs),
    /// Reruns the reproduction studies of docs/results.md from a seed, over the annotation
    /// server (embedded by default, at offline 1 and interactive 2 credits per state): data,
    /// figures and a report.md per study in --out, and the claims each checked.
    Experiments(ExperimentsArgs),
    /// Estimates an expert's recoverability mu (the return one wrong step costs when the expert
    /// acts before and after it) by Monte Carlo on the expert's own states, in process with the
    /// built-in environments and experts; prints the largest and the 95th-percentile gap with 95 %
    /// bootstrap intervals (--json: the whole estimate).
    Recoverability(RecoverabilityArgs),
}

#[allow(missing_docs)]
#[derive(Args)]
pub struct RecoverabilityArgs {
    /// Environment.
    #[arg(long, value_parser = parse_env_name)]
    pub env: String,
    /// Expert (default: the environment's own, the expert of the same name).
    #[arg(long)]
    pub expert: Option<String>,
    /// States sampled from the expert's episodes (one per episode).
    #[arg(long, default_value_t = 200)]
    pub states: usize,
    /// Deviations tried per state in a box action space (a discrete one tries every other action).
    #[arg(long, default_value_t = 8)]
    pub box_actions: usize,
    /// Seed of the episodes, steps, deviations and bootstrap.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the whole estimate (every state's gap) as JSON.
    #[arg(long)]
    pub json: bool,
}

#[allow(missing_docs)]
#[derive(Args)]
pub struct ExperimentsArgs {
    /// Studies to run, comma-separated (embedding reads the bullet study's runs: run it after).
    #[arg(
        long = "study",
        value_enum,
        value_delimiter = ',',
        default_value = "xor,toy,classic,bullet,embedding,refits,warm"
    )]
    pub studies: Vec<Study>,
    /// full: the report's runs (hours); ci: the reduced version the test suite checks.
    #[arg(long, value_enum, default_value = "full")]
    pub scale: Scale,
    /// Results folder (one subfolder per study).
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// First seed of every study.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Runs in parallel (the PyBullet study runs one at a time, for its memory figures).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Only these tasks of the classic and PyBullet studies (for example hopper-bullet).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<String>>,
    /// Seeds per variant instead of the scale's (what the machine allows).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Run every run again. Without it a run whose folder under --out holds it finished with the
    /// same configuration is kept and not bought again, so a study interrupted or run with more
    /// --seeds later completes what is missing.
    #[arg(long)]
    pub fresh: bool,
    /// Annotation server address; without it an embedded server runs on loopback.
    #[arg(long, env = "STAGGER_SERVER", requires = "api_key")]
    pub server: Option<String>,
    /// API key of the account on --server (its prices should be offline 1, interactive 2).
    #[arg(long, env = "STAGGER_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
}

#[allow(missing_docs)]
#[derive(Args)]
pub struct RunArgs {
    /// Algorithm.
    #[arg(long, value_enum, default_value = "stagger")]
    pub algo: Algo,
    /// Seed of everything the learner draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (default runs/run-ALGO-ENV-sSEED). Besides the results (config.json,
    /// curve.csv, curve.jsonl, summary.json, model.safetensors, labels.jsonl, plot.png) it gets
    /// every bought state as dataset.parquet and dataset.jsonl, and, from the start, resume.json
    /// and (embedded server) the ledger in ledger/.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the interrupted run in --out (SIGINT, a crash, a lost server): give the command
    /// line it started with plus --resume. It reruns from the start on the same server run, so
    /// what was bought is replayed free, and ends as an uninterrupted run would have, having paid
    /// the same; other settings than the recorded ones are refused, a finished run is reported
    /// complete.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub common: Common,
}

#[allow(missing_docs)]
#[derive(Args)]
pub struct CompareArgs {
    /// Comma-separated algorithms.
    #[arg(
        long,
        value_enum,
        default_value = "bc,stagger,warm-stagger",
        value_delimiter = ','
    )]
    pub algos: Vec<Algo>,
    /// A variant, repeatable: 'LABEL=ALGO [FLAGS]' runs ALGO with the shared flags and FLAGS on
    /// top, named LABEL (for example --variant 'wsd-1/2=warm-stagger --offline-fraction 2'
    /// --variant 'wsd-1/8=warm-stagger --offline-fraction 8'). Replaces --algos.
    #[arg(long = "variant", conflicts_with = "algos")]
    pub variants: Vec<String>,
    /// Number of seeds per algorithm.
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// Runs in parallel (each with its own connection).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Output directory (default runs/compare-ENV).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub common: Common,
}

#[allow(missing_docs)]
#[derive(Args, Clone)]
pub struct Common {
    /// Environment: a native one, a bridged one (hopper-bullet, half-cheetah-bullet, walker2d-bullet,
    /// ant-bullet, lunar-lander, lunar-lander-continuous; they need scripts/python-env), or any
    /// Gymnasium id as gym:<id> (with --expert).
    #[arg(long, default_value = "cartpole", value_parser = parse_env_name)]
    pub env: String,
    /// Expert to buy labels from (default: the one named like --env).
    #[arg(long)]
    pub expert: Option<String>,
    /// Policy class (default: tabular for discrete states, mlp otherwise).
    #[arg(long, value_parser = PossibleValuesParser::new(PolicyClass::NAMES))]
    pub policy: Option<String>,
    /// Annotation server address; without it an embedded server runs on loopback.
    #[arg(long, env = "STAGGER_SERVER", requires = "api_key")]
    pub server: Option<String>,
    /// API key of the account on --server.
    #[arg(long, env = "STAGGER_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// PEM file of the CA that signed an https:// --server's certificate.
    #[arg(long, env = "STAGGER_CA_CERT", requires = "server")]
    pub ca_cert: Option<std::path::PathBuf>,
    /// Credits each run may spend.
    #[arg(long, default_value_t = 500)]
    pub budget: u64,
    /// Evaluate every this many annotations.
    #[arg(long, default_value_t = 10)]
    pub eval_every: u64,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 5)]
    pub eval_episodes: usize,
    /// Warm-Stagger: this many full offline trajectories first.
    #[arg(long, conflicts_with = "offline_fraction")]
    pub offline_episodes: Option<u32>,
    /// Warm-Stagger "WSD (1/k)": the first 1/k of the annotations offline, one state per
    /// trajectory.
    #[arg(long, default_value_t = 4)]
    pub offline_fraction: u32,
    /// Warm-Stagger: the first 1/k of the budget's credits offline instead (one state per
    /// trajectory).
    #[arg(long, conflicts_with = "offline_episodes")]
    pub offline_credit_fraction: Option<u32>,
    /// DAgger's beta schedule: none (Algorithm 1: the previous policy alone), first, exp:P or
    /// linear:R; with round 0, round 0 is the schedule's first round.
    #[arg(long, default_value = "none")]
    pub dagger_schedule: BetaSchedule,
    /// DAgger's offline expert trajectories in round 0.
    #[arg(long, default_value_t = 1)]
    pub dagger_initial_demos: u32,
    /// DAgger's rollouts per round (all labelled before the refit).
    #[arg(long, default_value_t = 1)]
    pub dagger_rollouts: u32,
    /// Returned policy: last, or best on held-out labels (dagger, logloss-dagger, stagger,
    /// warm-stagger).
    #[arg(long, alias = "dagger-select", value_enum, default_value = "last")]
    pub select: Selection,
    /// Share of bought labels held out for --select best.
    #[arg(long, default_value_t = 0.2)]
    pub holdout: f64,
    /// Stagger's returned policy: the last iterate, or the uniform mixture of all iterates.
    #[arg(long, value_enum, default_value = "last")]
    pub stagger_output: StaggerOutput,
    /// bootstrap-dagger, mftpl: ensemble members K.
    #[arg(long, default_value_t = 5)]
    pub ensemble: usize,
    /// bootstrap-dagger, mftpl: label one state every this many steps (default H/50: 50 labels per
    /// full rollout); dagger, logloss-dagger: the same from an offset drawn per rollout (default:
    /// every visited state). With --dagger-initial-demos 0 this is DAgger as the Bootstrap-DAgger
    /// paper's code runs it (K = 20 on the PyBullet tasks). bc, logloss-bc: buy every K-th state of
    /// each expert trajectory from a phase drawn per trajectory (the Bootstrap-DAgger code's BC).
    #[arg(long)]
    pub label_every: Option<usize>,
    /// mftpl: size m of each member's perturbation set (its mean with --perturbation-draw poisson).
    #[arg(long, default_value_t = 100.0)]
    pub perturbation: f64,
    /// mftpl: poisson draws Poisson(m) pool states per member and fit (the algorithm as stated);
    /// fixed takes exactly m (the Bootstrap-DAgger paper's code).
    #[arg(long, value_enum, default_value = "poisson")]
    pub perturbation_draw: PerturbationDraw,
    /// mftpl: perturbation pool, a labels.jsonl file of an earlier run or demos:N (N expert
    /// trajectories bought offline first).
    #[arg(long)]
    pub pool: Option<PoolSource>,
    /// forward, smile: rollouts per iteration.
    #[arg(long, default_value_t = 1)]
    pub iteration_rollouts: u32,
    /// smile: mixing weight alpha in (0, 1].
    #[arg(long, default_value_t = 0.1)]
    pub smile_alpha: f64,
    /// MLP hidden layer widths, comma-separated (for example 8 for one tanh layer of 8 units).
    #[arg(long, value_delimiter = ',')]
    pub hidden: Option<Vec<usize>>,
    /// Start the MLP from the papers' learner (2x64 tanh, lr 2.5e-4, batch 100); with --hidden W,
    /// the papers' narrow learner.
    #[arg(long)]
    pub papers_learner: bool,
    /// Adam learning rate of the MLP or linear class.
    #[arg(long)]
    pub lr: Option<f64>,
    /// Minibatch size of the MLP or linear class.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Passes over the data in a from-scratch fit (MLP or linear class).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Training loss (logloss-bc always uses log).
    #[arg(
        long,
        value_parser = PossibleValuesParser::new(LossKind::NAMES).try_map(|s| LossKind::parse(&s))
    )]
    pub loss: Option<LossKind>,
    /// Gradient steps of one warm refit.
    #[arg(long)]
    pub refit_steps: Option<usize>,
    /// From-scratch refits: doubling, never, or a number of annotations.
    #[arg(long, default_value = "doubling")]
    pub full_fit: FullFit,
    /// Embedded server: ledger data directory (run: default ledger/ in --out, kept so that the run
    /// can be resumed; compare: default a temporary one).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Embedded server: offline price per state for the learner's account.
    #[arg(long)]
    pub offline_price: Option<u64>,
    /// Embedded server: interactive price per state for the learner's account.
    #[arg(long)]
    pub interactive_price: Option<u64>,
    /// A learner whose error rate is set: with this probability each action of its rollouts and
    /// evaluations is another one, drawn uniformly (discrete actions only).
    #[arg(long, default_value_t = 0.0)]
    pub action_noise: f64,
    /// How the learner's policy acts in its rollouts and evaluations: `mean` (its deterministic
    /// action, the Bootstrap-DAgger code's) or `sample` (draws from its Gaussian or softmax head,
    /// the Stagger code's).
    #[arg(long, value_enum, default_value_t = Acting::Mean)]
    pub acting: Acting,
}

impl Common {
    /// The run configuration these flags give `algo` with `seed`, checked.
    pub fn config(&self, algo: Algo, seed: u64) -> Result<RunConfig> {
        let entry = env_entry(&self.env)?;
        let policy = self
            .policy
            .clone()
            .unwrap_or_else(|| experiment::default_policy(&entry).to_string());
        let mut c = RunConfig::new(algo, &self.env, &policy, self.budget, seed);
        c.expert = self.expert.clone();
        c.eval.every = self.eval_every;
        c.eval.episodes = self.eval_episodes;
        c.warm_start = match (self.offline_episodes, self.offline_credit_fraction) {
            (Some(episodes), _) => WarmStart::Episodes { episodes },
            (None, Some(k)) => WarmStart::CreditFraction { k },
            (None, None) => WarmStart::Fraction {
                k: self.offline_fraction,
            },
        };
        c.dagger.schedule = self.dagger_schedule;
        c.dagger.initial_demos = self.dagger_initial_demos;
        c.dagger.rollouts = self.dagger_rollouts;
        c.dagger.label_every = self.label_every;
        c.bc_label_every = self
            .label_every
            .map(|k| u32::try_from(k).unwrap_or(u32::MAX));
        c.selection = self.select;
        c.holdout = self.holdout;
        c.stagger_output = self.stagger_output;
        c.ensemble = EnsembleConfig {
            members: self.ensemble,
            label_every: self.label_every,
            perturbation: self.perturbation,
            perturbation_draw: self.perturbation_draw,
            pool: self.pool.clone(),
        };
        c.iterative = IterativeConfig {
            rollouts: self.iteration_rollouts,
            alpha: self.smile_alpha,
        };
        c.learner = LearnerSettings {
            papers: self.papers_learner,
            hidden: self.hidden.clone(),
            lr: self.lr,
            batch_size: self.batch_size,
            epochs: self.epochs,
        };
        c.loss = self.loss;
        c.refit_steps = self.refit_steps;
        c.refit.full_fit = self.full_fit;
        c.action_noise = self.action_noise;
        c.acting = self.acting;
        experiment::check(&c)?;
        Ok(c)
    }
}

/// The run flags of a comparison variant, parsed on their own (without defaults or environment
/// variables, so that only the flags the variant gives replace the shared ones).
#[derive(Parser)]
// Named like the binary (clap's default name would be this package's), as its messages were.
#[command(name = "stagger-learner")]
pub struct VariantFlags {
    #[allow(missing_docs)]
    #[command(flatten)]
    pub common: Common,
}

/// The configuration of a `--variant 'LABEL=ALGO [FLAGS]'`: `base`'s flags with the variant's on top.
pub fn variant_config(base: &Common, spec: &str, seed: u64) -> Result<RunConfig> {
    use clap::{CommandFactory, FromArgMatches};
    let bad = |m: &str| anyhow::anyhow!("--variant {spec:?}: {m}");
    let (label, rest) = spec
        .split_once('=')
        .ok_or_else(|| bad("write it as LABEL=ALGO [FLAGS]"))?;
    let label = label.trim();
    if label.is_empty() {
        return Err(bad("the label is empty"));
    }
    let mut words = rest.split_whitespace();
    let algo = Algo::parse(words.next().ok_or_else(|| bad("no algorithm"))?)?;
    let matches = VariantFlags::command()
        .no_binary_name(true)
        .mut_args(|a| a.default_value(None).env(None))
        .try_get_matches_from(words)
        .map_err(|e| bad(&e.to_string()))?;
    let mut common = base.clone();
    common.update_from_arg_matches(&matches)?;
    // A flag without a value always has one in the matches (false when absent): keep the base's.
    common.papers_learner |= base.papers_learner;
    let mut config = common.config(algo, seed)?;
    config.label = Some(label.to_owned());
    Ok(config)
}

/// A known environment name, a `hybrid-toy:` size (checked now) or a `gym:` id (checked when the
/// run starts).
pub fn parse_env_name(s: &str) -> Result<String, String> {
    let known = ENVIRONMENTS
        .iter()
        .chain(BRIDGED_ENVIRONMENTS.iter().map(|t| &t.name));
    if s.starts_with("gym:") || known.clone().any(|n| *n == s) {
        Ok(s.to_owned())
    } else if s.starts_with(stagger_core::registry::TOY_PREFIX) {
        stagger_core::registry::toy_config(s).map_err(|e| e.to_string())?;
        Ok(s.to_owned())
    } else {
        Err(format!(
            "unknown environment; known: {}, hybrid-toy:<key=value,...>, or gym:<Gymnasium id>",
            known.copied().collect::<Vec<_>>().join(", ")
        ))
    }
}

/// The comparison's variants: `--variant`s, else one per `--algos` entry with the shared flags.
pub fn compare_config(args: &CompareArgs) -> Result<CompareConfig> {
    let variants = if args.variants.is_empty() {
        args.algos
            .iter()
            .map(|&algo| args.common.config(algo, args.first_seed))
            .collect::<Result<Vec<_>>>()?
    } else {
        args.variants
            .iter()
            .map(|spec| variant_config(&args.common, spec, args.first_seed))
            .collect::<Result<Vec<_>>>()?
    };
    Ok(CompareConfig {
        variants,
        seeds: args.seeds,
        first_seed: args.first_seed,
    })
}

#[cfg(test)]
mod tests {
    use clap::{CommandFactory, Parser};

    use super::*;

    fn refused(args: &[&str]) -> String {
        match Cli::try_parse_from(args) {
            Ok(_) => panic!("{args:?} was accepted"),
            Err(e) => {
                use clap::error::ErrorKind;
                // InvalidValue: not among the listed values; ValueValidation: refused by `FromStr`.
                assert!(
                    matches!(
                        e.kind(),
                        ErrorKind::InvalidValue | ErrorKind::ValueValidation
                    ),
                    "{e}"
                );
                e.to_string()
            }
        }
    }

    fn run_args(args: &[&str]) -> RunArgs {
        let argv = ["stagger-learner", "run"].iter().chain(args);
        match Cli::try_parse_from(argv).unwrap().command {
            Some(Command::Run(a)) => a,
            _ => panic!("not a run"),
        }
    }

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
        VariantFlags::command().debug_assert();
    }

    fn compare_args(args: &[&str]) -> CompareArgs {
        let argv = ["stagger-learner", "compare"].iter().chain(args);
        match Cli::try_parse_from(argv).unwrap().command {
            Some(Command::Compare(a)) => a,
            _ => panic!("not a compare"),
        }
    }

    #[test]
    fn variants_take_the_shared_flags_and_override_their_own() {
        let args = compare_args(&[
            "--env",
            "hybrid-toy",
            "--budget",
            "300",
            "--offline-fraction",
            "4",
            "--variant",
            "wsd-1/2=warm-stagger --offline-fraction 2",
            "--variant",
            "wsd-200=warm-stagger --offline-episodes 2 --budget 400",
            "--variant",
            "plain=stagger",
        ]);
        let c = compare_config(&args).unwrap();
        let names: Vec<String> = c.variants.iter().map(RunConfig::display_name).collect();
        assert_eq!(names, ["wsd-1/2", "wsd-200", "plain"]);
        assert_eq!(c.variants[0].warm_start, WarmStart::Fraction { k: 2 });
        assert_eq!(c.variants[0].budget, 300);
        assert_eq!(
            c.variants[1].warm_start,
            WarmStart::Episodes { episodes: 2 }
        );
        assert_eq!(c.variants[1].budget, 400);
        assert_eq!(c.variants[2].algo, Algo::Stagger);
        assert!(c.variants.iter().all(|v| v.env == "hybrid-toy"));
        for bad in ["nolabel", "x=dager", "x=stagger --nope 3", "=stagger"] {
            let args = compare_args(&["--variant", bad]);
            assert!(compare_config(&args).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_new_algorithms_and_learner_flags_parse() {
        let a = run_args(&[
            "--algo",
            "bootstrap-dagger",
            "--ensemble",
            "25",
            "--label-every",
            "20",
            "--hidden",
            "8",
            "--lr",
            "0.00025",
            "--batch-size",
            "100",
            "--epochs",
            "7",
        ]);
        let c = a.common.config(a.algo, 0).unwrap();
        assert_eq!(c.algo, Algo::BootstrapDagger);
        assert_eq!((c.ensemble.members, c.ensemble.label_every), (25, Some(20)));
        // DAgger as the Bootstrap-DAgger code runs it: cold, one state every 20 steps.
        let a = run_args(&[
            "--algo",
            "dagger",
            "--dagger-initial-demos",
            "0",
            "--label-every",
            "20",
        ]);
        let d = a.common.config(a.algo, 0).unwrap();
        assert_eq!(
            (d.dagger.initial_demos, d.dagger.label_every),
            (0, Some(20))
        );
        let zero = run_args(&["--algo", "dagger", "--label-every", "0"]);
        let e = zero.common.config(zero.algo, 0).unwrap_err().to_string();
        assert!(e.contains("--label-every"), "{e}");
        assert_eq!(c.learner.hidden, Some(vec![8]));
        let class = stagger_learner::experiment::policy_class(&c).unwrap();
        match class {
            PolicyClass::Mlp(m) => {
                assert_eq!(m.hidden, vec![8]);
                assert_eq!((m.lr, m.batch_size, m.fit_epochs), (0.00025, 100, 7));
            }
            other => panic!("{other:?}"),
        }
        let a = run_args(&["--papers-learner", "--hidden", "4"]);
        let c = a.common.config(a.algo, 0).unwrap();
        match stagger_learner::experiment::policy_class(&c).unwrap() {
            PolicyClass::Mlp(m) => assert_eq!(m, stagger_core::MlpConfig::papers_narrow(4)),
            other => panic!("{other:?}"),
        }
        for (args, needle) in [
            (
                vec!["--algo", "bootstrap-dagger", "--ensemble", "0"],
                "at least 1 member",
            ),
            (vec!["--hidden", "0"], "positive"),
            (vec!["--algo", "mftpl"], "pool"),
            (
                vec!["--algo", "mftpl", "--pool", "/nonexistent/labels.jsonl"],
                "nonexistent",
            ),
            (vec!["--policy", "linear", "--hidden", "8"], "mlp"),
            (vec!["--algo", "bc", "--select", "best"], "--select best"),
        ] {
            let a = run_args(&args);
            let e = a.common.config(a.algo, 0).unwrap_err().to_string();
            assert!(e.contains(needle), "{args:?}: {e}");
        }
    }

    #[test]
    fn experiments_take_studies_a_scale_tasks_and_seeds() {
        let cli = Cli::try_parse_from([
            "stagger-learner",
            "experiments",
            "--study",
            "xor,bullet",
            "--scale",
            "ci",
            "--tasks",
            "hopper-bullet",
            "--seeds",
            "3",
        ])
        .unwrap();
        match cli.command {
            Some(Command::Experiments(e)) => {
                assert_eq!(e.studies, vec![Study::Xor, Study::Bullet]);
                assert_eq!(e.scale, Scale::Ci);
                assert_eq!(e.tasks, Some(vec!["hopper-bullet".to_string()]));
                assert_eq!(e.seeds, Some(3));
                assert_eq!(e.out, PathBuf::from("results"));
            }
            _ => panic!("experiments"),
        }
        let e = Cli::try_parse_from(["stagger-learner", "experiments", "--study", "nope"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("xor") && e.contains("embedding"), "{e}");
        let noisy = run_args(&["--env", "xor", "--action-noise", "0.1"]);
        assert_eq!(
            noisy.common.config(Algo::Dagger, 0).unwrap().action_noise,
            0.1
        );
        let e = run_args(&["--env", "pendulum", "--action-noise", "0.1"])
            .common
            .config(Algo::Dagger, 0)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("discrete"), "{e}");
    }

    #[test]
    fn a_wrong_value_is_refused_with_the_valid_ones() {
        let e = refused(&["stagger-learner", "run", "--algo", "nope"]);
        assert!(e.contains("nope"), "{e}");
        for a in Algo::ALL {
            assert!(e.contains(a.name()), "{e}");
        }
        let e = refused(&["stagger-learner", "compare", "--algos", "bc,dager"]);
        assert!(e.contains("dager") && e.contains("warm-stagger"), "{e}");
        let e = refused(&["stagger-learner", "run", "--dagger-select", "worst"]);
        assert!(
            e.contains("worst") && e.contains("last") && e.contains("best"),
            "{e}"
        );
        let e = refused(&["stagger-learner", "run", "--env", "cartpol"]);
        assert!(e.contains("hybrid-toy") && e.contains("pendulum"), "{e}");
        let e = refused(&["stagger-learner", "run", "--policy", "forest"]);
        assert!(e.contains("tabular") && e.contains("mlp"), "{e}");
        let e = refused(&["stagger-learner", "run", "--loss", "hinge"]);
        assert!(e.contains("log") && e.contains("squared"), "{e}");
        let e = refused(&["stagger-learner", "run", "--full-fit", "often"]);
        assert!(e.contains("doubling") && e.contains("never"), "{e}");
        let e = refused(&["stagger-learner", "run", "--dagger-schedule", "cosine"]);
        assert!(e.contains("exp:P") && e.contains("linear:R"), "{e}");
    }

    #[test]
    fn right_values_parse_to_the_typed_settings() {
        let a = run_args(&[]);
        assert_eq!(a.algo, Algo::Stagger);
        assert_eq!(a.common.env, "cartpole");
        assert_eq!(a.common.select, Selection::Last);
        assert_eq!(a.common.dagger_schedule, BetaSchedule::None);
        assert_eq!(a.common.full_fit, FullFit::Doubling);
        assert_eq!(a.common.loss, None);
        let a = run_args(&[
            "--algo",
            "warm-stagger",
            "--env",
            "hybrid-toy",
            "--policy",
            "linear",
            "--dagger-select",
            "best",
            "--dagger-schedule",
            "exp:0.5",
            "--loss",
            "squared",
            "--full-fit",
            "40",
        ]);
        assert_eq!(a.algo, Algo::WarmStagger);
        assert_eq!(a.common.env, "hybrid-toy");
        assert_eq!(a.common.policy.as_deref(), Some("linear"));
        assert_eq!(a.common.select, Selection::BestOnValidation);
        assert_eq!(
            a.common.dagger_schedule,
            BetaSchedule::Exponential { p: 0.5 }
        );
        assert_eq!(a.common.loss, Some(LossKind::Squared));
        assert_eq!(a.common.full_fit, FullFit::Every { annotations: 40 });
        let cli =
            Cli::try_parse_from(["stagger-learner", "compare", "--algos", "dagger,bc-sampled"]);
        match cli.unwrap().command {
            Some(Command::Compare(c)) => assert_eq!(c.algos, vec![Algo::Dagger, Algo::BcSampled]),
            _ => panic!("not a compare"),
        }
        match Cli::try_parse_from(["stagger-learner", "compare"])
            .unwrap()
            .command
        {
            Some(Command::Compare(c)) => {
                assert_eq!(c.algos, vec![Algo::Bc, Algo::Stagger, Algo::WarmStagger])
            }
            _ => panic!("not a compare"),
        }
    }
}
