//! Graduated non-convexity (GNC) with the Geman-McClure kernel, after Yang, Antonante, Tzoumas
//! and Carlone, "Graduated Non-Convexity for Robust Spatial Perception" (RA-L 2020).
//!
//! The Geman-McClure loss `ρ_μ(e) = ½ μk² e² / (μk² + e²)` is convex on `e² < μk²/3`. GNC starts
//! with `μ` so large that every residual lies in the convex region (the problem is then
//! ordinary least squares), optimises, and divides `μ` by a factor (1.4) after each solve, warm
//! starting each time, until `μ = 1`: the robust problem. An outlier whose residual outgrows the
//! shrinking scale is switched off smoothly, before it can pull the estimate into its basin,
//! which makes GNC far less dependent on the initial guess than a redescending kernel alone.
//!
//! Factors carry their kernel in their noise model, so [`optimize_gnc`] takes a *builder*: a
//! function that returns the graph for a given kernel (and applies it to the factors that should
//! be robust, e.g. only the landmark observations).

use crate::factor::NonlinearFactorGraph;
use crate::optimize::{LevenbergMarquardt, LmParams, OptimizationReport};
use crate::{FactorGraphError, Key, RobustKernel, Values};
use std::collections::BTreeSet;

/// Settings of [`optimize_gnc`].
#[derive(Debug, Clone, PartialEq)]
pub struct GncParams {
    /// Geman-McClure scale `k` in sigmas of the whitened residual (default 3: about the 99%
    /// quantile of a 2-dof χ).
    pub k: f64,
    /// `μ` is divided by this after each solve (default 1.4, as the paper).
    pub mu_factor: f64,
    /// The starting `μ` is `max r² / k²` over the initial residuals, at most this (default 1e4).
    pub mu_max: f64,
    /// Levenberg-Marquardt at each `μ > 1` (default: at most 10 iterations, relative tolerance
    /// 1e-4).
    pub inner: LmParams,
    /// Levenberg-Marquardt at `μ = 1`, the final solve (default [`LmParams::tight`]).
    pub last: LmParams,
}

impl Default for GncParams {
    fn default() -> Self {
        GncParams {
            k: 3.0,
            mu_factor: 1.4,
            mu_max: 1e4,
            inner: LmParams::default().with_max_iterations(10).with_tolerances(1e-4, 1e-6),
            last: LmParams::tight(),
        }
    }
}

impl GncParams {
    /// Uses this linear solver in every solve.
    pub fn with_linear_solver(mut self, s: crate::LinearSolverKind) -> Self {
        self.inner = self.inner.with_linear_solver(s);
        self.last = self.last.with_linear_solver(s);
        self
    }

    fn validate(&self) -> crate::Result<()> {
        let ok = self.k.is_finite() && self.k > 0.0 && self.mu_factor > 1.0 && self.mu_max >= 1.0;
        if ok {
            Ok(())
        } else {
            Err(FactorGraphError::InvalidParameter(format!(
                "GNC needs k > 0, mu_factor > 1 and mu_max ≥ 1 (got k {}, factor {}, max {})",
                self.k, self.mu_factor, self.mu_max
            )))
        }
    }
}

/// The outcome of [`optimize_gnc`].
#[derive(Debug, Clone)]
pub struct GncReport {
    /// The final solve, at `μ = 1`.
    pub report: OptimizationReport,
    /// The `μ` of each solve, in order (the last is 1).
    pub mus: Vec<f64>,
    /// Levenberg-Marquardt iterations over all solves.
    pub total_iterations: usize,
}

/// Minimises the graph `build(kernel)` returns with the Geman-McClure kernel by graduated
/// non-convexity from `initial`, holding `fixed`. Returns the graph at `μ = 1` (to linearise
/// the result consistently) and the report.
///
/// # Errors
/// [`FactorGraphError::InvalidParameter`] for bad settings; the builder's and the optimiser's
/// errors.
pub fn optimize_gnc<E: From<FactorGraphError>>(
    mut build: impl FnMut(RobustKernel) -> Result<NonlinearFactorGraph, E>,
    initial: Values,
    fixed: &BTreeSet<Key>,
    params: &GncParams,
) -> Result<(NonlinearFactorGraph, GncReport), E> {
    params.validate()?;
    let k = params.k;
    // μ so large that the kernel is quadratic on every initial residual: ρ ≈ ½e², so twice each
    // factor's error is its squared whitened residual.
    let probe = build(RobustKernel::GemanMcClure { k, mu: 1e12 })?;
    let mut r2_max: f64 = 0.0;
    for f in probe.factors() {
        r2_max = r2_max.max(2.0 * f.error(&initial)?);
    }
    let mut mu = (r2_max / (k * k)).clamp(1.0, params.mu_max);
    let mut values = initial;
    let mut mus = Vec::new();
    let mut total_iterations = 0;
    while mu > 1.0 {
        let graph = build(RobustKernel::GemanMcClure { k, mu })?;
        let r = LevenbergMarquardt::new(params.inner.clone()).optimize_with_fixed(&graph, values, fixed)?;
        total_iterations += r.iterations.len();
        values = r.values;
        mus.push(mu);
        mu = (mu / params.mu_factor).max(1.0);
    }
    let graph = build(RobustKernel::GemanMcClure { k, mu: 1.0 })?;
    let report = LevenbergMarquardt::new(params.last.clone()).optimize_with_fixed(&graph, values, fixed)?;
    total_iterations += report.iterations.len();
    mus.push(1.0);
    Ok((graph, GncReport { report, mus, total_iterations }))
}
