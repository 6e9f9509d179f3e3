//! The one error type of this crate.

use crate::Key;

/// Everything that can go wrong when building or solving a factor graph.
///
/// Misuse and degenerate input are errors; how an optimisation ended (converged, iteration cap)
/// is a status in its report, not an error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FactorGraphError {
    /// A key was asked for that the container does not hold.
    #[error("no value for key {0}")]
    KeyNotFound(Key),
    /// A value exists but has another type than the one asked for.
    #[error("value {key} has type {found}, expected {expected}")]
    WrongType {
        /// The key.
        key: Key,
        /// The requested type.
        expected: &'static str,
        /// The stored type.
        found: &'static str,
    },
    /// Two blocks or vectors that must agree in size do not.
    #[error("dimension mismatch at {key}: expected {expected}, found {found}")]
    DimensionMismatch {
        /// Where the mismatch was found (the variable, or the factor's first key).
        key: Key,
        /// Expected size.
        expected: usize,
        /// Actual size.
        found: usize,
    },
    /// A number that must be finite is NaN or infinite.
    #[error("non-finite number in {what}")]
    NonFinite {
        /// What held it (a value, a factor, a noise model).
        what: String,
    },
    /// A noise model was built from invalid numbers.
    #[error("invalid noise model: {0}")]
    InvalidNoise(String),
    /// A covariance or information matrix is not symmetric positive definite.
    #[error("matrix is not symmetric positive definite: {0}")]
    NotPositiveDefinite(String),
    /// The linear system does not determine the variable `near`.
    ///
    /// Likely causes: no prior or fixed variable (gauge freedom), a landmark observed by a
    /// single bearing, a variable that no factor touches, or a chain of variables only
    /// related to each other.
    #[error(
        "rank-deficient system: elimination found no information on {near} (gauge freedom or an unobserved variable?)"
    )]
    RankDeficient {
        /// The variable at which elimination found the deficiency.
        near: Key,
    },
    /// Hard rows (constraints) that are linear combinations of others.
    #[error("linearly dependent hard constraints, found while eliminating {near}")]
    DependentConstraints {
        /// The variable being eliminated when the dependency showed.
        near: Key,
    },
    /// Hard rows that contradict each other: no point satisfies them all.
    #[error("inconsistent hard constraints (no feasible point), found while eliminating {near}")]
    InconsistentConstraints {
        /// The variable being eliminated when the contradiction showed.
        near: Key,
    },
    /// A factor names the same key twice, or a graph lists a key twice.
    #[error("duplicate key {0}")]
    DuplicateKey(Key),
    /// An ordering does not match the graph it is used with.
    #[error("invalid ordering: {0}")]
    InvalidOrdering(String),
    /// A parameter is out of its range.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// A back end cannot represent this problem.
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// A key could not be built from its parts.
    #[error("invalid key: {0}")]
    InvalidKey(String),
    /// faer's sparse Cholesky reported a failure (singular or indefinite normal equations).
    #[error("sparse Cholesky failed: {0}")]
    SparseCholesky(String),
}

/// Result with this crate's error.
pub type Result<T, E = FactorGraphError> = std::result::Result<T, E>;
