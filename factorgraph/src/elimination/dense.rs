//! Dense factors: a graph combined into one `‖R x − d‖²` over a chosen column order (a robot's
//! contributed map), its information and covariance.

use super::eliminate;
use crate::linear::{GaussianFactorGraph, JacobianFactor};
use crate::{FactorGraphError, Key, Result};
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::solve_upper_triangular_in_place;
use faer::{Accum, Mat, Par};
use std::collections::{BTreeMap, BTreeSet};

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
        // R⁻¹ D^{1/2}, by one blocked triangular solve; then its Gram matrix.
        let mut w = Mat::<f64>::zeros(n, n);
        for (i, hard) in self.hard.iter().enumerate().take(n) {
            if !hard {
                w[(i, i)] = 1.0;
            }
        }
        solve_upper_triangular_in_place(self.r.as_ref().subrows(0, n), w.as_mut(), Par::Seq);
        let mut cov = Mat::zeros(n, n);
        matmul(cov.as_mut(), Accum::Replace, w.as_ref(), w.transpose(), 1.0, Par::Seq);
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
