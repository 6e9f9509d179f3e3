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

/// [`Slam2dError::InvalidParameter`] naming the first of `fields` that is not positive and finite.
pub(crate) fn require_positive(fields: &[(&str, f64)]) -> Result<()> {
    match fields.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
        Some((name, v)) => Err(Slam2dError::InvalidParameter(format!("{name} must be positive, got {v}"))),
        None => Ok(()),
    }
}
