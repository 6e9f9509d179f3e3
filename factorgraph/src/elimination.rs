//! Variable elimination with QR, and *direct elimination* of hard rows.
//!
//! Eliminating frontal variables `x_f` from the factors that touch them stacks their rows into
//! one dense system `[A_f A_s | b]` (`x_s`: the separator) and processes it column by column:
//!
//! * **Soft column** (no remaining hard row has a non-zero in it): a Householder reflection
//!   over the remaining soft rows zeroes the column below its pivot (square-root SAM's QR).
//!   The pivot row is a soft conditional row.
//! * **Hard column** (some remaining hard row `c` has `c_j ≠ 0`): direct elimination. The hard
//!   row with the largest `|c_j|` is the pivot (partial pivoting); `x_j` is solved from it
//!   exactly and substituted into every other remaining row (`row −= (row_j / c_j) · c`), hard
//!   or soft. Soft rows keep their whitening: a substitution by an exact relation adds no noise.
//!   The pivot row is a hard conditional row.
//!
//! When every frontal column is done, the pivot rows form the [`GaussianConditional`]
//! `R x_f + S x_s = d` (upper triangular `R`, a flag per row). Remaining hard rows have no frontal
//! part: they carry on to the separator as hard rows of the new factor (or, if they vanished
//! entirely, were linearly dependent on the pivots: an error). Remaining soft rows are
//! compressed by QR over the separator into at most `dim(x_s)` rows. A variable partly fixed by
//! hard rows gets hard pivots for some columns and soft ones for the rest.
//!
//! [`eliminate_sequential`] runs this along an [`Ordering`]; [`eliminate_partial`] stops after a
//! given set of keys and returns the remaining graph, which is the exact (Gaussian) joint
//! density on the other keys (the paper's observation (a), section II-A).

use crate::linear::{BayesNet, GaussianConditional, GaussianFactorGraph, JacobianFactor};
use crate::ordering::Ordering;
use crate::values::VectorValues;
use crate::{FactorGraphError, Key, Result};
use faer::Mat;
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// A hard row's pivot must be at least this fraction of the row's largest entry.
const HARD_PIVOT_TOL: f64 = 1e-10;
/// A soft pivot below this fraction of its column's original norm means rank deficiency.
const RANK_TOL: f64 = 1e-10;
/// Group keys into one elimination step while the separator is at least this wide ...
const SUPERNODE_MIN_SEPARATOR: usize = 24;
/// ... and the group's frontal dimension below this.
const SUPERNODE_MAX_DIM: usize = 48;

/// Dense row-major working matrix for one elimination step.
struct Stack {
    cols: usize,
    data: Vec<f64>,
}

impl Stack {
    fn row(&self, r: usize) -> &[f64] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }
    fn at(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.cols + c]
    }
    fn set(&mut self, r: usize, c: usize, v: f64) {
        self.data[r * self.cols + c] = v;
    }
    /// `row[dst] -= f · row[src]` over columns `from..`.
    fn axpy_rows(&mut self, dst: usize, src: usize, f: f64, from: usize) {
        let c = self.cols;
        let (s, d) = if src < dst {
            let (a, b) = self.data.split_at_mut(dst * c);
            (&a[src * c..(src + 1) * c], &mut b[..c])
        } else {
            let (a, b) = self.data.split_at_mut(src * c);
            (&b[..c], &mut a[dst * c..(dst + 1) * c])
        };
        for k in from..c {
            d[k] -= f * s[k];
        }
    }

    /// Householder reflection over `rows` on column `j` (columns `j..` are updated).
    /// Returns the pivot value, or `None` when the column is zero on those rows.
    fn householder(&mut self, rows: &[usize], j: usize, scratch: &mut Vec<f64>) -> Option<f64> {
        let alpha2: f64 = rows.iter().map(|&r| self.at(r, j).powi(2)).sum();
        if alpha2 == 0.0 {
            return None;
        }
        let alpha = alpha2.sqrt();
        let first = rows[0];
        let x0 = self.at(first, j);
        let beta = if x0 >= 0.0 { -alpha } else { alpha };
        let v0 = x0 - beta;
        let vtv = v0 * v0 + (alpha2 - x0 * x0);
        if vtv <= 0.0 {
            return Some(x0);
        }
        let cols = self.cols;
        scratch.clear();
        scratch.resize(cols - j - 1, 0.0);
        // s_k = Σ v_r M[r][k]
        for (idx, &r) in rows.iter().enumerate() {
            let v = if idx == 0 { v0 } else { self.at(r, j) };
            if v == 0.0 {
                continue;
            }
            let row = &self.data[r * cols + j + 1..(r + 1) * cols];
            for (s, m) in scratch.iter_mut().zip(row) {
                *s += v * m;
            }
        }
        let scale = 2.0 / vtv;
        for (idx, &r) in rows.iter().enumerate() {
            let v = if idx == 0 { v0 } else { self.at(r, j) };
            if v != 0.0 {
                let f = scale * v;
                let row = &mut self.data[r * cols + j + 1..(r + 1) * cols];
                for (m, s) in row.iter_mut().zip(scratch.iter()) {
                    *m -= f * s;
                }
            }
            self.set(r, j, 0.0);
        }
        self.set(first, j, beta);
        Some(beta)
    }
}

/// Eliminates `frontals` from `factors` (all of which should involve at least one frontal):
/// returns the conditional on the frontals and the new factor on the separator (`None` when
/// nothing is left on it).
///
/// # Errors
/// [`FactorGraphError::RankDeficient`] if the factors do not determine a frontal,
/// [`FactorGraphError::DependentConstraints`] / [`FactorGraphError::InconsistentConstraints`]
/// for hard rows that are redundant or contradictory, [`FactorGraphError::DimensionMismatch`]
/// if the factors disagree on a key's width, [`FactorGraphError::KeyNotFound`] for a frontal no
/// factor involves.
pub fn eliminate(
    factors: &[&JacobianFactor],
    frontals: &[Key],
) -> Result<(GaussianConditional, Option<JacobianFactor>)> {
    eliminate_ranked(factors, frontals, None)
}

/// [`eliminate`] with the separator's columns ordered by `rank` (position in the elimination
/// order; keys without a rank go last, by key). Sequential elimination passes its ordering so
/// that each new factor is upper triangular in the order its variables will be eliminated: the
/// next elimination then finds the frontal column in the factor's first rows only, and the QR
/// that compresses the separator touches only the few new rows (O(s²) per step instead of O(s³)
/// for a dense separator of width s).
fn eliminate_ranked(
    factors: &[&JacobianFactor],
    frontals: &[Key],
    rank: Option<&HashMap<Key, usize>>,
) -> Result<(GaussianConditional, Option<JacobianFactor>)> {
    if frontals.is_empty() {
        return Err(FactorGraphError::InvalidOrdering("no frontal variables to eliminate".into()));
    }
    // Dimensions and column layout: frontals first, then separators in key order, then b.
    let mut dims: BTreeMap<Key, usize> = BTreeMap::new();
    for f in factors {
        for (i, k) in f.keys().iter().enumerate() {
            let d = f.block_dim(i);
            if let Some(old) = dims.insert(*k, d)
                && old != d
            {
                return Err(FactorGraphError::DimensionMismatch { key: *k, expected: old, found: d });
            }
        }
    }
    let mut col_of: HashMap<Key, usize> = HashMap::new();
    let mut frontal_dims = Vec::with_capacity(frontals.len());
    let mut nf = 0;
    for k in frontals {
        let d = *dims.get(k).ok_or(FactorGraphError::RankDeficient { near: *k })?;
        if col_of.insert(*k, nf).is_some() {
            return Err(FactorGraphError::DuplicateKey(*k));
        }
        frontal_dims.push((*k, d));
        nf += d;
    }
    let frontal_set: BTreeSet<Key> = frontals.iter().copied().collect();
    let mut separators: Vec<(Key, usize)> =
        dims.iter().filter(|(k, _)| !frontal_set.contains(k)).map(|(k, d)| (*k, *d)).collect();
    if let Some(rank) = rank {
        separators.sort_by_key(|(k, _)| (rank.get(k).copied().unwrap_or(usize::MAX), *k));
    }
    let mut ncols = nf;
    for (k, d) in &separators {
        col_of.insert(*k, ncols);
        ncols += d;
    }
    let ns = ncols - nf;
    let rhs_col = ncols;
    let cols = ncols + 1;
    let rows: usize = factors.iter().map(|f| f.rows()).sum();

    let mut m = Stack { cols, data: vec![0.0; rows * cols] };
    let mut hard = Vec::with_capacity(rows);
    let mut r0 = 0;
    for f in factors {
        let a = f.matrix();
        for (i, k) in f.keys().iter().enumerate() {
            let c0 = col_of[k];
            let off = f.block_offset(i);
            for c in 0..f.block_dim(i) {
                for r in 0..f.rows() {
                    m.set(r0 + r, c0 + c, a[(r, off + c)]);
                }
            }
        }
        for (r, b) in f.rhs().iter().enumerate() {
            m.set(r0 + r, rhs_col, *b);
        }
        hard.extend_from_slice(f.hard_rows());
        r0 += f.rows();
    }

    // Scales for the tolerances, from the original numbers.
    let mut col_scale = vec![0.0f64; ncols];
    let mut row_scale = vec![0.0f64; rows];
    for r in 0..rows {
        for (c, v) in m.row(r)[..ncols].iter().enumerate() {
            col_scale[c] += v * v;
            row_scale[r] = row_scale[r].max(v.abs());
        }
    }
    let col_scale: Vec<f64> = col_scale.into_iter().map(f64::sqrt).collect();
    let key_of_col = |c: usize| -> Key {
        let mut acc = 0;
        for (k, d) in frontal_dims.iter().chain(separators.iter()) {
            acc += d;
            if c < acc {
                return *k;
            }
        }
        frontals[0]
    };

    let mut soft: Vec<usize> = (0..rows).filter(|&r| !hard[r]).collect();
    let mut hard_rows: Vec<usize> = (0..rows).filter(|&r| hard[r]).collect();
    let mut pivots: Vec<(usize, bool)> = Vec::with_capacity(nf);
    let mut scratch = Vec::new();
    for j in 0..nf {
        // Direct elimination if a hard row can pivot on this column.
        let best = hard_rows
            .iter()
            .enumerate()
            .map(|(i, &r)| (i, r, m.at(r, j).abs()))
            .filter(|&(_, r, v)| v > HARD_PIVOT_TOL * row_scale[r].max(f64::MIN_POSITIVE))
            .max_by(|a, b| a.2.total_cmp(&b.2));
        if let Some((i, p, _)) = best {
            hard_rows.swap_remove(i);
            let pv = m.at(p, j);
            for &r in hard_rows.iter().chain(soft.iter()) {
                let v = m.at(r, j);
                if v != 0.0 {
                    m.axpy_rows(r, p, v / pv, j + 1);
                    m.set(r, j, 0.0);
                }
            }
            pivots.push((p, true));
            continue;
        }
        for &r in &hard_rows {
            m.set(r, j, 0.0);
        }
        let near = key_of_col(j);
        match m.householder(&soft, j, &mut scratch) {
            Some(beta) if beta.abs() > RANK_TOL * col_scale[j] && col_scale[j] > 0.0 => {
                pivots.push((soft.remove(0), false));
            }
            _ => return Err(FactorGraphError::RankDeficient { near }),
        }
    }
    let last_frontal = frontals[frontals.len() - 1];

    // Hard rows left over must still say something about the separator.
    for &r in &hard_rows {
        let sep_max = m.row(r)[nf..ncols].iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if sep_max <= HARD_PIVOT_TOL * row_scale[r].max(f64::MIN_POSITIVE) {
            let b = m.at(r, rhs_col).abs();
            let b_scale = row_scale[r].max(1.0);
            return Err(if b <= 1e-9 * b_scale {
                FactorGraphError::DependentConstraints { near: last_frontal }
            } else {
                FactorGraphError::InconsistentConstraints { near: last_frontal }
            });
        }
    }

    // Compress the soft rows over the separator.
    let mut kept_soft = Vec::new();
    if ns > 0 {
        let mut remaining = soft;
        for c in nf..ncols {
            if remaining.is_empty() {
                break;
            }
            match m.householder(&remaining, c, &mut scratch) {
                Some(beta) if beta.abs() > 1e-14 * col_scale[c] => kept_soft.push(remaining.remove(0)),
                _ => {
                    for &r in &remaining {
                        m.set(r, c, 0.0);
                    }
                }
            }
        }
    }

    let conditional = GaussianConditional {
        frontals: frontal_dims,
        separators: separators.clone(),
        r: Mat::from_fn(nf, nf, |i, c| if c >= i { m.at(pivots[i].0, c) } else { 0.0 }),
        s: Mat::from_fn(nf, ns, |i, c| m.at(pivots[i].0, nf + c)),
        d: pivots.iter().map(|&(p, _)| m.at(p, rhs_col)).collect(),
        hard: pivots.iter().map(|&(_, h)| h).collect(),
    };
    let new_rows: Vec<(usize, bool)> =
        kept_soft.iter().map(|&r| (r, false)).chain(hard_rows.iter().map(|&r| (r, true))).collect();
    let new_factor = if new_rows.is_empty() || ns == 0 {
        None
    } else {
        let a = Mat::from_fn(new_rows.len(), ns, |i, c| m.at(new_rows[i].0, nf + c));
        let b = new_rows.iter().map(|&(r, _)| m.at(r, rhs_col)).collect();
        let h = new_rows.iter().map(|&(_, h)| h).collect();
        Some(JacobianFactor::from_matrix(&separators, a, b, h)?)
    };
    Ok((conditional, new_factor))
}

/// Eliminates the keys of `order` one at a time, returning the Bayes net and the factors left.
fn eliminate_keys(factors: Vec<JacobianFactor>, order: &[Key]) -> Result<(BayesNet, Vec<JacobianFactor>)> {
    let mut involved: HashMap<Key, Vec<usize>> = HashMap::new();
    for (i, f) in factors.iter().enumerate() {
        for k in f.keys() {
            involved.entry(*k).or_default().push(i);
        }
    }
    let mut slots: Vec<Option<JacobianFactor>> = factors.into_iter().map(Some).collect();
    let rank: HashMap<Key, usize> = order.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let mut net = BayesNet::default();
    let mut pos = 0;
    while pos < order.len() {
        let key = order[pos];
        let ids = involved.remove(&key).unwrap_or_default();
        let mut taken: Vec<JacobianFactor> = ids.into_iter().filter_map(|i| slots[i].take()).collect();
        if taken.is_empty() {
            return Err(FactorGraphError::RankDeficient { near: key });
        }
        // Supernode: while the separator is wide, eliminate the next keys of the order that lie
        // in it together with this one, so that the wide dense block is stacked once per group
        // rather than once per key. (Joint elimination of any set of keys with all their
        // factors is exact; the grouping only changes the cost.)
        let mut frontals = vec![key];
        let mut frontal_dim: usize =
            taken[0].keys().iter().position(|k| *k == key).map_or(0, |i| taken[0].block_dim(i));
        while pos + frontals.len() < order.len() && frontal_dim < SUPERNODE_MAX_DIM {
            let next = order[pos + frontals.len()];
            let mut sep: HashMap<Key, usize> = HashMap::new();
            for f in &taken {
                for (i, k) in f.keys().iter().enumerate() {
                    if !frontals.contains(k) {
                        sep.insert(*k, f.block_dim(i));
                    }
                }
            }
            let sep_dim: usize = sep.values().sum();
            let Some(&next_dim) = sep.get(&next) else { break };
            if sep_dim < SUPERNODE_MIN_SEPARATOR {
                break;
            }
            let ids = involved.remove(&next).unwrap_or_default();
            taken.extend(ids.into_iter().filter_map(|i| slots[i].take()));
            frontals.push(next);
            frontal_dim += next_dim;
        }
        let refs: Vec<&JacobianFactor> = taken.iter().collect();
        let (conditional, new_factor) = eliminate_ranked(&refs, &frontals, Some(&rank))?;
        net.conditionals.push(conditional);
        if let Some(f) = new_factor {
            let id = slots.len();
            for k in f.keys() {
                involved.entry(*k).or_default().push(id);
            }
            slots.push(Some(f));
        }
        pos += frontals.len();
    }
    Ok((net, slots.into_iter().flatten().collect()))
}

/// Eliminates every variable in `ordering`, which must list each key of `graph` once.
///
/// # Errors
/// [`FactorGraphError::InvalidOrdering`] if the ordering and the graph's keys differ; the
/// errors of [`eliminate`].
pub fn eliminate_sequential(graph: &GaussianFactorGraph, ordering: &Ordering) -> Result<BayesNet> {
    let dims = graph.dims()?;
    if ordering.len() != dims.len() || ordering.keys().iter().any(|k| !dims.contains_key(k)) {
        return Err(FactorGraphError::InvalidOrdering(format!(
            "the ordering has {} keys, the graph {}; they must be the same set",
            ordering.len(),
            dims.len()
        )));
    }
    let (net, _) = eliminate_keys(graph.factors().to_vec(), ordering.keys())?;
    Ok(net)
}

/// Solves `min ‖A x − b‖²` subject to the hard rows, with an AMD ordering.
///
/// # Errors
/// As [`eliminate_sequential`].
pub fn solve(graph: &GaussianFactorGraph) -> Result<VectorValues> {
    let ordering = Ordering::amd(graph)?;
    eliminate_sequential(graph, &ordering)?.back_substitute()
}

/// Partial elimination: eliminates `keys` (in an AMD order of their sub-graph) and returns the
/// Bayes net over them and the remaining graph on the other keys, which is the exact joint
/// density on those keys implied by all factors.
///
/// # Errors
/// [`FactorGraphError::KeyNotFound`] for a key not in the graph; the errors of [`eliminate`].
pub fn eliminate_partial(
    graph: &GaussianFactorGraph,
    keys: &[Key],
) -> Result<(BayesNet, GaussianFactorGraph)> {
    let dims = graph.dims()?;
    let eliminate_set: BTreeSet<Key> = keys.iter().copied().collect();
    for k in keys {
        if !dims.contains_key(k) {
            return Err(FactorGraphError::KeyNotFound(*k));
        }
    }
    let kept: Vec<Key> = dims.keys().copied().filter(|k| !eliminate_set.contains(k)).collect();
    let ordering = Ordering::amd_constrained_last(graph, &kept)?;
    let order = &ordering.keys()[..ordering.len() - kept.len()];
    let (net, remaining) = eliminate_keys(graph.factors().to_vec(), order)?;
    let mut rest = GaussianFactorGraph::new();
    for f in remaining {
        rest.add(f);
    }
    Ok((net, rest))
}

/// A dense factor `‖R x − d‖²` (plus hard rows) over keys in a fixed order.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseFactor {
    /// Keys with dimensions, in column order.
    pub keys: Vec<(Key, usize)>,
    /// Upper-triangular square-root information.
    pub r: Mat<f64>,
    /// Right-hand side.
    pub d: Vec<f64>,
    /// Per-row hard flags.
    pub hard: Vec<bool>,
}

impl DenseFactor {
    /// The information matrix `Rᵀ R` of the soft rows.
    pub fn information(&self) -> Mat<f64> {
        let n = self.r.ncols();
        let mut h = Mat::zeros(n, n);
        for (i, hard) in self.hard.iter().enumerate() {
            if *hard {
                continue;
            }
            for a in 0..n {
                let ra = self.r[(i, a)];
                if ra == 0.0 {
                    continue;
                }
                for b in 0..n {
                    h[(a, b)] += ra * self.r[(i, b)];
                }
            }
        }
        h
    }

    /// Covariance `R⁻¹ D R⁻ᵀ` (`D`: 1 on soft rows, 0 on hard rows).
    pub fn covariance(&self) -> Mat<f64> {
        let n = self.r.ncols();
        // Columns of R⁻¹ D^{1/2}: solve R y = e_i for each soft row i.
        let mut w = Mat::<f64>::zeros(n, n);
        for i in 0..n {
            if self.hard[i] {
                continue;
            }
            for row in (0..=i).rev() {
                let mut acc = if row == i { 1.0 } else { 0.0 };
                for c in row + 1..=i {
                    acc -= self.r[(row, c)] * w[(c, i)];
                }
                w[(row, i)] = acc / self.r[(row, row)];
            }
        }
        let mut cov = Mat::zeros(n, n);
        for a in 0..n {
            for b in 0..n {
                let mut s = 0.0;
                for k in 0..n {
                    s += w[(a, k)] * w[(b, k)];
                }
                cov[(a, b)] = s;
            }
        }
        cov
    }
}

impl GaussianFactorGraph {
    /// Combines all factors into one dense upper-triangular factor over `key_order` (every key
    /// of the graph, in the column order wanted). With the remaining graph of a partial
    /// elimination this is a robot's contributed map `(R_r, d_r)`.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidOrdering`] if `key_order` is not the graph's key set; the errors
    /// of [`eliminate`] (rank deficiency if the factors do not determine every kept key).
    pub fn to_dense_factor(&self, key_order: &[Key]) -> Result<DenseFactor> {
        let dims = self.dims()?;
        let set: BTreeSet<Key> = key_order.iter().copied().collect();
        if set.len() != key_order.len()
            || set.len() != dims.len()
            || key_order.iter().any(|k| !dims.contains_key(k))
        {
            return Err(FactorGraphError::InvalidOrdering(
                "the key order must list every key of the graph once".into(),
            ));
        }
        let refs: Vec<&JacobianFactor> = self.factors().iter().collect();
        let (c, _) = eliminate(&refs, key_order)?;
        Ok(DenseFactor { keys: c.frontals, r: c.r, d: c.d, hard: c.hard })
    }

    /// Combines all factors into one upper-trapezoidal factor `‖R x − d‖²` over `columns`
    /// (every key of the graph, in the column order wanted) by a QR factorisation of their
    /// stacked rows: `R` has `min(rows, cols)` rows, zero below the diagonal. Unlike
    /// [`Self::to_dense_factor`] it accepts a rank-deficient density (a free segment's is, along
    /// the rigid motions of its variables) and ignores hard rows' flags.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidOrdering`] if a factor has a key `columns` lacks.
    pub fn to_trapezoidal_factor(&self, columns: &[Key]) -> Result<(Mat<f64>, Vec<f64>)> {
        let dims = self.dims()?;
        let mut offset = BTreeMap::new();
        let mut cols = 0;
        for k in columns {
            offset.insert(*k, cols);
            cols += dims.get(k).copied().unwrap_or(0);
        }
        if let Some(k) = dims.keys().find(|k| !offset.contains_key(k)) {
            return Err(FactorGraphError::InvalidOrdering(format!("the columns lack {k}")));
        }
        // [A | b]: the last column of R holds Qᵀb.
        let rows: usize = self.factors().iter().map(|f| f.rows()).sum();
        let mut aug = Mat::<f64>::zeros(rows, cols + 1);
        let mut row = 0;
        for f in self.factors() {
            for (i, k) in f.keys().iter().enumerate() {
                aug.as_mut()
                    .get_mut(row..row + f.rows(), offset[k]..offset[k] + dims[k])
                    .copy_from(f.block(i));
            }
            for (r, v) in f.rhs().iter().enumerate() {
                aug[(row + r, cols)] = *v;
            }
            row += f.rows();
        }
        let qr = aug.qr().thin_R().to_owned();
        let kept = rows.min(cols);
        let r = Mat::from_fn(kept, cols, |i, j| if j < i { 0.0 } else { qr[(i, j)] });
        Ok((r, (0..kept).map(|i| qr[(i, cols)]).collect()))
    }
}

/// Joint marginal covariance of `keys` (in that order): eliminates all other keys, combines
/// the rest into a dense `R` and returns `R⁻¹ D R⁻ᵀ`.
///
/// # Errors
/// As [`eliminate_partial`] and [`GaussianFactorGraph::to_dense_factor`].
pub fn marginal_covariance(graph: &GaussianFactorGraph, keys: &[Key]) -> Result<Mat<f64>> {
    let dims = graph.dims()?;
    let kept: BTreeSet<Key> = keys.iter().copied().collect();
    let others: Vec<Key> = dims.keys().copied().filter(|k| !kept.contains(k)).collect();
    let (_, rest) = eliminate_partial(graph, &others)?;
    Ok(rest.to_dense_factor(keys)?.covariance())
}
