//! The SQP iteration.

use crate::constraint::ConstrainedFactorGraph;
use crate::error::{Result, SqpError};
use crate::qp::{QpBackend, QpProblem, QpSolution, QpSolver, add_transpose_times, least_squares_multipliers};
use factorgraph::{FactorGraphError, JacobianFactor, Key, Values, VectorValues};
use faer::Mat;
use std::collections::BTreeSet;

/// Relative size of the merit function's round-off: decreases below this are not measurable.
const MERIT_ROUNDOFF: f64 = 1e-12;

/// SQP settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SqpParams {
    /// Iteration cap (default 100).
    pub max_iterations: usize,
    /// Converged when `‖c(x)‖_∞` is below this (default 1e-9) ...
    pub feasibility_tol: f64,
    /// ... and `‖∇f + J_cᵀλ‖_∞ ≤ stationarity_tol · max(1, ‖∇f‖_∞)` (default 1e-9).
    pub stationarity_tol: f64,
    /// Also stop when a feasible iterate takes a step with `‖α d‖_∞` below this (default 1e-10).
    pub step_tol: f64,
    /// Armijo constant of the line search (default 1e-4).
    pub armijo: f64,
    /// Smallest step length tried before the damping is raised (default 1e-6).
    pub min_step_length: f64,
    /// Initial Levenberg-Marquardt damping added to the QP's objective (default 0).
    pub damping_initial: f64,
    /// Damping multiplier on a failed line search (default 10).
    pub damping_factor: f64,
    /// Give up when the damping exceeds this (default 1e8).
    pub damping_max: f64,
    /// The QP solver (default direct elimination).
    pub backend: QpBackend,
}

impl Default for SqpParams {
    fn default() -> Self {
        SqpParams {
            max_iterations: 100,
            feasibility_tol: 1e-9,
            stationarity_tol: 1e-9,
            step_tol: 1e-10,
            armijo: 1e-4,
            min_step_length: 1e-6,
            damping_initial: 0.0,
            damping_factor: 10.0,
            damping_max: 1e8,
            backend: QpBackend::DirectElimination,
        }
    }
}

impl SqpParams {
    /// Sets the backend.
    pub fn with_backend(mut self, b: QpBackend) -> Self {
        self.backend = b;
        self
    }

    /// Checks ranges.
    ///
    /// # Errors
    /// [`SqpError::InvalidParameter`] naming the field.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("feasibility_tol", self.feasibility_tol),
            ("stationarity_tol", self.stationarity_tol),
            ("step_tol", self.step_tol),
            ("damping_initial", self.damping_initial),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SqpError::InvalidParameter(format!("{name} must be finite and >= 0, got {v}")));
            }
        }
        if !(self.armijo > 0.0 && self.armijo < 0.5) {
            return Err(SqpError::InvalidParameter(format!(
                "armijo must be in (0, 0.5), got {}",
                self.armijo
            )));
        }
        if !(self.min_step_length > 0.0 && self.min_step_length < 1.0) {
            return Err(SqpError::InvalidParameter("min_step_length must be in (0, 1)".into()));
        }
        if !(self.damping_factor > 1.0 && self.damping_max.is_finite()) {
            return Err(SqpError::InvalidParameter(
                "damping_factor must be > 1 and damping_max finite".into(),
            ));
        }
        Ok(())
    }
}

/// How the SQP run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum SqpStatus {
    /// Feasibility and stationarity below tolerance.
    Converged,
    /// Feasible, and the step fell below `step_tol`.
    StepBelowTolerance,
    /// The iteration cap was reached.
    MaxIterations,
    /// No step decreased the merit function even with the largest damping.
    LineSearchFailed,
    /// One full Gauss-Newton step was taken, as asked ([`Sqp::gauss_newton_step`]).
    SingleStep,
}

impl SqpStatus {
    /// Whether the result is a KKT point to tolerance.
    pub fn converged(self) -> bool {
        matches!(self, SqpStatus::Converged | SqpStatus::StepBelowTolerance)
    }
}

/// One SQP iteration, measured at its start.
#[derive(Debug, Clone, PartialEq)]
pub struct SqpIteration {
    /// Objective `f(x) = Σ‖W r‖²` (twice the factor-graph error).
    pub objective: f64,
    /// `‖c(x)‖_∞`.
    pub constraint_violation: f64,
    /// `‖∇f + J_cᵀλ‖_∞` with least-squares multipliers at `x`.
    pub stationarity: f64,
    /// Step length `α` taken (0 if none).
    pub step_length: f64,
    /// `‖d‖_∞` of the QP step.
    pub step_norm: f64,
    /// Merit `f + μ‖c‖₁` at `x`.
    pub merit: f64,
    /// Penalty `μ`.
    pub penalty: f64,
    /// Damping used for the accepted step.
    pub damping: f64,
}

/// The outcome of an SQP solve.
#[derive(Debug, Clone)]
pub struct SqpReport {
    /// The final values.
    pub values: Values,
    /// How it ended.
    pub status: SqpStatus,
    /// Multipliers per constraint factor at the final values (least squares).
    pub multipliers: Vec<Vec<f64>>,
    /// One record per iteration.
    pub iterations: Vec<SqpIteration>,
    /// Final objective `Σ‖W r‖²`.
    pub objective: f64,
    /// Final `‖c‖_∞`.
    pub constraint_violation: f64,
    /// Final stationarity `‖∇f + J_cᵀλ‖_∞`.
    pub stationarity: f64,
    /// Every QP solved along the way and its solution (kept only if asked for).
    pub qp_trace: Vec<(QpProblem, QpSolution)>,
}

/// The linearisation at one point.
struct Linearization {
    objective: factorgraph::GaussianFactorGraph,
    constraints: Vec<JacobianFactor>,
    f: f64,
    c_l1: f64,
    c_inf: f64,
}

fn linearize(problem: &ConstrainedFactorGraph, x: &Values) -> Result<Linearization> {
    let objective = problem.soft.linearize(x, &problem.fixed)?;
    let f = 2.0 * problem.soft.error(x)?;
    let mut constraints = Vec::with_capacity(problem.constraints.len());
    let (mut c_l1, mut c_inf) = (0.0, 0.0f64);
    for (i, c) in problem.constraints.iter().enumerate() {
        let (value, jac) = c.evaluate(x, true)?;
        if value.len() != c.dim() || jac.len() != c.keys().len() {
            return Err(SqpError::FactorGraph(FactorGraphError::DimensionMismatch {
                key: c.keys()[0],
                expected: c.dim(),
                found: value.len(),
            }));
        }
        if value.iter().chain(jac.iter().flat_map(|j| j.iter())).any(|v| !v.is_finite()) {
            return Err(SqpError::NonFinite { what: format!("constraint {i}") });
        }
        c_l1 += value.iter().map(|v| v.abs()).sum::<f64>();
        c_inf = c_inf.max(value.amax());
        let mut blocks = Vec::new();
        for (k, j) in c.keys().iter().zip(&jac) {
            if !problem.fixed.contains(k) {
                blocks.push((*k, factorgraph::linalg::to_faer(j)));
            }
        }
        let rhs: Vec<f64> = value.iter().map(|v| -v).collect();
        let hard = vec![true; rhs.len()];
        if blocks.is_empty() {
            return Err(SqpError::InvalidParameter(format!("constraint {i} involves only fixed variables")));
        }
        constraints.push(JacobianFactor::new(blocks, rhs, hard)?);
    }
    Ok(Linearization { objective, constraints, f, c_l1, c_inf })
}

/// The objective `f` at `x` and its constraints' violation, in the l1 and the ∞ norm.
struct Merit {
    f: f64,
    c_l1: f64,
    c_inf: f64,
}

impl Merit {
    fn at(problem: &ConstrainedFactorGraph, x: &Values) -> Result<Self> {
        let f = 2.0 * problem.soft.error(x)?;
        let (mut c_l1, mut c_inf) = (0.0, 0.0f64);
        for k in &problem.constraints {
            for v in k.evaluate(x, false)?.0.iter() {
                c_l1 += v.abs();
                c_inf = c_inf.max(v.abs());
            }
        }
        Ok(Merit { f, c_l1, c_inf })
    }

    /// The l1 merit function with penalty `mu`.
    fn phi(&self, mu: f64) -> f64 {
        self.f + mu * self.c_l1
    }
}

/// Sequential Quadratic Programming over a constrained factor graph.
#[derive(Debug, Clone, Default)]
pub struct Sqp {
    params: SqpParams,
    keep_trace: bool,
}

impl Sqp {
    /// With these settings.
    pub fn new(params: SqpParams) -> Self {
        Sqp { params, keep_trace: false }
    }

    /// Keep every QP and its solution in the report (for cross-solver tests).
    pub fn with_trace(mut self) -> Self {
        self.keep_trace = true;
        self
    }

    /// Solves the constrained problem from `initial`.
    ///
    /// # Errors
    /// Invalid settings; missing or non-finite values; QP failures ([`SqpError::Infeasible`],
    /// [`SqpError::DependentConstraints`], [`SqpError::Unconstrained`], back-end errors).
    pub fn optimize(&self, problem: &ConstrainedFactorGraph, initial: Values) -> Result<SqpReport> {
        let p = &self.params;
        p.validate()?;
        check_initial(problem, &initial)?;
        let mut solver: Box<dyn QpSolver> = p.backend.solver();
        let mut x = initial;
        let mut mu = 0.0f64;
        let mut damping = p.damping_initial;
        let mut iterations = Vec::new();
        let mut trace = Vec::new();
        let mut status = SqpStatus::MaxIterations;
        let free: BTreeSet<Key> = problem.keys().difference(&problem.fixed).copied().collect();
        for _ in 0..p.max_iterations {
            let lin = linearize(problem, &x)?;
            let qp0 = QpProblem { objective: lin.objective.clone(), constraints: lin.constraints.clone() };
            let layout = qp0.layout()?;
            let grad = lin.objective.gradient(&VectorValues::new()).scaled(2.0);
            let lambda_ls = least_squares_multipliers(&lin.constraints, &layout, &grad)?;
            let mut kkt = grad.clone();
            for (c, l) in lin.constraints.iter().zip(&lambda_ls) {
                add_transpose_times(c, l, &mut kkt);
            }
            let stationarity = kkt.norm_inf();
            let mut record = SqpIteration {
                objective: lin.f,
                constraint_violation: lin.c_inf,
                stationarity,
                step_length: 0.0,
                step_norm: 0.0,
                merit: lin.f + mu * lin.c_l1,
                penalty: mu,
                damping,
            };
            if lin.c_inf <= p.feasibility_tol && stationarity <= p.stationarity_tol * grad.norm_inf().max(1.0)
            {
                iterations.push(record);
                status = SqpStatus::Converged;
                break;
            }
            // Solve the QP, raising the damping until the l1 merit decreases enough.
            let accepted = loop {
                let mut qp = qp0.clone();
                if damping > 0.0 {
                    let s = damping.sqrt();
                    for k in &free {
                        let d = layout.columns[k].1;
                        let a = Mat::from_fn(d, d, |i, j| if i == j { s } else { 0.0 });
                        qp.objective.add(JacobianFactor::from_matrix(&[(*k, d)], a, vec![0.0; d], vec![])?);
                    }
                }
                let sol = solver.solve(&qp)?;
                let lambda_max =
                    sol.multipliers.iter().flat_map(|l| l.iter()).fold(0.0f64, |m, v| m.max(v.abs()));
                mu = mu.max(1.5 * lambda_max + 1e-12);
                let phi0 = lin.f + mu * lin.c_l1;
                let directional = grad.dot(&sol.step) - mu * lin.c_l1;
                let step_norm = sol.step.norm_inf();
                let f_roundoff = MERIT_ROUNDOFF * lin.f.abs().max(1.0);
                let mut alpha = 1.0;
                let mut found = None;
                while alpha >= p.min_step_length {
                    let candidate = x.retract(&sol.step.scaled(alpha))?;
                    if let Ok(m) = Merit::at(problem, &candidate)
                        && let phi = m.phi(mu)
                        && phi.is_finite()
                        && (phi <= phi0 + p.armijo * alpha * directional.min(0.0)
                            // Near the solution the merit's change is below its round-off
                            // (f is a sum of many squares): a full step whose predicted
                            // decrease is that small cannot be judged by the merit, so it is
                            // accepted when the merit does not grow beyond round-off ...
                            || (alpha == 1.0
                                && -directional <= MERIT_ROUNDOFF * phi0.abs().max(1.0)
                                && phi <= phi0 + MERIT_ROUNDOFF * phi0.abs().max(1.0))
                            // ... or, between points feasible to the tolerance, where the
                            // penalty's change is the round-off of the constraints times `mu`
                            // (on a hallway, 354 · 3e-13, above the objective's own), when the
                            // objective's predicted and actual changes are within its round-off.
                            || (alpha == 1.0
                                && lin.c_inf <= p.feasibility_tol
                                && m.c_inf <= p.feasibility_tol
                                && grad.dot(&sol.step).abs() <= f_roundoff
                                && m.f <= lin.f + f_roundoff))
                    {
                        found = Some((candidate, phi, m.c_inf));
                        break;
                    }
                    alpha *= 0.5;
                }
                if self.keep_trace {
                    trace.push((qp, sol));
                }
                match found {
                    Some((candidate, phi, c_inf)) => break Some((candidate, phi, c_inf, alpha, step_norm)),
                    None if step_norm <= p.step_tol => break None,
                    None => {
                        damping = if damping == 0.0 { 1e-6 } else { damping * p.damping_factor };
                        if damping > p.damping_max {
                            break None;
                        }
                    }
                }
            };
            let Some((candidate, phi, c_inf, alpha, step_norm)) = accepted else {
                iterations.push(record);
                status = if lin.c_inf <= p.feasibility_tol {
                    SqpStatus::StepBelowTolerance
                } else {
                    SqpStatus::LineSearchFailed
                };
                break;
            };
            record.step_length = alpha;
            record.step_norm = step_norm;
            record.merit = phi;
            record.penalty = mu;
            record.damping = damping;
            iterations.push(record);
            x = candidate;
            if alpha == 1.0 {
                damping /= p.damping_factor;
                if damping < 1e-12 {
                    damping = 0.0;
                }
            }
            if alpha * step_norm <= p.step_tol && c_inf <= p.feasibility_tol {
                status = SqpStatus::StepBelowTolerance;
                break;
            }
        }
        finish(problem, x, status, iterations, trace)
    }
}

impl Sqp {
    /// One Gauss-Newton step of the constrained problem from `initial`, taken in full: the QP
    /// with the soft factors and the constraints linearised at `initial` (no damping, no line
    /// search). It is a local method: from a start near the solution it converges as
    /// Gauss-Newton does on the problem with the constraints substituted, which is what
    /// relinearisation rounds need (each round is one Gauss-Newton step of a larger problem whose
    /// other part was already linearised at `initial`). Ends with
    /// [`SqpStatus::SingleStep`]; the report is measured at the new values.
    ///
    /// # Errors
    /// As [`Sqp::optimize`].
    pub fn gauss_newton_step(&self, problem: &ConstrainedFactorGraph, initial: Values) -> Result<SqpReport> {
        self.params.validate()?;
        check_initial(problem, &initial)?;
        let lin = linearize(problem, &initial)?;
        let qp = QpProblem { objective: lin.objective, constraints: lin.constraints };
        let sol = self.params.backend.solver().solve(&qp)?;
        let step_norm = sol.step.norm_inf();
        let x = initial.retract(&sol.step)?;
        let record = SqpIteration {
            objective: lin.f,
            constraint_violation: lin.c_inf,
            stationarity: f64::NAN,
            step_length: 1.0,
            step_norm,
            merit: f64::NAN,
            penalty: 0.0,
            damping: 0.0,
        };
        let trace = if self.keep_trace { vec![(qp, sol)] } else { Vec::new() };
        finish(problem, x, SqpStatus::SingleStep, vec![record], trace)
    }
}

/// Every key of the problem has a finite initial value.
fn check_initial(problem: &ConstrainedFactorGraph, initial: &Values) -> Result<()> {
    if let Some(k) = initial.first_non_finite() {
        return Err(SqpError::NonFinite { what: format!("value {k}") });
    }
    for k in problem.keys() {
        if !initial.contains(k) {
            return Err(SqpError::FactorGraph(FactorGraphError::KeyNotFound(k)));
        }
    }
    Ok(())
}

/// The report at the final values `x`: objective, violation, least-squares multipliers and
/// stationarity measured there.
fn finish(
    problem: &ConstrainedFactorGraph,
    x: Values,
    status: SqpStatus,
    iterations: Vec<SqpIteration>,
    qp_trace: Vec<(QpProblem, QpSolution)>,
) -> Result<SqpReport> {
    let lin = linearize(problem, &x)?;
    let qp = QpProblem { objective: lin.objective.clone(), constraints: lin.constraints.clone() };
    let layout = qp.layout()?;
    let grad = lin.objective.gradient(&VectorValues::new()).scaled(2.0);
    let multipliers = least_squares_multipliers(&lin.constraints, &layout, &grad)?;
    let mut kkt = grad;
    for (c, l) in lin.constraints.iter().zip(&multipliers) {
        add_transpose_times(c, l, &mut kkt);
    }
    Ok(SqpReport {
        values: x,
        status,
        multipliers,
        iterations,
        objective: lin.f,
        constraint_violation: lin.c_inf,
        stationarity: kkt.norm_inf(),
        qp_trace,
    })
}
