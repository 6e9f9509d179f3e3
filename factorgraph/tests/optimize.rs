//! Gauss-Newton and Levenberg-Marquardt on nonlinear problems with known minima, both linear
//! back ends, and the input errors of the optimisers.
#![allow(clippy::unwrap_used, missing_docs)]

use factorgraph::testing::fixtures::VectorPrior;
use factorgraph::testing::{assert_jacobians_match, check_manifold_laws};
use factorgraph::{
    Evaluation, Factor, FactorGraphError, GaussNewton, Key, LevenbergMarquardt, LinearSolverKind, LmParams,
    NoiseModel, NonlinearFactorGraph, RobustKernel, Stall, Status, Values,
};
use nalgebra::{DMatrix, DVector, Vector2};

type P2 = Vector2<f64>;

/// A residual of one point given by `model` (residual and its Jacobian, row-major), unit noise.
struct OnePoint {
    keys: [Key; 1],
    noise: NoiseModel,
    model: fn(&P2) -> (Vec<f64>, Vec<f64>),
}

impl OnePoint {
    fn new(key: Key, rows: usize, model: fn(&P2) -> (Vec<f64>, Vec<f64>)) -> Self {
        OnePoint { keys: [key], noise: NoiseModel::unit(rows).unwrap(), model }
    }
}

impl Factor for OnePoint {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn evaluate(&self, v: &Values, jac: bool) -> factorgraph::Result<Evaluation> {
        let (residual, jacobian) = (self.model)(v.get(self.keys[0])?);
        let rows = residual.len();
        let jacobians = if jac { vec![DMatrix::from_row_slice(rows, 2, &jacobian)] } else { vec![] };
        Ok(Evaluation { residual: DVector::from_vec(residual), jacobians })
    }
}

/// Rosenbrock as least squares: r = (10 (y − x²), 1 − x), minimum 0 at (1, 1).
fn rosenbrock_factor(key: Key) -> OnePoint {
    OnePoint::new(key, 2, |p| (vec![10.0 * (p.y - p.x * p.x), 1.0 - p.x], vec![-20.0 * p.x, 10.0, -1.0, 0.0]))
}

/// Distance between two points: r = ‖q − p‖ − z.
struct Range {
    keys: [Key; 2],
    z: f64,
    noise: NoiseModel,
}

impl Factor for Range {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn evaluate(&self, v: &Values, jac: bool) -> factorgraph::Result<Evaluation> {
        let p: &P2 = v.get(self.keys[0])?;
        let q: &P2 = v.get(self.keys[1])?;
        let d = q - p;
        let n = d.norm();
        let u = d / n;
        let jacobians = if jac {
            vec![DMatrix::from_row_slice(1, 2, &[-u.x, -u.y]), DMatrix::from_row_slice(1, 2, &[u.x, u.y])]
        } else {
            vec![]
        };
        Ok(Evaluation { residual: DVector::from_vec(vec![n - self.z]), jacobians })
    }
}

fn p(i: u64) -> Key {
    Key::symbol('p', i)
}

/// A rigid 4x4 grid of points with exact ranges between neighbours and diagonals, priors on two
/// corners: the truth is the unique zero-error minimum.
fn range_network() -> (NonlinearFactorGraph, Values, Values) {
    let truth = |i: u64| P2::new((i % 4) as f64 * 2.0, (i / 4) as f64 * 1.5);
    let mut g = NonlinearFactorGraph::new();
    let noise = NoiseModel::isotropic(1, 0.05).unwrap();
    for i in 0..16u64 {
        for j in i + 1..16 {
            let (a, b) = (truth(i), truth(j));
            if (a - b).norm() < 3.0 {
                g.add(Range { keys: [p(i), p(j)], z: (a - b).norm(), noise: noise.clone() });
            }
        }
    }
    for i in [0u64, 3] {
        g.add(VectorPrior::new(p(i), truth(i), NoiseModel::isotropic(2, 0.01).unwrap()));
    }
    let mut init = Values::new();
    let mut t = Values::new();
    for i in 0..16u64 {
        let wobble = P2::new(((i * 7) % 5) as f64 * 0.08 - 0.16, ((i * 3) % 4) as f64 * 0.07 - 0.1);
        init.insert(p(i), truth(i) + wobble);
        t.insert(p(i), truth(i));
    }
    (g, init, t)
}

#[test]
fn factor_jacobians_match_numerical_differentiation() {
    let (g, init, _) = range_network();
    for f in g.factors() {
        assert_jacobians_match(f.as_ref(), &init, 1e-6, 1e-8);
    }
    let mut v = Values::new();
    v.insert(p(0), P2::new(-1.2, 1.0));
    assert_jacobians_match(&rosenbrock_factor(p(0)), &v, 1e-6, 1e-6);
    check_manifold_laws(&[P2::new(1.0, 2.0), P2::new(-3.0, 0.5)], 1e-12);
    check_manifold_laws(&[1.5f64, -2.0], 1e-12);
}

/// Rosenbrock's function from the classic start (-1.2, 1), and LM's settings for it.
fn rosenbrock() -> (NonlinearFactorGraph, Values, LmParams) {
    let mut g = NonlinearFactorGraph::new();
    g.add(rosenbrock_factor(p(0)));
    let mut v = Values::new();
    v.insert(p(0), P2::new(-1.2, 1.0));
    (g, v, LmParams::tight().with_max_iterations(200))
}

#[test]
fn lm_solves_rosenbrock_from_the_classic_start() {
    let (g, v, params) = rosenbrock();
    let report = LevenbergMarquardt::new(params).optimize(&g, v).unwrap();
    assert!(report.status.converged(), "{:?}", report.status);
    let x: &P2 = report.values.get(p(0)).unwrap();
    assert!((x - P2::new(1.0, 1.0)).norm() < 1e-6, "{x}");
    assert!(report.final_error < 1e-12);
    // The error never increases across accepted iterations.
    let mut last = report.initial_error;
    for it in &report.iterations {
        assert!(it.error <= last + 1e-15);
        last = it.error;
    }
}

/// Residuals that stay large at the minimum: r = (x², x − 1, y − 2), minimum of
/// `½ (x⁴ + (x − 1)² + (y − 2)²)` at the root of `2x³ + x − 1` (x = 0.5898…), y = 2. There
/// the error's curvature in x is `4x² + 1 + 2x²`, Gauss-Newton's `4x² + 1` alone: full steps
/// overshoot by 29% each iteration and converge linearly. The line search ends at the same
/// minimum in fewer iterations, and the error never rises.
#[test]
fn a_line_search_takes_large_residual_steps_to_the_same_minimum_sooner() {
    let mut g = NonlinearFactorGraph::new();
    g.add(OnePoint::new(p(0), 3, |q| {
        (vec![q.x * q.x, q.x - 1.0, q.y - 2.0], vec![2.0 * q.x, 0.0, 1.0, 0.0, 0.0, 1.0])
    }));
    let mut at = Values::new();
    at.insert(p(0), P2::new(0.3, 1.0));
    assert_jacobians_match(g.factors()[0].as_ref(), &at, 1e-6, 1e-6);
    let root = {
        // Newton on 2x³ + x − 1.
        let mut x: f64 = 0.5;
        for _ in 0..50 {
            x -= (2.0 * x.powi(3) + x - 1.0) / (6.0 * x * x + 1.0);
        }
        x
    };
    let mut start = Values::new();
    start.insert(p(0), P2::new(2.0, 0.0));
    for kind in [LinearSolverKind::Elimination, LinearSolverKind::SparseCholesky] {
        let plain = LmParams::tight().with_linear_solver(kind);
        let searched = plain.clone().with_line_search(true);
        let a = LevenbergMarquardt::new(plain).optimize(&g, start.clone()).unwrap();
        let b = LevenbergMarquardt::new(searched).optimize(&g, start.clone()).unwrap();
        for report in [&a, &b] {
            assert!(report.status.converged(), "{:?}", report.status);
            let q: &P2 = report.values.get(p(0)).unwrap();
            assert!((q.x - root).abs() < 1e-5 && (q.y - 2.0).abs() < 1e-9, "{q} against x = {root}");
            let mut last = report.initial_error;
            for it in &report.iterations {
                assert!(it.error <= last);
                last = it.error;
            }
        }
        assert!(
            b.iterations.len() < a.iterations.len(),
            "{kind:?}: {} iterations with the search, {} without",
            b.iterations.len(),
            a.iterations.len()
        );
    }
}

/// Rosenbrock's valley is slow going: with a stall rule, LM gives up there, after the first two
/// steps in a row that each lowered the error by less than half while it stayed above the
/// bound, and its iterates until then are the full solve's.
#[test]
fn a_stall_rule_gives_up_in_a_slow_valley() {
    let (g, v, params) = rosenbrock();
    let full = LevenbergMarquardt::new(params.clone()).optimize(&g, v.clone()).unwrap();
    let stall = Stall { above: 1e-3, relative_tol: 0.5, steps: 2 };
    let stalled = LevenbergMarquardt::new(params.clone().with_stall(stall)).optimize(&g, v.clone()).unwrap();
    assert_eq!(stalled.status, Status::Stalled);
    assert!(!stalled.status.converged());
    let n = stalled.iterations.len();
    assert!(n < full.iterations.len(), "{n} of {} iterations", full.iterations.len());
    assert_eq!(stalled.iterations[..], full.iterations[..n], "the same iterates until the stall");
    let errors: Vec<f64> =
        std::iter::once(full.initial_error).chain(full.iterations.iter().map(|i| i.error)).collect();
    let slow = |k: usize| errors[k] > 1e-3 && errors[k - 1] - errors[k] < 0.5 * errors[k - 1];
    assert!(n >= 2 && slow(n) && slow(n - 1), "the last two steps were slow");
    assert!((2..n).all(|k| !(slow(k) && slow(k - 1))), "no two slow steps in a row before");
    // No step of the full solve is slow above an error bound of 1e3: the same solve.
    let loose = Stall { above: 1e3, relative_tol: 0.5, steps: 2 };
    let same = LevenbergMarquardt::new(params.clone().with_stall(loose)).optimize(&g, v.clone()).unwrap();
    assert_eq!(same.iterations, full.iterations);
    for bad in [
        Stall { above: f64::NAN, relative_tol: 0.5, steps: 2 },
        Stall { above: 1.0, relative_tol: 1.0, steps: 2 },
        Stall { above: 1.0, relative_tol: 0.5, steps: 0 },
    ] {
        assert!(matches!(
            LevenbergMarquardt::new(params.clone().with_stall(bad)).optimize(&g, v.clone()),
            Err(FactorGraphError::InvalidParameter(m)) if m.contains("stall")
        ));
    }
}

/// Both back ends, GN and LM, reach the known minimum; the two back ends give the same iterates.
#[test]
fn back_ends_agree_iterate_by_iterate() {
    let (g, init, truth) = range_network();
    for gn in [false, true] {
        let mut runs = Vec::new();
        for solver in [LinearSolverKind::Elimination, LinearSolverKind::SparseCholesky] {
            let params = LmParams::tight().with_linear_solver(solver);
            let r = if gn {
                GaussNewton::new(params).optimize(&g, init.clone()).unwrap()
            } else {
                LevenbergMarquardt::new(params).optimize(&g, init.clone()).unwrap()
            };
            assert!(r.status.converged(), "{:?}", r.status);
            assert!(r.final_error < 1e-16, "final error {}", r.final_error);
            for i in 0..16u64 {
                let a: &P2 = r.values.get(p(i)).unwrap();
                let b: &P2 = truth.get(p(i)).unwrap();
                assert!((a - b).norm() < 1e-8);
            }
            runs.push(r);
        }
        assert_eq!(runs[0].iterations.len(), runs[1].iterations.len());
        for (a, b) in runs[0].iterations.iter().zip(&runs[1].iterations) {
            // Relative 1e-9, with an absolute floor of 1e-20 once the error reaches round-off
            // (residuals ~1e-9 m on coordinates ~6 m: the two solvers' last digits differ).
            assert!((a.error - b.error).abs() <= 1e-9 * a.error + 1e-20, "{} vs {}", a.error, b.error);
            // Steps: relative 1e-9 plus an absolute floor of 1e-15 (round-off on coordinates ~6).
            assert!((a.step_norm - b.step_norm).abs() <= 1e-9 * a.step_norm + 1e-15);
        }
    }
}

/// A Cauchy kernel lets the inliers win against one wild prior; without it, the point is pulled.
#[test]
fn robust_kernel_rejects_an_outlier() {
    let mut g = NonlinearFactorGraph::new();
    let cauchy = NoiseModel::isotropic(2, 0.1).unwrap().with_robust(RobustKernel::Cauchy { k: 1.0 }).unwrap();
    for z in [P2::new(1.0, 1.0), P2::new(1.01, 0.99), P2::new(0.99, 1.0), P2::new(8.0, -5.0)] {
        g.add(VectorPrior::new(p(0), z, cauchy.clone()));
    }
    let mut v = Values::new();
    v.insert(p(0), P2::new(0.9, 0.9));
    let r = LevenbergMarquardt::new(LmParams::tight()).optimize(&g, v).unwrap();
    let x: &P2 = r.values.get(p(0)).unwrap();
    assert!((x - P2::new(1.0, 1.0)).norm() < 0.02, "{x}");
}

#[test]
fn optimiser_input_errors() {
    let (g, init, _) = range_network();
    let mut missing = init.clone();
    missing.remove(p(5));
    assert_eq!(
        LevenbergMarquardt::default().optimize(&g, missing).unwrap_err(),
        FactorGraphError::KeyNotFound(p(5))
    );
    let mut nan = init.clone();
    nan.insert(p(2), P2::new(f64::NAN, 0.0));
    assert!(matches!(
        LevenbergMarquardt::default().optimize(&g, nan),
        Err(FactorGraphError::NonFinite { .. })
    ));
    let mut wrong = init.clone();
    wrong.insert(p(1), 3.0f64);
    assert!(matches!(
        LevenbergMarquardt::default().optimize(&g, wrong),
        Err(FactorGraphError::WrongType { .. })
    ));
    let bad = LmParams { lambda_factor: 0.5, ..LmParams::default() };
    assert!(matches!(
        LevenbergMarquardt::new(bad).optimize(&g, init.clone()),
        Err(FactorGraphError::InvalidParameter(_))
    ));
    // Gauge freedom: ranges only, no prior. Gauss-Newton reports it; sparse Cholesky too.
    let mut free = NonlinearFactorGraph::new();
    for f in [(0u64, 1u64, 2.0), (1, 2, 2.0), (0, 2, 2.0)] {
        free.add(Range { keys: [p(f.0), p(f.1)], z: f.2, noise: NoiseModel::unit(1).unwrap() });
    }
    let mut v = Values::new();
    v.insert(p(0), P2::new(0.0, 0.0));
    v.insert(p(1), P2::new(2.1, 0.0));
    v.insert(p(2), P2::new(1.0, 1.6));
    assert!(matches!(
        GaussNewton::default().optimize(&free, v.clone()),
        Err(FactorGraphError::RankDeficient { .. })
    ));
    let sparse = LmParams::default().with_linear_solver(LinearSolverKind::SparseCholesky);
    assert!(matches!(GaussNewton::new(sparse).optimize(&free, v), Err(FactorGraphError::SparseCholesky(_))));
}

/// A point seen by 12 inliers around the origin and 8 mutually consistent outliers around
/// (5, 5), started at the outliers. Cauchy, a redescending kernel, stays in the outliers' basin;
/// graduated non-convexity starts convex (the weighted mean, nearer the inliers) and ends at
/// the inliers' mean.
#[test]
fn gnc_escapes_the_basin_a_redescending_kernel_is_stuck_in() {
    use factorgraph::{GncParams, optimize_gnc};
    let key = Key::symbol('p', 0);
    let mut points = Vec::new();
    for i in 0..12 {
        let a = i as f64;
        points.push(P2::new(0.05 * a.sin(), 0.05 * a.cos()));
    }
    for i in 0..8 {
        let a = i as f64;
        points.push(P2::new(5.0 + 0.05 * a.cos(), 5.0 + 0.05 * a.sin()));
    }
    let build = |kernel: Option<RobustKernel>| -> factorgraph::Result<NonlinearFactorGraph> {
        let mut g = NonlinearFactorGraph::new();
        for z in &points {
            let mut noise = NoiseModel::isotropic(2, 0.1)?;
            if let Some(k) = kernel {
                noise = noise.with_robust(k)?;
            }
            g.add(VectorPrior::new(key, *z, noise));
        }
        Ok(g)
    };
    let mut start = Values::new();
    start.insert(key, P2::new(5.0, 5.0));
    let inlier_mean = points[..12].iter().sum::<P2>() / 12.0;

    let cauchy = build(Some(RobustKernel::Cauchy { k: 1.0 })).unwrap();
    let stuck = LevenbergMarquardt::new(LmParams::tight()).optimize(&cauchy, start.clone()).unwrap();
    let p: &P2 = stuck.values.get(key).unwrap();
    assert!((p - P2::new(5.0, 5.0)).norm() < 0.1, "Cauchy stays with the outliers: {p}");

    let (graph, report) =
        optimize_gnc(|k| build(Some(k)), start, &std::collections::BTreeSet::new(), &GncParams::default())
            .unwrap();
    let p: &P2 = report.report.values.get(key).unwrap();
    // Geman-McClure down-weights the inliers' tails a little too, so the optimum is a weighted
    // inlier mean: within the inliers' 0.05 spread of their plain mean, far from the outliers.
    assert!((p - inlier_mean).norm() < 0.01, "GNC ends at the inliers: {p} vs {inlier_mean}");
    assert!(report.mus.len() > 5 && report.mus[0] > report.mus[1] && *report.mus.last().unwrap() == 1.0);
    assert!(report.report.status.converged());
    // The returned graph is the μ = 1 Geman-McClure graph: each outlier's loss is saturated at
    // k²/2 = 4.5, each inlier (at most 0.5σ off) adds below ½·0.5².
    let e = graph.error(&report.report.values).unwrap();
    assert!(e > 8.0 * 4.4 && e < 8.0 * 4.5 + 12.0 * 0.125, "{e}");
}

/// Relinearising into the previous linear graph (its storage reused) gives exactly what a fresh
/// linearisation gives, also when fixing a key drops a factor and changes the shapes.
#[test]
fn linearize_into_reuses_storage_and_equals_a_fresh_linearisation() {
    use factorgraph::GaussianFactorGraph;
    use std::collections::BTreeSet;
    let (graph, start) = factorgraph::testing::fixtures::point_chain(60, 4);
    let mut other = Values::new();
    for (i, k) in start.keys().enumerate() {
        other.insert(k, start.get::<P2>(k).unwrap() + P2::new(0.01 * i as f64, -0.02));
    }
    let none = BTreeSet::new();
    let first_fixed: BTreeSet<Key> = [Key::symbol('p', 0)].into();
    let mut out = GaussianFactorGraph::new();
    for (values, fixed) in [(&start, &none), (&other, &none), (&other, &first_fixed), (&start, &none)] {
        graph.linearize_into(values, fixed, &mut out).unwrap();
        let fresh = graph.linearize(values, fixed).unwrap();
        assert_eq!(out.factors(), fresh.factors());
    }
}

/// `Values::retract_from` rewrites a candidate in place to what `retract` gives, and falls back
/// to a fresh retraction when the candidate's keys or types differ.
#[test]
fn retract_from_equals_retract() {
    let (_, start) = factorgraph::testing::fixtures::point_chain(10, 2);
    let delta: factorgraph::VectorValues =
        start.keys().step_by(2).enumerate().map(|(i, k)| (k, vec![0.1 * i as f64, -0.3])).collect();
    let expected = start.retract(&delta).unwrap();
    let same = |a: &Values, b: &Values| {
        a.len() == b.len() && a.keys().all(|k| a.get::<P2>(k).unwrap() == b.get::<P2>(k).unwrap())
    };
    // Same keys and types: rewritten in place.
    let mut candidate = start.clone();
    candidate.retract_from(&start, &delta).unwrap();
    assert!(same(&candidate, &expected));
    // Other keys, or another type under a key: a fresh retraction.
    let mut other = Values::new();
    other.insert(Key::symbol('q', 0), P2::zeros());
    other.retract_from(&start, &delta).unwrap();
    assert!(same(&other, &expected));
    let mut typed = start.clone();
    typed.insert(start.keys().next().unwrap(), nalgebra::Vector3::<f64>::zeros());
    typed.retract_from(&start, &delta).unwrap();
    assert!(same(&typed, &expected));
    // A key without a value, or a tangent vector of the wrong length, is refused by name.
    let mut candidate = start.clone();
    let stranger: factorgraph::VectorValues = [(Key::symbol('q', 7), vec![0.0, 0.0])].into_iter().collect();
    let err = candidate.retract_from(&start, &stranger).unwrap_err();
    assert!(matches!(err, FactorGraphError::KeyNotFound(k) if k == Key::symbol('q', 7)), "{err}");
    let first = start.keys().next().unwrap();
    let short: factorgraph::VectorValues = [(first, vec![0.0])].into_iter().collect();
    let err = candidate.retract_from(&start, &short).unwrap_err();
    assert!(
        matches!(err, FactorGraphError::DimensionMismatch { key, expected: 2, found: 1 } if key == first),
        "{err}"
    );
}

/// A workspace kept across solves of one structure gives the same bits as fresh solves, makes
/// the sparse Cholesky's symbolic factorisation once, and serves the other back end after it.
#[test]
fn a_workspace_serves_solves_of_one_structure() {
    let (g, init, _) = range_network();
    let wobbled = |s: f64| {
        let mut v = init.clone();
        for i in 0..16u64 {
            let x: P2 = *init.get(p(i)).unwrap();
            v.insert(p(i), x + P2::new(s * (i % 3) as f64, -s * (i % 2) as f64));
        }
        v
    };
    let sparse = LmParams::tight().with_linear_solver(LinearSolverKind::SparseCholesky);
    let mut workspace = factorgraph::Workspace::new();
    for s in [0.0, 0.05, -0.03] {
        let fresh = LevenbergMarquardt::new(sparse.clone()).optimize(&g, wobbled(s)).unwrap();
        let kept = LevenbergMarquardt::new(sparse.clone())
            .optimize_in(&g, wobbled(s), &Default::default(), &mut workspace)
            .unwrap();
        assert_eq!(fresh.iterations, kept.iterations);
        for i in 0..16u64 {
            assert_eq!(fresh.values.get::<P2>(p(i)).unwrap(), kept.values.get::<P2>(p(i)).unwrap());
        }
        let stepped = GaussNewton::new(sparse.clone())
            .optimize_in(&g, wobbled(s), &Default::default(), &mut workspace)
            .unwrap();
        assert!(stepped.status.converged());
    }
    assert_eq!(workspace.symbolic_builds(), 1);
    let eliminated = LmParams::tight().with_linear_solver(LinearSolverKind::Elimination);
    let other = LevenbergMarquardt::new(eliminated.clone())
        .optimize_in(&g, init.clone(), &Default::default(), &mut workspace)
        .unwrap();
    let fresh = LevenbergMarquardt::new(eliminated).optimize(&g, init.clone()).unwrap();
    assert_eq!(fresh.iterations, other.iterations);
    assert_eq!(workspace.symbolic_builds(), 0, "the elimination back end replaced the sparse one");
}
