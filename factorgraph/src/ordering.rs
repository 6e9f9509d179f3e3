//! Elimination orderings: approximate minimum degree (faer's AMD) on the variable graph, and a
//! constrained variant that puts a given set of keys last (for partial elimination).

use crate::linear::GaussianFactorGraph;
use crate::{FactorGraphError, Key, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::{Pair, SymbolicSparseColMat};
use std::collections::{BTreeMap, BTreeSet};

/// The order in which variables are eliminated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ordering(Vec<Key>);

impl Ordering {
    /// An explicit ordering.
    ///
    /// # Errors
    /// [`FactorGraphError::DuplicateKey`] if a key repeats.
    pub fn new(keys: Vec<Key>) -> Result<Self> {
        let mut seen = BTreeSet::new();
        for k in &keys {
            if !seen.insert(*k) {
                return Err(FactorGraphError::DuplicateKey(*k));
            }
        }
        Ok(Ordering(keys))
    }

    /// Keys in their natural (sorted) order.
    ///
    /// # Errors
    /// As [`GaussianFactorGraph::dims`].
    pub fn natural(graph: &GaussianFactorGraph) -> Result<Self> {
        Ok(Ordering(graph.dims()?.into_keys().collect()))
    }

    /// Approximate minimum degree on the graph of variables (two variables are adjacent when a
    /// factor involves both).
    ///
    /// # Errors
    /// As [`GaussianFactorGraph::dims`].
    pub fn amd(graph: &GaussianFactorGraph) -> Result<Self> {
        Self::amd_constrained_last(graph, &[])
    }

    /// AMD on every key not in `last`, followed by `last` in the order given: the keys of
    /// `last` are eliminated after all others (or kept, in a partial elimination).
    ///
    /// # Errors
    /// As [`GaussianFactorGraph::dims`]; [`FactorGraphError::KeyNotFound`] for a key of `last`
    /// that is not in the graph.
    pub fn amd_constrained_last(graph: &GaussianFactorGraph, last: &[Key]) -> Result<Self> {
        let dims = graph.dims()?;
        let last_set: BTreeSet<Key> = last.iter().copied().collect();
        for k in last {
            if !dims.contains_key(k) {
                return Err(FactorGraphError::KeyNotFound(*k));
            }
        }
        let free: Vec<Key> = dims.keys().copied().filter(|k| !last_set.contains(k)).collect();
        let mut order = amd_of(graph, &free)?;
        order.extend_from_slice(last);
        Ok(Ordering(order))
    }

    /// The keys in elimination order.
    pub fn keys(&self) -> &[Key] {
        &self.0
    }

    /// Number of keys.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// AMD restricted to the sub-graph induced by `keys` (factor cliques restricted to `keys`).
fn amd_of(graph: &GaussianFactorGraph, keys: &[Key]) -> Result<Vec<Key>> {
    let n = keys.len();
    if n <= 2 {
        return Ok(keys.to_vec());
    }
    let index: BTreeMap<Key, usize> = keys.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let mut pairs: Vec<Pair<usize, usize>> = (0..n).map(|i| Pair::new(i, i)).collect();
    let mut local = Vec::new();
    for f in graph.factors() {
        local.clear();
        local.extend(f.keys().iter().filter_map(|k| index.get(k).copied()));
        for (a, &i) in local.iter().enumerate() {
            for &j in &local[a + 1..] {
                pairs.push(Pair::new(i.min(j), i.max(j)));
            }
        }
    }
    let internal = |e: &dyn std::fmt::Debug| FactorGraphError::InvalidOrdering(format!("AMD failed: {e:?}"));
    let (pattern, _) =
        SymbolicSparseColMat::<usize>::try_new_from_indices(n, n, &pairs).map_err(|e| internal(&e))?;
    let nnz = pattern.compute_nnz();
    let mut perm = vec![0usize; n];
    let mut perm_inv = vec![0usize; n];
    let mut mem = MemBuffer::new(faer::sparse::linalg::amd::order_scratch::<usize>(n, nnz));
    faer::sparse::linalg::amd::order(
        &mut perm,
        &mut perm_inv,
        pattern.as_ref(),
        Default::default(),
        MemStack::new(&mut mem),
    )
    .map_err(|e| internal(&e))?;
    Ok(perm.iter().map(|&i| keys[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::JacobianFactor;
    use crate::{L, X};
    use faer::Mat;

    fn keys_only(keys: &[Key]) -> JacobianFactor {
        let blocks = keys.iter().map(|k| (*k, Mat::<f64>::identity(1, 1))).collect();
        JacobianFactor::new(blocks, vec![0.0], vec![]).unwrap()
    }

    /// A star: x0 - l{0..5} all attached to x0, l's otherwise independent.
    ///
    ///   l0  l1  l2
    ///     \ | /
    ///      x0
    ///     / | \
    ///   l3  l4  l5
    /// AMD eliminates the leaves before the hub; constrained-last keeps the chosen keys last.
    #[test]
    fn amd_puts_the_hub_last_and_respects_constraints() {
        let mut g = GaussianFactorGraph::new();
        for j in 0..6 {
            g.add(keys_only(&[X(0), L(j)]));
        }
        let o = Ordering::amd(&g).unwrap();
        assert_eq!(o.len(), 7);
        assert_eq!(*o.keys().last().unwrap(), X(0));
        let o2 = Ordering::amd_constrained_last(&g, &[L(2), L(4)]).unwrap();
        assert_eq!(&o2.keys()[5..], &[L(2), L(4)]);
        assert!(Ordering::amd_constrained_last(&g, &[L(99)]).is_err());
        assert!(Ordering::new(vec![X(0), X(0)]).is_err());
    }
}
