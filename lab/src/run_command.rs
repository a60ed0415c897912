//! The `run` command: one algorithm with one seed into a run directory, started fresh or resumed
//! from what the directory records, then its files and the summary table.

use std::path::PathBuf;

use anyhow::Result;
use stagger_learner::experiment::{self, RunStart};
use stagger_learner::{BarProgress, RunInfo};

use crate::cli::RunArgs;
use crate::endpoint::Endpoint;
use crate::interrupt::exit_on_interrupt;
use crate::outputs::{self, files};
use crate::report::{BandOptions, summarize_curves, summary_table};
use crate::resume::{RecordedServer, ResumeRecord};

/// `path` made absolute (relative to the working directory), so that a recorded data directory
/// names the same place from wherever the run is resumed.
fn absolute(path: &std::path::Path) -> Result<PathBuf> {
    Ok(std::path::absolute(path)?)
}

/// Runs `stagger-learner run`.
pub fn run(args: RunArgs) -> Result<()> {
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
    let record = ResumeRecord::read(&out)?;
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
            (
                Endpoint::open(common, config.budget, ledger)?,
                Some(record.run_id),
            )
        }
        (false, None) => {
            let ledger = server.data_dir(&out).map(|dir| (dir, None));
            (Endpoint::open(common, config.budget, ledger)?, None)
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
        ResumeRecord {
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
