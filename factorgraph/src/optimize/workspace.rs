//! What an optimiser keeps from one solve to the next: the linear back end (its symbolic
//! work) and the linear graph's storage.

use crate::elimination::EliminationPlan;
use crate::linear::GaussianFactorGraph;
use crate::ordering::Ordering;
use crate::sparse::SparseNormalEquations;
use crate::values::VectorValues;
use crate::{FactorGraphError, Result};

use super::LinearSolverKind;

/// What [`LevenbergMarquardt::optimize_in`](super::LevenbergMarquardt::optimize_in) and
/// [`GaussNewton::optimize_in`](super::GaussNewton::optimize_in) keep between solves: the linear
/// back end with its symbolic work (the sparse Cholesky's AMD ordering and pattern, or the
/// elimination plan), made again only when a linearisation's structure (the keys of each
/// factor) changes, and the storage of the linear graphs (the current linearisation and the
/// one at the point a step tries). Solving a sequence of graphs of one
/// structure (a feedback round's merge after another's) in one workspace skips the symbolic
/// work after the first; the numbers are those of a fresh solve.
#[derive(Default)]
pub struct Workspace {
    backend: Option<Backend>,
    linear: GaussianFactorGraph,
    /// The linearisation at the point tried, which becomes `linear` when the step is accepted
    /// (for a back end that needs the linear graph for every solve; the sparse Cholesky holds
    /// its loaded system, and the point tried is linearised into `linear` itself).
    trial: GaussianFactorGraph,
}

impl Workspace {
    /// Nothing kept yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// How many times the sparse Cholesky's symbolic factorisation was made in this workspace
    /// (0 for the elimination back end, or before any solve).
    pub fn symbolic_builds(&self) -> usize {
        match &self.backend {
            Some(Backend::Sparse(s)) => s.symbolic_builds(),
            _ => 0,
        }
    }

    /// The back end of `kind` (a new one when the kept one is of another kind), the linear
    /// graph's storage and that of the linearisation at a trial point.
    pub(super) fn parts(
        &mut self,
        kind: LinearSolverKind,
    ) -> (&mut Backend, &mut GaussianFactorGraph, &mut GaussianFactorGraph) {
        if self.backend.as_ref().is_none_or(|b| b.kind() != kind) {
            self.backend = None;
        }
        let backend = self.backend.get_or_insert_with(|| Backend::new(kind));
        (backend, &mut self.linear, &mut self.trial)
    }
}

/// The linear back ends behind one interface: load a linearisation, solve it with damping.
pub(super) enum Backend {
    /// The plan is made for the first linearisation and kept while the structure stays.
    Elimination(Option<Box<EliminationPlan>>),
    Sparse(Box<SparseNormalEquations>),
}

impl Backend {
    fn kind(&self) -> LinearSolverKind {
        match self {
            Backend::Elimination(_) => LinearSolverKind::Elimination,
            Backend::Sparse(_) => LinearSolverKind::SparseCholesky,
        }
    }

    fn new(kind: LinearSolverKind) -> Self {
        match kind {
            LinearSolverKind::Elimination => Backend::Elimination(None),
            LinearSolverKind::SparseCholesky => Backend::Sparse(Box::default()),
        }
    }

    pub(super) fn load(&mut self, g: &GaussianFactorGraph) -> Result<()> {
        match self {
            Backend::Elimination(plan) => {
                if !plan.as_ref().is_some_and(|p| p.fits(g)) {
                    *plan = Some(Box::new(EliminationPlan::new(g, &Ordering::amd(g)?)?));
                }
                Ok(())
            }
            Backend::Sparse(s) => s.load(g),
        }
    }

    /// Whether [`Backend::solve`] and [`Backend::predicted_decrease`] use the loaded system
    /// alone, not the linear graph (which may then be overwritten between solves), and the
    /// predicted decrease of a step it solved is always known.
    pub(super) fn holds_system(&self) -> bool {
        matches!(self, Backend::Sparse(_))
    }

    /// Solves the loaded system `g` with damping `lambda`.
    pub(super) fn solve(&mut self, g: &GaussianFactorGraph, lambda: f64) -> Result<VectorValues> {
        match self {
            Backend::Elimination(Some(plan)) => plan.eliminate(g, lambda)?.back_substitute(),
            Backend::Elimination(None) => Err(FactorGraphError::InvalidParameter("no system loaded".into())),
            Backend::Sparse(s) => s.solve(lambda),
        }
    }

    /// The decrease of the linear model's error a step of `solve(lambda)` predicts, when the
    /// back end knows it without evaluating the model at `delta` (`None`: evaluate it);
    /// `error_at_zero` is the model's error at δ = 0.
    pub(super) fn predicted_decrease(
        &self,
        delta: &VectorValues,
        lambda: f64,
        error_at_zero: f64,
    ) -> Option<f64> {
        match self {
            // The QR's residual is `‖A δ − b‖² + λ‖δ‖²` at the damped solution.
            Backend::Elimination(plan) => {
                let residual = plan.as_ref()?.discarded()?;
                Some(error_at_zero - 0.5 * (residual - lambda * delta.norm().powi(2)))
            }
            Backend::Sparse(s) => s.predicted_decrease(delta, lambda),
        }
    }
}
