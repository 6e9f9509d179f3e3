//! Variables on manifolds: the [`Manifold`] trait and its object-safe companion [`Variable`].

use nalgebra::SVector;
use std::any::Any;
use std::fmt::Debug;

/// A smooth manifold with a chart at every point.
///
/// `retract(delta)` moves along the tangent vector `delta` (length `DIM`); `local(other)` is its
/// inverse: the tangent vector that takes `self` to `other`.
///
/// Invariants: `x.retract(&x.local(&y)) ≈ y` and `x.local(&x.retract(&v)) ≈ v` for small `v`,
/// and `x.local(&x) == 0`. `testing::check_manifold_laws` (feature `testing`) checks them.
pub trait Manifold: Clone + Debug + Send + Sync + 'static {
    /// Tangent-space dimension.
    const DIM: usize;
    /// The point reached from `self` along `delta` (length `DIM`).
    fn retract(&self, delta: &[f64]) -> Self;
    /// The tangent vector at `self` that reaches `other`.
    fn local(&self, other: &Self) -> Vec<f64>;
    /// Whether every number in the value is finite.
    fn is_finite(&self) -> bool;
}

/// Object-safe view of a [`Manifold`] value, so one container can hold poses and points.
/// Implemented for every `Manifold`; users implement `Manifold`, not this.
pub trait Variable: Debug + Send + Sync {
    /// Tangent-space dimension.
    fn dim(&self) -> usize;
    /// [`Manifold::retract`], boxed.
    fn retract_boxed(&self, delta: &[f64]) -> Box<dyn Variable>;
    /// [`Manifold::local`]; `None` if `other` has another type.
    fn local_dyn(&self, other: &dyn Variable) -> Option<Vec<f64>>;
    /// Downcasting support.
    fn as_any(&self) -> &dyn Any;
    /// The Rust type name, for error messages.
    fn type_name(&self) -> &'static str;
    /// A boxed copy.
    fn clone_boxed(&self) -> Box<dyn Variable>;
    /// [`Manifold::is_finite`].
    fn finite(&self) -> bool;
    /// `self ← base.retract(delta)` without allocating; `false` (nothing changed) if `base` has
    /// another type or the variable does not support it.
    fn retract_from(&mut self, _base: &dyn Variable, _delta: &[f64]) -> bool {
        false
    }
    /// `self ← other` without allocating; `false` (nothing changed) if `other` has another type
    /// or the variable does not support it.
    fn assign_from(&mut self, _other: &dyn Variable) -> bool {
        false
    }
}

impl<T: Manifold> Variable for T {
    fn dim(&self) -> usize {
        T::DIM
    }
    fn retract_boxed(&self, delta: &[f64]) -> Box<dyn Variable> {
        Box::new(self.retract(delta))
    }
    fn retract_from(&mut self, base: &dyn Variable, delta: &[f64]) -> bool {
        match base.as_any().downcast_ref::<T>() {
            Some(b) => {
                *self = b.retract(delta);
                true
            }
            None => false,
        }
    }
    fn assign_from(&mut self, other: &dyn Variable) -> bool {
        match other.as_any().downcast_ref::<T>() {
            Some(o) => {
                *self = o.clone();
                true
            }
            None => false,
        }
    }
    fn local_dyn(&self, other: &dyn Variable) -> Option<Vec<f64>> {
        other.as_any().downcast_ref::<T>().map(|o| self.local(o))
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn type_name(&self) -> &'static str {
        std::any::type_name::<T>()
    }
    fn clone_boxed(&self) -> Box<dyn Variable> {
        Box::new(self.clone())
    }
    fn finite(&self) -> bool {
        self.is_finite()
    }
}

/// Euclidean vectors are manifolds with `retract(d) = x + d`.
impl<const D: usize> Manifold for SVector<f64, D> {
    const DIM: usize = D;
    fn retract(&self, delta: &[f64]) -> Self {
        let mut out = *self;
        for (o, d) in out.iter_mut().zip(delta) {
            *o += d;
        }
        out
    }
    fn local(&self, other: &Self) -> Vec<f64> {
        (other - self).iter().copied().collect()
    }
    fn is_finite(&self) -> bool {
        self.iter().all(|v| v.is_finite())
    }
}

/// A scalar is a 1-dimensional Euclidean manifold.
impl Manifold for f64 {
    const DIM: usize = 1;
    fn retract(&self, delta: &[f64]) -> Self {
        self + delta.first().copied().unwrap_or(0.0)
    }
    fn local(&self, other: &Self) -> Vec<f64> {
        vec![other - self]
    }
    fn is_finite(&self) -> bool {
        f64::is_finite(*self)
    }
}
