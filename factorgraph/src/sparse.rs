//! The sparse-Cholesky linear back end: normal equations `(AᵀA + λI) δ = Aᵀb` factored by faer's
//! supernodal/simplicial Cholesky, with the symbolic factorisation (AMD ordering, elimination
//! tree, pattern of L) computed once and reused while the graph's structure stays the same.

use crate::linear::GaussianFactorGraph;
use crate::values::VectorValues;
use crate::{FactorGraphError, Key, Result};
use faer::Side;
use faer::prelude::*;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};
use std::collections::BTreeMap;

/// Normal equations with a cached symbolic Cholesky factorisation.
pub struct SparseNormalEquations {
    layout: BTreeMap<Key, (usize, usize)>,
    n: usize,
    structure: Vec<Vec<Key>>,
    pattern: Option<(SymbolicSparseColMat<usize>, Argsort<usize>, SymbolicLlt<usize>)>,
    values: Vec<f64>,
    rhs: Vec<f64>,
    symbolic_builds: usize,
}

impl Default for SparseNormalEquations {
    fn default() -> Self {
        Self::new()
    }
}

impl SparseNormalEquations {
    /// No system loaded yet.
    pub fn new() -> Self {
        SparseNormalEquations {
            layout: BTreeMap::new(),
            n: 0,
            structure: Vec::new(),
            pattern: None,
            values: Vec::new(),
            rhs: Vec::new(),
            symbolic_builds: 0,
        }
    }

    /// How many times the symbolic factorisation was computed (1 across iterations of one graph).
    pub fn symbolic_builds(&self) -> usize {
        self.symbolic_builds
    }

    /// Visits the upper-triangle entries contributed by each factor, in a fixed order.
    fn for_each_entry(&self, graph: &GaussianFactorGraph, mut visit: impl FnMut(usize, usize, f64)) {
        for f in graph.factors() {
            let a = f.matrix();
            let blocks: Vec<(usize, usize, usize)> = f
                .keys()
                .iter()
                .enumerate()
                .map(|(i, k)| (self.layout[k].0, f.block_offset(i), f.block_dim(i)))
                .collect();
            for &(ga, la, da) in &blocks {
                for &(gb, lb, db) in &blocks {
                    if ga > gb {
                        continue;
                    }
                    for i in 0..da {
                        for j in 0..db {
                            let (row, col) = (ga + i, gb + j);
                            if row > col {
                                continue;
                            }
                            let mut s = 0.0;
                            for r in 0..f.rows() {
                                s += a[(r, la + i)] * a[(r, lb + j)];
                            }
                            visit(row, col, s);
                        }
                    }
                }
            }
        }
    }

    /// Loads the normal equations of `graph`, rebuilding the symbolic factorisation only when
    /// its structure (the keys of each factor) changed.
    ///
    /// # Errors
    /// [`FactorGraphError::Unsupported`] for hard rows (they have no normal-equation form; use
    /// elimination); [`FactorGraphError::DimensionMismatch`]; [`FactorGraphError::SparseCholesky`].
    pub fn load(&mut self, graph: &GaussianFactorGraph) -> Result<()> {
        if graph.has_hard_rows() {
            return Err(FactorGraphError::Unsupported(
                "the sparse Cholesky back end cannot hold hard rows; use elimination".into(),
            ));
        }
        let structure: Vec<Vec<Key>> = graph.factors().iter().map(|f| f.keys().to_vec()).collect();
        if self.pattern.is_none() || structure != self.structure {
            let dims = graph.dims()?;
            self.layout.clear();
            let mut n = 0;
            for (k, d) in dims {
                self.layout.insert(k, (n, d));
                n += d;
            }
            self.n = n;
            let mut pairs = Vec::new();
            self.for_each_entry(graph, |r, c, _| pairs.push(Pair::new(r, c)));
            pairs.extend((0..n).map(|i| Pair::new(i, i)));
            let err = |e: &dyn std::fmt::Debug| FactorGraphError::SparseCholesky(format!("{e:?}"));
            let (sym, argsort) =
                SymbolicSparseColMat::try_new_from_indices(n, n, &pairs).map_err(|e| err(&e))?;
            let llt = SymbolicLlt::try_new(sym.as_ref(), Side::Upper).map_err(|e| err(&e))?;
            self.pattern = Some((sym, argsort, llt));
            self.structure = structure;
            self.symbolic_builds += 1;
        }
        self.values.clear();
        let mut vals = std::mem::take(&mut self.values);
        self.for_each_entry(graph, |_, _, v| vals.push(v));
        vals.extend(std::iter::repeat_n(0.0, self.n));
        self.values = vals;
        self.rhs = vec![0.0; self.n];
        for f in graph.factors() {
            let a = f.matrix();
            for (i, k) in f.keys().iter().enumerate() {
                let (g0, _) = self.layout[k];
                for c in 0..f.block_dim(i) {
                    let mut s = 0.0;
                    for r in 0..f.rows() {
                        s += a[(r, f.block_offset(i) + c)] * f.rhs()[r];
                    }
                    self.rhs[g0 + c] += s;
                }
            }
        }
        Ok(())
    }

    /// Solves `(AᵀA + λI) δ = Aᵀb` for the loaded system.
    ///
    /// # Errors
    /// [`FactorGraphError::SparseCholesky`] when the (damped) normal equations are not positive
    /// definite, e.g. gauge freedom at `λ = 0`; [`FactorGraphError::InvalidParameter`] if nothing
    /// is loaded.
    pub fn solve(&mut self, lambda: f64) -> Result<VectorValues> {
        let llt = self.factor(lambda)?;
        let mut x = Col::<f64>::from_fn(self.n, |i| self.rhs[i]);
        llt.solve_in_place(x.as_mat_mut());
        self.unpack(&x)
    }

    /// Solves `(AᵀA + λI) X = B` for several right-hand sides with one numeric factorisation:
    /// each of `rhs` is a vector over the loaded system's keys (keys it lacks are zero). The
    /// loaded `Aᵀb` is not used.
    ///
    /// # Errors
    /// As [`SparseNormalEquations::solve`]; [`FactorGraphError::KeyNotFound`] for a key the
    /// system lacks, [`FactorGraphError::DimensionMismatch`] for a block of the wrong size.
    pub fn solve_many(&mut self, lambda: f64, rhs: &[VectorValues]) -> Result<Vec<VectorValues>> {
        let llt = self.factor(lambda)?;
        let mut out = Vec::with_capacity(rhs.len());
        for b in rhs {
            let mut x = Col::<f64>::zeros(self.n);
            for (k, v) in b.iter() {
                match self.layout.get(&k) {
                    Some(&(o, d)) if d == v.len() => {
                        for (i, vi) in v.iter().enumerate() {
                            x[o + i] = *vi;
                        }
                    }
                    Some(&(_, d)) => {
                        return Err(FactorGraphError::DimensionMismatch {
                            key: k,
                            expected: d,
                            found: v.len(),
                        });
                    }
                    None => return Err(FactorGraphError::KeyNotFound(k)),
                }
            }
            llt.solve_in_place(x.as_mat_mut());
            out.push(self.unpack(&x)?);
        }
        Ok(out)
    }

    /// The numeric Cholesky factorisation of `AᵀA + λI` on the cached symbolic one.
    fn factor(&mut self, lambda: f64) -> Result<Llt<usize, f64>> {
        let Some((sym, argsort, llt_sym)) = &self.pattern else {
            return Err(FactorGraphError::InvalidParameter("no system loaded".into()));
        };
        let n = self.n;
        let len = self.values.len();
        for v in &mut self.values[len - n..] {
            *v = lambda;
        }
        let err = |e: &dyn std::fmt::Debug| FactorGraphError::SparseCholesky(format!("{e:?}"));
        let h = SparseColMat::new_from_argsort(sym.clone(), argsort, &self.values).map_err(|e| err(&e))?;
        Llt::try_new_with_symbolic(llt_sym.clone(), h.as_ref(), Side::Upper).map_err(|e| {
            FactorGraphError::SparseCholesky(format!(
                "normal equations not positive definite ({e:?}): gauge freedom or an unobserved variable?"
            ))
        })
    }

    /// A solution vector by key, refused if any entry is not finite.
    fn unpack(&self, x: &Col<f64>) -> Result<VectorValues> {
        if x.iter().any(|v| !v.is_finite()) {
            return Err(FactorGraphError::SparseCholesky("non-finite solution".into()));
        }
        Ok(self.layout.iter().map(|(k, &(o, d))| (*k, (o..o + d).map(|i| x[i]).collect())).collect())
    }
}
