//! The `experiments` command: the reproduction studies over one server (embedded by default, at
//! offline 1 and interactive 2 credits per state), printing each claim and where each report is.

use anyhow::Result;
use indicatif::MultiProgress;
use stagger_learner::annotator::Prices;
use stagger_learner::embedded::{EmbeddedConfig, EmbeddedServer};
use stagger_learner::{Annotator, BarProgress, GrpcAnnotator, LearnerError, Progress};

use crate::bars::FinishingBar;
use crate::cli::ExperimentsArgs;
use crate::compare::{AnnotatorFactory, Keep};
use crate::endpoint::grpc_config;
use crate::studies::{self, Lab};

/// Runs `stagger-learner experiments`.
pub fn run_experiments(args: ExperimentsArgs) -> Result<()> {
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
    // Accounts at other prices (a study that sweeps C) on the embedded server.
    let accounts = |prices: Prices| -> Result<Box<AnnotatorFactory<'static>>, LearnerError> {
        let server = server.as_ref().ok_or_else(|| {
            LearnerError::Config(
                "a study at other prices needs an account at them: run it on the embedded server \
                 (without --server)"
                    .into(),
            )
        })?;
        let name = format!("stagger-lab-{}-{}", prices.offline, prices.interactive);
        let key = server.open_account(&name, 1_000_000_000_000, prices)?;
        let url = url.clone();
        Ok(Box::new(
            move || -> Result<Box<dyn Annotator>, LearnerError> {
                Ok(Box::new(GrpcAnnotator::connect(grpc_config(
                    &url, &key, &None,
                ))?))
            },
        ))
    };
    let multi = MultiProgress::new();
    let make = |label: &str, budget: u64| -> Box<dyn Progress + Send> {
        Box::new(FinishingBar(BarProgress::new(label, budget, Some(&multi))))
    };
    let lab = Lab {
        connect: &connect,
        accounts: Some(&accounts),
        jobs: args.jobs,
        server: label.clone(),
        seed: args.seed,
        scale: args.scale,
        tasks: args.tasks.clone(),
        seeds: args.seeds,
        progress: &make,
        keep: if args.fresh {
            Keep::Nothing
        } else {
            Keep::Finished
        },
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
