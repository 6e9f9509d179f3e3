//! The one error type of this crate.

use std::path::PathBuf;

/// What can go wrong reading scenarios, simulating, or solving.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Slam2dError {
    /// A line of a file is wrong.
    #[error("{}:{line}: {message}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A file or directory as a whole is wrong (missing, empty, inconsistent).
    #[error("{}: {message}", path.display())]
    Scenario {
        /// The file or directory.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Reading or writing failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A robot name was asked for that the scenario does not have.
    #[error("unknown robot {0:?}")]
    UnknownRobot(String),
    /// A parameter is out of range.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// The factor-graph machinery failed.
    #[error(transparent)]
    FactorGraph(#[from] factorgraph::FactorGraphError),
    /// The constrained (SQP) solve failed.
    #[error(transparent)]
    Sqp(#[from] sqp::SqpError),
}

/// Result with this crate's error.
pub type Result<T, E = Slam2dError> = std::result::Result<T, E>;
