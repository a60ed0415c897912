//! Study 8: Warm-Stagger's offline share swept against the price ratio `C`. The talk claims that
//! Warm-Stagger, which buys the first `1/k` of its annotations offline (one state per expert
//! trajectory) and the rest interactively, can be more cost-efficient than both of its sources
//! alone, BC and Stagger, when interactive states cost more than offline ones. Here the papers'
//! three splits, WSD (1/8), (1/4) and (1/2), run beside the papers' BC and Stagger on the classic
//! tasks at `C` = 1, 2 and 4 (offline 1 credit, interactive `C`), each `C` from an account at
//! those prices, and each split's claim is judged on its paired 95 % intervals: its normalised area
//! under the return-cost curve above BC's and above Stagger's.
//!
//! The budget in credits grows with `C` (the classic study's budget at `C` = 2, times `C / 2`), so
//! that Stagger buys the same number of queries at every `C` and BC proportionally more states.

use std::path::Path;

use stagger_learner::annotator::Prices;
use stagger_learner::config::{Algo, RunConfig, WarmStart};
use stagger_learner::error::LearnerError;

use super::baselines::papers_bc;
use super::task::{area_above_all, compare_task};
use super::{Claim, Lab, Scale, Study, StudyReport, md_table};

/// The tasks (environment, credits per run at `C` = 2), the ratios `C`, the splits `k` (WSD 1/k),
/// the seeds and the evaluation episodes at `scale`.
pub struct WarmSettings {
    /// Environments and their budgets at `C` = 2.
    pub tasks: Vec<(&'static str, u64)>,
    /// Interactive prices (offline 1).
    pub ratios: Vec<u64>,
    /// The splits' `k`.
    pub splits: Vec<u32>,
    /// Seeds per variant.
    pub seeds: u64,
    /// Evaluation episodes.
    pub episodes: usize,
}

/// The settings of `scale`.
pub fn settings(scale: Scale) -> WarmSettings {
    match scale {
        Scale::Full => WarmSettings {
            tasks: vec![
                ("cartpole", 800),
                ("acrobot", 800),
                ("mountain-car-continuous", 1_200),
                ("pendulum", 1_200),
            ],
            ratios: vec![1, 2, 4],
            splits: vec![8, 4, 2],
            seeds: 10,
            episodes: 10,
        },
        Scale::Ci => WarmSettings {
            tasks: vec![("cartpole", 300)],
            ratios: vec![1, 4],
            splits: vec![4],
            seeds: 2,
            episodes: 5,
        },
    }
}

/// The name of split `k`.
fn split_name(k: u32) -> String {
    format!("wsd-1/{k}")
}

/// Runs the study into `dir`.
pub fn run(lab: &Lab<'_>, dir: &Path) -> Result<StudyReport, LearnerError> {
    let mut s = settings(lab.scale);
    s.seeds = lab.seeds.unwrap_or(s.seeds);
    if let Some(names) = &lab.tasks {
        s.tasks.retain(|(env, _)| names.iter().any(|n| n == env));
    }
    let mut report = StudyReport::new(Study::Warm, lab.scale);
    report.notes.push(format!(
        "{} seeds per variant; offline 1 credit per state, interactive C in {:?}; MLP 2x64 tanh; \
         evaluation about 30 times per run on {} episodes; bc = one state per expert trajectory, \
         wsd-1/k = the first 1/k of the annotations offline (one state per trajectory), the rest \
         Stagger's queries; credits per run = the classic study's budget x C / 2",
        s.seeds, s.ratios, s.episodes
    ));
    let mut rows = Vec::new();
    for &(env, budget_at_2) in &s.tasks {
        for &c in &s.ratios {
            let budget = budget_at_2 * c / 2;
            let mut base = RunConfig::new(Algo::Stagger, env, "mlp", budget, lab.seed);
            base.eval.every = (budget / 30).max(1);
            base.eval.episodes = s.episodes;
            let mut variants = vec![
                papers_bc(&base),
                RunConfig {
                    label: Some("stagger".into()),
                    ..base.clone()
                },
            ];
            for &k in &s.splits {
                variants.push(RunConfig {
                    algo: Algo::WarmStagger,
                    label: Some(split_name(k)),
                    warm_start: WarmStart::Fraction { k },
                    ..base.clone()
                });
            }
            let prices = Prices {
                offline: 1,
                interactive: c,
            };
            let tag = format!("{env}-c{c}");
            let r = lab.at_prices(prices, |lab| {
                compare_task(
                    lab,
                    dir,
                    &tag,
                    &format!("{env} at C = {c} ({budget} credits)"),
                    variants,
                    s.seeds,
                    &mut report,
                )
            })?;
            let scale = r.expert.abs().max(f64::MIN_POSITIVE);
            let mut cells = vec![env.to_owned(), c.to_string()];
            for (i, &k) in s.splits.iter().enumerate() {
                let name = split_name(k);
                let (holds, figures) = area_above_all(
                    &r.result.curve,
                    scale,
                    &name,
                    &["bc", "stagger"],
                    51 + 2 * i as u64,
                );
                cells.push(if holds {
                    "**yes**".to_owned()
                } else {
                    "no".to_owned()
                });
                report.claims.push(Claim::new(
                    &format!("{env}-c{c}-{name}-cost-efficient"),
                    format!(
                        "{env} at C = {c}: {name}'s normalised area under the return-cost curve \
                         is above BC's and above Stagger's (paired)"
                    ),
                    holds,
                    figures,
                ));
            }
            rows.push(cells);
        }
    }
    let mut header = vec!["task".to_owned(), "C".to_owned()];
    header.extend(s.splits.iter().map(|&k| split_name(k)));
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    report.tables.insert(
        0,
        (
            "Where each split is more cost-efficient than BC and Stagger (paired 95 % intervals)"
                .into(),
            md_table(&header, &rows),
        ),
    );
    Ok(report)
}
