//! The learner's command line: `run` one algorithm or `compare` several over seeds, against a
//! remote annotation server (`--server`, `--api-key`) or an embedded one on loopback; the
//! `experiments`; an expert's `recoverability`.

use anyhow::Result;
use clap::Parser;
use stagger_lab::cli::{Cli, Command};
use stagger_lab::compare_command::run_compare;
use stagger_lab::experiments_command::run_experiments;
use stagger_lab::recoverability_command::run_recoverability;
use stagger_lab::run_command::run;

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
        Some(Command::Recoverability(args)) => run_recoverability(args),
        None => match Cli::parse_from(["stagger-learner", "compare"]).command {
            Some(Command::Compare(args)) => run_compare(args),
            _ => unreachable!("the compare subcommand parses to Compare"),
        },
    }
}
