//! Containers: [`Values`] (points on manifolds, one per key) and [`VectorValues`] (tangent vectors).

use crate::key_map::KeyMap;
use crate::manifold::{Manifold, Variable};
use crate::{FactorGraphError, Key, Result};
use std::collections::BTreeMap;

/// A heterogeneous map from keys to manifold values (poses, points, ...), ordered by key.
///
/// The values sit in slots in the order they were inserted; a hash index finds a key's slot
/// (the lookup of every factor's keys at every linearisation), and an ordered index gives the
/// key order that iteration follows.
#[derive(Default)]
pub struct Values {
    slots: Vec<(Key, Box<dyn Variable>)>,
    index: KeyMap<usize>,
    order: BTreeMap<Key, usize>,
}

impl std::fmt::Debug for Values {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_map().entries(self.iter()).finish()
    }
}

impl Clone for Values {
    fn clone(&self) -> Self {
        Values {
            slots: self.slots.iter().map(|(k, v)| (*k, v.clone_boxed())).collect(),
            index: self.index.clone(),
            order: self.order.clone(),
        }
    }
}

impl Values {
    /// An empty container.
    pub fn new() -> Self {
        Self::default()
    }

    /// Inserts or replaces the value of `key`.
    pub fn insert<T: Manifold>(&mut self, key: Key, value: T) {
        self.insert_boxed(key, Box::new(value));
    }

    /// Inserts a boxed value.
    pub fn insert_boxed(&mut self, key: Key, value: Box<dyn Variable>) {
        match self.index.get(&key) {
            Some(&slot) => self.slots[slot].1 = value,
            None => {
                let slot = self.slots.len();
                self.slots.push((key, value));
                self.index.insert(key, slot);
                self.order.insert(key, slot);
            }
        }
    }

    /// The boxed value of `key`, if any.
    fn slot(&self, key: Key) -> Option<&dyn Variable> {
        self.index.get(&key).map(|&slot| self.slots[slot].1.as_ref())
    }

    /// The value of `key` as a `T`.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] or [`FactorGraphError::WrongType`].
    pub fn get<T: Manifold>(&self, key: Key) -> Result<&T> {
        let v = self.slot(key).ok_or(FactorGraphError::KeyNotFound(key))?;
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
        self.slot(key).ok_or(FactorGraphError::KeyNotFound(key))
    }

    /// Whether `key` has a value.
    pub fn contains(&self, key: Key) -> bool {
        self.index.contains_key(&key)
    }

    /// Removes a value, returning whether it was there.
    pub fn remove(&mut self, key: Key) -> bool {
        let Some(slot) = self.index.remove(&key) else { return false };
        self.order.remove(&key);
        self.slots.swap_remove(slot);
        // The last slot moved into the one freed.
        if let Some((moved, _)) = self.slots.get(slot) {
            let moved = *moved;
            self.index.insert(moved, slot);
            self.order.insert(moved, slot);
        }
        true
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Keys in order.
    pub fn keys(&self) -> impl Iterator<Item = Key> + '_ {
        self.order.keys().copied()
    }

    /// Key-value pairs in key order.
    pub fn iter(&self) -> impl Iterator<Item = (Key, &dyn Variable)> + '_ {
        self.order.iter().map(|(k, &slot)| (*k, self.slots[slot].1.as_ref()))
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
        self.slots.iter().map(|(_, v)| v.dim()).sum()
    }

    /// The first key whose value has a non-finite number, if any.
    pub fn first_non_finite(&self) -> Option<Key> {
        self.iter().find(|(_, v)| !v.finite()).map(|(k, _)| k)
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
    /// keys in the same slots with the same types as `base` (the candidate of an optimiser's
    /// step, rewritten at every trial); otherwise as `*self = base.retract(delta)?`.
    ///
    /// # Errors
    /// As [`Values::retract`]; on error `self` is unspecified.
    pub fn retract_from(&mut self, base: &Values, delta: &VectorValues) -> Result<()> {
        if self.slots.len() == base.slots.len() {
            let mut reused = true;
            let mut moved = 0;
            for ((k, mine), (kb, theirs)) in self.slots.iter_mut().zip(&base.slots) {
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
            let v = self.slot(key).ok_or(FactorGraphError::KeyNotFound(key))?;
            if v.dim() != d.len() {
                return Err(FactorGraphError::DimensionMismatch { key, expected: v.dim(), found: d.len() });
            }
        }
        for (key, d) in delta.iter() {
            if let Some(&slot) = self.index.get(&key) {
                let v = &mut self.slots[slot].1;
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
        for (k, v) in self.iter() {
            let o = other.get_dyn(k)?;
            let d = v.local_dyn(o).ok_or(FactorGraphError::WrongType {
                key: k,
                expected: v.type_name(),
                found: o.type_name(),
            })?;
            out.insert(k, d);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(v: &Values, k: Key) -> f64 {
        *v.get::<f64>(k).unwrap()
    }

    #[test]
    fn values_iterate_in_key_order_whatever_the_order_of_insertion() {
        let mut v = Values::new();
        for i in [5u64, 1, 9, 3, 7] {
            v.insert(Key::symbol('x', i), i as f64);
        }
        v.insert(Key::symbol('l', 2), -2.0);
        let keys: Vec<Key> = v.keys().collect();
        let mut sorted = keys.clone();
        sorted.sort();
        assert_eq!(keys, sorted);
        assert_eq!(v.iter().map(|(k, _)| k).collect::<Vec<_>>(), keys);
        // Replacing keeps one value per key.
        v.insert(Key::symbol('x', 3), 30.0);
        assert_eq!(v.len(), 6);
        assert_eq!(scalar(&v, Key::symbol('x', 3)), 30.0);
    }

    #[test]
    fn a_removed_value_is_gone_and_the_others_stay_found() {
        let mut v = Values::new();
        for i in 0..6u64 {
            v.insert(Key::symbol('x', i), i as f64);
        }
        assert!(v.remove(Key::symbol('x', 1)));
        assert!(!v.remove(Key::symbol('x', 1)));
        assert!(v.remove(Key::symbol('x', 5)));
        assert!(matches!(v.get::<f64>(Key::symbol('x', 1)), Err(FactorGraphError::KeyNotFound(_))));
        for i in [0u64, 2, 3, 4] {
            assert_eq!(scalar(&v, Key::symbol('x', i)), i as f64);
        }
        assert_eq!(v.keys().map(|k| k.index()).collect::<Vec<_>>(), vec![0, 2, 3, 4]);
        // A retraction into a container of other slots gives what a fresh one does.
        let delta: VectorValues = [(Key::symbol('x', 2), vec![0.5])].into_iter().collect();
        let mut other = Values::new();
        other.insert(Key::symbol('x', 9), 0.0);
        other.retract_from(&v, &delta).unwrap();
        assert_eq!(scalar(&other, Key::symbol('x', 2)), 2.5);
        assert_eq!(other.keys().collect::<Vec<_>>(), v.keys().collect::<Vec<_>>());
        // And into a clone, in place.
        let mut same = v.clone();
        same.retract_from(&v, &delta).unwrap();
        assert_eq!(scalar(&same, Key::symbol('x', 2)), 2.5);
        assert_eq!(scalar(&same, Key::symbol('x', 4)), 4.0);
    }
}
