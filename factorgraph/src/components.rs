//! Connected parts of a factor graph: which variables are linked through factors.

use crate::{JacobianFactor, Key};
use std::collections::BTreeMap;

/// Union-find over the variables of `index` (numbered `0..index.len()`) linked by sharing a
/// factor: each variable's root, the same for every variable of a connected part (the smallest
/// number in it). Keys of `factors` that `index` lacks link nothing.
///
/// ```
/// use factorgraph::{JacobianFactor, X, components::linked_roots};
/// use std::collections::BTreeMap;
/// let (a, b, c) = (X(0), X(1), X(2));
/// let index: BTreeMap<_, _> = [(a, 0), (b, 1), (c, 2)].into();
/// let link = JacobianFactor::from_matrix(&[(a, 1), (b, 1)], faer::mat![[1.0, -1.0]], vec![0.0], vec![]).unwrap();
/// assert_eq!(linked_roots(&[link], &index), vec![0, 0, 2]);
/// ```
pub fn linked_roots(factors: &[JacobianFactor], index: &BTreeMap<Key, usize>) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..index.len()).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    for f in factors {
        let ids: Vec<usize> = f.keys().iter().filter_map(|k| index.get(k).copied()).collect();
        for w in ids.windows(2) {
            let (a, b) = (find(&mut parent, w[0]), find(&mut parent, w[1]));
            parent[a.max(b)] = a.min(b);
        }
    }
    (0..parent.len()).map(|i| find(&mut parent, i)).collect()
}
