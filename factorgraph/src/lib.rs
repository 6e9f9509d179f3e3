//! Factor graphs on manifolds, solved by variable elimination (square-root SAM).
//!
//! The problem is nonlinear least squares over variables `x` on manifolds:
//!
//! ```text
//!   x* = argmin_x  Σ_i ρ_i( ‖W_i (h_i(x) ⊖ z_i)‖ )        (ρ(e) = e²/2 without a robust kernel)
//! ```
//!
//! At each iterate the factors are linearised into a [`GaussianFactorGraph`] `‖A δ − b‖²`, which
//! variable elimination turns into a [`BayesNet`] `R δ = d` (QR per variable) and solves by
//! back-substitution. Three operations of the paper (Cunningham, Paluri, Dellaert, "Fully
//! Distributed SLAM using Constrained Factor Graphs") live here:
//!
//! * elimination with QR ([`elimination::eliminate_sequential`]; an [`EliminationPlan`] keeps
//!   the symbolic part for graphs of one structure, as Levenberg-Marquardt's iterations are);
//! * *partial* elimination ([`elimination::eliminate_partial`]): eliminating a set of variables
//!   leaves factors that are the exact joint density on the others, combined into one dense
//!   `(R, d)` by [`GaussianFactorGraph::to_dense_factor`];
//! * *direct elimination* of hard rows (noise sigma 0, [`NoiseModel::constrained_mixed`]): a
//!   variable is solved exactly from its constraint rows and substituted, rather than QR'd.
//!
//! Modules: [`key`] (symbols), [`manifold`] and [`values`] (variables), [`noise`] (whitening,
//! hard rows, robust kernels), [`factor`] (nonlinear factors), [`linear`] (Jacobian factors,
//! conditionals, Bayes nets), [`ordering`] (AMD), [`elimination`], [`sparse`] (sparse Cholesky
//! back end), [`optimize`] (Gauss-Newton, Levenberg-Marquardt), [`components`] (connected
//! parts), and, with the `testing` feature, `testing` (numerical Jacobians, manifold laws,
//! fixtures for other crates' tests).
//!
//! # Example
//! A point `p` with a prior at (0, 0) and a measured offset to a second point `q`; optimise,
//! then partially eliminate `p` to get the density on `q` alone.
//! ```
//! use factorgraph::prelude::*;
//! use nalgebra::{Matrix2, Vector2};
//!
//! /// `q − p = z`: a typed factor ([`residual`]) writes only its residual and Jacobians.
//! struct Offset { keys: [Key; 2], z: Vector2<f64>, noise: NoiseModel }
//! impl Residual for Offset {
//!     type Variables = (Vector2<f64>, Vector2<f64>);
//!     fn keys(&self) -> &[Key] { &self.keys }
//!     fn noise_model(&self) -> &NoiseModel { &self.noise }
//!     fn residual(&self, (p, q): (&Vector2<f64>, &Vector2<f64>), out: &mut Out<'_>) -> factorgraph::Result<()> {
//!         out.residual(&(q - p - self.z));
//!         out.jacobian(0, &-Matrix2::identity());
//!         out.jacobian(1, &Matrix2::identity());
//!         Ok(())
//!     }
//! }
//! /// `p = z`.
//! struct Prior { keys: [Key; 1], z: Vector2<f64>, noise: NoiseModel }
//! impl Residual for Prior {
//!     type Variables = (Vector2<f64>,);
//!     fn keys(&self) -> &[Key] { &self.keys }
//!     fn noise_model(&self) -> &NoiseModel { &self.noise }
//!     fn residual(&self, (p,): (&Vector2<f64>,), out: &mut Out<'_>) -> factorgraph::Result<()> {
//!         out.residual(&(p - self.z));
//!         out.jacobian(0, &Matrix2::identity());
//!         Ok(())
//!     }
//! }
//!
//! let (p, q) = (Key::symbol('p', 0), Key::symbol('q', 0));
//! let mut graph = NonlinearFactorGraph::new();
//! graph.add(Prior { keys: [p], z: Vector2::zeros(), noise: NoiseModel::isotropic(2, 0.1)? });
//! graph.add(Offset { keys: [p, q], z: Vector2::new(1.0, 2.0), noise: NoiseModel::isotropic(2, 0.2)? });
//! let mut initial = Values::new();
//! initial.insert(p, Vector2::new(0.3, -0.1));
//! initial.insert(q, Vector2::new(0.0, 0.0));
//!
//! let report = LevenbergMarquardt::new(LmParams::default()).optimize(&graph, initial)?;
//! assert!(report.final_error() < 1e-12);
//! let q_hat: &Vector2<f64> = report.values.get(q)?;
//! assert!((q_hat - Vector2::new(1.0, 2.0)).norm() < 1e-9);
//!
//! // Marginalise p: the density left on q has covariance 0.1² + 0.2² per axis.
//! let linear = graph.linearize(&report.values, &Default::default())?;
//! let (_bayes_net, rest) = eliminate_partial(&linear, &[p])?;
//! let dense = rest.to_dense_factor(&[q])?;
//! let cov = dense.covariance();
//! assert!((cov[(0, 0)] - 0.05).abs() < 1e-12);
//! # Ok::<(), factorgraph::FactorGraphError>(())
//! ```
#![warn(missing_docs)]

pub mod components;
pub mod elimination;
pub mod error;
pub mod factor;
pub mod gnc;
pub mod key;
pub mod linalg;
pub mod linear;
pub mod manifold;
pub mod noise;
pub mod optimize;
pub mod ordering;
pub mod residual;
pub mod sparse;
#[cfg(any(test, feature = "testing"))]
pub mod testing;
mod threads;
pub mod values;

pub use elimination::{
    DenseFactor, EliminationPlan, FrontFactorization, eliminate, eliminate_partial, eliminate_sequential,
    marginal_covariance,
};
pub use error::{FactorGraphError, Result};
pub use factor::{Evaluation, Factor, LinearizedFactor, NonlinearFactorGraph};
pub use gnc::{GncParams, GncReport, optimize_gnc};
pub use key::{Key, L, X};
pub use linear::{BayesNet, GaussianConditional, GaussianFactorGraph, JacobianFactor};
pub use manifold::{Manifold, Variable};
pub use noise::{NoiseModel, RobustKernel};
pub use optimize::{
    GaussNewton, IterationRecord, LevenbergMarquardt, LinearSolverKind, LmParams, OptimizationReport, Stall,
    Status, Workspace,
};
pub use ordering::Ordering;
pub use residual::{Out, Residual};
pub use threads::{on_this_thread, set_threads, threads};
pub use values::{Values, VectorValues};

/// The traits and types most users need: `use factorgraph::prelude::*;`.
pub mod prelude {
    pub use crate::{
        Evaluation, Factor, GaussianFactorGraph, JacobianFactor, Key, LevenbergMarquardt, LmParams, Manifold,
        NoiseModel, NonlinearFactorGraph, Ordering, Out, Residual, Values, VectorValues, eliminate_partial,
        eliminate_sequential,
    };
}
