//! Containers: [`Values`] (points on manifolds, one per key) and [`VectorValues`] (tangent vectors).

use crate::manifold::{Manifold, Variable};
use crate::{FactorGraphError, Key, Result};
use std::collections::BTreeMap;

/// A heterogeneous map from keys to manifold values (poses, points, ...), ordered by key.
#[derive(Debug, Default)]
pub struct Values {
    map: BTreeMap<Key, Box<dyn Variable>>,
}

impl Clone for Values {
    fn clone(&self) -> Self {
        Values { map: self.map.iter().map(|(k, v)| (*k, v.clone_boxed())).collect() }
    }
}

impl Values {
    /// An empty container.
    pub fn new() -> Self {
        Self::default()
    }

    /// Inserts or replaces the value of `key`.
    pub fn insert<T: Manifold>(&mut self, key: Key, value: T) {
        self.map.insert(key, Box::new(value));
    }

    /// Inserts a boxed value.
    pub fn insert_boxed(&mut self, key: Key, value: Box<dyn Variable>) {
        self.map.insert(key, value);
    }

    /// The value of `key` as a `T`.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] or [`FactorGraphError::WrongType`].
    pub fn get<T: Manifold>(&self, key: Key) -> Result<&T> {
        let v = self.map.get(&key).ok_or(FactorGraphError::KeyNotFound(key))?;
        v.as_any().downcast_ref::<T>().ok_or(FactorGraphError::WrongType {
            key,
            expected: std::any::type_name::<T>(),
            found: v.type_name(),
        })
    }

    /// The boxed value of `key`.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`].
    pub fn get_dyn(&self, key: Key) -> Result<&dyn Variable> {
        self.map.get(&key).map(|b| b.as_ref()).ok_or(FactorGraphError::KeyNotFound(key))
    }

    /// Whether `key` has a value.
    pub fn contains(&self, key: Key) -> bool {
        self.map.contains_key(&key)
    }

    /// Removes a value, returning whether it was there.
    pub fn remove(&mut self, key: Key) -> bool {
        self.map.remove(&key).is_some()
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Keys in order.
    pub fn keys(&self) -> impl Iterator<Item = Key> + '_ {
        self.map.keys().copied()
    }

    /// Key-value pairs in key order.
    pub fn iter(&self) -> impl Iterator<Item = (Key, &dyn Variable)> + '_ {
        self.map.iter().map(|(k, v)| (*k, v.as_ref()))
    }

    /// Tangent dimension of `key`'s value.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`].
    pub fn dim(&self, key: Key) -> Result<usize> {
        Ok(self.get_dyn(key)?.dim())
    }

    /// Sum of tangent dimensions.
    pub fn total_dim(&self) -> usize {
        self.map.values().map(|v| v.dim()).sum()
    }

    /// The first key whose value has a non-finite number, if any.
    pub fn first_non_finite(&self) -> Option<Key> {
        self.map.iter().find(|(_, v)| !v.finite()).map(|(k, _)| *k)
    }

    /// Values moved along `delta`: every key of `delta` is retracted, others are copied.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] for a key of `delta` without a value,
    /// [`FactorGraphError::DimensionMismatch`] for a tangent vector of the wrong length.
    pub fn retract(&self, delta: &VectorValues) -> Result<Values> {
        let mut out = self.clone();
        out.retract_in_place(delta)?;
        Ok(out)
    }

    /// `self ← base.retract(delta)`, reusing this container's storage when it holds the same
    /// keys with the same types as `base` (the candidate of an optimiser's step, rewritten at
    /// every trial); otherwise as `*self = base.retract(delta)?`.
    ///
    /// # Errors
    /// As [`Values::retract`]; on error `self` is unspecified.
    pub fn retract_from(&mut self, base: &Values, delta: &VectorValues) -> Result<()> {
        if self.map.len() == base.map.len() {
            let mut reused = true;
            let mut moved = 0;
            for ((k, mine), (kb, theirs)) in self.map.iter_mut().zip(&base.map) {
                reused = k == kb
                    && match delta.get(*k) {
                        Some(d) if d.len() != theirs.dim() => {
                            return Err(FactorGraphError::DimensionMismatch {
                                key: *k,
                                expected: theirs.dim(),
                                found: d.len(),
                            });
                        }
                        Some(d) => {
                            moved += 1;
                            mine.retract_from(theirs.as_ref(), d)
                        }
                        None => mine.assign_from(theirs.as_ref()),
                    };
                if !reused {
                    break;
                }
            }
            // Every key of `delta` must have been one of `base`'s (else `retract` names it).
            if reused && moved == delta.len() {
                return Ok(());
            }
        }
        *self = base.retract(delta)?;
        Ok(())
    }

    /// [`Values::retract`] in place.
    ///
    /// # Errors
    /// As [`Values::retract`]; on error nothing is changed.
    pub fn retract_in_place(&mut self, delta: &VectorValues) -> Result<()> {
        for (key, d) in delta.iter() {
            let v = self.map.get(&key).ok_or(FactorGraphError::KeyNotFound(key))?;
            if v.dim() != d.len() {
                return Err(FactorGraphError::DimensionMismatch { key, expected: v.dim(), found: d.len() });
            }
        }
        for (key, d) in delta.iter() {
            if let Some(v) = self.map.get_mut(&key) {
                *v = v.retract_boxed(d);
            }
        }
        Ok(())
    }

    /// Tangent vectors from `self` to `other` for every key of `self`.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] if `other` lacks a key, [`FactorGraphError::WrongType`]
    /// if the types differ.
    pub fn local(&self, other: &Values) -> Result<VectorValues> {
        let mut out = VectorValues::new();
        for (k, v) in &self.map {
            let o = other.get_dyn(*k)?;
            let d = v.local_dyn(o).ok_or(FactorGraphError::WrongType {
                key: *k,
                expected: v.type_name(),
                found: o.type_name(),
            })?;
            out.insert(*k, d);
        }
        Ok(out)
    }
}

/// Tangent vectors (or any real vectors), one per key, ordered by key.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VectorValues {
    map: BTreeMap<Key, Vec<f64>>,
}

impl VectorValues {
    /// Empty.
    pub fn new() -> Self {
        Self::default()
    }

    /// Zero vectors with the dimensions of `values`.
    pub fn zeros_like(values: &Values) -> Self {
        VectorValues { map: values.iter().map(|(k, v)| (k, vec![0.0; v.dim()])).collect() }
    }

    /// Inserts or replaces.
    pub fn insert(&mut self, key: Key, v: Vec<f64>) {
        self.map.insert(key, v);
    }

    /// The vector of `key`.
    pub fn get(&self, key: Key) -> Option<&[f64]> {
        self.map.get(&key).map(|v| v.as_slice())
    }

    /// Mutable vector of `key`.
    pub fn get_mut(&mut self, key: Key) -> Option<&mut Vec<f64>> {
        self.map.get_mut(&key)
    }

    /// Whether `key` is present.
    pub fn contains(&self, key: Key) -> bool {
        self.map.contains_key(&key)
    }

    /// Takes the vector of `key` out.
    pub fn remove(&mut self, key: Key) -> Option<Vec<f64>> {
        self.map.remove(&key)
    }

    /// Number of vectors.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Pairs in key order.
    pub fn iter(&self) -> impl Iterator<Item = (Key, &[f64])> + '_ {
        self.map.iter().map(|(k, v)| (*k, v.as_slice()))
    }

    /// Keys in order.
    pub fn keys(&self) -> impl Iterator<Item = Key> + '_ {
        self.map.keys().copied()
    }

    /// Largest absolute entry (0 when empty).
    pub fn norm_inf(&self) -> f64 {
        self.map.values().flat_map(|v| v.iter()).fold(0.0, |m, x| m.max(x.abs()))
    }

    /// Euclidean norm of all entries.
    pub fn norm(&self) -> f64 {
        self.map.values().flat_map(|v| v.iter()).map(|x| x * x).sum::<f64>().sqrt()
    }

    /// Every vector multiplied by `s`.
    pub fn scaled(&self, s: f64) -> VectorValues {
        VectorValues { map: self.map.iter().map(|(k, v)| (*k, v.iter().map(|x| x * s).collect())).collect() }
    }

    /// Sum of squares of all entries.
    pub fn squared_norm(&self) -> f64 {
        self.map.values().flat_map(|v| v.iter()).map(|x| x * x).sum()
    }

    /// Inner product over the keys both hold (a merge of the two sorted maps).
    pub fn dot(&self, other: &VectorValues) -> f64 {
        let mut a = self.map.iter().peekable();
        let mut b = other.map.iter().peekable();
        let mut sum = 0.0;
        while let (Some((ka, va)), Some((kb, vb))) = (a.peek(), b.peek()) {
            match ka.cmp(kb) {
                std::cmp::Ordering::Less => {
                    a.next();
                }
                std::cmp::Ordering::Greater => {
                    b.next();
                }
                std::cmp::Ordering::Equal => {
                    sum += va.iter().zip(vb.iter()).map(|(x, y)| x * y).sum::<f64>();
                    a.next();
                    b.next();
                }
            }
        }
        sum
    }
}

impl FromIterator<(Key, Vec<f64>)> for VectorValues {
    fn from_iter<I: IntoIterator<Item = (Key, Vec<f64>)>>(iter: I) -> Self {
        VectorValues { map: iter.into_iter().collect() }
    }
}
