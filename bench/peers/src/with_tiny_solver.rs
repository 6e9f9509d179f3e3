//! The graph in tiny-solver 0.18: each pose and point a named parameter vector (`(x, y, θ)` and
//! `(x, y)`, updated by plain addition: tiny-solver has no SE2 manifold), cfgslam's residuals
//! whitened inside its `Factor`s and differentiated by its dynamic duals, the `FIX` pose held
//! by `fix_variable`, and its `LevenbergMarquardtOptimizer` (sparse Cholesky) with the stopping
//! tolerances of cfgslam's. tiny-solver's cost is `Σ ‖r‖²`, twice cfgslam's, so its absolute
//! tolerance is doubled.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use nalgebra::{DVector, Matrix2, Matrix3, RealField};
use tiny_solver::factors::{Factor as TinyFactor, FactorImpl};
use tiny_solver::optimizer::{Optimizer, OptimizerOptions};
use tiny_solver::{LevenbergMarquardtOptimizer, Problem};

use crate::graph::{Factor, Graph, Point, Pose};
use crate::objective::{self, Whitening};
use crate::{Run, Stopping};

fn pose<T: RealField>(v: &DVector<T>) -> [T; 3] {
    [v[0].clone(), v[1].clone(), v[2].clone()]
}

fn point<T: RealField>(v: &DVector<T>) -> [T; 2] {
    [v[0].clone(), v[1].clone()]
}

/// One of cfgslam's factors with its whitening.
struct Whitened {
    factor: Factor,
    w: Matrix3<f64>,
    logmap: bool,
}

impl Whitened {
    fn w2(&self) -> Matrix2<f64> {
        self.w.fixed_view::<2, 2>(0, 0).into_owned()
    }
}

impl<T: RealField> TinyFactor<T> for Whitened {
    fn residual_func(&self, p: &[DVector<T>]) -> DVector<T> {
        match &self.factor {
            Factor::Between { z, .. } => DVector::from_row_slice(&objective::whiten(
                &self.w,
                objective::between(z, &pose(&p[0]), &pose(&p[1]), self.logmap),
            )),
            Factor::PosePrior { z, .. } => DVector::from_row_slice(&objective::whiten(
                &self.w,
                objective::pose_prior(z, &pose(&p[0]), self.logmap),
            )),
            Factor::BearingRange { bearing, range, .. } => DVector::from_row_slice(&objective::whiten(
                &self.w2(),
                objective::bearing_range(*bearing, *range, &pose(&p[0]), &point(&p[1])),
            )),
            Factor::PointBetween { z, .. } => DVector::from_row_slice(&objective::whiten(
                &self.w2(),
                objective::point_between(z, &point(&p[0]), &point(&p[1])),
            )),
            Factor::PointPrior { z, .. } => DVector::from_row_slice(&objective::whiten(
                &self.w2(),
                objective::point_prior(z, &point(&p[0])),
            )),
        }
    }
}

/// A factor that counts its linearisations (its evaluations with duals): one per iteration of
/// tiny-solver's loop, accepted or not.
struct Counted {
    inner: Whitened,
    linearisations: Arc<AtomicUsize>,
}

impl TinyFactor<f64> for Counted {
    fn residual_func(&self, p: &[DVector<f64>]) -> DVector<f64> {
        self.inner.residual_func(p)
    }
}

impl TinyFactor<num_dual::DualDVec64> for Counted {
    fn residual_func(&self, p: &[DVector<num_dual::DualDVec64>]) -> DVector<num_dual::DualDVec64> {
        self.linearisations.fetch_add(1, Ordering::Relaxed);
        self.inner.residual_func(p)
    }
}

fn pose_name(i: u64) -> String {
    format!("x{i}")
}

fn point_name(j: u64) -> String {
    format!("l{j}")
}

/// Builds and solves `graph` with tiny-solver.
pub fn solve(graph: &Graph, white: &Whitening, stopping: &Stopping) -> Result<Run, String> {
    let start = Instant::now();
    let mut problem = Problem::new();
    let linearisations = Arc::new(AtomicUsize::new(0));
    for (k, f) in graph.factors.iter().enumerate() {
        let (dim, names) = match f {
            Factor::Between { i, j, .. } => (3, vec![pose_name(*i), pose_name(*j)]),
            Factor::PosePrior { i, .. } => (3, vec![pose_name(*i)]),
            Factor::BearingRange { i, j, .. } => (2, vec![pose_name(*i), point_name(*j)]),
            Factor::PointBetween { a, b, .. } => (2, vec![point_name(*a), point_name(*b)]),
            Factor::PointPrior { a, .. } => (2, vec![point_name(*a)]),
        };
        let inner = Whitened { factor: f.clone(), w: white.w[k], logmap: graph.logmap };
        let factor: Box<dyn FactorImpl + Send> = if k == 0 {
            Box::new(Counted { inner, linearisations: linearisations.clone() })
        } else {
            Box::new(inner)
        };
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        problem.add_residual_block(dim, &names, factor, None);
    }
    if let Some(i) = graph.fixed {
        for d in 0..3 {
            problem.fix_variable(&pose_name(i), d);
        }
    }
    let mut initial = HashMap::new();
    for (i, p) in &graph.poses {
        initial.insert(pose_name(*i), DVector::from_row_slice(p));
    }
    for (j, p) in &graph.points {
        initial.insert(point_name(*j), DVector::from_row_slice(p));
    }
    let options = OptimizerOptions {
        max_iteration: stopping.max_iterations,
        min_abs_error_decrease_threshold: 2.0 * stopping.absolute,
        min_rel_error_decrease_threshold: stopping.relative,
        min_error_threshold: 0.0,
        ..Default::default()
    };
    let build_seconds = start.elapsed().as_secs_f64();

    let start = Instant::now();
    let solution = LevenbergMarquardtOptimizer::default()
        .optimize(&problem, &initial, Some(options))
        .ok_or("tiny-solver returned no solution (its cost became NaN)")?;
    let optimize_seconds = start.elapsed().as_secs_f64();

    let value = |name: String| solution.get(&name).cloned().ok_or(format!("tiny-solver lost {name}"));
    let mut poses: BTreeMap<u64, Pose> = BTreeMap::new();
    for i in graph.poses.keys() {
        poses.insert(*i, pose(&value(pose_name(*i))?));
    }
    let mut points: BTreeMap<u64, Point> = BTreeMap::new();
    for j in graph.points.keys() {
        points.insert(*j, point(&value(point_name(*j))?));
    }
    let iterations = linearisations.load(Ordering::Relaxed);
    Ok(Run {
        build_seconds,
        optimize_seconds,
        iterations,
        iteration_is: "a pass of its loop: one linearisation and one solve, the step accepted or not",
        converged: iterations < stopping.max_iterations,
        poses,
        points,
    })
}
