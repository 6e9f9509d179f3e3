//! Constrained factor graphs solved by SQP (in progress).

/// Errors of the SQP solver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SqpError {
    /// The factor-graph machinery failed.
    #[error(transparent)]
    FactorGraph(#[from] factorgraph::FactorGraphError),
}
