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
    /// A parameter is out of range, or two options exclude each other.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// A robot's contributed map (or a delta of it) is inconsistent: sizes, finiteness, indices.
    #[error("contributed map of {robot}: {reason}")]
    InvalidMap {
        /// Whose map.
        robot: String,
        /// What is wrong.
        reason: String,
    },
    /// There is nothing to merge.
    #[error("no contributed maps to merge")]
    NoMaps,
    /// The same robot's data given twice (the same measurements under two names): merged, it
    /// would be counted twice and the map would claim twice the certainty it has.
    #[error("{first} and {second}: {what}; the merge would count the same data twice")]
    DoubleCounted {
        /// The first robot.
        first: String,
        /// The second robot.
        second: String,
        /// What they share.
        what: String,
    },
    /// More robots than the keys of a graph can label (255).
    #[error("at most 255 robots are supported, got {count}")]
    TooManyRobots {
        /// How many there were.
        count: usize,
    },
    /// A robot could not be placed in the global frame: its base frame is not determined (it
    /// shares fewer than two landmarks with the placed robots), or a global map lacks it.
    #[error("robot {robot} could not be placed: {reason}")]
    Unplaced {
        /// The robot.
        robot: String,
        /// Why.
        reason: String,
    },
    /// A robot's contributed map does not determine its variables: its information is singular.
    /// Likely causes: a landmark seen once by bearing only, or a segment with no anchoring
    /// measurement whose density is taken on its own.
    #[error("{robot}'s contributed map has a singular information")]
    SingularMap {
        /// The robot.
        robot: String,
    },
    /// The factor-graph machinery failed.
    #[error(transparent)]
    FactorGraph(#[from] factorgraph::FactorGraphError),
    /// The constrained (SQP) solve failed.
    #[error(transparent)]
    Sqp(#[from] sqp::SqpError),
}

impl Slam2dError {
    /// Whether the error is an outcome of a solve on valid input (a robot that cannot be placed,
    /// a singular density, the factor-graph or SQP machinery failing) rather than a mistake in
    /// the input or the options. The command line exits with 2 for the former, 1 for the latter.
    pub fn is_solver_failure(&self) -> bool {
        matches!(
            self,
            Slam2dError::Unplaced { .. }
                | Slam2dError::SingularMap { .. }
                | Slam2dError::FactorGraph(_)
                | Slam2dError::Sqp(_)
        )
    }
}

/// A setting written as text that does not parse (`--keyframes`, `--relinearise`, ...): what
/// was expected and what was given.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ParseError(pub String);

/// Result with this crate's error.
pub type Result<T, E = Slam2dError> = std::result::Result<T, E>;

/// [`Slam2dError::InvalidParameter`] naming the first of `fields` that is not positive and finite.
pub(crate) fn require_positive(fields: &[(&str, f64)]) -> Result<()> {
    match fields.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
        Some((name, v)) => Err(Slam2dError::InvalidParameter(format!("{name} must be positive, got {v}"))),
        None => Ok(()),
    }
}
