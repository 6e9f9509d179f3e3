//! One elimination step: the frontal variables out of the factors that touch them, by QR on the
//! soft rows and direct elimination on the hard ones (the method is described in
//! [`crate::elimination`]).

use super::FrontFactorization;
use super::normal::{NormalBuffers, eliminate_normal};
use crate::linear::{GaussianConditional, JacobianFactor};
use crate::{FactorGraphError, Key, Result};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::householder::{
    apply_block_householder_sequence_transpose_on_the_left_in_place_scratch,
    apply_block_householder_sequence_transpose_on_the_left_in_place_with_conj,
};
use faer::linalg::qr::no_pivoting::factor::{qr_in_place, qr_in_place_scratch, recommended_block_size};
use faer::{Conj, Mat, MatRef, Par};
use std::collections::HashMap;

/// A hard row's pivot must be at least this fraction of the row's largest entry.
const HARD_PIVOT_TOL: f64 = 1e-10;
/// A soft pivot below this fraction of its column's original norm means rank deficiency.
const RANK_TOL: f64 = 1e-10;

/// The buffers of one elimination step, kept from step to step so that a whole elimination
/// allocates only what it returns.
#[derive(Default)]
pub(crate) struct FrontWorkspace {
    /// The stacked system, column-major, for a step without hard rows.
    qr: QrBuffers,
    /// The stacked system `[A_f A_s | b]`, row-major, `cols` wide.
    data: Vec<f64>,
    cols: usize,
    hard: Vec<bool>,
    col_scale: Vec<f64>,
    row_scale: Vec<f64>,
    soft: Vec<usize>,
    /// The blocked path's rows of the new factor.
    kept: Vec<usize>,
    hard_rows: Vec<usize>,
    pivots: Vec<(usize, bool)>,
    scratch: Vec<f64>,
    /// The normal equations of a step by Cholesky.
    pub(super) normal: NormalBuffers,
    /// Every key of the step with its width: frontals first, then separators.
    pub(super) columns: Vec<(Key, usize)>,
    /// Key to its first column (during setup: to its place in `columns`).
    pub(super) col_of: HashMap<Key, usize>,
    /// What the last step left out of the system: the squared norm of the residual rows it
    /// dropped (`None` after a step with hard rows, which does not track it).
    pub(crate) discarded: Option<f64>,
}

/// The stacked system of a step without hard rows and what its QR needs: the matrix (rows
/// sorted by their first nonzero column), each row's first nonzero column, the order that sorts
/// them, faer's block coefficients and scratch space (with its size in bytes).
struct QrBuffers {
    matrix: Mat<f64>,
    leads: Vec<usize>,
    /// `(first nonzero column, row as stacked)` of every row, sorted.
    order: Vec<(usize, usize)>,
    /// Each row's place in `matrix`, by its place in the stack.
    dest: Vec<usize>,
    /// `(first column, block)` of each block of the factor being stacked.
    block_cols: Vec<(usize, usize)>,
    coeff: Mat<f64>,
    scratch: Option<(MemBuffer, usize)>,
}

impl Default for QrBuffers {
    fn default() -> Self {
        QrBuffers {
            matrix: Mat::new(),
            leads: Vec::new(),
            order: Vec::new(),
            dest: Vec::new(),
            block_cols: Vec::new(),
            coeff: Mat::new(),
            scratch: None,
        }
    }
}

impl QrBuffers {
    /// Stacks `[A_f A_s | b]` of `factors` (columns at `col_of`, `ncols` of them before the
    /// right-hand side), with `√damping · I` rows on the first `damping_rows` columns, into
    /// `matrix` with its rows sorted by their first nonzero column (ties in stacking order);
    /// `leads` gets each row's first nonzero column. Returns the number of rows.
    fn stack_by_leading_column(
        &mut self,
        factors: &[&JacobianFactor],
        col_of: &HashMap<Key, usize>,
        ncols: usize,
        damping_rows: usize,
        damping: f64,
    ) -> usize {
        self.order.clear();
        for f in factors {
            let a = f.matrix();
            let first = self.order.len();
            self.order.extend((first..first + f.rows()).map(|stacked| (ncols, stacked)));
            // The blocks in column order, each column in turn: the first nonzero found in a row
            // is its leading one.
            self.block_cols.clear();
            self.block_cols.extend(f.keys().iter().enumerate().map(|(i, k)| (col_of[k], i)));
            self.block_cols.sort_unstable();
            let mut unset = f.rows();
            'blocks: for &(c0, i) in &self.block_cols {
                for c in 0..f.block_dim(i) {
                    let column = column_slice(a, f.block_offset(i) + c);
                    for (r, lead) in self.order[first..].iter_mut().enumerate() {
                        if lead.0 == ncols && column[r] != 0.0 {
                            lead.0 = c0 + c;
                            unset -= 1;
                        }
                    }
                    if unset == 0 {
                        break 'blocks;
                    }
                }
            }
        }
        for c in 0..damping_rows {
            self.order.push((c, self.order.len()));
        }
        let rows = self.order.len();
        self.order.sort_unstable();
        self.dest.clear();
        self.dest.resize(rows, 0);
        self.leads.clear();
        for (at, &(lead, stacked)) in self.order.iter().enumerate() {
            self.dest[stacked] = at;
            self.leads.push(lead);
        }
        self.matrix.truncate(0, 0);
        self.matrix.resize_with(rows, ncols + 1, |_, _| 0.0);
        let mut r0 = 0;
        for f in factors {
            let dest = &self.dest[r0..r0 + f.rows()];
            let a = f.matrix();
            for (i, k) in f.keys().iter().enumerate() {
                let c0 = col_of[k];
                for c in 0..f.block_dim(i) {
                    let from = column_slice(a, f.block_offset(i) + c);
                    let to = self.matrix.col_as_slice_mut(c0 + c);
                    for (&at, &v) in dest.iter().zip(from) {
                        to[at] = v;
                    }
                }
            }
            for (r, b) in f.rhs().iter().enumerate() {
                self.matrix[(dest[r], ncols)] = *b;
            }
            r0 += f.rows();
        }
        let s = damping.sqrt();
        for c in 0..damping_rows {
            self.matrix[(self.dest[r0 + c], c)] = s;
        }
        rows
    }

    /// Householder QR of `matrix` in place (its first `min(rows, cols)` rows become `R`), in
    /// panels of faer's blocked QR that each take only the rows reaching the panel: a row whose
    /// first nonzero column lies right of the panel is untouched by it, so a stack of a wide
    /// upper-triangular factor and a few new rows costs about what those rows need (on
    /// simulated cities, 0.43-0.55 of the dense QR's flops).
    fn staircase_qr(&mut self) {
        let (rows, cols) = (self.matrix.nrows(), self.matrix.ncols());
        let size = rows.min(cols);
        if size == 0 {
            return;
        }
        let block = recommended_block_size::<f64>(rows, cols);
        self.coeff.truncate(0, 0);
        self.coeff.resize_with(block, block, |_, _| 0.0);
        let need = StackReq::any_of(&[
            qr_in_place_scratch::<f64>(rows, block, block, Par::Seq, Default::default()),
            apply_block_householder_sequence_transpose_on_the_left_in_place_scratch::<f64>(rows, block, cols),
        ]);
        let (mut buffer, bytes) = match self.scratch.take() {
            Some((buffer, bytes)) if bytes >= need.size_bytes() => (buffer, bytes),
            _ => {
                let grown = need.or(StackReq::new::<f64>(4096));
                (MemBuffer::new(grown), grown.size_bytes())
            }
        };
        let stack = MemStack::new(&mut buffer);
        let mut reached = 0;
        let mut j = 0;
        while j < size {
            let w = block.min(size - j);
            while reached < rows && self.leads[reached] < j + w {
                reached += 1;
            }
            let end = reached.max(j + w);
            let (mut panel, trailing) = self.matrix.as_mut().get_mut(j..end, j..cols).split_at_col_mut(w);
            let mut coeff = self.coeff.as_mut().get_mut(0..w, 0..w);
            qr_in_place(panel.as_mut(), coeff.as_mut(), Par::Seq, stack, Default::default());
            if trailing.ncols() > 0 {
                apply_block_householder_sequence_transpose_on_the_left_in_place_with_conj(
                    panel.as_ref(),
                    coeff.as_ref(),
                    Conj::No,
                    trailing,
                    Par::Seq,
                    stack,
                );
            }
            j += w;
        }
        self.scratch = Some((buffer, bytes));
    }
}

impl std::fmt::Debug for FrontWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrontWorkspace").field("columns", &self.columns).finish_non_exhaustive()
    }
}

impl FrontWorkspace {
    fn at(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.cols + c]
    }

    fn set(&mut self, r: usize, c: usize, v: f64) {
        self.data[r * self.cols + c] = v;
    }

    fn row(&self, r: usize) -> &[f64] {
        &self.data[r * self.cols..(r + 1) * self.cols]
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
        for (dk, sk) in d[from..].iter_mut().zip(&s[from..]) {
            *dk -= f * sk;
        }
    }

    /// Householder reflection over the rows `self.soft[first..]` (or `rows`) on column `j`
    /// (columns `j..` are updated). Returns the pivot value, or `None` when the column is zero
    /// on those rows.
    fn householder(&mut self, rows: &[usize], j: usize) -> Option<f64> {
        let cols = self.cols;
        let alpha2: f64 = rows.iter().map(|&r| self.data[r * cols + j].powi(2)).sum();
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
        let mut scratch = std::mem::take(&mut self.scratch);
        scratch.clear();
        scratch.resize(cols - j - 1, 0.0);
        // s_k = Σ v_r M[r][k]
        for (idx, &r) in rows.iter().enumerate() {
            let v = if idx == 0 { v0 } else { self.data[r * cols + j] };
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
            let v = if idx == 0 { v0 } else { self.data[r * cols + j] };
            if v != 0.0 {
                let f = scale * v;
                let row = &mut self.data[r * cols + j + 1..(r + 1) * cols];
                for (m, s) in row.iter_mut().zip(scratch.iter()) {
                    *m -= f * s;
                }
            }
            self.data[r * cols + j] = 0.0;
        }
        self.set(first, j, beta);
        self.scratch = scratch;
        Some(beta)
    }

    /// The key of column `c`.
    pub(super) fn key_of_col(&self, c: usize) -> Key {
        let mut acc = 0;
        for (k, d) in &self.columns {
            acc += d;
            if c < acc {
                return *k;
            }
        }
        self.columns[0].0
    }

    /// Lays out the columns of a step: frontals first (with their widths from `dims` if
    /// given, else from the factors), then separators (by `rank`, keys without a rank last by
    /// key; or by key). Fills `columns` and `col_of`; returns the frontal and the separator
    /// widths.
    fn lay_out(
        &mut self,
        factors: &[&JacobianFactor],
        frontals: &[Key],
        layout: &Layout,
    ) -> Result<(usize, usize)> {
        self.columns.clear();
        self.col_of.clear();
        for (i, k) in frontals.iter().enumerate() {
            if frontals[..i].contains(k) {
                return Err(FactorGraphError::DuplicateKey(*k));
            }
            self.col_of.insert(*k, i);
            self.columns.push((*k, layout.dims.and_then(|d| d.get(k).copied()).unwrap_or(0)));
        }
        for f in factors {
            for (i, k) in f.keys().iter().enumerate() {
                let d = f.block_dim(i);
                match self.col_of.get(k) {
                    Some(&at) if self.columns[at].1 == 0 => self.columns[at].1 = d,
                    Some(&at) if self.columns[at].1 != d => {
                        return Err(FactorGraphError::DimensionMismatch {
                            key: *k,
                            expected: self.columns[at].1,
                            found: d,
                        });
                    }
                    Some(_) => {}
                    None => {
                        self.col_of.insert(*k, self.columns.len());
                        self.columns.push((*k, d));
                    }
                }
            }
        }
        // A frontal no factor involves (or only with zero width) is undetermined.
        if let Some((k, _)) = self.columns[..frontals.len()].iter().find(|(_, d)| *d == 0) {
            return Err(FactorGraphError::RankDeficient { near: *k });
        }
        let separators = &mut self.columns[frontals.len()..];
        match layout.rank {
            Some(rank) => {
                separators.sort_unstable_by_key(|(k, _)| (rank.get(k).copied().unwrap_or(usize::MAX), *k))
            }
            None => separators.sort_unstable_by_key(|(k, _)| *k),
        }
        let mut col = 0;
        let mut nf = 0;
        for (i, (k, d)) in self.columns.iter().enumerate() {
            self.col_of.insert(*k, col);
            col += d;
            if i + 1 == frontals.len() {
                nf = col;
            }
        }
        Ok((nf, col - nf))
    }

    /// Stacks the factors' rows (and, with `damping > 0`, `√damping · I` rows on every frontal
    /// column) into `data`; fills `hard`. Returns the number of rows.
    fn stack(&mut self, factors: &[&JacobianFactor], nf: usize, ncols: usize, damping: f64) -> usize {
        let damping_rows = if damping > 0.0 { nf } else { 0 };
        let rows: usize = factors.iter().map(|f| f.rows()).sum::<usize>() + damping_rows;
        let cols = ncols + 1;
        self.cols = cols;
        self.data.clear();
        self.data.resize(rows * cols, 0.0);
        self.hard.clear();
        let mut r0 = 0;
        for f in factors {
            let a = f.matrix();
            for (i, k) in f.keys().iter().enumerate() {
                let c0 = self.col_of[k];
                let off = f.block_offset(i);
                for c in 0..f.block_dim(i) {
                    let column = a.col(off + c);
                    for r in 0..f.rows() {
                        self.data[(r0 + r) * cols + c0 + c] = column[r];
                    }
                }
            }
            for (r, b) in f.rhs().iter().enumerate() {
                self.data[(r0 + r) * cols + ncols] = *b;
            }
            self.hard.extend_from_slice(f.hard_rows());
            r0 += f.rows();
        }
        let s = damping.sqrt();
        for c in 0..damping_rows {
            self.data[(r0 + c) * cols + c] = s;
            self.hard.push(false);
        }
        rows
    }
}

/// Column `j` of a factor's matrix as a slice: a `Mat`'s columns are contiguous.
fn column_slice(a: MatRef<'_, f64>, j: usize) -> &[f64] {
    let column = a.col(j);
    match column.try_as_col_major() {
        Some(c) => c.as_slice(),
        None => unreachable!("a JacobianFactor's matrix is a Mat, whose columns are contiguous"),
    }
}

/// What a sequential elimination knows of the whole graph, for laying out each step.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Layout<'a> {
    /// Every key's width (a frontal that no remaining factor involves still gets its columns,
    /// which damping rows may determine).
    pub dims: Option<&'a HashMap<Key, usize>>,
    /// Position in the elimination order: separators are laid out in it (keys without a rank
    /// last, by key; `None`: by key). Sequential elimination passes its ordering so that each
    /// new factor is upper triangular in the order its variables will be eliminated: the next
    /// elimination then finds the frontal column in the factor's first rows only, and the QR
    /// that compresses the separator touches only the few new rows (O(s²) per step instead of
    /// O(s³) for a dense separator of width s).
    pub rank: Option<&'a HashMap<Key, usize>>,
}

/// Eliminates `frontals` from `factors` (all of which should involve at least one frontal),
/// with the columns laid out by `layout` and, when `damping > 0`, the Levenberg-Marquardt rows
/// `√damping · I` on every frontal variable; a step without hard rows by `factorization` (by
/// Cholesky unless its normal equations cannot resolve a frontal pivot: then by QR).
/// Returns the conditional on the frontals and the new factor on the separator (`None` when
/// nothing is left on it).
pub(crate) fn eliminate_front(
    ws: &mut FrontWorkspace,
    factors: &[&JacobianFactor],
    frontals: &[Key],
    layout: &Layout,
    damping: f64,
    factorization: FrontFactorization,
) -> Result<(GaussianConditional, Option<JacobianFactor>)> {
    if frontals.is_empty() {
        return Err(FactorGraphError::InvalidOrdering("no frontal variables to eliminate".into()));
    }
    let (nf, ns) = ws.lay_out(factors, frontals, layout)?;
    if !factors.iter().any(|f| f.has_hard_rows()) {
        if factorization == FrontFactorization::Cholesky
            && let Some(step) = eliminate_normal(ws, factors, frontals.len(), nf, ns, damping)?
        {
            return Ok(step);
        }
        return eliminate_soft(ws, factors, frontals.len(), nf, ns, damping);
    }
    ws.discarded = None;
    eliminate_by_columns(ws, factors, frontals, nf, ns, damping)
}

/// The general path of [`eliminate_front`], once the columns are laid out: column by column,
/// direct elimination where a hard row can pivot and a Householder reflection otherwise.
fn eliminate_by_columns(
    ws: &mut FrontWorkspace,
    factors: &[&JacobianFactor],
    frontals: &[Key],
    nf: usize,
    ns: usize,
    damping: f64,
) -> Result<(GaussianConditional, Option<JacobianFactor>)> {
    let ncols = nf + ns;
    let rhs_col = ncols;
    let rows = ws.stack(factors, nf, ncols, damping);

    // Scales for the tolerances, from the original numbers.
    ws.col_scale.clear();
    ws.col_scale.resize(ncols, 0.0);
    ws.row_scale.clear();
    for r in 0..rows {
        let row = &ws.data[r * ws.cols..r * ws.cols + ncols];
        let mut largest = 0.0f64;
        for (s, v) in ws.col_scale.iter_mut().zip(row) {
            *s += v * v;
            largest = largest.max(v.abs());
        }
        ws.row_scale.push(largest);
    }
    for s in &mut ws.col_scale {
        *s = s.sqrt();
    }

    let mut soft = std::mem::take(&mut ws.soft);
    let mut hard_rows = std::mem::take(&mut ws.hard_rows);
    soft.clear();
    hard_rows.clear();
    for r in 0..rows {
        if ws.hard[r] { hard_rows.push(r) } else { soft.push(r) }
    }
    ws.pivots.clear();
    let mut first_soft = 0;
    for j in 0..nf {
        // Direct elimination if a hard row can pivot on this column.
        let best = hard_rows
            .iter()
            .enumerate()
            .map(|(i, &r)| (i, r, ws.at(r, j).abs()))
            .filter(|&(_, r, v)| v > HARD_PIVOT_TOL * ws.row_scale[r].max(f64::MIN_POSITIVE))
            .max_by(|a, b| a.2.total_cmp(&b.2));
        if let Some((i, p, _)) = best {
            hard_rows.swap_remove(i);
            let pv = ws.at(p, j);
            for &r in hard_rows.iter().chain(soft[first_soft..].iter()) {
                let v = ws.at(r, j);
                if v != 0.0 {
                    ws.axpy_rows(r, p, v / pv, j + 1);
                    ws.set(r, j, 0.0);
                }
            }
            ws.pivots.push((p, true));
            continue;
        }
        for &r in &hard_rows {
            ws.set(r, j, 0.0);
        }
        let remaining = &soft[first_soft..];
        match (!remaining.is_empty()).then(|| ws.householder(remaining, j)).flatten() {
            Some(beta) if beta.abs() > RANK_TOL * ws.col_scale[j] && ws.col_scale[j] > 0.0 => {
                ws.pivots.push((soft[first_soft], false));
                first_soft += 1;
            }
            _ => {
                let near = ws.key_of_col(j);
                ws.soft = soft;
                ws.hard_rows = hard_rows;
                return Err(FactorGraphError::RankDeficient { near });
            }
        }
    }
    let last_frontal = frontals[frontals.len() - 1];

    // Hard rows left over must still say something about the separator.
    for &r in &hard_rows {
        let sep_max = ws.row(r)[nf..ncols].iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if sep_max <= HARD_PIVOT_TOL * ws.row_scale[r].max(f64::MIN_POSITIVE) {
            let b = ws.at(r, rhs_col).abs();
            let b_scale = ws.row_scale[r].max(1.0);
            return Err(if b <= 1e-9 * b_scale {
                FactorGraphError::DependentConstraints { near: last_frontal }
            } else {
                FactorGraphError::InconsistentConstraints { near: last_frontal }
            });
        }
    }

    // Compress the soft rows over the separator: the rows kept are soft[first_soft..kept_end].
    let kept_start = first_soft;
    let mut next = first_soft;
    for c in nf..ncols {
        if next == soft.len() {
            break;
        }
        let remaining = &soft[next..];
        match ws.householder(remaining, c) {
            Some(beta) if beta.abs() > 1e-14 * ws.col_scale[c] => next += 1,
            _ => {
                for &r in remaining {
                    ws.set(r, c, 0.0);
                }
            }
        }
    }
    let kept_soft = &soft[kept_start..next];

    let separators = ws.columns[frontals.len()..].to_vec();
    let pivots = &ws.pivots;
    let conditional = GaussianConditional {
        frontals: ws.columns[..frontals.len()].to_vec(),
        separators: separators.clone(),
        r: Mat::from_fn(nf, nf, |i, c| if c >= i { ws.at(pivots[i].0, c) } else { 0.0 }),
        s: Mat::from_fn(nf, ns, |i, c| ws.at(pivots[i].0, nf + c)),
        d: pivots.iter().map(|&(p, _)| ws.at(p, rhs_col)).collect(),
        hard: pivots.iter().map(|&(_, h)| h).collect(),
    };
    let new_rows = kept_soft.len() + hard_rows.len();
    let new_factor = if new_rows == 0 || ns == 0 {
        None
    } else {
        let row_of =
            |i: usize| if i < kept_soft.len() { kept_soft[i] } else { hard_rows[i - kept_soft.len()] };
        let a = Mat::from_fn(new_rows, ns, |i, c| ws.at(row_of(i), nf + c));
        let b = (0..new_rows).map(|i| ws.at(row_of(i), rhs_col)).collect();
        let h = (0..new_rows).map(|i| i >= kept_soft.len()).collect();
        Some(JacobianFactor::from_matrix(&separators, a, b, h)?)
    };
    ws.soft = soft;
    ws.hard_rows = hard_rows;
    Ok((conditional, new_factor))
}

/// [`eliminate_front`] for a step without hard rows: one Householder QR (faer's blocked QR, by
/// panels over the rows they reach) of the whole stack `[A_f A_s | b]`, whose first rows are the
/// conditional and the next ones the new factor. The conditional is the column-by-column path's
/// up to the signs of its rows. Where the separator columns are rank deficient (information on
/// them comes from later steps) the new factor's rows are another square root of the same
/// information `[A_s b]ᵀ[A_s b]`: the rows with a negligible separator part are dropped, as the
/// column-by-column path drops them.
fn eliminate_soft(
    ws: &mut FrontWorkspace,
    factors: &[&JacobianFactor],
    num_frontals: usize,
    nf: usize,
    ns: usize,
    damping: f64,
) -> Result<(GaussianConditional, Option<JacobianFactor>)> {
    let ncols = nf + ns;
    let damping_rows = if damping > 0.0 { nf } else { 0 };
    let rows = ws.qr.stack_by_leading_column(factors, &ws.col_of, ncols, damping_rows, damping);
    ws.col_scale.clear();
    ws.col_scale.extend((0..ncols).map(|c| ws.qr.matrix.col(c).norm_l2()));
    ws.qr.staircase_qr();
    let r = &ws.qr.matrix;
    for j in 0..nf {
        if j >= rows || !(r[(j, j)].abs() > RANK_TOL * ws.col_scale[j] && ws.col_scale[j] > 0.0) {
            return Err(FactorGraphError::RankDeficient { near: ws.key_of_col(j) });
        }
    }
    // Rows of the new factor: those below the conditional whose separator part is not
    // negligible against the columns' scales.
    ws.kept.clear();
    ws.kept.extend(
        (nf..rows.min(ncols)).filter(|&i| (i..ncols).any(|c| r[(i, c)].abs() > 1e-14 * ws.col_scale[c])),
    );
    let kept = &ws.kept;
    // The least-squares residual of the step (below the triangle, in the right-hand side's
    // column) and the right-hand sides of the rows dropped.
    let mut discarded = if rows > ncols { r[(ncols, ncols)].powi(2) } else { 0.0 };
    let mut next_kept = kept.iter().peekable();
    for i in nf..rows.min(ncols) {
        if next_kept.next_if_eq(&&i).is_none() {
            discarded += r[(i, ncols)].powi(2);
        }
    }
    ws.discarded = Some(discarded);
    let separators = ws.columns[num_frontals..].to_vec();
    let upper = |i: usize, c: usize| if c >= i { r[(i, c)] } else { 0.0 };
    let conditional = GaussianConditional {
        frontals: ws.columns[..num_frontals].to_vec(),
        separators: separators.clone(),
        r: Mat::from_fn(nf, nf, upper),
        s: Mat::from_fn(nf, ns, |i, c| r[(i, nf + c)]),
        d: (0..nf).map(|i| r[(i, ncols)]).collect(),
        hard: vec![false; nf],
    };
    let new_factor = if kept.is_empty() || ns == 0 {
        None
    } else {
        let a = Mat::from_fn(kept.len(), ns, |i, c| upper(kept[i], nf + c));
        let b = kept.iter().map(|&i| r[(i, ncols)]).collect();
        Some(JacobianFactor::from_matrix(&separators, a, b, vec![false; kept.len()])?)
    };
    Ok((conditional, new_factor))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pseudo-random number in [-1, 1) (a fixed sequence: the same cases on every run).
    fn draw(state: &mut u64) -> f64 {
        *state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*state >> 11) as f64) / ((1u64 << 52) as f64) - 1.0
    }

    /// Rows of `m` up to sign: each row of `a` equals the same row of `b` or its negation.
    fn equal_up_to_row_signs(a: &Mat<f64>, b: &Mat<f64>, d_a: &[f64], d_b: &[f64]) -> f64 {
        let mut worst = 0.0f64;
        for i in 0..a.nrows() {
            let sign =
                if (0..a.ncols()).map(|c| a[(i, c)] * b[(i, c)]).sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
            for c in 0..a.ncols() {
                worst = worst.max((a[(i, c)] - sign * b[(i, c)]).abs());
            }
            worst = worst.max((d_a[i] - sign * d_b[i]).abs());
        }
        worst
    }

    /// `[A b]ᵀ[A b]` of a factor, the information it holds.
    fn information(f: &JacobianFactor) -> Mat<f64> {
        let ab = Mat::from_fn(f.rows(), f.matrix().ncols() + 1, |i, c| {
            if c < f.matrix().ncols() { f.matrix()[(i, c)] } else { f.rhs()[i] }
        });
        ab.transpose() * &ab
    }

    /// The largest difference between two factors' information `[A b]ᵀ[A b]`, leaving out the
    /// error's constant `bᵀb` (the QR keeps some of it in rows that hold only a residual),
    /// against the largest diagonal entry of the first's (at least 1).
    fn information_gap(a: &JacobianFactor, b: &JacobianFactor) -> f64 {
        let (i_a, i_b) = (information(a), information(b));
        let scale = (0..i_a.nrows()).map(|i| i_a[(i, i)]).fold(1.0f64, f64::max);
        let n = i_a.nrows() - 1;
        let worst = (0..=n)
            .flat_map(|i| (0..=n).map(move |j| (i, j)))
            .filter(|&(i, j)| i < n || j < n)
            .map(|(i, j)| (i_a[(i, j)] - i_b[(i, j)]).abs())
            .fold(0.0, f64::max);
        worst / scale
    }

    /// Random steps: 2-10 keys of width 1-3, 2-8 factors over most of them with 1-5 rows each,
    /// 1-3 frontals.
    fn random_steps() -> Vec<(Vec<JacobianFactor>, Vec<Key>)> {
        let mut state = 7u64;
        let mut steps = Vec::new();
        for case in 0..60 {
            let num_keys = 2 + case % 9;
            let keys: Vec<Key> = (0..num_keys as u64).map(|i| Key::symbol('v', i)).collect();
            let dims: Vec<usize> = (0..num_keys).map(|i| 1 + (i + case) % 3).collect();
            let mut factors = Vec::new();
            for f in 0..(2 + case % 7) {
                let members: Vec<usize> =
                    (0..num_keys).filter(|i| (i + f) % 3 != 0 || *i == f % num_keys).collect();
                let rows = 1 + (f + case) % 5;
                let blocks = members
                    .iter()
                    .map(|&i| (keys[i], Mat::from_fn(rows, dims[i], |_, _| draw(&mut state))))
                    .collect();
                let b = (0..rows).map(|_| draw(&mut state)).collect();
                factors.push(JacobianFactor::new(blocks, b, vec![]).unwrap());
            }
            steps.push((factors, keys[..1 + case % 3].to_vec()));
        }
        // A pose with rows on itself alone (what eliminated landmarks that only it saw leave),
        // odometry to the next pose and a bearing to a landmark: 4 rows on 5 separator columns.
        let (p, q, l) = (Key::symbol('x', 0), Key::symbol('x', 1), Key::symbol('l', 0));
        let mut block = |rows: usize, cols: usize| Mat::from_fn(rows, cols, |_, _| draw(&mut state));
        let factors = vec![
            JacobianFactor::new(vec![(p, block(6, 3))], vec![0.5; 6], vec![]).unwrap(),
            JacobianFactor::new(vec![(p, block(3, 3)), (q, block(3, 3))], vec![0.1; 3], vec![]).unwrap(),
            JacobianFactor::new(vec![(p, block(1, 3)), (l, block(1, 2))], vec![0.2], vec![]).unwrap(),
        ];
        steps.push((factors, vec![p]));
        steps
    }

    /// The blocked QR of a step without hard rows gives the conditional of the column-by-column
    /// path up to the signs of its rows, and a new factor with the same information (up to the
    /// error's constant), with and without damping, on steps of every shape (fewer rows than
    /// columns, separators that the step leaves rank deficient, several frontals).
    #[test]
    fn blocked_qr_equals_the_column_by_column_path() {
        let mut compared = 0;
        let mut deficient = 0;
        for (case, (factors, frontals)) in random_steps().iter().enumerate() {
            let refs: Vec<&JacobianFactor> = factors.iter().collect();
            for damping in [0.0, 0.3] {
                let mut ws = FrontWorkspace::default();
                let (nf, ns) = ws.lay_out(&refs, frontals, &Layout::default()).unwrap();
                let blocked = eliminate_soft(&mut ws, &refs, frontals.len(), nf, ns, damping);
                let by_columns = eliminate_by_columns(&mut ws, &refs, frontals, nf, ns, damping);
                let (blocked, by_columns) = match (blocked, by_columns) {
                    (Ok(a), Ok(b)) => (a, b),
                    (Err(a), Err(b)) => {
                        assert_eq!(a, b, "case {case}");
                        continue;
                    }
                    (a, b) => panic!("case {case}: {a:?} against {b:?}"),
                };
                let (c_a, c_b) = (&blocked.0, &by_columns.0);
                assert_eq!(c_a.frontals, c_b.frontals);
                assert_eq!(c_a.separators, c_b.separators);
                let rs_a =
                    Mat::from_fn(nf, nf + ns, |i, c| if c < nf { c_a.r[(i, c)] } else { c_a.s[(i, c - nf)] });
                let rs_b =
                    Mat::from_fn(nf, nf + ns, |i, c| if c < nf { c_b.r[(i, c)] } else { c_b.s[(i, c - nf)] });
                assert!(equal_up_to_row_signs(&rs_a, &rs_b, &c_a.d, &c_b.d) < 1e-12, "case {case}");
                match (&blocked.1, &by_columns.1) {
                    (None, None) => {}
                    (Some(f_a), Some(f_b)) => {
                        assert_eq!(f_a.keys(), f_b.keys());
                        let stacked = factors.iter().map(|f| f.rows()).sum::<usize>()
                            + if damping > 0.0 { nf } else { 0 };
                        deficient += usize::from(f_b.rows() < stacked.min(nf + ns) - nf);
                        // The column-by-column path drops rows that only hold a residual, which
                        // the blocked one may keep.
                        let gap = information_gap(f_b, f_a);
                        assert!(gap < 1e-12, "case {case}: {gap}");
                    }
                    (a, b) => panic!("case {case}: {a:?} against {b:?}"),
                }
                compared += 1;
            }
        }
        assert!(compared >= 100, "only {compared} of 122 steps compared");
        assert!(deficient >= 2, "only {deficient} steps left their separator rank deficient");
    }

    /// The Cholesky of a step's normal equations gives the QR's conditional (up to the signs of
    /// its rows) and a new factor of the same information, on every random step, also where
    /// the separator is left rank deficient; a step the QR finds rank deficient it leaves to the
    /// QR.
    #[test]
    fn normal_equations_give_the_qr_step() {
        let (mut compared, mut left_to_qr) = (0, 0);
        for (case, (factors, frontals)) in random_steps().iter().enumerate() {
            let refs: Vec<&JacobianFactor> = factors.iter().collect();
            for damping in [0.0, 0.3] {
                let mut ws = FrontWorkspace::default();
                let (nf, ns) = ws.lay_out(&refs, frontals, &Layout::default()).unwrap();
                let qr = eliminate_soft(&mut ws, &refs, frontals.len(), nf, ns, damping);
                let qr_discarded = ws.discarded.unwrap_or(0.0);
                let normal = eliminate_normal(&mut ws, &refs, frontals.len(), nf, ns, damping);
                let (qr, normal) = match (qr, normal.unwrap()) {
                    (Ok(a), Some(b)) => (a, b),
                    (_, None) => {
                        left_to_qr += 1;
                        continue;
                    }
                    (a, b) => panic!("case {case}: {a:?} against {b:?}"),
                };
                let (c_a, c_b) = (&qr.0, &normal.0);
                assert_eq!(c_a.frontals, c_b.frontals);
                assert_eq!(c_a.separators, c_b.separators);
                assert!((0..nf).all(|i| c_b.r[(i, i)] > 0.0), "case {case}");
                let rs = |c: &GaussianConditional| {
                    Mat::from_fn(nf, nf + ns, |i, j| if j < nf { c.r[(i, j)] } else { c.s[(i, j - nf)] })
                };
                let scale = c_a.r.norm_max().max(1.0);
                let worst = equal_up_to_row_signs(&rs(c_a), &rs(c_b), &c_a.d, &c_b.d);
                assert!(worst < 1e-10 * scale, "case {case}: {worst}");
                match (&qr.1, &normal.1) {
                    (None, None) => {}
                    (Some(f_a), Some(f_b)) => {
                        assert_eq!(f_a.keys(), f_b.keys());
                        let gap = information_gap(f_a, f_b);
                        assert!(gap < 1e-10, "case {case}: {gap}");
                        // The error's constant with what each step left out.
                        let total = |f: &JacobianFactor, discarded: f64| {
                            f.rhs().iter().map(|v| v * v).sum::<f64>() + discarded
                        };
                        let (t_a, t_b) = (total(f_a, qr_discarded), total(f_b, ws.discarded.unwrap()));
                        assert!((t_a - t_b).abs() < 1e-10 * t_a.max(1.0), "case {case}: {t_a} against {t_b}");
                    }
                    (a, b) => panic!("case {case}: {a:?} against {b:?}"),
                }
                compared += 1;
            }
        }
        assert!(compared >= 100, "only {compared} of 122 steps compared");
        assert!(left_to_qr >= 1, "no step was left to the QR");
    }

    /// A wide step (95 columns, past faer's blocked Cholesky threshold) whose separator has a
    /// column with no information of its own in its middle (a copy of the one before it): the
    /// normal equations drop it and keep the QR's information everywhere else.
    #[test]
    fn a_wide_step_drops_a_dependent_separator_column() {
        let mut state = 11u64;
        let frontal = Key::symbol('x', 0);
        let separators: Vec<Key> = (0..46).map(|i| Key::symbol('l', i)).collect();
        let rows = 120;
        let mut blocks = vec![(frontal, Mat::from_fn(rows, 3, |_, _| draw(&mut state)))];
        for k in &separators {
            blocks.push((*k, Mat::from_fn(rows, 2, |_, _| draw(&mut state))));
        }
        // l20's first column is l19's second.
        let copy = blocks[20].1.col(1).to_owned();
        blocks[21].1.col_mut(0).copy_from(&copy);
        let b = (0..rows).map(|_| draw(&mut state)).collect();
        let factors = [JacobianFactor::new(blocks, b, vec![]).unwrap()];
        let refs: Vec<&JacobianFactor> = factors.iter().collect();
        let mut ws = FrontWorkspace::default();
        let (nf, ns) = ws.lay_out(&refs, &[frontal], &Layout::default()).unwrap();
        let (c_a, f_a) = eliminate_soft(&mut ws, &refs, 1, nf, ns, 0.0).unwrap();
        let (c_b, f_b) = eliminate_normal(&mut ws, &refs, 1, nf, ns, 0.0).unwrap().expect("resolved");
        let rs = |c: &GaussianConditional| {
            Mat::from_fn(nf, nf + ns, |i, j| if j < nf { c.r[(i, j)] } else { c.s[(i, j - nf)] })
        };
        assert!(equal_up_to_row_signs(&rs(&c_a), &rs(&c_b), &c_a.d, &c_b.d) < 1e-10);
        let (f_a, f_b) = (f_a.unwrap(), f_b.unwrap());
        assert_eq!(f_b.rows(), ns - 1, "one separator column dropped");
        let gap = information_gap(&f_a, &f_b);
        assert!(gap < 1e-10, "{gap}");
    }

    /// The QR by panels over the rows they reach keeps the information `AᵀA` of staircase
    /// matrices (rows sorted by their first nonzero column), with whole columns of zeros among
    /// them, of every shape from one row to more rows than columns and panels of 1 to 8
    /// columns.
    #[test]
    fn staircase_qr_keeps_the_information() {
        let mut state = 3u64;
        for case in 0..200 {
            let (rows, cols) = (1 + case % 41, 1 + (case / 3) % 37);
            let mut leads: Vec<usize> =
                (0..rows).map(|i| (i * 7 + case) % (cols + 1)).map(|l| l.min(cols - 1)).collect();
            leads.sort_unstable();
            let a = Mat::from_fn(rows, cols, |r, c| {
                if c >= leads[r] && (c + case) % 4 != 1 { draw(&mut state) } else { 0.0 }
            });
            let mut qr = QrBuffers { matrix: a.clone(), leads, ..QrBuffers::default() };
            qr.staircase_qr();
            let r = Mat::from_fn(rows.min(cols), cols, |i, c| if c >= i { qr.matrix[(i, c)] } else { 0.0 });
            let worst = (a.transpose() * &a - r.transpose() * &r).norm_max();
            assert!(worst < 1e-12, "case {case} ({rows} x {cols}): {worst}");
        }
    }
}
