//! Typed factors: a factor author writes only the residual of the factor's variables, as their
//! own types, and its Jacobians (after GTSAM's `NoiseModelFactorN`).
//!
//! A type implementing [`Residual`] is a [`Factor`]: the blanket implementation fetches the
//! variables from [`Values`] by the factor's keys, checks their types, and hands the author
//! storage ([`Out`]) to write the residual and, when asked, one Jacobian per variable into.
//! [`Factor::evaluate_into`] reuses the caller's [`Evaluation`], so an evaluation allocates
//! nothing once its buffers have their sizes.
//!
//! ```
//! use factorgraph::prelude::*;
//! use factorgraph::residual::{Out, Residual};
//! use nalgebra::{Matrix2, Vector2};
//!
//! /// `q − p = z` between two points.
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
//!
//! let (p, q) = (Key::symbol('p', 0), Key::symbol('q', 0));
//! let f = Offset { keys: [p, q], z: Vector2::new(1.0, 2.0), noise: NoiseModel::isotropic(2, 0.5)? };
//! let mut values = Values::new();
//! values.insert(p, Vector2::new(0.0, 0.0));
//! values.insert(q, Vector2::new(1.0, 1.0));
//! let e = f.evaluate(&values, true)?;
//! assert_eq!(e.residual.as_slice(), &[0.0, -1.0]);
//! assert_eq!(f.error(&values)?, 0.5 * (1.0 / 0.25));
//! # Ok::<(), factorgraph::FactorGraphError>(())
//! ```

use crate::factor::{Evaluation, Factor};
use crate::manifold::Manifold;
use crate::noise::NoiseModel;
use crate::values::Values;
use crate::{FactorGraphError, Key, Result};
use nalgebra::{DMatrix, DVector, SMatrix};

/// A factor written as a residual of typed variables. Every implementor is a [`Factor`].
pub trait Residual: Send + Sync {
    /// The variables' types, in key order: `(A,)`, `(A, B)` or `(A, B, C)`.
    type Variables: Variables;
    /// The variables, in the order of [`Residual::Variables`].
    fn keys(&self) -> &[Key];
    /// The noise model (its dimension is the residual's).
    fn noise_model(&self) -> &NoiseModel;
    /// Writes the unwhitened residual `h(x) ⊖ z` into `out` and, if [`Out::wants_jacobians`],
    /// the Jacobian with respect to each variable's tangent space ([`Out::jacobian`]).
    ///
    /// # Errors
    /// A point where the residual is not defined (e.g. a bearing to a landmark on the pose).
    fn residual(&self, x: <Self::Variables as Variables>::Refs<'_>, out: &mut Out<'_>) -> Result<()>;
}

/// A tuple of variable types, fetched from [`Values`] together.
pub trait Variables {
    /// References to the values, as [`Residual::residual`] receives them.
    type Refs<'v>;
    /// How many variables.
    const COUNT: usize;
    /// The values of `keys` (exactly [`Variables::COUNT`] of them).
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] or [`FactorGraphError::WrongType`] naming the key.
    fn fetch<'v>(values: &'v Values, keys: &[Key]) -> Result<Self::Refs<'v>>;
    /// The tangent dimension of variable `i`.
    fn dim(i: usize) -> usize;
}

macro_rules! variables {
    ($count:expr; $($t:ident $i:tt),+) => {
        impl<$($t: Manifold),+> Variables for ($($t,)+) {
            type Refs<'v> = ($(&'v $t,)+);
            const COUNT: usize = $count;
            fn fetch<'v>(values: &'v Values, keys: &[Key]) -> Result<Self::Refs<'v>> {
                Ok(($(values.get::<$t>(keys[$i])?,)+))
            }
            fn dim(i: usize) -> usize {
                [$($t::DIM),+][i]
            }
        }
    };
}

variables!(1; A 0);
variables!(2; A 0, B 1);
variables!(3; A 0, B 1, C 2);

/// Where a [`Residual`] writes: the residual, and the Jacobians when they are wanted. The
/// storage belongs to the caller and is sized before [`Residual::residual`] is called.
pub struct Out<'a> {
    residual: &'a mut DVector<f64>,
    jacobians: Option<&'a mut [DMatrix<f64>]>,
    /// The first write of the wrong size: (variable, or `None` for the residual; expected and
    /// found length).
    mismatch: Option<(Option<usize>, usize, usize)>,
}

impl Out<'_> {
    /// Whether the Jacobians are wanted (the author may skip computing them otherwise).
    pub fn wants_jacobians(&self) -> bool {
        self.jacobians.is_some()
    }

    /// Writes the residual (of the factor's dimension; another size is reported as a
    /// [`FactorGraphError::DimensionMismatch`] by the evaluation).
    pub fn residual<const R: usize>(&mut self, r: &SMatrix<f64, R, 1>) {
        if self.residual.len() == R {
            self.residual.as_mut_slice().copy_from_slice(r.as_slice());
        } else {
            self.mismatch.get_or_insert((None, self.residual.len(), R));
        }
    }

    /// Writes the Jacobian with respect to variable `i` (rows: the residual, columns: the
    /// variable's tangent space); nothing when Jacobians are not wanted. A block of the wrong
    /// shape, or a variable out of range, is reported by the evaluation.
    pub fn jacobian<const R: usize, const C: usize>(&mut self, i: usize, j: &SMatrix<f64, R, C>) {
        let Some(all) = self.jacobians.as_deref_mut() else { return };
        match all.get_mut(i) {
            Some(block) if block.shape() == (R, C) => block.as_mut_slice().copy_from_slice(j.as_slice()),
            Some(block) => {
                let expected = block.len();
                self.mismatch.get_or_insert((Some(i), expected, R * C));
            }
            None => {
                self.mismatch.get_or_insert((Some(i), 0, R * C));
            }
        }
    }
}

impl<T: Residual> Factor for T {
    fn keys(&self) -> &[Key] {
        Residual::keys(self)
    }

    fn noise_model(&self) -> &NoiseModel {
        Residual::noise_model(self)
    }

    fn evaluate(&self, values: &Values, jacobians: bool) -> Result<Evaluation> {
        let mut out = Evaluation { residual: DVector::zeros(0), jacobians: Vec::new() };
        self.evaluate_into(values, jacobians, &mut out)?;
        Ok(out)
    }

    fn evaluate_into(&self, values: &Values, jacobians: bool, out: &mut Evaluation) -> Result<()> {
        let keys = Residual::keys(self);
        let count = <T::Variables as Variables>::COUNT;
        if keys.len() != count {
            return Err(FactorGraphError::DimensionMismatch {
                key: keys.first().copied().unwrap_or(Key::symbol('?', 0)),
                expected: count,
                found: keys.len(),
            });
        }
        let x = <T::Variables as Variables>::fetch(values, keys)?;
        let rows = Residual::noise_model(self).dim();
        if out.residual.len() != rows {
            out.residual = DVector::zeros(rows);
        }
        if jacobians {
            out.jacobians.resize_with(count, || DMatrix::zeros(0, 0));
            for (i, j) in out.jacobians.iter_mut().enumerate() {
                let cols = <T::Variables as Variables>::dim(i);
                if j.shape() != (rows, cols) {
                    *j = DMatrix::zeros(rows, cols);
                }
            }
        } else {
            out.jacobians.clear();
        }
        let Evaluation { residual, jacobians: js } = out;
        let mut sink = Out { residual, jacobians: jacobians.then_some(js.as_mut_slice()), mismatch: None };
        Residual::residual(self, x, &mut sink)?;
        match sink.mismatch {
            None => Ok(()),
            Some((variable, expected, found)) => Err(FactorGraphError::DimensionMismatch {
                key: variable.and_then(|i| keys.get(i).copied()).unwrap_or(keys[0]),
                expected,
                found,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::fixtures::VectorOffset;
    use nalgebra::Vector2;

    /// A second evaluation into the same storage reuses it: same buffers, the new numbers.
    #[test]
    fn evaluate_into_reuses_the_callers_storage() {
        let (p, q) = (Key::symbol('p', 0), Key::symbol('q', 0));
        let f = VectorOffset::new(p, q, Vector2::new(1.0, 2.0), NoiseModel::isotropic(2, 0.5).unwrap());
        let mut values = Values::new();
        values.insert(p, Vector2::new(0.0, 0.0));
        values.insert(q, Vector2::new(1.0, 1.0));
        let mut out = Evaluation { residual: DVector::zeros(0), jacobians: Vec::new() };
        f.evaluate_into(&values, true, &mut out).unwrap();
        let buffer = out.residual.as_ptr();
        values.insert(q, Vector2::new(3.0, 3.0));
        f.evaluate_into(&values, true, &mut out).unwrap();
        assert_eq!(out.residual.as_ptr(), buffer, "the residual's buffer is reused");
        assert_eq!(out.residual.as_slice(), &[2.0, 1.0]);
        assert_eq!(out.jacobians[1], DMatrix::identity(2, 2));
        // A missing or mistyped variable names its key.
        let mut wrong = Values::new();
        wrong.insert(p, Vector2::new(0.0, 0.0));
        wrong.insert(q, 1.0f64);
        assert!(
            matches!(f.evaluate(&wrong, false), Err(FactorGraphError::WrongType { key, .. }) if key == q)
        );
    }

    /// A residual whose author writes the wrong size is an error naming the factor, not a panic.
    #[test]
    fn a_residual_of_the_wrong_size_is_an_error() {
        struct Short([Key; 1], NoiseModel);
        impl Residual for Short {
            type Variables = (Vector2<f64>,);
            fn keys(&self) -> &[Key] {
                &self.0
            }
            fn noise_model(&self) -> &NoiseModel {
                &self.1
            }
            fn residual(&self, (p,): (&Vector2<f64>,), out: &mut Out<'_>) -> Result<()> {
                out.residual(&nalgebra::Vector1::new(p.x));
                out.jacobian(3, &nalgebra::Matrix2::identity());
                Ok(())
            }
        }
        let p = Key::symbol('p', 0);
        let f = Short([p], NoiseModel::isotropic(2, 1.0).unwrap());
        let mut values = Values::new();
        values.insert(p, Vector2::new(1.0, 2.0));
        let e = f.evaluate(&values, true);
        assert!(
            matches!(e, Err(FactorGraphError::DimensionMismatch { key, expected: 2, found: 1 }) if key == p),
            "{e:?}"
        );
    }
}
