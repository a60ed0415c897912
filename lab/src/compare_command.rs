//! The `compare` command: several algorithms or variants over several seeds, one progress bar per
//! run, then the table and where the plot is.

use std::path::PathBuf;

use anyhow::Result;
use indicatif::MultiProgress;
use stagger_learner::{Annotator, BarProgress, LearnerError, Progress, RunConfig};

use crate::bars::FinishingBar;
use crate::cli::{CompareArgs, compare_config};
use crate::compare::compare;
use crate::endpoint::Endpoint;

/// Runs `stagger-learner compare`.
pub fn run_compare(args: CompareArgs) -> Result<()> {
    let config = compare_config(&args)?;
    let first = &config.variants[0];
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/compare-{}", first.env)));
    let budget: u64 = config.variants.iter().map(|v| v.budget).sum::<u64>() * args.seeds;
    let endpoint = Endpoint::open(&args.common, budget, None)?;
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
    if !result.paired.is_empty() {
        println!(
            "paired over seeds, each variant minus {} (95 % intervals):\n{}",
            config.variants[0].display_name(),
            result.paired_table
        );
    }
    println!(
        "every run's spending equals the server's ledger; curves, plot and models in {} (plot: {})",
        out.display(),
        result.plot.display()
    );
    endpoint.close();
    Ok(())
}
