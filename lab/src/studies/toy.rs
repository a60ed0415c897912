//! Study 2: the hybrid toy MDP of the Warm-Stagger theorem at `C = 2` (an interactive label costs
//! two offline ones). BC (one expert trajectory per round), DAgger (every visited state labelled),
//! Stagger (one state per rollout) and Warm-Stagger with about `S/6`, `2S/3` and `8S/3` offline
//! labels first (200, 800 and 3200 at the paper's size, `S = 1202`), over many seeds, mean with
//! 80 % bootstrap bands, and the share of `E` and `E'` each has labels for as it spends.
//!
//! The claim: with `O(S/H)` offline trajectories and few interactive queries Warm-Stagger matches
//! the expert at total cost `O(S)`, while BC and Stagger with the same budget have not; checked at
//! the paper's size and at a smaller one, and at the paper's own protocol: `C = 1` (bought from an
//! account at offline 1 / interactive 1), 22,000 annotations (220 rounds of 100), 200 seeds.

use std::collections::HashSet;
use std::path::Path;
use std::sync::Mutex;

use stagger_core::registry::{TOY_PREFIX, toy_config};

use stagger_learner::config::{Algo, RunConfig, WarmStart};
use stagger_learner::error::LearnerError;

use crate::compare::CompareConfig;
use crate::report::{self, BandOptions, PlotOptions, expert_threshold};

use super::figure::{self, Axes, Series};
use super::reach::{self, by_annotations};
use super::{Claim, Lab, Scale, Study, StudyReport};

/// One size of the toy and its runs.
#[derive(Debug, Clone, PartialEq)]
pub struct ToySize {
    /// Environment (and expert) name.
    pub env: String,
    /// Credits per run.
    pub budget: u64,
    /// Seeds per algorithm.
    pub seeds: u64,
    /// Credits per interactive state (offline 1): the lab's 2, or another account's.
    pub interactive_price: u64,
    /// Annotations between evaluations (default: a fortieth of the budget).
    pub eval_every: Option<u64>,
}

/// The sizes studied at `scale`.
pub fn sizes(scale: Scale) -> Vec<ToySize> {
    match scale {
        Scale::Full => vec![
            // The paper's size costs about 8 times the small one per run: 40 seeds here.
            ToySize {
                env: "hybrid-toy".into(),
                budget: 12_000,
                seeds: 40,
                interactive_price: 2,
                eval_every: None,
            },
            ToySize {
                env: format!("{TOY_PREFIX}good=50,recovery=250,actions=20,horizon=50"),
                budget: 3_000,
                seeds: 200,
                interactive_price: 2,
                eval_every: None,
            },
            // The paper's protocol: C = 1, 220 rounds of 100 annotations, 200 seeds.
            ToySize {
                env: "hybrid-toy".into(),
                budget: 22_000,
                seeds: 200,
                interactive_price: 1,
                eval_every: Some(100),
            },
        ],
        Scale::Ci => vec![
            ToySize {
                env: format!("{TOY_PREFIX}good=20,recovery=100,actions=10,horizon=30"),
                budget: 1_200,
                seeds: 6,
                interactive_price: 2,
                eval_every: None,
            },
            ToySize {
                env: format!("{TOY_PREFIX}good=40,recovery=160,actions=10,horizon=40"),
                budget: 1_600,
                seeds: 6,
                interactive_price: 2,
                eval_every: None,
            },
            ToySize {
                env: format!("{TOY_PREFIX}good=20,recovery=100,actions=10,horizon=30"),
                budget: 800,
                seeds: 3,
                interactive_price: 1,
                eval_every: Some(40),
            },
        ],
    }
}

/// One run's coverage: its variant and, at each twentieth of the budget, the shares of `E` and
/// `E'` it had labels for.
type Coverage = (String, Vec<(f64, f64)>);

/// The toy's parameters of a size's environment name.
fn params(env: &str) -> Result<stagger_core::envs::HybridToyConfig, LearnerError> {
    if env == "hybrid-toy" {
        return Ok(Default::default());
    }
    toy_config(env).map_err(|e| LearnerError::Config(e.to_string()))
}

/// Runs the study into `dir`.
pub fn run(lab: &Lab<'_>, dir: &Path) -> Result<StudyReport, LearnerError> {
    let mut report = StudyReport::new(Study::Toy, lab.scale);
    for (i, mut size) in sizes(lab.scale).into_iter().enumerate() {
        size.seeds = lab.seeds.unwrap_or(size.seeds);
        let out = dir.join(format!("size-{}", i + 1));
        if size.interactive_price == 2 {
            run_size(lab, &out, &size, i + 1, &mut report)?;
        } else {
            let prices = stagger_learner::annotator::Prices {
                offline: 1,
                interactive: size.interactive_price,
            };
            lab.at_prices(prices, |lab| run_size(lab, &out, &size, i + 1, &mut report))?;
        }
    }
    Ok(report)
}

fn run_size(
    lab: &Lab<'_>,
    dir: &Path,
    size: &ToySize,
    index: usize,
    report: &mut StudyReport,
) -> Result<(), LearnerError> {
    let p = params(&size.env)?;
    let states = p.num_states();
    let mut base = RunConfig::new(Algo::Bc, &size.env, "tabular", size.budget, lab.seed);
    base.eval.every = size.eval_every.unwrap_or(size.budget / 40).max(1);
    base.eval.episodes = 20;
    let mut variants = Vec::new();
    for algo in [Algo::Bc, Algo::Dagger, Algo::Stagger] {
        variants.push(RunConfig {
            algo,
            ..base.clone()
        });
    }
    let mut warm = Vec::new();
    for share in [6.0, 1.5, 0.375] {
        let labels = (states as f64 / share).round() as u64;
        let episodes = ((labels as f64 / p.horizon as f64).round() as u32).max(1);
        let name = format!("warm-stagger-{}off", episodes as usize * p.horizon);
        warm.push(name.clone());
        variants.push(RunConfig {
            algo: Algo::WarmStagger,
            label: Some(name),
            warm_start: WarmStart::Episodes { episodes },
            ..base.clone()
        });
    }
    let config = CompareConfig {
        variants,
        seeds: size.seeds,
        first_seed: lab.seed,
    };
    report.notes.push(format!(
        "size {index}: {} (|E|={}, |E'|={}, |A|={}, H={}, gamma={:.3}); {} seeds, {} credits per \
         run at offline 1 / interactive {}, tabular learner, evaluation every {} annotations on 20 \
         episodes",
        size.env,
        p.num_good,
        p.num_recovery,
        p.num_actions,
        p.horizon,
        p.gamma,
        size.seeds,
        size.budget,
        size.interactive_price,
        base.eval.every
    ));
    // Coverage: per run, the share of E and E' labelled at each 1/20 of the budget.
    let grid: Vec<u64> = (1..=20).map(|k| size.budget * k / 20).collect();
    let coverage: Mutex<Vec<Coverage>> = Mutex::new(Vec::new());
    let result = lab.compare(&config, dir, &|r| {
        let (mut spent, mut e, mut ep) = (0u64, HashSet::new(), HashSet::new());
        let mut at = Vec::with_capacity(grid.len());
        let mut next = 0;
        let mut push_until =
            |spent: u64, e: &HashSet<usize>, ep: &HashSet<usize>, at: &mut Vec<_>| {
                while next < grid.len() && grid[next] < spent {
                    at.push((
                        e.len() as f64 / p.num_good as f64,
                        ep.len() as f64 / p.num_recovery as f64,
                    ));
                    next += 1;
                }
            };
        for b in &r.purchases {
            spent += b.unit_cost;
            push_until(spent, &e, &ep, &mut at);
            let s = b.state[0] as usize;
            if s < p.num_good {
                e.insert(s);
            } else if s < p.num_good + p.num_recovery {
                ep.insert(s);
            }
        }
        push_until(u64::MAX, &e, &ep, &mut at);
        coverage
            .lock()
            .expect("coverage")
            .push((r.config.display_name(), at));
    })?;
    let expert = result
        .expert_return
        .ok_or_else(|| LearnerError::Setup(format!("{}: no expert return was known", size.env)))?;
    // Figures: return against cost and against annotations, coverage of E and E'.
    let tag = format!("size-{index}");
    let by_count = format!("{tag}-return-by-annotations.png");
    report::plot_curves_with(
        &dir.parent().expect("study dir").join(&by_count),
        &format!("{}: return against annotations", size.env),
        &by_annotations(&result.curve),
        Some(expert),
        &PlotOptions {
            x_label: "annotations".into(),
            ..PlotOptions::default()
        },
    )
    .map_err(|e| super::output_err(dir, e))?;
    let by_cost = format!("{tag}-return-by-cost.png");
    std::fs::copy(
        &result.plot,
        dir.parent().expect("study dir").join(&by_cost),
    )
    .map_err(|e| super::output_err(&result.plot, e))?;
    let coverage = coverage.into_inner().expect("coverage");
    for (which, file) in [(0, "E"), (1, "Eprime")] {
        let series: Vec<Series> = config
            .variants
            .iter()
            .map(|v| {
                let name = v.display_name();
                let runs: Vec<&Vec<(f64, f64)>> = coverage
                    .iter()
                    .filter(|(n, _)| *n == name)
                    .map(|(_, c)| c)
                    .collect();
                let points = grid
                    .iter()
                    .enumerate()
                    .map(|(k, &c)| {
                        let mean = runs
                            .iter()
                            .map(|r| {
                                let v = r[k.min(r.len() - 1)];
                                if which == 0 { v.0 } else { v.1 }
                            })
                            .sum::<f64>()
                            / runs.len().max(1) as f64;
                        (c as f64, mean)
                    })
                    .collect();
                Series { name, points }
            })
            .collect();
        let f = format!("{tag}-coverage-{file}.png");
        figure::lines(
            &dir.parent().expect("study dir").join(&f),
            &Axes {
                title: &format!(
                    "{}: share of {} labelled",
                    size.env,
                    if which == 0 { "E" } else { "E'" }
                ),
                x: "cumulative cost (credits)",
                y: "share labelled",
                log_log: false,
            },
            &series,
        )?;
        report.figures.push(f);
    }
    report.figures.insert(0, by_count);
    report.figures.insert(0, by_cost);
    // Tables and claims.
    let rows = report::summarize_curves(&result.curve, &BandOptions::default(), Some(expert))
        .map_err(|e| super::output_err(dir, e))?;
    let final_of = |name: &str| rows.iter().find(|r| r.algo == name);
    report.tables.push((
        format!(
            "Size {index} ({}): final return, expert {expert:.1}",
            size.env
        ),
        super::task::final_table(&rows),
    ));
    report.tables.push((
        format!("Size {index}: first reaching 95 % of the expert"),
        reach::table(&reach::first_reach(&result.curve, expert), expert),
    ));
    let best_warm = warm
        .iter()
        .filter_map(|n| final_of(n))
        .max_by(|a, b| a.final_mean.total_cmp(&b.final_mean))
        .expect("warm-stagger rows");
    let bc = final_of("bc").expect("bc row");
    let stagger = final_of("stagger").expect("stagger row");
    let threshold = expert_threshold(expert);
    report.claims.push(Claim::new(
        &format!("size{index}-warm-reaches-expert"),
        format!(
            "Size {index}: Warm-Stagger (best offline share) reaches 95 % of the expert within the budget"
        ),
        best_warm.final_mean >= threshold,
        format!(
            "{} {:.1} (band {:.1}..{:.1}), threshold {threshold:.1}",
            best_warm.algo, best_warm.final_mean, best_warm.final_lo, best_warm.final_hi
        ),
    ));
    report.claims.push(Claim::new(
        &format!("size{index}-warm-beats-bc-and-stagger"),
        format!("Size {index}: at the same cost Warm-Stagger ends above both BC and Stagger"),
        best_warm.final_mean > bc.final_mean && best_warm.final_mean > stagger.final_mean,
        format!(
            "{} {:.1}, bc {:.1}, stagger {:.1}",
            best_warm.algo, best_warm.final_mean, bc.final_mean, stagger.final_mean
        ),
    ));
    Ok(())
}
