//! Cross-solver consistency: direct elimination, Clarabel and a dense KKT solve agree on every
//! QP and on the final SQP solutions and multipliers; both satisfy the KKT conditions.
//!
//! Tolerances: Clarabel runs with gap and feasibility tolerances 1e-12 (interior point, with
//! iterative refinement), so on these well-conditioned problems its step agrees with the
//! elimination's to about 1e-10; we assert 1e-7 relative (to max(1, ‖·‖_∞)) on steps and 1e-6
//! on multipliers, whose recovery (from `(C Cᵀ) λ = −C g`) squares the condition of `C`.
#![allow(clippy::unwrap_used, missing_docs)]

use factorgraph::testing::fixtures::VectorPrior;
use factorgraph::{FactorGraphError, JacobianFactor, Key, NoiseModel, Values, VectorValues};
use faer::Mat;
use nalgebra::{DMatrix, DVector, Vector2, Vector3};
use sqp::fixtures::{base_key, landmark_key, merge_problem, random_qp};
use sqp::{
    ConstrainedFactorGraph, Constraint, QpBackend, QpProblem, QpSolution, Sqp, SqpError, SqpParams, SqpStatus,
};

fn rel_step_diff(a: &VectorValues, b: &VectorValues) -> f64 {
    let scale = a.norm_inf().max(1.0);
    a.iter()
        .map(|(k, x)| x.iter().zip(b.get(k).unwrap()).fold(0.0f64, |m, (p, q)| m.max((p - q).abs())))
        .fold(0.0, f64::max)
        / scale
}

fn rel_multiplier_diff(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let scale = a.iter().flatten().fold(1.0f64, |m, v| m.max(v.abs()));
    a.iter().flatten().zip(b.iter().flatten()).fold(0.0f64, |m, (p, q)| m.max((p - q).abs())) / scale
}

fn solve_all(qp: &QpProblem) -> Vec<QpSolution> {
    [QpBackend::DirectElimination, QpBackend::Clarabel, QpBackend::DenseKkt, QpBackend::ExplicitSubstitution]
        .iter()
        .map(|b| b.solver().solve(qp).unwrap())
        .collect()
}

fn assert_agree(qp: &QpProblem, sols: &[QpSolution]) {
    for s in sols {
        assert!(qp.constraint_residual(&s.step) < 1e-9, "feasibility {}", qp.constraint_residual(&s.step));
        let g = qp.objective.gradient(&VectorValues::new()).norm_inf().max(1.0);
        assert!(qp.kkt_residual(s) < 1e-7 * g, "stationarity {}", qp.kkt_residual(s));
    }
    for other in &sols[1..] {
        let ds = rel_step_diff(&sols[0].step, &other.step);
        let dl = rel_multiplier_diff(&sols[0].multipliers, &other.multipliers);
        assert!(ds < 1e-7, "step differs by {ds:e}");
        assert!(dl < 1e-6, "multipliers differ by {dl:e}");
    }
}

/// Random equality-constrained least squares of several sizes: all three back ends agree.
#[test]
fn random_constrained_least_squares_agree() {
    for (seed, n, p) in [(1, 3, 1), (2, 5, 4), (3, 10, 9), (4, 30, 25), (5, 60, 70), (6, 100, 150)] {
        let qp = random_qp(seed, n, p);
        let sols = solve_all(&qp);
        assert_agree(&qp, &sols);
        // Direct elimination satisfies the hard rows to round-off.
        assert!(qp.constraint_residual(&sols[0].step) < 1e-12);
    }
}

struct Circle {
    keys: [Key; 1],
}

impl Constraint for Circle {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn dim(&self) -> usize {
        1
    }
    fn evaluate(&self, v: &Values, jac: bool) -> factorgraph::Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let p: &Vector2<f64> = v.get(self.keys[0])?;
        Ok((
            DVector::from_vec(vec![p.norm_squared() - 1.0]),
            if jac { vec![DMatrix::from_row_slice(1, 2, &[2.0 * p.x, 2.0 * p.y])] } else { vec![] },
        ))
    }
}

fn circle_problem() -> (ConstrainedFactorGraph, Values) {
    let k = Key::symbol('p', 0);
    let mut g = ConstrainedFactorGraph::new();
    // Pull towards (1.2, 0) with sigma 0.1, constrained to the unit circle: x* = (1, 0), λ = 20.
    g.soft.add(VectorPrior::new(k, Vector2::new(1.2, 0.0), NoiseModel::isotropic(2, 0.1).unwrap()));
    g.add_constraint(Circle { keys: [k] });
    let mut v = Values::new();
    v.insert(k, Vector2::new(0.3, 0.8));
    (g, v)
}

/// Two planar poses (as plain 3-vectors) with priors, constrained to a fixed relative
/// transform `x2 = x1 ⊕ z` (`R(θ1) z_t + t1 − t2 = 0`, `θ1 + z_θ − θ2 = 0`). The priors agree
/// with the constraint, so the minimum is at the priors with zero multipliers.
struct RelativePose {
    keys: [Key; 2],
    z: Vector3<f64>,
}

impl Constraint for RelativePose {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn dim(&self) -> usize {
        3
    }
    fn evaluate(&self, v: &Values, jac: bool) -> factorgraph::Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let a: &Vector3<f64> = v.get(self.keys[0])?;
        let b: &Vector3<f64> = v.get(self.keys[1])?;
        let (s, c) = a.z.sin_cos();
        let rz = Vector2::new(c * self.z.x - s * self.z.y, s * self.z.x + c * self.z.y);
        let value = DVector::from_vec(vec![rz.x + a.x - b.x, rz.y + a.y - b.y, a.z + self.z.z - b.z]);
        let jacobians = if jac {
            vec![
                DMatrix::from_row_slice(3, 3, &[1.0, 0.0, -rz.y, 0.0, 1.0, rz.x, 0.0, 0.0, 1.0]),
                -DMatrix::identity(3, 3),
            ]
        } else {
            vec![]
        };
        Ok((value, jacobians))
    }
}

fn relative_pose_problem() -> (ConstrainedFactorGraph, Values, Vector3<f64>, Vector3<f64>) {
    let (a, b) = (Key::symbol('x', 1), Key::symbol('x', 2));
    let z = Vector3::new(2.0, 1.0, 0.7);
    let x1 = Vector3::<f64>::new(1.0, -1.0, 2.8);
    let (s, c) = x1.z.sin_cos();
    let x2 = Vector3::new(x1.x + c * z.x - s * z.y, x1.y + s * z.x + c * z.y, x1.z + z.z);
    let mut g = ConstrainedFactorGraph::new();
    g.soft.add(VectorPrior::new(a, x1, NoiseModel::from_sigmas(&[0.1, 0.1, 0.05]).unwrap()));
    g.soft.add(VectorPrior::new(b, x2, NoiseModel::from_sigmas(&[0.2, 0.2, 0.1]).unwrap()));
    g.add_constraint(RelativePose { keys: [a, b], z });
    let mut v = Values::new();
    v.insert(a, x1 + Vector3::new(0.5, -0.3, 0.4));
    v.insert(b, x2 + Vector3::new(-0.4, 0.6, -0.5));
    (g, v, x1, x2)
}

/// Runs SQP with every back end; checks every QP of the direct run against the other two,
/// and the final solutions and multipliers against each other.
fn cross_check(problem: &ConstrainedFactorGraph, initial: &Values) -> Vec<sqp::SqpReport> {
    let mut reports = Vec::new();
    for backend in [
        QpBackend::DirectElimination,
        QpBackend::Clarabel,
        QpBackend::DenseKkt,
        QpBackend::ExplicitSubstitution,
    ] {
        let sqp = Sqp::new(SqpParams::default().with_backend(backend)).with_trace();
        let r = sqp.optimize(problem, initial.clone()).unwrap();
        assert!(r.status.converged(), "{backend:?}: {:?}", r.status);
        assert!(r.constraint_violation < 1e-9, "{backend:?} violation {}", r.constraint_violation);
        reports.push(r);
    }
    for (qp, sol) in &reports[0].qp_trace {
        let mut all = vec![sol.clone()];
        all.push(QpBackend::Clarabel.solver().solve(qp).unwrap());
        all.push(QpBackend::DenseKkt.solver().solve(qp).unwrap());
        all.push(QpBackend::ExplicitSubstitution.solver().solve(qp).unwrap());
        assert_agree(qp, &all);
    }
    let keys: Vec<Key> = reports[0].values.keys().collect();
    for other in &reports[1..] {
        let d = reports[0].values.local(&other.values).unwrap();
        assert!(d.norm_inf() < 1e-7, "solutions differ by {:e}", d.norm_inf());
        assert!(rel_multiplier_diff(&reports[0].multipliers, &other.multipliers) < 1e-6);
        assert_eq!(keys.len(), other.values.len());
    }
    reports
}

#[test]
fn circle_has_the_known_constrained_minimum() {
    let (g, v) = circle_problem();
    let reports = cross_check(&g, &v);
    let r = &reports[0];
    assert_eq!(r.status, SqpStatus::Converged);
    let p: &Vector2<f64> = r.values.get(Key::symbol('p', 0)).unwrap();
    assert!((p - Vector2::new(1.0, 0.0)).norm() < 1e-9, "{p}");
    assert!((r.multipliers[0][0] - 20.0).abs() < 1e-6);
    // KKT: ∇f + J_cᵀλ = 0, scaled by ‖∇f‖ = 40.
    assert!(r.stationarity < 1e-8 * 40.0);
}

#[test]
fn relative_pose_constraint_reaches_the_priors() {
    let (g, v, x1, x2) = relative_pose_problem();
    let reports = cross_check(&g, &v);
    let r = &reports[0];
    let a: &Vector3<f64> = r.values.get(Key::symbol('x', 1)).unwrap();
    let b: &Vector3<f64> = r.values.get(Key::symbol('x', 2)).unwrap();
    assert!((a - x1).amax() < 1e-8 && (b - x2).amax() < 1e-8);
    assert!(r.multipliers[0].iter().all(|l| l.abs() < 1e-6));
}

/// The paper's Fig. 3c shape, 2 and 3 robots: every QP and the final map agree across back ends.
#[test]
fn merge_shaped_problem_agrees_across_back_ends() {
    for (seed, robots) in [(11, 2), (12, 3)] {
        let (g, v, truth) = merge_problem(seed, robots, 12, 8);
        let reports = cross_check(&g, &v);
        // The merged landmarks are near the truth (noise 0.05 per copy).
        for (j, t) in truth.iter().enumerate() {
            let l: &Vector2<f64> = reports[0].values.get(landmark_key(j)).unwrap();
            assert!((l - t).norm() < 0.5, "landmark {j}");
        }
        // The anchor's base frame did not move.
        let t0: &Vector3<f64> = reports[0].values.get(base_key(0)).unwrap();
        assert_eq!(*t0, Vector3::zeros());
    }
}

fn eye(d: usize) -> Mat<f64> {
    Mat::identity(d, d)
}

#[test]
fn qp_errors_are_reported() {
    let x = Key::symbol('x', 0);
    let y = Key::symbol('y', 0);
    let soft = JacobianFactor::new(vec![(x, eye(2))], vec![0.0, 0.0], vec![]).unwrap();
    let row = |a: f64, b: f64, e: f64| {
        JacobianFactor::new(
            vec![(x, Mat::from_fn(1, 2, |_, j| if j == 0 { a } else { b }))],
            vec![e],
            vec![true],
        )
        .unwrap()
    };
    // Inconsistent: x0 = 1 and 2 x0 = 3.
    let mut qp = QpProblem::default();
    qp.objective.add(soft.clone());
    qp.constraints = vec![row(1.0, 0.0, 1.0), row(2.0, 0.0, 3.0)];
    assert!(matches!(QpBackend::DirectElimination.solver().solve(&qp), Err(SqpError::Infeasible { .. })));
    assert!(matches!(
        QpBackend::Clarabel.solver().solve(&qp),
        Err(SqpError::Infeasible { .. } | SqpError::ClarabelStatus(_))
    ));
    assert!(matches!(QpBackend::DenseKkt.solver().solve(&qp), Err(SqpError::SingularKkt)));
    // Dependent (LICQ): x0 + x1 = 1, x0 = 0, and 2 x0 + 2 x1 = 2: the third depends on the first.
    qp.constraints = vec![row(1.0, 1.0, 1.0), row(1.0, 0.0, 0.0), row(2.0, 2.0, 2.0)];
    match QpBackend::DirectElimination.solver().solve(&qp) {
        Err(SqpError::DependentConstraints { constraints, .. }) => assert_eq!(constraints, vec![2]),
        other => panic!("expected DependentConstraints, got {other:?}"),
    }
    // Flat objective along a feasible direction: y appears only in a constraint fixing y[1].
    let mut y_only = QpProblem::default();
    y_only.objective.add(JacobianFactor::new(vec![(x, eye(2))], vec![0.0, 0.0], vec![]).unwrap());
    y_only.constraints = vec![
        JacobianFactor::new(vec![(y, Mat::from_fn(1, 2, |_, j| j as f64))], vec![0.0], vec![true]).unwrap(),
    ];
    assert!(matches!(
        QpBackend::DirectElimination.solver().solve(&y_only),
        Err(SqpError::Unconstrained { .. })
    ));
    // Non-finite values at the SQP entry.
    let (g, mut v) = circle_problem();
    v.insert(Key::symbol('p', 0), Vector2::new(f64::NAN, 0.0));
    assert!(matches!(Sqp::default().optimize(&g, v), Err(SqpError::NonFinite { .. })));
    // A missing value.
    let (g, _) = circle_problem();
    assert!(matches!(
        Sqp::default().optimize(&g, Values::new()),
        Err(SqpError::FactorGraph(FactorGraphError::KeyNotFound(_)))
    ));
    // Bad settings.
    let bad = SqpParams { armijo: 0.9, ..SqpParams::default() };
    let (g, v) = circle_problem();
    assert!(matches!(Sqp::new(bad).optimize(&g, v), Err(SqpError::InvalidParameter(_))));
}

/// Every constraint's analytic Jacobians against central differences (through the shared helper).
#[test]
fn constraint_jacobians_match_numerical_differentiation() {
    use factorgraph::testing::assert_jacobians_match;
    use sqp::ConstraintAsFactor;
    let (g, v) = circle_problem();
    for c in &g.constraints {
        assert_jacobians_match(&ConstraintAsFactor::new(c.as_ref()).unwrap(), &v, 1e-6, 1e-8);
    }
    let (g, v, _, _) = relative_pose_problem();
    for c in &g.constraints {
        assert_jacobians_match(&ConstraintAsFactor::new(c.as_ref()).unwrap(), &v, 1e-6, 1e-8);
    }
    let (g, v, _) = merge_problem(3, 3, 10, 6);
    for c in &g.constraints {
        assert_jacobians_match(&ConstraintAsFactor::new(c.as_ref()).unwrap(), &v, 1e-6, 1e-7);
    }
}

/// With every base frame held, the merge-shaped problem is linear-quadratic: one Gauss-Newton
/// step reaches SQP's converged solution, on every back end.
#[test]
fn one_gauss_newton_step_solves_a_linear_problem() {
    let (mut g, v, _) = merge_problem(13, 3, 12, 8);
    for r in 0..3 {
        g.fixed.insert(base_key(r));
    }
    let converged = Sqp::new(SqpParams::default()).optimize(&g, v.clone()).unwrap();
    for backend in [
        QpBackend::DirectElimination,
        QpBackend::Clarabel,
        QpBackend::DenseKkt,
        QpBackend::ExplicitSubstitution,
    ] {
        let step =
            Sqp::new(SqpParams::default().with_backend(backend)).gauss_newton_step(&g, v.clone()).unwrap();
        assert_eq!(step.status, SqpStatus::SingleStep);
        let d = step.values.local(&converged.values).unwrap().norm_inf();
        // Clarabel's interior point stops at its own tolerance (about 1e-8 relative).
        let tol = if backend == QpBackend::Clarabel { 1e-6 } else { 1e-10 };
        assert!(d < tol, "{backend:?}: {d:e}");
        assert!(step.constraint_violation < 1e-9, "{backend:?}: {}", step.constraint_violation);
    }
}

/// On the nonlinear problem the single step is the first QP of an SQP run from the same start,
/// taken in full.
#[test]
fn gauss_newton_step_is_the_first_full_qp_step() {
    let (g, v, _) = merge_problem(14, 3, 12, 8);
    let step = Sqp::new(SqpParams::default()).with_trace().gauss_newton_step(&g, v.clone()).unwrap();
    let run = Sqp::new(SqpParams::default()).with_trace().optimize(&g, v.clone()).unwrap();
    let (first, taken) = (&run.qp_trace[0].1.step, &step.qp_trace[0].1.step);
    assert!(rel_step_diff(first, taken) < 1e-12);
    let expected = v.retract(taken).unwrap();
    assert!(step.values.local(&expected).unwrap().norm_inf() == 0.0);
    assert_eq!(step.iterations.len(), 1);
    assert_eq!(step.iterations[0].step_length, 1.0);
}
