//! Hard equality constraints `c(x) = 0` and the constrained factor graph.

use crate::error::{Result, SqpError};
use factorgraph::{Key, NonlinearFactorGraph, Values};
use nalgebra::{DMatrix, DVector};
use std::collections::BTreeSet;

/// A vector equality constraint `c(x) = 0` on a few variables. Not a probability: it holds
/// exactly at a feasible point (e.g. the frame-of-reference constraint `T ⊕ l − l^r = 0`).
pub trait Constraint: Send + Sync {
    /// The variables, in the order of the Jacobians.
    fn keys(&self) -> &[Key];
    /// Number of scalar constraints.
    fn dim(&self) -> usize;
    /// `c(x)` and, if asked, `∂c/∂x_k` for each key (perturbing through `retract`).
    ///
    /// # Errors
    /// Missing or mistyped values.
    fn evaluate(
        &self,
        values: &Values,
        jacobians: bool,
    ) -> factorgraph::Result<(DVector<f64>, Vec<DMatrix<f64>>)>;
}

/// Soft (probabilistic) factors plus hard constraints over one set of variables, some held fixed.
#[derive(Default)]
pub struct ConstrainedFactorGraph {
    /// The probabilistic factors: the objective `f(x) = Σ ‖W r‖²`.
    pub soft: NonlinearFactorGraph,
    /// The constraints `c_i(x) = 0`.
    pub constraints: Vec<Box<dyn Constraint>>,
    /// Keys held at their initial values.
    pub fixed: BTreeSet<Key>,
}

impl std::fmt::Debug for ConstrainedFactorGraph {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "ConstrainedFactorGraph({} soft, {} constraints, {} fixed)",
            self.soft.len(),
            self.constraints.len(),
            self.fixed.len()
        )
    }
}

impl ConstrainedFactorGraph {
    /// Empty.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a constraint.
    pub fn add_constraint<C: Constraint + 'static>(&mut self, c: C) {
        self.constraints.push(Box::new(c));
    }

    /// Every key of the soft factors and the constraints.
    pub fn keys(&self) -> BTreeSet<Key> {
        let mut k = self.soft.keys();
        for c in &self.constraints {
            k.extend(c.keys().iter().copied());
        }
        k
    }

    /// `‖c(x)‖_∞` over all constraints.
    ///
    /// # Errors
    /// As [`Constraint::evaluate`]; [`SqpError::NonFinite`].
    pub fn constraint_violation(&self, values: &Values) -> Result<f64> {
        let mut m = 0.0f64;
        for (i, c) in self.constraints.iter().enumerate() {
            let (v, _) = c.evaluate(values, false)?;
            if v.iter().any(|x| !x.is_finite()) {
                return Err(SqpError::NonFinite { what: format!("constraint {i}") });
            }
            m = m.max(v.amax());
        }
        Ok(m)
    }
}

/// A constraint seen as a factor with residual `c(x)` and unit noise, so that
/// `factorgraph::testing::assert_jacobians_match` checks constraint Jacobians too.
pub struct ConstraintAsFactor<'a> {
    constraint: &'a dyn Constraint,
    noise: factorgraph::NoiseModel,
}

impl<'a> ConstraintAsFactor<'a> {
    /// Wraps `constraint`.
    ///
    /// # Errors
    /// If the constraint has dimension 0.
    pub fn new(constraint: &'a dyn Constraint) -> Result<Self> {
        Ok(ConstraintAsFactor { constraint, noise: factorgraph::NoiseModel::unit(constraint.dim())? })
    }
}

impl factorgraph::Factor for ConstraintAsFactor<'_> {
    fn keys(&self) -> &[Key] {
        self.constraint.keys()
    }
    fn noise_model(&self) -> &factorgraph::NoiseModel {
        &self.noise
    }
    fn evaluate(&self, values: &Values, jacobians: bool) -> factorgraph::Result<factorgraph::Evaluation> {
        let (residual, jacobians) = self.constraint.evaluate(values, jacobians)?;
        Ok(factorgraph::Evaluation { residual, jacobians })
    }
}
