//! The learner's command line: `run` one algorithm or `compare` several over seeds, against a
//! remote annotation server (`--server`, `--api-key`) or an embedded one on loopback.

use std::path::PathBuf;

use anyhow::Result;
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::{Args, Parser, Subcommand};
use indicatif::MultiProgress;
use stagger_core::registry::BRIDGED_ENVIRONMENTS;
use stagger_core::registry::ENVIRONMENTS;
use stagger_core::{LossKind, PolicyClass};
use stagger_learner::compare::{CompareConfig, compare};
use stagger_learner::embedded::{EmbeddedConfig, EmbeddedServer};
use stagger_learner::experiment::{self, RunStart, env_entry};
use stagger_learner::outputs::{self, files};
use stagger_learner::report::{BandOptions, summarize_curves, summary_table};
use stagger_learner::resume::{RecordedServer, RunRecord};
use stagger_learner::studies::{self, Lab, Scale, Study};
use stagger_learner::{
    Algo, Annotator, BarProgress, BetaSchedule, EnsembleConfig, FullFit, GrpcAnnotator, GrpcConfig,
    IterativeConfig, LearnerError, LearnerSettings, PoolSource, Progress, RunConfig, RunInfo,
    Selection, StaggerOutput, WarmStart,
};

#[derive(Parser)]
#[command(
    name = "stagger-learner",
    version,
    about = "Stagger, Warm-Stagger, BC, DAgger, Bootstrap-DAgger, MFTPL-P, Forward Training and SMILe \
             against the annotation server. Without a command: \
             a short comparison of bc, stagger and warm-stagger on cartpole with an embedded server."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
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
}

#[derive(Args)]
struct ExperimentsArgs {
    /// Studies to run, comma-separated (embedding reads the bullet study's runs: run it after).
    #[arg(
        long = "study",
        value_enum,
        value_delimiter = ',',
        default_value = "xor,toy,classic,bullet,embedding"
    )]
    studies: Vec<Study>,
    /// full: the report's runs (hours); ci: the reduced version the test suite checks.
    #[arg(long, value_enum, default_value = "full")]
    scale: Scale,
    /// Results folder (one subfolder per study).
    #[arg(long, default_value = "results")]
    out: PathBuf,
    /// First seed of every study.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Runs in parallel (the PyBullet study runs one at a time, for its memory figures).
    #[arg(long, default_value_t = 2)]
    jobs: usize,
    /// Only these tasks of the classic and PyBullet studies (for example hopper-bullet).
    #[arg(long, value_delimiter = ',')]
    tasks: Option<Vec<String>>,
    /// Seeds per variant instead of the scale's (what the machine allows).
    #[arg(long)]
    seeds: Option<u64>,
    /// Annotation server address; without it an embedded server runs on loopback.
    #[arg(long, env = "STAGGER_SERVER", requires = "api_key")]
    server: Option<String>,
    /// API key of the account on --server (its prices should be offline 1, interactive 2).
    #[arg(long, env = "STAGGER_API_KEY", hide_env_values = true)]
    api_key: Option<String>,
}

#[derive(Args)]
struct RunArgs {
    /// Algorithm.
    #[arg(long, value_enum, default_value = "stagger")]
    algo: Algo,
    /// Seed of everything the learner draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory (default runs/run-ALGO-ENV-sSEED). Besides the results (config.json,
    /// curve.csv, curve.jsonl, summary.json, model.safetensors, labels.jsonl, plot.png) it gets
    /// every bought state as dataset.parquet and dataset.jsonl, and, from the start, resume.json
    /// and (embedded server) the ledger in ledger/.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the interrupted run in --out (SIGINT, a crash, a lost server): give the command
    /// line it started with plus --resume. It reruns from the start on the same server run, so
    /// what was bought is replayed free, and ends as an uninterrupted run would have, having paid
    /// the same; other settings than the recorded ones are refused, a finished run is reported
    /// complete.
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    common: Common,
}

#[derive(Args)]
struct CompareArgs {
    /// Comma-separated algorithms.
    #[arg(
        long,
        value_enum,
        default_value = "bc,stagger,warm-stagger",
        value_delimiter = ','
    )]
    algos: Vec<Algo>,
    /// A variant, repeatable: 'LABEL=ALGO [FLAGS]' runs ALGO with the shared flags and FLAGS on
    /// top, named LABEL (for example --variant 'wsd-1/2=warm-stagger --offline-fraction 2'
    /// --variant 'wsd-1/8=warm-stagger --offline-fraction 8'). Replaces --algos.
    #[arg(long = "variant", conflicts_with = "algos")]
    variants: Vec<String>,
    /// Number of seeds per algorithm.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Runs in parallel (each with its own connection).
    #[arg(long, default_value_t = 2)]
    jobs: usize,
    /// Output directory (default runs/compare-ENV).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    common: Common,
}

#[derive(Args, Clone)]
struct Common {
    /// Environment: a native one, a bridged one (hopper-bullet, half-cheetah-bullet, walker2d-bullet,
    /// ant-bullet, lunar-lander, lunar-lander-continuous; they need scripts/python-env), or any
    /// Gymnasium id as gym:<id> (with --expert).
    #[arg(long, default_value = "cartpole", value_parser = parse_env_name)]
    env: String,
    /// Expert to buy labels from (default: the one named like --env).
    #[arg(long)]
    expert: Option<String>,
    /// Policy class (default: tabular for discrete states, mlp otherwise).
    #[arg(long, value_parser = PossibleValuesParser::new(PolicyClass::NAMES))]
    policy: Option<String>,
    /// Annotation server address; without it an embedded server runs on loopback.
    #[arg(long, env = "STAGGER_SERVER", requires = "api_key")]
    server: Option<String>,
    /// API key of the account on --server.
    #[arg(long, env = "STAGGER_API_KEY", hide_env_values = true)]
    api_key: Option<String>,
    /// PEM file of the CA that signed an https:// --server's certificate.
    #[arg(long, env = "STAGGER_CA_CERT", requires = "server")]
    ca_cert: Option<std::path::PathBuf>,
    /// Credits each run may spend.
    #[arg(long, default_value_t = 500)]
    budget: u64,
    /// Evaluate every this many annotations.
    #[arg(long, default_value_t = 10)]
    eval_every: u64,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 5)]
    eval_episodes: usize,
    /// Warm-Stagger: this many full offline trajectories first.
    #[arg(long, conflicts_with = "offline_fraction")]
    offline_episodes: Option<u32>,
    /// Warm-Stagger "WSD (1/k)": the first 1/k of the annotations offline, one state per
    /// trajectory.
    #[arg(long, default_value_t = 4)]
    offline_fraction: u32,
    /// Warm-Stagger: the first 1/k of the budget's credits offline instead (one state per
    /// trajectory).
    #[arg(long, conflicts_with = "offline_episodes")]
    offline_credit_fraction: Option<u32>,
    /// DAgger's beta schedule: none (Algorithm 1: the previous policy alone), first, exp:P or
    /// linear:R; with round 0, round 0 is the schedule's first round.
    #[arg(long, default_value = "none")]
    dagger_schedule: BetaSchedule,
    /// DAgger's offline expert trajectories in round 0.
    #[arg(long, default_value_t = 1)]
    dagger_initial_demos: u32,
    /// DAgger's rollouts per round (all labelled before the refit).
    #[arg(long, default_value_t = 1)]
    dagger_rollouts: u32,
    /// Returned policy: last, or best on held-out labels (dagger, logloss-dagger, stagger,
    /// warm-stagger).
    #[arg(long, alias = "dagger-select", value_enum, default_value = "last")]
    select: Selection,
    /// Share of bought labels held out for --select best.
    #[arg(long, default_value_t = 0.2)]
    holdout: f64,
    /// Stagger's returned policy: the last iterate, or the uniform mixture of all iterates.
    #[arg(long, value_enum, default_value = "last")]
    stagger_output: StaggerOutput,
    /// bootstrap-dagger, mftpl: ensemble members K.
    #[arg(long, default_value_t = 5)]
    ensemble: usize,
    /// bootstrap-dagger, mftpl: label one state every this many steps (default H/50: 50 labels per
    /// full rollout).
    #[arg(long)]
    label_every: Option<usize>,
    /// mftpl: mean size m of each member's Poisson(m) perturbation set.
    #[arg(long, default_value_t = 100.0)]
    perturbation: f64,
    /// mftpl: perturbation pool, a labels.jsonl file of an earlier run or demos:N (N expert
    /// trajectories bought offline first).
    #[arg(long)]
    pool: Option<PoolSource>,
    /// forward, smile: rollouts per iteration.
    #[arg(long, default_value_t = 1)]
    iteration_rollouts: u32,
    /// smile: mixing weight alpha in (0, 1].
    #[arg(long, default_value_t = 0.1)]
    smile_alpha: f64,
    /// MLP hidden layer widths, comma-separated (for example 8 for one tanh layer of 8 units).
    #[arg(long, value_delimiter = ',')]
    hidden: Option<Vec<usize>>,
    /// Start the MLP from the papers' learner (2x64 tanh, lr 2.5e-4, batch 100); with --hidden W,
    /// the papers' narrow learner.
    #[arg(long)]
    papers_learner: bool,
    /// Adam learning rate of the MLP or linear class.
    #[arg(long)]
    lr: Option<f64>,
    /// Minibatch size of the MLP or linear class.
    #[arg(long)]
    batch_size: Option<usize>,
    /// Passes over the data in a from-scratch fit (MLP or linear class).
    #[arg(long)]
    epochs: Option<usize>,
    /// Training loss (logloss-bc always uses log).
    #[arg(
        long,
        value_parser = PossibleValuesParser::new(LossKind::NAMES).try_map(|s| LossKind::parse(&s))
    )]
    loss: Option<LossKind>,
    /// Gradient steps of one warm refit.
    #[arg(long)]
    refit_steps: Option<usize>,
    /// From-scratch refits: doubling, never, or a number of annotations.
    #[arg(long, default_value = "doubling")]
    full_fit: FullFit,
    /// Embedded server: ledger data directory (run: default ledger/ in --out, kept so that the run
    /// can be resumed; compare: default a temporary one).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Embedded server: offline price per state for the learner's account.
    #[arg(long)]
    offline_price: Option<u64>,
    /// Embedded server: interactive price per state for the learner's account.
    #[arg(long)]
    interactive_price: Option<u64>,
    /// A learner whose error rate is set: with this probability each action of its rollouts and
    /// evaluations is another one, drawn uniformly (discrete actions only).
    #[arg(long, default_value_t = 0.0)]
    action_noise: f64,
}

impl Common {
    fn config(&self, algo: Algo, seed: u64) -> Result<RunConfig> {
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
        c.selection = self.select;
        c.holdout = self.holdout;
        c.stagger_output = self.stagger_output;
        c.ensemble = EnsembleConfig {
            members: self.ensemble,
            label_every: self.label_every,
            perturbation: self.perturbation,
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
        experiment::check(&c)?;
        Ok(c)
    }

    /// Checks --server and --api-key with one connection (fails fast when the server is unreachable
    /// or refuses the key), or starts the embedded server with an account of `budget` credits
    /// (`ledger`: its data directory instead of --data-dir, and an account of it to take up again).
    fn endpoint(&self, budget: u64, ledger: Option<(PathBuf, Option<String>)>) -> Result<Endpoint> {
        let (url, key, server, label) = match (&self.server, &self.api_key) {
            (Some(url), Some(key)) => (url.clone(), key.clone(), None, url.clone()),
            _ => {
                let (data_dir, account) = match ledger {
                    Some((dir, account)) => (Some(dir), account),
                    None => (self.data_dir.clone(), None),
                };
                let server = EmbeddedServer::start(&EmbeddedConfig {
                    data_dir,
                    account,
                    budget,
                    offline_price: self.offline_price,
                    interactive_price: self.interactive_price,
                    environments: (self.env.starts_with("gym:")
                        || self.env.starts_with(stagger_core::registry::TOY_PREFIX))
                    .then(|| self.env.clone())
                    .into_iter()
                    .collect(),
                })?;
                let label = format!("embedded server at {}", server.url());
                (
                    server.url().to_string(),
                    server.api_key().to_string(),
                    Some(server),
                    label,
                )
            }
        };
        let ca_cert = self.ca_cert.clone().filter(|_| server.is_none());
        drop(GrpcAnnotator::connect(grpc_config(&url, &key, &ca_cert))?);
        Ok(Endpoint {
            url,
            key,
            ca_cert,
            server,
            label,
        })
    }
}

/// `path` made absolute (relative to the working directory), so that a recorded data directory
/// names the same place from wherever the run is resumed.
fn absolute(path: &std::path::Path) -> Result<PathBuf> {
    Ok(std::path::absolute(path)?)
}

/// On SIGINT (Ctrl-C), says how to resume and exits with status 130. Everything the run wrote is
/// on disk by then (its record at the start; each label in the ledger, committed before it is
/// answered), so nothing is lost: `--resume` replays what was bought.
fn exit_on_interrupt(out: &std::path::Path) {
    let out = out.display().to_string();
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        else {
            return;
        };
        if rt.block_on(tokio::signal::ctrl_c()).is_ok() {
            eprintln!(
                "\ninterrupted: what the run bought is kept; to continue it, run the same command \
                 with --resume (--out {out})"
            );
            std::process::exit(130);
        }
    });
}

/// The run flags of a comparison variant, parsed on their own (without defaults or environment
/// variables, so that only the flags the variant gives replace the shared ones).
#[derive(Parser)]
struct VariantFlags {
    #[command(flatten)]
    common: Common,
}

/// The configuration of a `--variant 'LABEL=ALGO [FLAGS]'`: `base`'s flags with the variant's on top.
fn variant_config(base: &Common, spec: &str, seed: u64) -> Result<RunConfig> {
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
fn parse_env_name(s: &str) -> Result<String, String> {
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

/// Where the labels come from.
struct Endpoint {
    url: String,
    key: String,
    ca_cert: Option<std::path::PathBuf>,
    server: Option<EmbeddedServer>,
    label: String,
}

fn grpc_config(url: &str, key: &str, ca_cert: &Option<std::path::PathBuf>) -> GrpcConfig {
    let mut config = GrpcConfig::new(url, key);
    config.target.ca_cert = ca_cert.clone();
    config
}

impl Endpoint {
    fn connect(&self) -> Result<GrpcAnnotator, LearnerError> {
        Ok(GrpcAnnotator::connect(grpc_config(
            &self.url,
            &self.key,
            &self.ca_cert,
        ))?)
    }

    /// Stops the embedded server, if any (after every connection was dropped, so its graceful
    /// shutdown has no open stream to wait for).
    fn close(self) {
        if let Some(s) = self.server {
            s.shutdown();
        }
    }
}

/// Runs the command; an error (a bad option, an unreachable server, a failed run) is printed as a
/// message with its causes, one per line, and exits with status 1. It is never a backtrace, even
/// with `RUST_BACKTRACE` set: that variable is for panics, which are bugs.
fn main() -> std::process::ExitCode {
    match run_command() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{}", error_message(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// `error: WHAT` and a `caused by: WHY` line per cause.
fn error_message(e: &anyhow::Error) -> String {
    let mut text = format!("error: {e}");
    for cause in e.chain().skip(1) {
        text.push_str(&format!("\n  caused by: {cause}"));
    }
    text
}

fn run_command() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Run(args)) => run(args),
        Some(Command::Compare(args)) => run_compare(args),
        Some(Command::Experiments(args)) => run_experiments(args),
        None => match Cli::parse_from(["stagger-learner", "compare"]).command {
            Some(Command::Compare(args)) => run_compare(args),
            _ => unreachable!("the compare subcommand parses to Compare"),
        },
    }
}

fn run(args: RunArgs) -> Result<()> {
    let algo = args.algo;
    let config = args.common.config(algo, args.seed)?;
    let out = args.out.unwrap_or_else(|| {
        PathBuf::from(format!("runs/run-{}-{}-s{}", algo, config.env, args.seed))
    });
    let common = &args.common;
    // The server as this command line names it (an embedded server's account comes later).
    let server = match &common.server {
        Some(url) => RecordedServer::Remote { url: url.clone() },
        None => RecordedServer::Embedded {
            data_dir: common.data_dir.as_deref().map(absolute).transpose()?,
            account_id: String::new(),
            offline_price: common.offline_price,
            interactive_price: common.interactive_price,
        },
    };
    let record = RunRecord::read(&out)?;
    let (endpoint, start_run_id) = match (args.resume, record) {
        (false, Some(_)) => anyhow::bail!(
            "{} already holds a run ({}): add --resume to continue it, or choose another --out",
            out.display(),
            files::RESUME
        ),
        (true, None) => anyhow::bail!(
            "nothing to resume in {}: it has no {} (a run writes it when it starts)",
            out.display(),
            files::RESUME
        ),
        (true, Some(record)) => {
            record.check_same(&out, &config, &server)?;
            if out.join(files::SUMMARY).exists() {
                println!(
                    "the run in {} is complete (its {} is written): nothing to resume",
                    out.display(),
                    files::SUMMARY
                );
                return Ok(());
            }
            let ledger = match &record.server {
                RecordedServer::Embedded { account_id, .. } => record
                    .server
                    .data_dir(&out)
                    .map(|dir| (dir, Some(account_id.clone()))),
                RecordedServer::Remote { .. } => None,
            };
            eprintln!(
                "resuming run {} in {}: what it bought is replayed free",
                record.run_id,
                out.display()
            );
            (common.endpoint(config.budget, ledger)?, Some(record.run_id))
        }
        (false, None) => {
            let ledger = server.data_dir(&out).map(|dir| (dir, None));
            (common.endpoint(config.budget, ledger)?, None)
        }
    };
    let server = match server {
        RecordedServer::Embedded {
            data_dir,
            offline_price,
            interactive_price,
            ..
        } => RecordedServer::Embedded {
            data_dir,
            account_id: endpoint
                .server
                .as_ref()
                .map(|s| s.account_id().to_owned())
                .unwrap_or_default(),
            offline_price,
            interactive_price,
        },
        remote => remote,
    };
    exit_on_interrupt(&out);
    let where_ = endpoint.label.clone();
    let mut ann = endpoint.connect()?;
    eprintln!(
        "{algo} on {} (policy {}), labels from {where_}",
        config.env, config.policy
    );
    let mut bar = BarProgress::new(&format!("{algo} seed {}", args.seed), config.budget, None);
    let mut record_run = |run: &RunInfo| {
        RunRecord {
            config: config.clone(),
            run_id: run.run_id.clone(),
            server: server.clone(),
        }
        .write(&out)
    };
    let start = match start_run_id {
        Some(run_id) => RunStart::Resume { run_id },
        None => RunStart::Open {
            opened: &mut record_run,
        },
    };
    let result = experiment::execute_from(&config, &mut ann, &mut bar, start)?;
    bar.finish(&format!("return {:.1}", result.final_eval.mean));
    outputs::write_run(&out, &result, &where_)?;
    result.check_usage()?;
    let rows = summarize_curves(&result.curve, &BandOptions::default(), result.expert_return)?;
    println!("{}", summary_table(&rows));
    println!(
        "stopped: {}; spent {} credits ({} offline, {} interactive), equal to the server's ledger",
        result.stop,
        result.tally.cost(),
        result.tally.offline,
        result.tally.interactive
    );
    println!("results in {}", out.display());
    drop(ann);
    endpoint.close();
    Ok(())
}

fn run_compare(args: CompareArgs) -> Result<()> {
    let config = compare_config(&args)?;
    let first = &config.variants[0];
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/compare-{}", first.env)));
    let budget: u64 = config.variants.iter().map(|v| v.budget).sum::<u64>() * args.seeds;
    let endpoint = args.common.endpoint(budget, None)?;
    let where_ = endpoint.label.clone();
    eprintln!(
        "comparing {} on {} over {} seed(s), budget {} each, labels from {where_}",
        config
            .variants
            .iter()
            .map(RunConfig::display_name)
            .collect::<Vec<_>>()
            .join(", "),
        first.env,
        args.seeds,
        first.budget
    );
    let multi = MultiProgress::new();
    let make = |label: &str, budget: u64| -> Box<dyn Progress + Send> {
        Box::new(FinishingBar(BarProgress::new(label, budget, Some(&multi))))
    };
    let connect =
        || -> Result<Box<dyn Annotator>, LearnerError> { Ok(Box::new(endpoint.connect()?)) };
    let result = compare(&config, &connect, args.jobs, &out, &where_, &make)?;
    println!("{}", result.table);
    println!(
        "every run's spending equals the server's ledger; curves, plot and models in {} (plot: {})",
        out.display(),
        result.plot.display()
    );
    endpoint.close();
    Ok(())
}

fn run_experiments(args: ExperimentsArgs) -> Result<()> {
    let (url, key, server) = match (&args.server, &args.api_key) {
        (Some(url), Some(key)) => (url.clone(), key.clone(), None),
        _ => {
            let server = EmbeddedServer::start(&EmbeddedConfig {
                data_dir: None,
                account: None,
                budget: 1_000_000_000_000,
                offline_price: Some(1),
                interactive_price: Some(2),
                environments: args
                    .studies
                    .iter()
                    .flat_map(|&s| studies::extra_environments(s, args.scale))
                    .collect(),
            })?;
            (
                server.url().to_string(),
                server.api_key().to_string(),
                Some(server),
            )
        }
    };
    let label = match &server {
        Some(s) => format!("embedded server at {}", s.url()),
        None => url.clone(),
    };
    let connect = || -> Result<Box<dyn Annotator>, LearnerError> {
        Ok(Box::new(GrpcAnnotator::connect(grpc_config(
            &url, &key, &None,
        ))?))
    };
    drop(connect()?);
    let multi = MultiProgress::new();
    let make = |label: &str, budget: u64| -> Box<dyn Progress + Send> {
        Box::new(FinishingBar(BarProgress::new(label, budget, Some(&multi))))
    };
    let lab = Lab {
        connect: &connect,
        jobs: args.jobs,
        server: label.clone(),
        seed: args.seed,
        scale: args.scale,
        tasks: args.tasks.clone(),
        seeds: args.seeds,
        progress: &make,
    };
    let mut failed = 0;
    for &study in &args.studies {
        eprintln!(
            "study {} ({:?} scale), labels from {label}",
            study.name(),
            args.scale
        );
        let report = studies::run_study(study, &lab, &args.out)?;
        for c in &report.claims {
            println!(
                "[{}] {}: {} ({})",
                if c.holds { "holds" } else { "does not hold" },
                study.name(),
                c.statement,
                c.figures
            );
            failed += usize::from(!c.holds);
        }
        println!(
            "{}: report in {}",
            study.name(),
            args.out.join(study.name()).join("report.md").display()
        );
    }
    println!("{failed} claim(s) not supported by these runs (reported as measured, not retried)");
    if let Some(s) = server {
        s.shutdown();
    }
    Ok(())
}

/// The comparison's variants: `--variant`s, else one per `--algos` entry with the shared flags.
fn compare_config(args: &CompareArgs) -> Result<CompareConfig> {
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

/// A bar that marks itself finished when its run is dropped.
struct FinishingBar(BarProgress);

impl Progress for FinishingBar {
    fn spent(&mut self, spent: u64, budget: u64) {
        self.0.spent(spent, budget);
    }
    fn evaluated(&mut self, mean_return: f64) {
        self.0.evaluated(mean_return);
    }
}

impl Drop for FinishingBar {
    fn drop(&mut self) {
        self.0.finish("done");
    }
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
