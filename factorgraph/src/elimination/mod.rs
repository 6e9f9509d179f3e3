//! Variable elimination with QR, and *direct elimination* of hard rows.
//!
//! Eliminating frontal variables `x_f` from the factors that touch them stacks their rows into
//! one dense system `[A_f A_s | b]` (`x_s`: the separator) and processes it column by column:
//!
//! * **Soft column** (no remaining hard row has a non-zero in it): a Householder reflection
//!   over the remaining soft rows zeroes the column below its pivot (square-root SAM's QR).
//!   The pivot row is a soft conditional row.
//! * **Hard column** (some remaining hard row `c` has `c_j ≠ 0`): direct elimination. The hard
//!   row with the largest `|c_j|` is the pivot (partial pivoting); `x_j` is solved from it
//!   exactly and substituted into every other remaining row (`row −= (row_j / c_j) · c`), hard
//!   or soft. Soft rows keep their whitening: a substitution by an exact relation adds no noise.
//!   The pivot row is a hard conditional row.
//!
//! When every frontal column is done, the pivot rows form the [`GaussianConditional`]
//! `R x_f + S x_s = d` (upper triangular `R`, a flag per row). Remaining hard rows have no frontal
//! part: they carry on to the separator as hard rows of the new factor (or, if they vanished
//! entirely, were linearly dependent on the pivots: an error). Remaining soft rows are
//! compressed by QR over the separator into at most `dim(x_s)` rows. A variable partly fixed by
//! hard rows gets hard pivots for some columns and soft ones for the rest.
//!
//! A step with no hard row at all (every step of an unconstrained least-squares problem) does
//! the same QR in one go: faer's blocked Householder QR of the whole stack, whose rows are the
//! conditional and then the new factor.
//!
//! [`eliminate_sequential`] runs this along an [`Ordering`]; [`eliminate_partial`] stops after a
//! given set of keys and returns the remaining graph, which is the exact (Gaussian) joint
//! density on the other keys (the paper's observation (a), section II-A). Both make an
//! [`EliminationPlan`], the symbolic part (which keys are eliminated together, from which
//! factors); whoever eliminates many graphs of one structure keeps the plan and runs only the
//! numeric part again.

mod dense;
mod front;
mod normal;
mod plan;

pub use dense::DenseFactor;
pub use plan::EliminationPlan;

use crate::linear::{BayesNet, GaussianConditional, GaussianFactorGraph, JacobianFactor};
use crate::ordering::Ordering;
use crate::values::VectorValues;
use crate::{Key, Result};
use faer::Mat;
use front::{FrontWorkspace, Layout, eliminate_front};
use std::collections::BTreeSet;

/// Eliminates `frontals` from `factors` (all of which should involve at least one frontal):
/// returns the conditional on the frontals and the new factor on the separator (`None` when
/// nothing is left on it), with the separator's keys in key order.
///
/// # Errors
/// [`FactorGraphError::RankDeficient`] if the factors do not determine a frontal,
/// [`FactorGraphError::DependentConstraints`] / [`FactorGraphError::InconsistentConstraints`]
/// for hard rows that are redundant or contradictory, [`FactorGraphError::DimensionMismatch`]
/// if the factors disagree on a key's width, [`FactorGraphError::DuplicateKey`] for a frontal
/// listed twice.
///
/// [`FactorGraphError::RankDeficient`]: crate::FactorGraphError::RankDeficient
/// [`FactorGraphError::DependentConstraints`]: crate::FactorGraphError::DependentConstraints
/// [`FactorGraphError::InconsistentConstraints`]: crate::FactorGraphError::InconsistentConstraints
/// [`FactorGraphError::DimensionMismatch`]: crate::FactorGraphError::DimensionMismatch
/// [`FactorGraphError::DuplicateKey`]: crate::FactorGraphError::DuplicateKey
pub fn eliminate(
    factors: &[&JacobianFactor],
    frontals: &[Key],
) -> Result<(GaussianConditional, Option<JacobianFactor>)> {
    eliminate_front(
        &mut FrontWorkspace::default(),
        factors,
        frontals,
        &Layout::default(),
        0.0,
        FrontFactorization::Qr,
    )
}

/// How a step of elimination without hard rows factors the system of its factors (a step with
/// hard rows eliminates them directly and reflects the rest, whichever is chosen).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum FrontFactorization {
    /// Householder QR of the stacked rows (square-root SAM): the default, and the most accurate.
    #[default]
    Qr,
    /// Cholesky of the step's normal equations `[A b]ᵀ[A b]`, summed factor by factor: on wide
    /// steps of factors with few rows (the supernodes of a robot's trajectory), a fraction of
    /// the QR's arithmetic. It squares the step's condition number, as a sparse Cholesky does.
    /// The same density up to round-off; the conditionals' rows have positive diagonals where
    /// the QR's have either sign.
    Cholesky,
}

/// Eliminates every variable in `ordering`, which must list each key of `graph` once. To
/// eliminate many graphs of one structure, make an [`EliminationPlan`] once instead.
///
/// # Errors
/// [`FactorGraphError::InvalidOrdering`] if the ordering and the graph's keys differ; the
/// errors of [`eliminate`].
///
/// [`FactorGraphError::InvalidOrdering`]: crate::FactorGraphError::InvalidOrdering
pub fn eliminate_sequential(graph: &GaussianFactorGraph, ordering: &Ordering) -> Result<BayesNet> {
    EliminationPlan::new(graph, ordering)?.eliminate(graph, 0.0)
}

/// Solves `min ‖A x − b‖²` subject to the hard rows, with an AMD ordering.
///
/// # Errors
/// As [`eliminate_sequential`].
pub fn solve(graph: &GaussianFactorGraph) -> Result<VectorValues> {
    let ordering = Ordering::amd(graph)?;
    eliminate_sequential(graph, &ordering)?.back_substitute()
}

/// Partial elimination: eliminates `keys` (in an AMD order of their sub-graph) and returns the
/// Bayes net over them and the remaining graph on the other keys, which is the exact joint
/// density on those keys implied by all factors.
///
/// # Errors
/// [`FactorGraphError::KeyNotFound`] for a key not in the graph; the errors of [`eliminate`].
///
/// [`FactorGraphError::KeyNotFound`]: crate::FactorGraphError::KeyNotFound
pub fn eliminate_partial(
    graph: &GaussianFactorGraph,
    keys: &[Key],
) -> Result<(BayesNet, GaussianFactorGraph)> {
    EliminationPlan::partial(graph, keys)?.eliminate_partial(graph)
}

/// Joint marginal covariance of `keys` (in that order): eliminates all other keys, combines
/// the rest into a dense `R` and returns `R⁻¹ D R⁻ᵀ`.
///
/// # Errors
/// As [`eliminate_partial`] and [`GaussianFactorGraph::to_dense_factor`].
pub fn marginal_covariance(graph: &GaussianFactorGraph, keys: &[Key]) -> Result<Mat<f64>> {
    let dims = graph.dims()?;
    let kept: BTreeSet<Key> = keys.iter().copied().collect();
    let others: Vec<Key> = dims.keys().copied().filter(|k| !kept.contains(k)).collect();
    let (_, rest) = eliminate_partial(graph, &others)?;
    Ok(rest.to_dense_factor(keys)?.covariance())
}
