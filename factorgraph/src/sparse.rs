//! The sparse-Cholesky linear back end: normal equations `(AᵀA + λI) δ = Aᵀb` factored by faer's
//! supernodal Cholesky, with the symbolic factorisation (AMD ordering of the keys,
//! elimination tree, pattern of L) computed once and reused while the graph's structure stays
//! the same, and the numeric factorisation written into buffers kept across loads, on one thread
//! (`Par::Seq`: the same numbers for every thread count).

use crate::linear::GaussianFactorGraph;
use crate::values::VectorValues;
use crate::{FactorGraphError, Key, Result};
use faer::Side;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::prelude::*;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::linalg::{SupernodalThreshold, amd};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat, SymbolicSparseColMatRef};
use faer::{Conj, Par};
use std::collections::BTreeMap;

/// Normal equations with a cached symbolic Cholesky factorisation.
pub struct SparseNormalEquations {
    /// Each key's first column and dimension, the keys laid out in their elimination order.
    layout: BTreeMap<Key, (usize, usize)>,
    n: usize,
    /// The keys of every factor, flat, and where each factor's keys end: the structure the
    /// symbolic factorisation was computed for.
    structure: Vec<Key>,
    structure_ends: Vec<usize>,
    /// The first column of each of those keys (flat, as `structure`).
    starts: Vec<usize>,
    pattern: Option<Pattern>,
    /// For each upper-triangle product a factor contributes, in visiting order, its place among
    /// the pattern's values (32 bits: the reload of every iteration reads them all); and the
    /// place of each diagonal entry.
    positions: Vec<u32>,
    /// For each of those products, the two columns of its factor's `A` it takes, and where each
    /// factor's products end.
    columns: Vec<[u32; 2]>,
    product_ends: Vec<usize>,
    diagonal: Vec<usize>,
    /// `AᵀA` on the pattern, and `AᵀA + λI` as last factored.
    values: Vec<f64>,
    damped: Vec<f64>,
    rhs: Vec<f64>,
    symbolic_builds: usize,
}

/// The pattern of `AᵀA + λI` (its lower triangle, the columns in elimination order), its
/// symbolic Cholesky factorisation, and the buffers every numeric factorisation and solve reuse
/// (the factor's values and the scratch of both): nothing is allocated per iteration.
struct Pattern {
    matrix: SymbolicSparseColMat<usize>,
    cholesky: SymbolicCholesky<usize>,
    factor: Vec<f64>,
    factor_scratch: MemBuffer,
    solve_scratch: MemBuffer,
    /// Whether `factor` holds the factorisation of the loaded system at the last `λ`.
    factored: Option<f64>,
}

impl Default for SparseNormalEquations {
    fn default() -> Self {
        Self::new()
    }
}

/// From this many columns on, a factor's products come from one dense `AᵀA` (a blocked,
/// sequential matrix product) instead of a dot product each: the dense factors of contributed
/// maps have tens of columns.
const GRAM_COLUMNS: usize = 16;

/// How many upper-triangle products the factors of `graph` contribute: per factor, the entries
/// `(row, col)`, `row <= col`, of its blocks (distinct keys' columns do not overlap, so the
/// products of two blocks are all on one side of the diagonal).
fn upper_products(graph: &GaussianFactorGraph) -> usize {
    graph
        .factors()
        .iter()
        .map(|f| {
            let cols = f.matrix().ncols();
            cols * (cols + 1) / 2
        })
        .sum()
}

/// Which keys meet in a factor, one triangle, as compressed columns: column `b` holds the
/// blocks `rows[ptr[b]..ptr[b + 1]]`, sorted; `b` itself last in the upper triangle, first in
/// the lower.
struct KeyPattern {
    ptr: Vec<usize>,
    rows: Vec<usize>,
}

impl KeyPattern {
    /// The pattern (the `upper` triangle, or the lower) of `count` blocks met by factors whose
    /// blocks are `factor_blocks`, flat, each factor's ending at its entry of `ends`.
    fn new(count: usize, factor_blocks: &[usize], ends: &[usize], upper: bool) -> Self {
        // Every (row, column) meeting with duplicates, by a counting sort on the column.
        let mut ptr = vec![0usize; count + 1];
        let each_meeting = |visit: &mut dyn FnMut(usize, usize)| {
            let mut begin = 0;
            for &end in ends {
                let keys = &factor_blocks[begin..end];
                for &a in keys {
                    for &b in keys {
                        if (a < b) == upper && a != b {
                            visit(a, b);
                        }
                    }
                }
                begin = end;
            }
            for b in 0..count {
                visit(b, b);
            }
        };
        each_meeting(&mut |_, b| ptr[b + 1] += 1);
        for b in 0..count {
            ptr[b + 1] += ptr[b];
        }
        let mut fill = ptr.clone();
        let mut rows = vec![0usize; ptr[count]];
        each_meeting(&mut |a, b| {
            rows[fill[b]] = a;
            fill[b] += 1;
        });
        // Sorted and without duplicates, compacted in place.
        let mut at = 0;
        for b in 0..count {
            let (begin, end) = (ptr[b], ptr[b + 1]);
            rows[begin..end].sort_unstable();
            ptr[b] = at;
            let mut last = None;
            for i in begin..end {
                if last != Some(rows[i]) {
                    last = Some(rows[i]);
                    rows[at] = rows[i];
                    at += 1;
                }
            }
        }
        ptr[count] = at;
        rows.truncate(at);
        KeyPattern { ptr, rows }
    }

    /// The blocks of column `b`.
    fn rows(&self, b: usize) -> &[usize] {
        &self.rows[self.ptr[b]..self.ptr[b + 1]]
    }
}

/// The AMD ordering of the keys (the blocks that block `b` meets in a factor are
/// `keys.rows(b)`, upper triangle): the blocks in elimination order, each key's columns to be
/// kept together. Ordering keys instead of columns gives the same fill for keys whose columns
/// always meet, at a fraction of the work.
fn block_ordering(keys: &KeyPattern, count: usize) -> Result<Vec<usize>> {
    let pattern = SymbolicSparseColMatRef::new_checked(count, count, &keys.ptr, None, &keys.rows);
    let (mut order, mut order_inv) = (vec![0usize; count], vec![0usize; count]);
    let mut scratch = MemBuffer::new(amd::order_scratch::<usize>(count, keys.rows.len()));
    amd::order(&mut order, &mut order_inv, pattern, amd::Control::default(), MemStack::new(&mut scratch))
        .map_err(|e| FactorGraphError::SparseCholesky(format!("{e:?}")))?;
    Ok(order)
}

/// The pattern of the transpose of the `n × n` pattern `(col_ptr, row_idx)`, rows sorted.
fn transposed(n: usize, col_ptr: &[usize], row_idx: &[usize]) -> SymbolicSparseColMat<usize> {
    let mut ptr = vec![0usize; n + 1];
    for &r in row_idx {
        ptr[r + 1] += 1;
    }
    for i in 0..n {
        ptr[i + 1] += ptr[i];
    }
    let mut fill = ptr.clone();
    let mut rows = vec![0usize; row_idx.len()];
    for c in 0..n {
        for &r in &row_idx[col_ptr[c]..col_ptr[c + 1]] {
            rows[fill[r]] = c;
            fill[r] += 1;
        }
    }
    SymbolicSparseColMat::new_checked(n, n, ptr, None, rows)
}

impl SparseNormalEquations {
    /// No system loaded yet.
    pub fn new() -> Self {
        SparseNormalEquations {
            layout: BTreeMap::new(),
            n: 0,
            structure: Vec::new(),
            structure_ends: Vec::new(),
            starts: Vec::new(),
            pattern: None,
            positions: Vec::new(),
            columns: Vec::new(),
            product_ends: Vec::new(),
            diagonal: Vec::new(),
            values: Vec::new(),
            damped: Vec::new(),
            rhs: Vec::new(),
            symbolic_builds: 0,
        }
    }

    /// How many times the symbolic factorisation was computed (1 across iterations of one graph).
    pub fn symbolic_builds(&self) -> usize {
        self.symbolic_builds
    }

    /// Whether `graph` has the keys, factor by factor, the pattern was computed for.
    fn same_structure(&self, graph: &GaussianFactorGraph) -> bool {
        let factors = graph.factors();
        if self.pattern.is_none() || factors.len() != self.structure_ends.len() {
            return false;
        }
        let mut begin = 0;
        factors.iter().zip(&self.structure_ends).all(|(f, &end)| {
            let same = f.keys() == &self.structure[begin..end];
            begin = end;
            same
        })
    }

    /// The pattern of `AᵀA + λI` for `graph`'s structure, its symbolic Cholesky factorisation,
    /// and where each product lands in it. Built key by key, not entry by entry: the pattern of
    /// which keys meet in a factor and its AMD ordering, then the keys' columns laid out in that
    /// order (each key's columns together) and the lower triangle's scalar pattern expanded from
    /// the keys', sorted as built. The matrix so assembled is the permuted one the supernodal
    /// factorisation takes as it is: no permutation, nor transposition, at each factorisation.
    fn build_symbolic(&mut self, graph: &GaussianFactorGraph) -> Result<()> {
        let dims = graph.dims()?;
        let block_keys: Vec<Key> = dims.keys().copied().collect();
        let count = block_keys.len();
        self.structure.clear();
        self.structure_ends.clear();
        // Each factor's keys as blocks, in key order for the ordering.
        let mut factor_blocks = Vec::new();
        for f in graph.factors() {
            self.structure.extend_from_slice(f.keys());
            self.structure_ends.push(self.structure.len());
            for k in f.keys() {
                factor_blocks
                    .push(block_keys.binary_search(k).map_err(|_| FactorGraphError::KeyNotFound(*k))?);
            }
        }
        let order =
            block_ordering(&KeyPattern::new(count, &factor_blocks, &self.structure_ends, true), count)?;
        // From here on a block is its place in the elimination order: its first column and
        // dimension are `blocks[b]`.
        let mut place = vec![0usize; count];
        for (at, &b) in order.iter().enumerate() {
            place[b] = at;
        }
        for b in &mut factor_blocks {
            *b = place[*b];
        }
        self.layout.clear();
        let mut blocks: Vec<(usize, usize)> = Vec::with_capacity(count);
        let mut n = 0;
        for &b in &order {
            let d = dims[&block_keys[b]];
            self.layout.insert(block_keys[b], (n, d));
            blocks.push((n, d));
            n += d;
        }
        self.n = n;
        self.starts.clear();
        self.starts.extend(factor_blocks.iter().map(|&b| blocks[b].0));
        // Per block column, the blocks of its rows in the lower triangle, sorted (itself first).
        let meets = KeyPattern::new(count, &factor_blocks, &self.structure_ends, false);
        // The scalar pattern: a column holds its own block's rows from the diagonal down, then
        // its row blocks below whole. `slots[i]`: where row block `meets.rows[i]` starts among
        // the row blocks below, within each column of its block column.
        let mut col_ptr = Vec::with_capacity(n + 1);
        col_ptr.push(0);
        let nnz: usize = blocks
            .iter()
            .enumerate()
            .map(|(b, &(_, dim))| {
                let below: usize = meets.rows(b).iter().filter(|&&r| r != b).map(|&r| blocks[r].1).sum();
                dim * below + dim * (dim + 1) / 2
            })
            .sum();
        if u32::try_from(nnz).is_err() {
            return Err(FactorGraphError::SparseCholesky(format!(
                "{nnz} nonzeros in the normal equations, more than 32-bit places address"
            )));
        }
        let mut row_idx = Vec::with_capacity(nnz);
        let mut slots = vec![0usize; meets.rows.len()];
        for (b, &(first, dim)) in blocks.iter().enumerate() {
            // The block itself is its column's first row block.
            let (own, end) = (meets.ptr[b], meets.ptr[b + 1]);
            let mut at = 0;
            for i in own + 1..end {
                slots[i] = at;
                at += blocks[meets.rows[i]].1;
            }
            for j in 0..dim {
                row_idx.extend(first + j..first + dim);
                for &r in &meets.rows[own + 1..end] {
                    let (rf, rd) = blocks[r];
                    row_idx.extend(rf..rf + rd);
                }
                col_ptr.push(row_idx.len());
            }
        }
        // Where each product lands, in the order `load` visits them: a product `(row, col)`,
        // `row <= col`, of the upper triangle is the entry `(col, row)` of the lower.
        self.positions.clear();
        let products = upper_products(graph);
        self.positions.reserve(products);
        self.columns.clear();
        self.columns.reserve(products);
        self.product_ends.clear();
        // A factor's columns are counted in 32 bits.
        let column = |c: usize| {
            u32::try_from(c).map_err(|_| FactorGraphError::SparseCholesky(format!("a factor of {c} columns")))
        };
        let mut begin = 0;
        for (f, &end) in graph.factors().iter().zip(&self.structure_ends) {
            let (starts, keys) = (&self.starts[begin..end], &factor_blocks[begin..end]);
            for (i, &ga) in starts.iter().enumerate() {
                for (j, &gb) in starts.iter().enumerate() {
                    if ga > gb {
                        continue;
                    }
                    let (col_block, row_block) = (keys[i], keys[j]);
                    let (di, dj) = (f.block_dim(i), f.block_dim(j));
                    if col_block == row_block {
                        let la = f.block_offset(i);
                        for p in 0..di {
                            for q in p..dj {
                                // Below `nnz`, checked above.
                                self.positions.push((col_ptr[ga + p] + q - p) as u32);
                                self.columns.push([column(la + p)?, column(la + q)?]);
                            }
                        }
                        continue;
                    }
                    let found = meets.rows(col_block).binary_search(&row_block).map_err(|_| {
                        FactorGraphError::SparseCholesky("a product outside the pattern".into())
                    })?;
                    let slot = slots[meets.ptr[col_block] + found];
                    let (la, lb) = (f.block_offset(i), f.block_offset(j));
                    for p in 0..di {
                        for q in 0..dj {
                            self.positions.push((col_ptr[ga + p] + di - p + slot + q) as u32);
                            self.columns.push([column(la + p)?, column(lb + q)?]);
                        }
                    }
                }
            }
            self.product_ends.push(self.positions.len());
            begin = end;
        }
        self.diagonal.clear();
        self.diagonal.extend(col_ptr[..n].iter().copied());
        debug_assert_eq!(row_idx.len(), nnz);
        // faer's symbolic factorisation without an ordering reads the upper triangle.
        let upper = transposed(n, &col_ptr, &row_idx);
        let sym = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        let err = |e: &dyn std::fmt::Debug| FactorGraphError::SparseCholesky(format!("{e:?}"));
        let cholesky = factorize_symbolic_cholesky(
            upper.as_ref(),
            Side::Upper,
            SymmetricOrdering::Identity,
            // Supernodal always: faer's flop-ratio rule picks the simplicial factorisation for
            // these graphs, which the supernodal one beats by 10-26% on the cities and the
            // one-robot problems and equals on the pose graphs (docs/RESULTS.md).
            CholeskySymbolicParams {
                supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
                ..Default::default()
            },
        )
        .map_err(|e| err(&e))?;
        self.values = vec![0.0; nnz];
        let factor_scratch =
            MemBuffer::new(cholesky.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()));
        let solve_scratch = MemBuffer::new(cholesky.solve_in_place_scratch::<f64>(1, Par::Seq));
        self.pattern = Some(Pattern {
            factor: vec![0.0; cholesky.len_val()],
            matrix: sym,
            cholesky,
            factor_scratch,
            solve_scratch,
            factored: None,
        });
        self.symbolic_builds += 1;
        Ok(())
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
        if !self.same_structure(graph) {
            self.build_symbolic(graph)?;
        }
        if let Some(p) = &mut self.pattern {
            p.factored = None;
        }
        let mut values = std::mem::take(&mut self.values);
        values.fill(0.0);
        self.rhs.clear();
        self.rhs.resize(self.n, 0.0);
        // One pass over the factors: each one's products and its part of `Aᵀb` while its
        // numbers are at hand.
        let mut e = 0;
        let mut begin = 0;
        for ((f, &end), &products) in graph.factors().iter().zip(&self.structure_ends).zip(&self.product_ends)
        {
            let starts = &self.starts[begin..end];
            let a = f.matrix();
            let gram = (a.ncols() >= GRAM_COLUMNS).then(|| {
                let mut g = Mat::<f64>::zeros(a.ncols(), a.ncols());
                faer::linalg::matmul::matmul(
                    g.as_mut(),
                    faer::Accum::Replace,
                    a.transpose(),
                    a,
                    1.0,
                    Par::Seq,
                );
                g
            });
            for (&[p, q], &at) in self.columns[e..products].iter().zip(&self.positions[e..products]) {
                let (p, q) = (p as usize, q as usize);
                values[at as usize] += match &gram {
                    Some(g) => g[(p, q)],
                    None => f.column(p).iter().zip(f.column(q)).fold(0.0, |s, (x, y)| s + x * y),
                };
            }
            e = products;
            for (i, &g0) in starts.iter().enumerate() {
                let offset = f.block_offset(i);
                for c in 0..f.block_dim(i) {
                    let s = f.column(offset + c).iter().zip(f.rhs()).fold(0.0, |s, (x, b)| s + x * b);
                    self.rhs[g0 + c] += s;
                }
            }
            begin = end;
        }
        self.values = values;
        Ok(())
    }

    /// Solves `(AᵀA + λI) δ = Aᵀb` for the loaded system.
    ///
    /// # Errors
    /// [`FactorGraphError::SparseCholesky`] when the (damped) normal equations are not positive
    /// definite, e.g. gauge freedom at `λ = 0`; [`FactorGraphError::InvalidParameter`] if nothing
    /// is loaded.
    pub fn solve(&mut self, lambda: f64) -> Result<VectorValues> {
        let mut x = Col::<f64>::from_fn(self.n, |i| self.rhs[i]);
        self.factor(lambda)?;
        self.solve_in_place(&mut x)?;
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
        self.factor(lambda)?;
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
            self.solve_in_place(&mut x)?;
            out.push(self.unpack(&x)?);
        }
        Ok(out)
    }

    /// The decrease `½‖b‖² − ½‖b − Aδ‖²` of the linear model that a step `δ` solving
    /// `(AᵀA + λI) δ = Aᵀb` achieves: `½ (δᵀAᵀb + λ‖δ‖²)`, in O(n) (`None` if `δ` is not over
    /// the loaded keys).
    pub fn predicted_decrease(&self, delta: &VectorValues, lambda: f64) -> Option<f64> {
        let mut sum = 0.0;
        for (k, &(o, d)) in &self.layout {
            let v = delta.get(*k)?;
            if v.len() != d {
                return None;
            }
            for (i, vi) in v.iter().enumerate() {
                sum += vi * (self.rhs[o + i] + lambda * vi);
            }
        }
        Some(0.5 * sum)
    }

    /// The numeric Cholesky factorisation of `AᵀA + λI` on the cached symbolic one, into the
    /// reused buffer (skipped when it already holds this `λ`'s).
    fn factor(&mut self, lambda: f64) -> Result<()> {
        let Some(p) = &mut self.pattern else {
            return Err(FactorGraphError::InvalidParameter("no system loaded".into()));
        };
        if p.factored == Some(lambda) {
            return Ok(());
        }
        p.factored = None;
        self.damped.clear();
        self.damped.extend_from_slice(&self.values);
        for &d in &self.diagonal {
            self.damped[d] += lambda;
        }
        let h = SparseColMatRef::new(p.matrix.as_ref(), &self.damped);
        p.cholesky
            .factorize_numeric_llt(
                &mut p.factor,
                h,
                Side::Lower,
                LltRegularization::default(),
                Par::Seq,
                MemStack::new(&mut p.factor_scratch),
                Default::default(),
            )
            .map_err(|e| {
                FactorGraphError::SparseCholesky(format!(
                    "normal equations not positive definite ({e:?}): gauge freedom or an unobserved variable?"
                ))
            })?;
        p.factored = Some(lambda);
        Ok(())
    }

    /// `x ← (AᵀA + λI)⁻¹ x` with the last factorisation.
    fn solve_in_place(&mut self, x: &mut Col<f64>) -> Result<()> {
        let Some(p) = &mut self.pattern else {
            return Err(FactorGraphError::InvalidParameter("no system loaded".into()));
        };
        LltRef::new(&p.cholesky, &p.factor).solve_in_place_with_conj(
            Conj::No,
            x.as_mat_mut(),
            Par::Seq,
            MemStack::new(&mut p.solve_scratch),
        );
        Ok(())
    }

    /// A solution vector by key, refused if any entry is not finite.
    fn unpack(&self, x: &Col<f64>) -> Result<VectorValues> {
        if x.iter().any(|v| !v.is_finite()) {
            return Err(FactorGraphError::SparseCholesky("non-finite solution".into()));
        }
        Ok(self.layout.iter().map(|(k, &(o, d))| (*k, (o..o + d).map(|i| x[i]).collect())).collect())
    }
}
