//! The error type of the report module.

use std::path::Path;

/// Why a report could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Reading or writing a file failed (the message names the file).
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The plotting backend failed, or the plot file type is not supported.
    #[error("plot: {0}")]
    Plot(String),
    /// A line of a curve file could not be parsed.
    #[error("line {line}: {message}")]
    Parse {
        /// 1-based line number in the file.
        line: usize,
        /// What was wrong with it.
        message: String,
    },
    /// The data handed in cannot be reported (empty, non-finite values, ...).
    #[error("invalid report data: {0}")]
    Invalid(String),
}

impl ReportError {
    /// Wraps an I/O error so that its message names the file it concerns; the kind is kept.
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        ReportError::Io(std::io::Error::new(
            source.kind(),
            format!("{}: {source}", path.display()),
        ))
    }
}
