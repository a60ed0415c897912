//! The research harness over the learner: run directories and their files, resuming a run,
//! comparisons over seeds, curve files, plots and tables, the reproduction studies, and the
//! `stagger-learner` command line that drives them. It depends on the learner library
//! (`stagger_learner`), never the other way round.
//!
//! - [`outputs`]: the files of a run directory.
//! - [`export`]: the record of every bought state as the run's dataset, JSON lines and Parquet.
//! - [`kept`]: a finished run as a comparison sees it, fresh or read back from its directory (so
//!   that a study run again keeps what an earlier sitting finished).
//! - [`resume`]: what a run directory records at the start so that `--resume` continues the run.
//! - [`compare`]: several algorithms over several seeds, pooled into one plot and table.
//! - [`report`]: curve files, plots and the end-of-run table.
//! - [`studies`]: the reproduction studies of `stagger-learner experiments` (docs/results.md).
//! - [`cli`]: the command line's subcommands and flags, and the run configurations they give.
//! - `endpoint`: where a command's labels come from (`--server` or the embedded server).
//! - `run_command`: the `run` command, fresh or resumed, into a run directory.
//! - `compare_command`: the `compare` command.
//! - `experiments_command`: the `experiments` command.
//! - [`recoverability_command`]: the `recoverability` command (an expert's `mu`, in process).
//! - [`interrupt`]: what a run does on SIGINT (says how to resume, exits with status 130).
//! - [`bars`]: one progress bar per run of a command that runs several at once.
//!
//! `endpoint` and the three command modules need the learner's embedded server: feature `embedded`,
//! on by default, which the `stagger-learner` binary requires.

pub mod bars;
pub mod cli;
pub mod compare;
#[cfg(feature = "embedded")]
pub mod compare_command;
#[cfg(feature = "embedded")]
pub mod endpoint;
#[cfg(feature = "embedded")]
pub mod experiments_command;
pub mod export;
pub mod interrupt;
pub mod kept;
pub mod outputs;
pub mod recoverability_command;
pub mod report;
pub mod resume;
#[cfg(feature = "embedded")]
pub mod run_command;
pub mod studies;
