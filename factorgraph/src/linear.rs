//! Linear factors: [`JacobianFactor`], [`GaussianFactorGraph`], and what elimination makes of
//! them, [`GaussianConditional`] and [`BayesNet`].
//!
//! A Jacobian factor is `‖A x − b‖²` over the soft rows plus the hard rows `A_h x = b_h`, with
//! `A = [A_1 … A_k]` one dense block per key.

use crate::values::VectorValues;
use crate::{FactorGraphError, Key, Result};
use faer::{Mat, MatMut, MatRef};
use std::collections::BTreeMap;

/// A linear factor `A x − b` with one dense block per key and a hard flag per row.
#[derive(Debug, Clone, PartialEq)]
pub struct JacobianFactor {
    keys: Vec<Key>,
    offsets: Vec<usize>,
    /// `A`, column-major with a column stride of its rows: a factor has a few rows, and a
    /// column padded to the SIMD alignment (as `faer::Mat` pads them, to 8 doubles) would take
    /// two to four times the memory that linearisation and assembly sweep through.
    a: Vec<f64>,
    b: Vec<f64>,
    hard: Vec<bool>,
}

impl JacobianFactor {
    /// Builds a factor from `(key, block)` pairs, the right-hand side and per-row hard flags
    /// (`hard` may be empty: all rows soft).
    ///
    /// # Errors
    /// [`FactorGraphError::DimensionMismatch`] if the blocks' rows, `b` or `hard` disagree,
    /// [`FactorGraphError::DuplicateKey`], [`FactorGraphError::NonFinite`].
    pub fn new(blocks: Vec<(Key, Mat<f64>)>, b: Vec<f64>, hard: Vec<bool>) -> Result<Self> {
        let rows = b.len();
        let mut keys = Vec::with_capacity(blocks.len());
        let mut offsets = vec![0];
        for (k, m) in &blocks {
            if m.nrows() != rows {
                return Err(FactorGraphError::DimensionMismatch {
                    key: *k,
                    expected: rows,
                    found: m.nrows(),
                });
            }
            if keys.contains(k) {
                return Err(FactorGraphError::DuplicateKey(*k));
            }
            keys.push(*k);
            offsets.push(offsets[offsets.len() - 1] + m.ncols());
        }
        let hard = if hard.is_empty() { vec![false; rows] } else { hard };
        if hard.len() != rows {
            return Err(FactorGraphError::DimensionMismatch {
                key: keys.first().copied().unwrap_or(Key::symbol('?', 0)),
                expected: rows,
                found: hard.len(),
            });
        }
        let mut a = Vec::with_capacity(rows * offsets[offsets.len() - 1]);
        for (_, m) in &blocks {
            for j in 0..m.ncols() {
                a.extend((0..rows).map(|i| m[(i, j)]));
            }
        }
        let f = JacobianFactor { keys, offsets, a, b, hard };
        f.check_finite()?;
        Ok(f)
    }

    /// Builds from a whole matrix whose columns are the keys' blocks in order.
    ///
    /// # Errors
    /// As [`JacobianFactor::new`].
    pub fn from_matrix(keys: &[(Key, usize)], a: Mat<f64>, b: Vec<f64>, hard: Vec<bool>) -> Result<Self> {
        let mut offsets = vec![0];
        let mut ks = Vec::with_capacity(keys.len());
        for (k, d) in keys {
            if ks.contains(k) {
                return Err(FactorGraphError::DuplicateKey(*k));
            }
            ks.push(*k);
            offsets.push(offsets[offsets.len() - 1] + d);
        }
        let first = ks.first().copied().unwrap_or(Key::symbol('?', 0));
        if a.ncols() != offsets[offsets.len() - 1] {
            return Err(FactorGraphError::DimensionMismatch {
                key: first,
                expected: offsets[offsets.len() - 1],
                found: a.ncols(),
            });
        }
        if a.nrows() != b.len() {
            return Err(FactorGraphError::DimensionMismatch {
                key: first,
                expected: a.nrows(),
                found: b.len(),
            });
        }
        let hard = if hard.is_empty() { vec![false; b.len()] } else { hard };
        if hard.len() != b.len() {
            return Err(FactorGraphError::DimensionMismatch {
                key: first,
                expected: b.len(),
                found: hard.len(),
            });
        }
        let a = (0..a.ncols())
            .flat_map(|j| (0..a.nrows()).map(move |i| (i, j)))
            .map(|(i, j)| a[(i, j)])
            .collect();
        let f = JacobianFactor { keys: ks, offsets, a, b, hard };
        f.check_finite()?;
        Ok(f)
    }

    /// A factor of soft rows over `keys` (with their widths, in block order) from `a`,
    /// column-major with a column stride of `b.len()`: what an elimination step lays out.
    ///
    /// # Errors
    /// [`FactorGraphError::NonFinite`].
    pub(crate) fn from_column_major(keys: &[(Key, usize)], a: Vec<f64>, b: Vec<f64>) -> Result<Self> {
        let mut offsets = Vec::with_capacity(keys.len() + 1);
        offsets.push(0);
        for (_, d) in keys {
            offsets.push(offsets[offsets.len() - 1] + d);
        }
        debug_assert_eq!(a.len(), b.len() * offsets[offsets.len() - 1]);
        let hard = vec![false; b.len()];
        let f = JacobianFactor { keys: keys.iter().map(|(k, _)| *k).collect(), offsets, a, b, hard };
        f.check_finite()?;
        Ok(f)
    }

    /// Makes this factor an all-zero one of `rows` rows over `columns` (soft rows), keeping its
    /// storage where the shape is the same: what an in-place relinearisation writes into.
    /// Returns whether the shape changed.
    pub(crate) fn reshape(
        &mut self,
        columns: impl Iterator<Item = (Key, usize)> + Clone,
        rows: usize,
    ) -> bool {
        let changed = !self.has_shape(columns.clone(), rows);
        if changed {
            self.keys.clear();
            self.keys.extend(columns.clone().map(|(k, _)| k));
            self.offsets.clear();
            self.offsets.push(0);
            for (_, d) in columns {
                self.offsets.push(self.offsets[self.offsets.len() - 1] + d);
            }
            self.a.clear();
            self.a.resize(rows * self.offsets[self.offsets.len() - 1], 0.0);
            self.b.clear();
            self.b.resize(rows, 0.0);
        }
        self.hard.clear();
        self.hard.resize(rows, false);
        changed
    }

    /// Whether the factor has `rows` rows over exactly these `(key, dimension)` blocks.
    pub(crate) fn has_shape(
        &self,
        mut columns: impl Iterator<Item = (Key, usize)> + Clone,
        rows: usize,
    ) -> bool {
        self.b.len() == rows
            && self.keys.len() == columns.clone().count()
            && self
                .keys
                .iter()
                .zip(self.offsets.windows(2))
                .all(|(k, w)| columns.next() == Some((*k, w[1] - w[0])))
    }

    /// `A`, `b` and the hard flags to write into.
    pub(crate) fn parts_mut(&mut self) -> (faer::MatMut<'_, f64>, &mut [f64], &mut [bool]) {
        let (rows, cols) = (self.b.len(), self.offsets[self.offsets.len() - 1]);
        (MatMut::from_column_major_slice_mut(&mut self.a, rows, cols), &mut self.b, &mut self.hard)
    }

    /// An empty factor to [`JacobianFactor::reshape`].
    pub(crate) fn empty() -> Self {
        JacobianFactor { keys: Vec::new(), offsets: vec![0], a: Vec::new(), b: Vec::new(), hard: Vec::new() }
    }

    /// Refuses non-finite entries, naming the keys.
    pub(crate) fn check_finite(&self) -> Result<()> {
        if self.a.iter().any(|v| !v.is_finite()) || self.b.iter().any(|v| !v.is_finite()) {
            return Err(FactorGraphError::NonFinite { what: format!("linear factor on {:?}", self.keys) });
        }
        Ok(())
    }

    /// The keys, in block order.
    pub fn keys(&self) -> &[Key] {
        &self.keys
    }

    /// Column dimension of block `i`.
    pub fn block_dim(&self, i: usize) -> usize {
        self.offsets[i + 1] - self.offsets[i]
    }

    /// Column offset of block `i` in [`JacobianFactor::matrix`].
    pub fn block_offset(&self, i: usize) -> usize {
        self.offsets[i]
    }

    /// Block `i` of `A`.
    pub fn block(&self, i: usize) -> MatRef<'_, f64> {
        self.matrix().get(.., self.offsets[i]..self.offsets[i + 1])
    }

    /// Column `c` of `A`.
    pub(crate) fn column(&self, c: usize) -> &[f64] {
        let rows = self.b.len();
        &self.a[c * rows..(c + 1) * rows]
    }

    /// The whole `A`.
    pub fn matrix(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.a, self.b.len(), self.offsets[self.offsets.len() - 1])
    }

    /// The right-hand side `b`.
    pub fn rhs(&self) -> &[f64] {
        &self.b
    }

    /// Per-row hard flags.
    pub fn hard_rows(&self) -> &[bool] {
        &self.hard
    }

    /// Whether any row is hard.
    pub fn has_hard_rows(&self) -> bool {
        self.hard.iter().any(|h| *h)
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.b.len()
    }

    /// `A x − b`, with zero for keys `x` lacks.
    pub fn residual(&self, x: &VectorValues) -> Vec<f64> {
        let mut r: Vec<f64> = self.b.iter().map(|v| -v).collect();
        for (i, k) in self.keys.iter().enumerate() {
            if let Some(xk) = x.get(*k) {
                let blk = self.block(i);
                for (c, xv) in xk.iter().enumerate().take(blk.ncols()) {
                    for row in 0..blk.nrows() {
                        r[row] += blk[(row, c)] * xv;
                    }
                }
            }
        }
        r
    }

    /// `½‖A x − b‖²` over the soft rows.
    pub fn error(&self, x: &VectorValues) -> f64 {
        // Small factors (the common case) need no allocation.
        let mut small = [0.0f64; 8];
        let mut large = Vec::new();
        let r: &mut [f64] = if self.rows() <= small.len() {
            &mut small[..self.rows()]
        } else {
            large.resize(self.rows(), 0.0);
            &mut large
        };
        for (ri, b) in r.iter_mut().zip(&self.b) {
            *ri = -b;
        }
        for (i, k) in self.keys.iter().enumerate() {
            if let Some(xk) = x.get(*k) {
                let blk = self.block(i);
                for (c, xv) in xk.iter().enumerate().take(blk.ncols()) {
                    for (row, ri) in r.iter_mut().enumerate() {
                        *ri += blk[(row, c)] * xv;
                    }
                }
            }
        }
        0.5 * r.iter().zip(&self.hard).filter(|(_, h)| !**h).map(|(v, _)| v * v).sum::<f64>()
    }

    /// Largest `|A x − b|` over the hard rows (0 without hard rows).
    pub fn constraint_violation(&self, x: &VectorValues) -> f64 {
        let r = self.residual(x);
        r.iter().zip(&self.hard).filter(|(_, h)| **h).fold(0.0, |m, (v, _)| m.max(v.abs()))
    }

    /// Adds `scale · Aᵀ(A x − b)` restricted to the soft rows into `g` (the gradient of the soft
    /// error times `scale`).
    pub fn accumulate_gradient(&self, x: &VectorValues, scale: f64, g: &mut VectorValues) {
        let r = self.residual(x);
        for (i, k) in self.keys.iter().enumerate() {
            let blk = self.block(i);
            let entry = g.get_mut(*k);
            let mut local = vec![0.0; blk.ncols()];
            for c in 0..blk.ncols() {
                for row in 0..blk.nrows() {
                    if !self.hard[row] {
                        local[c] += blk[(row, c)] * r[row];
                    }
                }
            }
            match entry {
                Some(e) => {
                    for (e, l) in e.iter_mut().zip(&local) {
                        *e += scale * l;
                    }
                }
                None => g.insert(*k, local.iter().map(|v| v * scale).collect()),
            }
        }
    }
}

/// A set of linear factors.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GaussianFactorGraph {
    factors: Vec<JacobianFactor>,
}

impl GaussianFactorGraph {
    /// Empty.
    pub fn new() -> Self {
        Self::default()
    }

    /// The factors, to relinearise in place.
    pub(crate) fn factors_mut(&mut self) -> &mut Vec<JacobianFactor> {
        &mut self.factors
    }

    /// Adds a factor.
    pub fn add(&mut self, f: JacobianFactor) {
        self.factors.push(f);
    }

    /// The factors.
    pub fn factors(&self) -> &[JacobianFactor] {
        &self.factors
    }

    /// Takes the factors out.
    pub fn into_factors(self) -> Vec<JacobianFactor> {
        self.factors
    }

    /// Number of factors.
    pub fn len(&self) -> usize {
        self.factors.len()
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.factors.is_empty()
    }

    /// The dimension of every key, checking that all factors agree.
    ///
    /// # Errors
    /// [`FactorGraphError::DimensionMismatch`] if two factors give a key different widths.
    pub fn dims(&self) -> Result<BTreeMap<Key, usize>> {
        // Sorted by key, then by place (every key of every factor), and packed: a graph's keys
        // recur in many factors, and one sort costs less than a map lookup per key.
        let mut all: Vec<(Key, usize, usize)> =
            Vec::with_capacity(self.factors.iter().map(|f| f.keys().len()).sum());
        for f in &self.factors {
            for (i, k) in f.keys().iter().enumerate() {
                all.push((*k, all.len(), f.block_dim(i)));
            }
        }
        all.sort_unstable_by_key(|&(k, at, _)| (k, at));
        let mut dims: Vec<(Key, usize)> = Vec::new();
        for (k, _, d) in all {
            match dims.last() {
                Some(&(last, expected)) if last == k => {
                    if expected != d {
                        return Err(FactorGraphError::DimensionMismatch { key: k, expected, found: d });
                    }
                }
                _ => dims.push((k, d)),
            }
        }
        Ok(dims.into_iter().collect())
    }

    /// `½ Σ ‖A_i x − b_i‖²` over soft rows.
    pub fn error(&self, x: &VectorValues) -> f64 {
        self.factors.iter().map(|f| f.error(x)).sum()
    }

    /// `½ Σ ‖b_i‖²` over soft rows: [`GaussianFactorGraph::error`] at `x = 0`, the same bits
    /// without touching the matrices.
    pub fn error_at_zero(&self) -> f64 {
        self.factors
            .iter()
            .map(|f| 0.5 * f.b.iter().zip(&f.hard).filter(|(_, h)| !**h).map(|(b, _)| b * b).sum::<f64>())
            .sum()
    }

    /// Largest hard-row residual.
    pub fn constraint_violation(&self, x: &VectorValues) -> f64 {
        self.factors.iter().fold(0.0, |m, f| m.max(f.constraint_violation(x)))
    }

    /// Whether any factor has hard rows.
    pub fn has_hard_rows(&self) -> bool {
        self.factors.iter().any(|f| f.has_hard_rows())
    }

    /// The gradient `Aᵀ(A x − b)` of the soft error.
    pub fn gradient(&self, x: &VectorValues) -> VectorValues {
        let mut g = VectorValues::new();
        for f in &self.factors {
            f.accumulate_gradient(x, 1.0, &mut g);
        }
        g
    }

    /// The whole system as dense `(A, b, hard)` with columns in `order` (each key's block in turn).
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidOrdering`] if `order` misses a key of the graph,
    /// [`FactorGraphError::DimensionMismatch`] as [`GaussianFactorGraph::dims`].
    pub fn to_dense(&self, order: &[Key]) -> Result<(Mat<f64>, Vec<f64>, Vec<bool>)> {
        let dims = self.dims()?;
        let mut offset = BTreeMap::new();
        let mut n = 0;
        for k in order {
            let d = *dims.get(k).ok_or(FactorGraphError::KeyNotFound(*k))?;
            offset.insert(*k, n);
            n += d;
        }
        let m: usize = self.factors.iter().map(|f| f.rows()).sum();
        let mut a = Mat::zeros(m, n);
        let mut b = Vec::with_capacity(m);
        let mut hard = Vec::with_capacity(m);
        let mut row = 0;
        for f in &self.factors {
            for (i, k) in f.keys().iter().enumerate() {
                let o = *offset
                    .get(k)
                    .ok_or_else(|| FactorGraphError::InvalidOrdering(format!("order lacks {k}")))?;
                let blk = f.block(i);
                for c in 0..blk.ncols() {
                    for r in 0..blk.nrows() {
                        a[(row + r, o + c)] = blk[(r, c)];
                    }
                }
            }
            b.extend_from_slice(f.rhs());
            hard.extend_from_slice(f.hard_rows());
            row += f.rows();
        }
        Ok((a, b, hard))
    }
}

/// A Gaussian conditional `R x_f + S x_s = d` on frontal keys given separator keys.
///
/// `R` is upper triangular. Soft rows carry unit noise; hard rows (from direct elimination of
/// constraints) are exact. So `x_f = R⁻¹(d − S x_s + e)` with `e ~ N(0, D)`, `D` the diagonal
/// with 1 on soft rows and 0 on hard rows.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianConditional {
    pub(crate) frontals: Vec<(Key, usize)>,
    pub(crate) separators: Vec<(Key, usize)>,
    pub(crate) r: Mat<f64>,
    pub(crate) s: Mat<f64>,
    pub(crate) d: Vec<f64>,
    pub(crate) hard: Vec<bool>,
}

impl GaussianConditional {
    /// Frontal keys with their dimensions.
    pub fn frontals(&self) -> &[(Key, usize)] {
        &self.frontals
    }

    /// Separator keys with their dimensions.
    pub fn separators(&self) -> &[(Key, usize)] {
        &self.separators
    }

    /// The upper-triangular `R`.
    pub fn r(&self) -> MatRef<'_, f64> {
        self.r.as_ref()
    }

    /// The separator block `S`.
    pub fn s(&self) -> MatRef<'_, f64> {
        self.s.as_ref()
    }

    /// The right-hand side `d`.
    pub fn d(&self) -> &[f64] {
        &self.d
    }

    /// Per-row hard flags.
    pub fn hard_rows(&self) -> &[bool] {
        &self.hard
    }

    /// Solves for the frontals given the separators' values in `x`, inserting them into `x`.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] if a separator has no value yet.
    pub fn solve_into(&self, x: &mut VectorValues) -> Result<()> {
        let n = self.d.len();
        let mut rhs = self.d.clone();
        let mut col = 0;
        for (k, dim) in &self.separators {
            let v = x.get(*k).ok_or(FactorGraphError::KeyNotFound(*k))?;
            for c in 0..*dim {
                let vc = v[c];
                if vc != 0.0 {
                    for i in 0..n {
                        rhs[i] -= self.s[(i, col + c)] * vc;
                    }
                }
            }
            col += dim;
        }
        for i in (0..n).rev() {
            let mut acc = rhs[i];
            for j in i + 1..n {
                acc -= self.r[(i, j)] * rhs[j];
            }
            rhs[i] = acc / self.r[(i, i)];
        }
        let mut o = 0;
        for (k, dim) in &self.frontals {
            x.insert(*k, rhs[o..o + dim].to_vec());
            o += dim;
        }
        Ok(())
    }
}

/// The result of elimination: conditionals in elimination order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BayesNet {
    pub(crate) conditionals: Vec<GaussianConditional>,
}

impl BayesNet {
    /// The conditionals, in the order their frontals were eliminated.
    pub fn conditionals(&self) -> &[GaussianConditional] {
        &self.conditionals
    }

    /// Number of conditionals.
    pub fn len(&self) -> usize {
        self.conditionals.len()
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.conditionals.is_empty()
    }

    /// Appends the conditionals of `other`, a net over other frontals (e.g. of an independent
    /// part of the same graph): back-substitution solves them first.
    pub fn append(&mut self, other: BayesNet) {
        self.conditionals.extend(other.conditionals);
    }

    /// Back-substitution: solves every frontal, last eliminated first.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] if a separator is neither a frontal here nor given
    /// (use [`BayesNet::back_substitute_given`] after a partial elimination).
    pub fn back_substitute(&self) -> Result<VectorValues> {
        self.back_substitute_given(VectorValues::new())
    }

    /// Back-substitution with the values of the keys that were not eliminated given.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] if a separator has no value.
    pub fn back_substitute_given(&self, given: VectorValues) -> Result<VectorValues> {
        let mut x = given;
        for c in self.conditionals.iter().rev() {
            c.solve_into(&mut x)?;
        }
        Ok(x)
    }

    /// The net that an elimination of `graph` (its factors) would give if `graph` had this net's
    /// information:
    /// every conditional keeps its `R` and `S`, and takes the right-hand side `d` for which the
    /// net's `½‖R x − d‖²` has `graph`'s gradient at `x = 0` on the frontals. Also returns what
    /// is left of `graph`'s gradient on the separators (`Aᵀb` minus what the conditionals carry):
    /// the right-hand side the factor left over by elimination takes, `Rᵀd` of it equal to this.
    ///
    /// With `graph` a relinearisation of the graph this net was eliminated from, the net and the
    /// left-over factor so give a quasi-Newton step with the old information and the new
    /// gradient, at the cost of one pass over the conditionals; where the step is zero, the new
    /// gradient is zero on the frontals too.
    ///
    /// # Errors
    /// [`FactorGraphError::Unsupported`] for hard rows (their right-hand side is a constraint,
    /// not a gradient); [`FactorGraphError::DimensionMismatch`] when `graph` gives a key another
    /// width; [`FactorGraphError::InvalidOrdering`] when a conditional has a separator that an
    /// earlier one eliminated (not a net of one elimination).
    pub fn refit<'a>(
        &self,
        graph: impl IntoIterator<Item = &'a JacobianFactor>,
    ) -> Result<(BayesNet, VectorValues)> {
        Self::refit_conditionals(&self.conditionals, graph)
    }

    /// [`BayesNet::refit`] of some consecutive conditionals of a net (those of an independent
    /// part of its graph, say) without copying them first.
    ///
    /// # Errors
    /// As [`BayesNet::refit`].
    pub fn refit_conditionals<'a>(
        conditionals: &[GaussianConditional],
        graph: impl IntoIterator<Item = &'a JacobianFactor>,
    ) -> Result<(BayesNet, VectorValues)> {
        let old = conditionals;
        let unsupported = || Err(FactorGraphError::Unsupported("refitting a net with hard rows".into()));
        if old.iter().any(|c| c.hard.iter().any(|h| *h)) {
            return unsupported();
        }
        // Aᵀb, key by key.
        let mut g = VectorValues::new();
        for f in graph {
            if f.has_hard_rows() {
                return unsupported();
            }
            for (i, k) in f.keys().iter().enumerate() {
                let blk = f.block(i);
                let sum =
                    (0..blk.ncols()).map(|c| (0..blk.nrows()).map(|r| blk[(r, c)] * f.b[r]).sum::<f64>());
                match g.get_mut(*k) {
                    Some(e) if e.len() == blk.ncols() => e.iter_mut().zip(sum).for_each(|(e, s)| *e += s),
                    Some(e) => {
                        return Err(FactorGraphError::DimensionMismatch {
                            key: *k,
                            expected: e.len(),
                            found: blk.ncols(),
                        });
                    }
                    None => g.insert(*k, sum.collect()),
                }
            }
        }
        // In elimination order: Rᵢᵀ dᵢ is what is left on the frontals, and Sᵢᵀ dᵢ leaves the
        // separators.
        let mut conditionals = Vec::with_capacity(old.len());
        let mut eliminated = std::collections::BTreeSet::new();
        for c in old {
            let mut d = Vec::with_capacity(c.d.len());
            for (k, dim) in &c.frontals {
                match g.remove(*k) {
                    Some(v) if v.len() == *dim => d.extend(v),
                    Some(v) => {
                        return Err(FactorGraphError::DimensionMismatch {
                            key: *k,
                            expected: *dim,
                            found: v.len(),
                        });
                    }
                    None => d.extend(std::iter::repeat_n(0.0, *dim)),
                }
                eliminated.insert(*k);
            }
            // Rᵀ is lower triangular: forward substitution.
            for i in 0..d.len() {
                let mut acc = d[i];
                for j in 0..i {
                    acc -= c.r[(j, i)] * d[j];
                }
                d[i] = acc / c.r[(i, i)];
            }
            let mut col = 0;
            for (k, dim) in &c.separators {
                if eliminated.contains(k) {
                    return Err(FactorGraphError::InvalidOrdering(format!(
                        "{k} is a separator after its own conditional"
                    )));
                }
                let left: Vec<f64> =
                    (0..*dim).map(|j| -(0..d.len()).map(|i| c.s[(i, col + j)] * d[i]).sum::<f64>()).collect();
                match g.get_mut(*k) {
                    Some(e) => e.iter_mut().zip(&left).for_each(|(e, l)| *e += l),
                    None => g.insert(*k, left),
                }
                col += dim;
            }
            conditionals.push(GaussianConditional { d, ..c.clone() });
        }
        Ok((BayesNet { conditionals }, g))
    }
}
