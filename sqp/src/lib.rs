//! Constrained factor graphs (the paper's section III) solved by Sequential Quadratic
//! Programming, with the QP subproblems solved by variable elimination in which the constraints
//! are eliminated *directly*.
//!
//! # The problem
//! ```text
//!   min_x  f(x) = Σ_i ‖W_i (h_i(x) ⊖ z_i)‖²     subject to   c(x) = 0
//! ```
//! with soft (probabilistic) factors in `f` and hard equality constraints `c` (paper, eq. 5-6:
//! Lagrangian `L(x, λ) = f(x) + λᵀc(x)`; we write `+λ`, the paper `−λ`, which only flips λ's sign).
//!
//! # The SQP iteration
//! At iterate `x_k` the soft factors are linearised to `‖A d − b‖²` (`A = W J`, `b = −W r`), so
//! that the Gauss-Newton Hessian of the objective is `2AᵀA` (paper, eq. 13) and its gradient
//! `∇f = −2Aᵀb`; the constraints are linearised to `C d = −c(x_k)` (eq. 10). The QP subproblem
//! (eq. 11) is
//! ```text
//!   min_d ‖A d − b‖² (+ μ_d ‖d‖²)   s.t.   C d = −c(x_k)
//! ```
//! whose KKT conditions `2Aᵀ(A d − b) + Cᵀλ = 0` give the multipliers (eq. 12-14 with the
//! Gauss-Newton Hessian of the Lagrangian, whose constraint-curvature term `Σ λ_i ∇²c_i` is
//! dropped as the paper's eq. 13 does). The default back end ([`QpBackend::DirectElimination`])
//! puts `C d = −c` into `factorgraph`'s elimination as hard rows, which are eliminated exactly by
//! substitution (the paper's "direct elimination"), then recovers `λ` by least squares from the
//! KKT condition. [`QpBackend::ExplicitSubstitution`] eliminates the constraints directly too,
//! but up front: each constraint that gives one variable explicitly (the frame constraints give
//! the robots' copies) is substituted into the objective, and the reduced least squares is solved
//! by sparse Cholesky. [`QpBackend::Clarabel`] and [`QpBackend::DenseKkt`] solve the same QP as
//! cross-checks.
//!
//! **Globalisation.** The step is taken along `d` with a backtracking (Armijo) line search on the
//! l1 exact penalty merit `φ(x) = f(x) + μ‖c(x)‖₁`, with `μ ≥ 1.5 ‖λ‖_∞` raised from the QP's
//! multipliers. The l1 merit is exact (a KKT point of the problem is a minimiser of `φ` for
//! `μ > ‖λ*‖_∞`), needs no multiplier estimate in the merit itself, and its directional derivative
//! along the QP step, `∇fᵀd − μ‖c‖₁`, is negative whenever the QP Hessian is positive definite, so
//! a descent step always exists. When the line search fails, Levenberg-Marquardt damping `μ_d` is
//! added to the QP objective and raised tenfold until a step is accepted; it decays after full
//! steps. Near the solution the merit's change falls below its round-off, which the penalty term
//! dominates (`μ` times the round-off of every constraint); between points feasible to
//! `feasibility_tol`, a full step is then accepted when the objective's predicted and actual
//! changes are within the objective's own round-off, so the iteration goes on to the last digits
//! instead of stalling.
//!
//! **Stopping.** Converged when `‖c(x)‖_∞ ≤ feasibility_tol` and the KKT stationarity
//! `‖∇f + J_cᵀλ‖_∞ ≤ stationarity_tol · max(1, ‖∇f‖_∞)`, with `λ` the least-squares multipliers at
//! `x`; or when a feasible iterate's step falls below `step_tol`; else at the iteration cap.
//!
//! # Example
//! A point constrained to the unit circle `c = x² + y² − 1`, pulled towards (1.2, 0) with sigma
//! 0.1: the solution is (1, 0) with `∇f = 2·100·(1 − 1.2, 0) = (−40, 0)`, `∇c = (2, 0)`, so
//! `∇f + λ∇c = 0` gives λ = 20.
//!
//! Convergence is linear here, not quadratic: the Gauss-Newton Hessian leaves out the constraint
//! curvature `λ∇²c = 40 I` next to `∇²f = 200 I`, so the error shrinks by about 40/200 per
//! iteration. That ratio is small when the constraint forces are small next to the measurement
//! information, as for the frame-of-reference constraints of the map merge.
//! ```
//! use factorgraph::{Key, NoiseModel, Out, Residual, Values};
//! use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
//! use sqp::{Constraint, ConstrainedFactorGraph, Sqp, SqpParams};
//!
//! struct Pull { keys: [Key; 1], noise: NoiseModel }
//! impl Residual for Pull {
//!     type Variables = (Vector2<f64>,);
//!     fn keys(&self) -> &[Key] { &self.keys }
//!     fn noise_model(&self) -> &NoiseModel { &self.noise }
//!     fn residual(&self, (p,): (&Vector2<f64>,), out: &mut Out<'_>) -> factorgraph::Result<()> {
//!         out.residual(&(p - Vector2::new(1.2, 0.0)));
//!         out.jacobian(0, &Matrix2::identity());
//!         Ok(())
//!     }
//! }
//! struct Circle { keys: [Key; 1] }
//! impl Constraint for Circle {
//!     fn keys(&self) -> &[Key] { &self.keys }
//!     fn dim(&self) -> usize { 1 }
//!     fn evaluate(&self, v: &Values, jac: bool) -> factorgraph::Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
//!         let p: &Vector2<f64> = v.get(self.keys[0])?;
//!         let c = DVector::from_vec(vec![p.norm_squared() - 1.0]);
//!         Ok((c, if jac { vec![DMatrix::from_row_slice(1, 2, &[2.0 * p.x, 2.0 * p.y])] } else { vec![] }))
//!     }
//! }
//! let k = Key::symbol('p', 0);
//! let mut problem = ConstrainedFactorGraph::new();
//! problem.soft.add(Pull { keys: [k], noise: NoiseModel::isotropic(2, 0.1)? });
//! problem.add_constraint(Circle { keys: [k] });
//! let mut initial = Values::new();
//! initial.insert(k, Vector2::new(0.3, 0.8));
//! let report = Sqp::new(SqpParams::default()).optimize(&problem, initial)?;
//! assert!(report.status.converged());
//! let p: &Vector2<f64> = report.values.get(k)?;
//! assert!((p - Vector2::new(1.0, 0.0)).norm() < 1e-8);
//! assert!((report.multipliers[0][0] - 20.0).abs() < 1e-6);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod constraint;
pub mod error;
#[cfg(any(test, feature = "testing"))]
pub mod fixtures;
pub mod qp;
pub mod solver;

pub use constraint::{ConstrainedFactorGraph, Constraint, ConstraintAsFactor};
pub use error::{Result, SqpError};
pub use qp::{ClarabelQp, DenseKkt, DirectElimination, QpBackend, QpProblem, QpSolution, QpSolver};
pub use solver::{Sqp, SqpIteration, SqpParams, SqpReport, SqpStatus};
