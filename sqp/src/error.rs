//! The one error type of this crate.

use factorgraph::{FactorGraphError, Key};

/// What can go wrong setting up or solving a constrained problem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SqpError {
    /// The linearised constraints contradict each other: the QP has no feasible point.
    #[error("infeasible QP: the linearised constraints are inconsistent (found near {near})")]
    Infeasible {
        /// The variable being eliminated when the contradiction showed.
        near: Key,
    },
    /// Linearly dependent constraints (LICQ fails).
    #[error(
        "linearly dependent constraints (LICQ fails): constraint factors {constraints:?} depend on earlier ones (found near {near})"
    )]
    DependentConstraints {
        /// Indices of constraint factors whose rows depend on earlier rows (empty if the problem
        /// was too large to identify them).
        constraints: Vec<usize>,
        /// The variable being eliminated when the dependency showed.
        near: Key,
    },
    /// The objective is flat along a feasible direction: the variable `near` is determined by
    /// neither the soft factors nor the constraints.
    #[error(
        "the objective is flat along feasible directions involving {near}: nothing determines it (gauge freedom?)"
    )]
    Unconstrained {
        /// The variable at which elimination found the free direction.
        near: Key,
    },
    /// A number is NaN or infinite.
    #[error("non-finite number in {what}")]
    NonFinite {
        /// Where.
        what: String,
    },
    /// Clarabel rejected the problem during setup.
    #[error("Clarabel setup failed: {0}")]
    ClarabelSetup(String),
    /// Clarabel did not solve the QP.
    #[error("Clarabel did not solve the QP: status {0}")]
    ClarabelStatus(String),
    /// The dense KKT matrix is singular.
    #[error("the KKT system is singular (dependent constraints or a flat objective)")]
    SingularKkt,
    /// A parameter is out of range.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// The factor-graph machinery failed otherwise.
    #[error(transparent)]
    FactorGraph(FactorGraphError),
}

impl From<FactorGraphError> for SqpError {
    fn from(e: FactorGraphError) -> Self {
        match e {
            FactorGraphError::InconsistentConstraints { near } => SqpError::Infeasible { near },
            FactorGraphError::DependentConstraints { near } => {
                SqpError::DependentConstraints { constraints: vec![], near }
            }
            FactorGraphError::RankDeficient { near } => SqpError::Unconstrained { near },
            FactorGraphError::NonFinite { what } => SqpError::NonFinite { what },
            other => SqpError::FactorGraph(other),
        }
    }
}

/// Result with this crate's error.
pub type Result<T, E = SqpError> = std::result::Result<T, E>;
