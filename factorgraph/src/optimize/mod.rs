//! Nonlinear least squares: Gauss-Newton and Levenberg-Marquardt over a factor graph.
//!
//! Both minimise `E(x) = Σ_i ρ_i(‖W_i (h_i(x) ⊖ z_i)‖)` by solving, at each iterate, the
//! linearised problem `min_δ ‖A δ − b‖² (+ λ‖δ‖²)` and retracting `x ← x.retract(δ)`.
//! Levenberg-Marquardt follows GTSAM's schedule: a step is accepted when the actual error
//! decrease is at least `min_model_fidelity` times the decrease the linear model predicted; then
//! `λ /= lambda_factor`, otherwise `λ *= lambda_factor` and the step is retried, until
//! `λ > lambda_upper_bound`. Both stop on a relative or absolute error decrease below tolerance,
//! an error below `error_tol`, a step with `‖δ‖_∞ < step_tol`, or the iteration cap.

mod workspace;

use crate::factor::NonlinearFactorGraph;
use crate::linear::GaussianFactorGraph;
use crate::values::{Values, VectorValues};
use crate::{FactorGraphError, Key, Result};
use std::collections::BTreeSet;
pub use workspace::Workspace;

/// Which linear solver computes each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum LinearSolverKind {
    /// Sequential variable elimination with dense QR per variable (handles hard rows).
    #[default]
    Elimination,
    /// faer's sparse Cholesky of the normal equations, symbolic factorisation reused.
    SparseCholesky,
}

/// Settings shared by Gauss-Newton and Levenberg-Marquardt. Defaults follow GTSAM's.
#[derive(Debug, Clone, PartialEq)]
pub struct LmParams {
    /// Iteration cap (default 100).
    pub max_iterations: usize,
    /// Stop when `(E_old − E_new) / E_old` falls below this (default 1e-5).
    pub relative_error_tol: f64,
    /// Stop when `E_old − E_new` falls below this (default 1e-5).
    pub absolute_error_tol: f64,
    /// Stop when `E` falls below this (default 0).
    pub error_tol: f64,
    /// Stop when the accepted step has `‖δ‖_∞` below this (default 0: off, as GTSAM).
    pub step_tol: f64,
    /// Initial damping (default 1e-5).
    pub lambda_initial: f64,
    /// Damping multiplier (default 10).
    pub lambda_factor: f64,
    /// Give up when the damping exceeds this (default 1e5).
    pub lambda_upper_bound: f64,
    /// Damping never drops below this (default 0).
    pub lambda_lower_bound: f64,
    /// Accept a step when actual / predicted decrease exceeds this (default 1e-3).
    pub min_model_fidelity: f64,
    /// The linear solver (default elimination).
    pub linear_solver: LinearSolverKind,
    /// Give up on a solve that stalls far from any plausible optimum (default: never).
    pub stall: Option<Stall>,
    /// Scale each step by a line search along it (default false). The error at the full step
    /// and its slope at the start fit a parabola; when its minimum lies more than a tenth of
    /// the step away, the step is taken to that minimum instead (within `[0.1, 2]` times the
    /// step) if the error is lower there. Gauss-Newton's model leaves out the residuals' own
    /// curvature; where that is large (maps that disagree, pulled together through rotations),
    /// full steps overshoot one mode by the same fraction every iteration, and converge only
    /// linearly. The search costs one error evaluation per step.
    pub line_search: bool,
}

/// When a solve has stalled: `steps` accepted steps in a row each lowered the error by less than
/// `relative_tol` of it while the error stayed above `above`. The caller knows what error a
/// plausible optimum has (e.g. about half the degrees of freedom for a right noise model), and
/// that a solve crawling far above it is in a wrong basin: its time is better spent on another
/// start. The solve then ends with [`Status::Stalled`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stall {
    /// The error above which a slow step counts.
    pub above: f64,
    /// The relative decrease below which a step is slow.
    pub relative_tol: f64,
    /// Slow steps in a row that make a stall (at least 1).
    pub steps: usize,
}

impl Default for LmParams {
    fn default() -> Self {
        LmParams {
            max_iterations: 100,
            relative_error_tol: 1e-5,
            absolute_error_tol: 1e-5,
            error_tol: 0.0,
            step_tol: 0.0,
            lambda_initial: 1e-5,
            lambda_factor: 10.0,
            lambda_upper_bound: 1e5,
            lambda_lower_bound: 0.0,
            min_model_fidelity: 1e-3,
            linear_solver: LinearSolverKind::Elimination,
            stall: None,
            line_search: false,
        }
    }
}

impl LmParams {
    /// The settings of GTSAM's reference solutions (`tests/data/reference/README.md`): relative
    /// tolerance 1e-10, absolute 1e-12.
    pub fn tight() -> Self {
        LmParams { relative_error_tol: 1e-10, absolute_error_tol: 1e-12, ..Self::default() }
    }

    /// Sets the iteration cap.
    pub fn with_max_iterations(mut self, n: usize) -> Self {
        self.max_iterations = n;
        self
    }

    /// Sets the linear solver.
    pub fn with_linear_solver(mut self, s: LinearSolverKind) -> Self {
        self.linear_solver = s;
        self
    }

    /// Sets the relative and absolute error tolerances.
    pub fn with_tolerances(mut self, relative: f64, absolute: f64) -> Self {
        self.relative_error_tol = relative;
        self.absolute_error_tol = absolute;
        self
    }

    /// Sets the step tolerance.
    pub fn with_step_tol(mut self, t: f64) -> Self {
        self.step_tol = t;
        self
    }

    /// Sets when the solve gives up as stalled ([`Stall`]).
    pub fn with_stall(mut self, stall: Stall) -> Self {
        self.stall = Some(stall);
        self
    }

    /// Sets [`LmParams::line_search`].
    pub fn with_line_search(mut self, on: bool) -> Self {
        self.line_search = on;
        self
    }

    /// Checks ranges.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidParameter`] naming the offending field.
    pub fn validate(&self) -> Result<()> {
        let nonneg = [
            ("relative_error_tol", self.relative_error_tol),
            ("absolute_error_tol", self.absolute_error_tol),
            ("error_tol", self.error_tol),
            ("step_tol", self.step_tol),
            ("lambda_initial", self.lambda_initial),
            ("lambda_lower_bound", self.lambda_lower_bound),
            ("min_model_fidelity", self.min_model_fidelity),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FactorGraphError::InvalidParameter(format!(
                    "{name} must be finite and >= 0, got {v}"
                )));
            }
        }
        if !(self.lambda_factor.is_finite() && self.lambda_factor > 1.0) {
            return Err(FactorGraphError::InvalidParameter(format!(
                "lambda_factor must be > 1, got {}",
                self.lambda_factor
            )));
        }
        if let Some(Stall { above, relative_tol, steps }) = self.stall
            && !(above.is_finite() && above >= 0.0 && (0.0..1.0).contains(&relative_tol) && steps >= 1)
        {
            return Err(FactorGraphError::InvalidParameter(format!(
                "a stall needs a finite error bound >= 0, a relative decrease in [0, 1) and at least one \
                 step, got {above}, {relative_tol} and {steps}"
            )));
        }
        if self.lambda_upper_bound.is_nan() || self.lambda_upper_bound < self.lambda_initial {
            return Err(FactorGraphError::InvalidParameter(
                "lambda_upper_bound must be >= lambda_initial".into(),
            ));
        }
        Ok(())
    }
}

/// Why an optimisation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Status {
    /// The relative error decrease fell below its tolerance.
    RelativeDecrease,
    /// The absolute error decrease fell below its tolerance.
    AbsoluteDecrease,
    /// The error fell below `error_tol`.
    ErrorBelowTolerance,
    /// The step fell below `step_tol`.
    StepBelowTolerance,
    /// The iteration cap was reached.
    MaxIterations,
    /// Levenberg-Marquardt's damping exceeded its upper bound without an accepted step.
    LambdaExceeded,
    /// The error decreased too slowly far above a plausible optimum ([`LmParams::stall`]).
    Stalled,
}

impl Status {
    /// Whether this counts as converged (error, step or decrease tolerances met).
    pub fn converged(self) -> bool {
        matches!(
            self,
            Status::RelativeDecrease
                | Status::AbsoluteDecrease
                | Status::ErrorBelowTolerance
                | Status::StepBelowTolerance
        )
    }
}

/// One accepted iteration.
#[derive(Debug, Clone, PartialEq)]
pub struct IterationRecord {
    /// Error after the iteration.
    pub error: f64,
    /// Damping with which the step was accepted (0 for Gauss-Newton).
    pub lambda: f64,
    /// `‖δ‖_∞` of the step.
    pub step_norm: f64,
    /// Linear solves tried for this iteration.
    pub solves: usize,
}

/// The outcome of an optimisation.
#[derive(Debug, Clone)]
pub struct OptimizationReport {
    /// The final values.
    pub values: Values,
    /// How it ended.
    pub status: Status,
    /// Error at the initial values.
    pub initial_error: f64,
    /// Error at the final values.
    pub final_error: f64,
    /// One record per accepted iteration.
    pub iterations: Vec<IterationRecord>,
}

impl OptimizationReport {
    /// The final error.
    pub fn final_error(&self) -> f64 {
        self.final_error
    }
}

/// Checks the settings and the inputs, and returns the error at `initial` with whether `linear`
/// now holds the linearisation there (it does unless linearising fails where the error does
/// not; the first iteration then linearises, and reports the failure, as it always did).
fn prepare(
    p: &LmParams,
    graph: &NonlinearFactorGraph,
    initial: &Values,
    fixed: &BTreeSet<Key>,
    linear: &mut GaussianFactorGraph,
) -> Result<(f64, bool)> {
    p.validate()?;
    check_inputs(graph, initial, fixed)?;
    linearize_with_error(graph, initial, fixed, linear)
}

/// The error at `values` and whether `linear` holds the linearisation there: both from one
/// evaluation of each factor, or, if linearising fails, the error alone.
fn linearize_with_error(
    graph: &NonlinearFactorGraph,
    values: &Values,
    fixed: &BTreeSet<Key>,
    linear: &mut GaussianFactorGraph,
) -> Result<(f64, bool)> {
    match graph.linearize_with_error_into(values, fixed, linear) {
        Ok(error) => Ok((error, true)),
        Err(_) => Ok((graph.error(values)?, false)),
    }
}

fn check_inputs(graph: &NonlinearFactorGraph, values: &Values, fixed: &BTreeSet<Key>) -> Result<()> {
    if let Some(k) = values.first_non_finite() {
        return Err(FactorGraphError::NonFinite { what: format!("value {k}") });
    }
    for k in graph.keys() {
        if !values.contains(k) {
            return Err(FactorGraphError::KeyNotFound(k));
        }
    }
    for k in fixed {
        if !values.contains(*k) {
            return Err(FactorGraphError::KeyNotFound(*k));
        }
    }
    Ok(())
}

/// Why the solve stops after an accepted step from error `old` to `new` (`‖δ‖_∞ = step`), if it
/// does; `slow` counts the slow steps in a row of [`LmParams::stall`].
fn convergence(params: &LmParams, old: f64, new: f64, step: f64, slow: &mut usize) -> Option<Status> {
    if new <= params.error_tol {
        return Some(Status::ErrorBelowTolerance);
    }
    if step < params.step_tol {
        return Some(Status::StepBelowTolerance);
    }
    let decrease = old - new;
    if let Some(stall) = params.stall {
        *slow = if new > stall.above && decrease < stall.relative_tol * old { *slow + 1 } else { 0 };
        if *slow >= stall.steps {
            return Some(Status::Stalled);
        }
    }
    if params.absolute_error_tol > 0.0 && decrease <= params.absolute_error_tol {
        return Some(Status::AbsoluteDecrease);
    }
    if params.relative_error_tol > 0.0 && old > 0.0 && decrease / old <= params.relative_error_tol {
        return Some(Status::RelativeDecrease);
    }
    None
}

/// [`LmParams::line_search`] for the step `delta` from `values` (error `error`), which predicts
/// the decrease `predicted` of the linear model at damping `lambda`: `candidate` becomes the
/// point taken, `delta` and `predicted` that point's step and the model's decrease along it.
/// Returns the error at `candidate`.
fn line_search(
    graph: &NonlinearFactorGraph,
    values: &Values,
    error: f64,
    (delta, predicted, lambda): (&mut VectorValues, &mut f64, f64),
    candidate: &mut Values,
) -> Result<f64> {
    let full = graph.error(candidate).unwrap_or(f64::INFINITY);
    // With `(AᵀA + λI) δ = g`: the slope of the error along `δ` is `−gᵀδ`, and the model's
    // decrease is `½ (gᵀδ + λ‖δ‖²)`, so `gᵀδ = 2 predicted − λ‖δ‖²` and `δᵀAᵀAδ = gᵀδ − λ‖δ‖²`.
    let damping = lambda * delta.norm().powi(2);
    let slope = 2.0 * *predicted - damping;
    let curvature = full - error + slope;
    if !(full.is_finite() && slope > 0.0 && curvature > 0.0) {
        return Ok(full);
    }
    let alpha = (slope / (2.0 * curvature)).clamp(0.1, 2.0);
    if (alpha - 1.0).abs() <= 0.1 {
        return Ok(full);
    }
    let scaled = delta.scaled(alpha);
    let mut point = values.clone();
    point.retract_from(values, &scaled)?;
    let there = graph.error(&point).unwrap_or(f64::INFINITY);
    if there < full {
        *predicted = alpha * slope - 0.5 * alpha * alpha * (slope - damping);
        *delta = scaled;
        *candidate = point;
        return Ok(there);
    }
    Ok(full)
}

/// Levenberg-Marquardt.
#[derive(Debug, Clone, Default)]
pub struct LevenbergMarquardt {
    params: LmParams,
}

impl LevenbergMarquardt {
    /// With these settings.
    pub fn new(params: LmParams) -> Self {
        LevenbergMarquardt { params }
    }

    /// Minimises the graph's error from `initial`.
    ///
    /// # Errors
    /// Invalid settings, missing or non-finite values, and linear-solver errors that damping
    /// cannot cure.
    pub fn optimize(&self, graph: &NonlinearFactorGraph, initial: Values) -> Result<OptimizationReport> {
        self.optimize_with_fixed(graph, initial, &BTreeSet::new())
    }

    /// As [`LevenbergMarquardt::optimize`], holding the `fixed` keys at their initial values.
    ///
    /// # Errors
    /// As [`LevenbergMarquardt::optimize`].
    pub fn optimize_with_fixed(
        &self,
        graph: &NonlinearFactorGraph,
        initial: Values,
        fixed: &BTreeSet<Key>,
    ) -> Result<OptimizationReport> {
        self.optimize_in(graph, initial, fixed, &mut Workspace::new())
    }

    /// As [`LevenbergMarquardt::optimize_with_fixed`], keeping the linear back end's symbolic
    /// work and storage in `workspace` for the next solve of a graph of the same structure
    /// (e.g. the same graph at another point): the result is the same bits as a fresh solve's.
    ///
    /// # Errors
    /// As [`LevenbergMarquardt::optimize`].
    pub fn optimize_in(
        &self,
        graph: &NonlinearFactorGraph,
        initial: Values,
        fixed: &BTreeSet<Key>,
        workspace: &mut Workspace,
    ) -> Result<OptimizationReport> {
        let p = &self.params;
        let (backend, linear, trial) = workspace.parts(p.linear_solver);
        let (initial_error, mut linearized) = prepare(p, graph, &initial, fixed, linear)?;
        let mut values = initial;
        let mut error = initial_error;
        let mut lambda = p.lambda_initial;
        let mut iterations = Vec::new();
        let mut slow = 0;
        let mut status = Status::MaxIterations;
        // The trial point, rewritten in place at every step tried.
        let mut candidate = values.clone();
        // A point tried after an accepted step is linearised as its error is evaluated (into
        // `trial`): accepted too, as it mostly is, its linearisation is done. After a rejection,
        // and in the last iteration allowed, only the error is evaluated, since a rejected
        // point's Jacobians, and the last point's, are wasted.
        let mut linearize_trial = true;
        'outer: for iteration in 0..p.max_iterations {
            if error <= p.error_tol {
                status = Status::ErrorBelowTolerance;
                break;
            }
            if !linearized {
                graph.linearize_into(&values, fixed, linear)?;
            }
            let model_error_at_zero = linear.error_at_zero();
            backend.load(linear)?;
            let mut solves = 0;
            loop {
                solves += 1;
                let step = match backend.solve(linear, lambda) {
                    Ok(d) => Some(d),
                    Err(FactorGraphError::RankDeficient { .. } | FactorGraphError::SparseCholesky(_))
                        if lambda < p.lambda_upper_bound && solves < 64 && lambda > 0.0 =>
                    {
                        None
                    }
                    Err(e) => return Err(e),
                };
                if let Some(mut delta) = step {
                    candidate.retract_from(&values, &delta)?;
                    let mut predicted = match backend.predicted_decrease(&delta, lambda, model_error_at_zero)
                    {
                        Some(p) => p,
                        None => model_error_at_zero - linear.error(&delta),
                    };
                    // A back end that holds the loaded system solves again without the linear
                    // graph, which can then take the trial point's linearisation.
                    let in_place = backend.holds_system();
                    let linearize_here = linearize_trial && iteration + 1 < p.max_iterations;
                    let searched = if p.line_search {
                        let step = (&mut delta, &mut predicted, lambda);
                        Some(line_search(graph, &values, error, step, &mut candidate)?)
                    } else {
                        None
                    };
                    let (new_error, trial_linearized) = if linearize_here {
                        let into = if in_place { &mut *linear } else { &mut *trial };
                        linearize_with_error(graph, &candidate, fixed, into).unwrap_or((f64::INFINITY, false))
                    } else {
                        match searched {
                            Some(e) => (e, false),
                            None => (graph.error(&candidate).unwrap_or(f64::INFINITY), false),
                        }
                    };
                    let actual = error - new_error;
                    let accepted = new_error.is_finite()
                        && if predicted > 0.0 {
                            actual / predicted > p.min_model_fidelity
                        } else {
                            actual >= 0.0
                        };
                    if accepted {
                        let step_norm = delta.norm_inf();
                        iterations.push(IterationRecord { error: new_error, lambda, step_norm, solves });
                        std::mem::swap(&mut values, &mut candidate);
                        if trial_linearized && !in_place {
                            std::mem::swap(linear, trial);
                        }
                        linearized = trial_linearized;
                        linearize_trial = true;
                        let old = error;
                        error = new_error;
                        lambda = (lambda / p.lambda_factor).max(p.lambda_lower_bound);
                        if let Some(s) = convergence(p, old, new_error, step_norm, &mut slow) {
                            status = s;
                            break 'outer;
                        }
                        continue 'outer;
                    }
                    // `linear` may hold the rejected point's linearisation now: the back end
                    // holds the system, and the next accepted step linearises again.
                    linearize_trial = false;
                }
                lambda =
                    if lambda == 0.0 { 1e-12f64.max(p.lambda_initial) } else { lambda * p.lambda_factor };
                if lambda > p.lambda_upper_bound {
                    status = Status::LambdaExceeded;
                    break 'outer;
                }
            }
        }
        Ok(OptimizationReport { values, status, initial_error, final_error: error, iterations })
    }
}

/// Gauss-Newton: undamped steps, always accepted.
#[derive(Debug, Clone, Default)]
pub struct GaussNewton {
    params: LmParams,
}

impl GaussNewton {
    /// With these settings (the damping fields are ignored).
    pub fn new(params: LmParams) -> Self {
        GaussNewton { params }
    }

    /// Minimises the graph's error from `initial`.
    ///
    /// # Errors
    /// As [`LevenbergMarquardt::optimize`]; a rank-deficient system is an error here.
    pub fn optimize(&self, graph: &NonlinearFactorGraph, initial: Values) -> Result<OptimizationReport> {
        self.optimize_with_fixed(graph, initial, &BTreeSet::new())
    }

    /// As [`GaussNewton::optimize`], holding the `fixed` keys constant.
    ///
    /// # Errors
    /// As [`GaussNewton::optimize`].
    pub fn optimize_with_fixed(
        &self,
        graph: &NonlinearFactorGraph,
        initial: Values,
        fixed: &BTreeSet<Key>,
    ) -> Result<OptimizationReport> {
        self.optimize_in(graph, initial, fixed, &mut Workspace::new())
    }

    /// As [`GaussNewton::optimize_with_fixed`], keeping the linear back end's symbolic work and
    /// storage in `workspace` (see [`LevenbergMarquardt::optimize_in`]).
    ///
    /// # Errors
    /// As [`GaussNewton::optimize`].
    pub fn optimize_in(
        &self,
        graph: &NonlinearFactorGraph,
        initial: Values,
        fixed: &BTreeSet<Key>,
        workspace: &mut Workspace,
    ) -> Result<OptimizationReport> {
        let p = &self.params;
        let (backend, linear, _) = workspace.parts(p.linear_solver);
        let (initial_error, mut linearized) = prepare(p, graph, &initial, fixed, linear)?;
        let mut values = initial;
        let mut error = initial_error;
        let mut iterations = Vec::new();
        let mut slow = 0;
        let mut status = Status::MaxIterations;
        for iteration in 0..p.max_iterations {
            if error <= p.error_tol {
                status = Status::ErrorBelowTolerance;
                break;
            }
            if !linearized {
                graph.linearize_into(&values, fixed, linear)?;
            }
            backend.load(linear)?;
            let delta = backend.solve(linear, 0.0)?;
            values.retract_in_place(&delta)?;
            // Every step is taken: the new point's error comes with its linearisation, but
            // for the last step allowed (a single step's, as a merge step's).
            let new_error;
            (new_error, linearized) = if iteration + 1 < p.max_iterations {
                linearize_with_error(graph, &values, fixed, linear)?
            } else {
                (graph.error(&values)?, false)
            };
            let step_norm = delta.norm_inf();
            iterations.push(IterationRecord { error: new_error, lambda: 0.0, step_norm, solves: 1 });
            let old = error;
            error = new_error;
            if let Some(s) = convergence(p, old, new_error, step_norm, &mut slow) {
                status = s;
                break;
            }
        }
        Ok(OptimizationReport { values, status, initial_error, final_error: error, iterations })
    }
}
