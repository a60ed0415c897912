//! The papers' baselines, as the studies run them by default, and the named variants kept beside
//! them. From the papers' public code (the Bootstrap-DAgger code and the Stagger code built on it):
//!
//! - BC (`bc`): one expert state per expert trajectory, at a uniformly drawn time step, so every
//!   state is an i.i.d. draw from the expert's state distribution (the Stagger code). Buying whole
//!   trajectories is its own variant, `bc-full`.
//! - DAgger (`dagger`): as the Bootstrap-DAgger code runs it: a cold start (no offline round), no
//!   mixing (the learner always acts), one rollout per round, one label every
//!   [`SPARSE_EVERY`] steps from a phase drawn per rollout. Algorithm 1 (one expert trajectory
//!   bought first, then every visited state labelled) is its own variant, `dagger-dense`.
//! - Bootstrap-DAgger (`bd-K`) labels like that DAgger, one member drawn at every step of its
//!   rollouts; `bd-1` is included. MFTPL-P (`mp-K`) perturbs with a fixed pool of the labels of an
//!   earlier DAgger run (another seed), read from its run directory and not charged to the run;
//!   each member's perturbation set is a fixed number of pool states, the run's label budget over
//!   [`PERTURBATION_RATE`] (the code's `additional_sample_budget`). `mp-K-poisson` is the
//!   algorithm as stated, with `Poisson(m)` states of the same mean.
//!
//! The comparisons against them are judged on paired seeds ([`super::task`]).

use std::path::{Path, PathBuf};

use stagger_learner::config::{Algo, EnsembleConfig, PerturbationDraw, PoolSource, RunConfig};
use stagger_learner::error::LearnerError;

use super::Lab;
use crate::compare::CompareConfig;

/// One label every this many steps of a rollout, from a random phase (the Bootstrap-DAgger code's
/// `subsample_frequency`), for DAgger and the ensembles.
pub const SPARSE_EVERY: usize = 20;

/// The seed offset of the earlier DAgger run whose labels are MFTPL-P's pool (so the pool never
/// shares a seed with the runs it serves).
pub const POOL_SEED_OFFSET: u64 = 1_000;

/// The Bootstrap-DAgger code's `additional_sample_rate`: a perturbation set holds the run's label
/// budget divided by it (the 15 of the paper's `MP-25(15)`).
pub const PERTURBATION_RATE: f64 = 15.0;

/// The papers' perturbation-set size for a run of `labels` annotations.
pub fn papers_perturbation(labels: u64) -> f64 {
    (labels as f64 / PERTURBATION_RATE).round().max(1.0)
}

/// What the studies' notes say of the baselines.
pub const BASELINES_NOTE: &str = "the papers' baselines: bc = one state per expert trajectory \
     (bc-full buys whole trajectories), dagger = cold start, no mixing, one label every 20 steps \
     of each rollout from a random phase (dagger-dense = Algorithm 1: one expert trajectory first, \
     every visited state labelled), bd-K labels every 20 steps too, mp-K's pool is the labels of \
     an earlier DAgger run of another seed (not charged to the MFTPL-P run), each member's \
     perturbation set exactly labels / 15 of its states (mp-K-poisson: Poisson of that mean)";

/// The papers' BC on `base`.
pub fn papers_bc(base: &RunConfig) -> RunConfig {
    RunConfig {
        algo: Algo::BcSampled,
        label: Some("bc".into()),
        ..base.clone()
    }
}

/// DAgger as the Bootstrap-DAgger code runs it, on `base`.
pub fn papers_dagger(base: &RunConfig) -> RunConfig {
    let mut c = RunConfig {
        algo: Algo::Dagger,
        label: Some("dagger".into()),
        ..base.clone()
    };
    c.dagger.initial_demos = 0;
    c.dagger.rollouts = 1;
    c.dagger.label_every = Some(SPARSE_EVERY);
    c
}

/// The realizable comparison: `bc` first (the reference of the paired statistics), then Stagger,
/// Warm-Stagger, the papers' DAgger, and with `variants` the named variants `bc-full` and
/// `dagger-dense`.
pub fn papers_realizable(base: &RunConfig, variants: bool) -> Vec<RunConfig> {
    let named = |algo, label: &str| RunConfig {
        algo,
        label: Some(label.into()),
        ..base.clone()
    };
    let mut out = vec![
        papers_bc(base),
        named(Algo::Stagger, "stagger"),
        named(Algo::WarmStagger, "warm-stagger"),
        papers_dagger(base),
    ];
    if variants {
        out.push(named(Algo::Bc, "bc-full"));
        out.push(named(Algo::Dagger, "dagger-dense"));
    }
    out
}

/// Bootstrap-DAgger of `members`, labelling like the papers' DAgger.
pub fn papers_bd(narrow: &RunConfig, members: usize) -> RunConfig {
    RunConfig {
        algo: Algo::BootstrapDagger,
        label: Some(format!("bd-{members}")),
        ensemble: EnsembleConfig {
            members,
            label_every: Some(SPARSE_EVERY),
            ..EnsembleConfig::default()
        },
        ..narrow.clone()
    }
}

/// MFTPL-P of `members`, labelling like the papers' DAgger, its perturbation pool the file `pool`,
/// each member's perturbation set `size` states drawn as `draw` says (named `mp-K`, or
/// `mp-K-poisson` for Poisson sizes).
pub fn papers_mp(
    narrow: &RunConfig,
    members: usize,
    pool: PathBuf,
    size: f64,
    draw: PerturbationDraw,
) -> RunConfig {
    let label = match draw {
        PerturbationDraw::Fixed => format!("mp-{members}"),
        PerturbationDraw::Poisson => format!("mp-{members}-poisson"),
    };
    RunConfig {
        algo: Algo::Mftpl,
        label: Some(label),
        ensemble: EnsembleConfig {
            members,
            label_every: Some(SPARSE_EVERY),
            perturbation: size,
            perturbation_draw: draw,
            pool: Some(PoolSource::File { path: pool }),
        },
        ..narrow.clone()
    }
}

/// The non-realizable comparison on the narrow learner of `labels` annotations: `bc`, `dagger`,
/// `bd-1`, `bd-K` and `mp-K` (its perturbation pool the file `pool`), and with `variants`
/// `mp-K-poisson`.
pub fn papers_non_realizable(
    narrow: &RunConfig,
    members: usize,
    pool: PathBuf,
    labels: u64,
    variants: bool,
) -> Vec<RunConfig> {
    let size = papers_perturbation(labels);
    let mut out = vec![
        papers_bc(narrow),
        papers_dagger(narrow),
        papers_bd(narrow, 1),
        papers_bd(narrow, members),
        papers_mp(narrow, members, pool.clone(), size, PerturbationDraw::Fixed),
    ];
    if variants {
        out.push(papers_mp(
            narrow,
            members,
            pool,
            size,
            PerturbationDraw::Poisson,
        ));
    }
    out
}

/// Runs the earlier DAgger run whose labels are MFTPL-P's pool on `env` (the papers' DAgger on the
/// narrow learner `narrow`, seed offset by [`POOL_SEED_OFFSET`]) into `dir/<env>-pool`, and
/// returns its labels file.
pub fn pool_run(
    lab: &Lab<'_>,
    dir: &Path,
    env: &str,
    narrow: &RunConfig,
) -> Result<PathBuf, LearnerError> {
    let out = dir.join(format!("{env}-pool"));
    let dagger = papers_dagger(narrow);
    let seed = lab.seed + POOL_SEED_OFFSET;
    let labels = out
        .join(dagger.dir_name())
        .join(format!("seed-{seed}"))
        .join(crate::outputs::files::LABELS);
    let config = CompareConfig {
        variants: vec![dagger],
        seeds: 1,
        first_seed: seed,
    };
    lab.compare(&config, &out, &|_| {})?;
    if !labels.is_file() {
        return Err(LearnerError::Setup(format!(
            "the pool run wrote no {}",
            labels.display()
        )));
    }
    Ok(labels)
}
