//! Keeping a factor's information: a segment linearised anew (in a new version or a feedback
//! round) whose shape barely changed since its information was computed keeps its square-root
//! information `R` and gets a new right-hand side, chosen so that the factor's gradient at the new
//! point is exactly the new linearisation's. A merge then takes a quasi-Newton step instead of a
//! Gauss-Newton one, with the same fixed point, and the factor travels as its right-hand side
//! alone ([`crate::delta::FactorItem::Information`]).

use super::condensation::{Condensation, Support};
use super::map::{ContributedMap, MapFactor, SharedVariable};
use super::relinearise::Relinearise;
use nalgebra::{DMatrix, DVector};
use std::collections::BTreeMap;

/// How far the kept information's gradient may be from the new linearisation's, relative to
/// `‖R‖_F ‖d‖` of the new factor (which bounds the gradient): far above round-off (1e-16 times
/// the size), far below what a wrong gauge leaves (the gradient times the angle between two
/// gauges, some 1e-4 of it).
pub(super) const GRADIENT_TOLERANCE: f64 = 1e-10;

/// The information a factor over `variables` (with these kinds, in column order) has at `point`
/// (2 numbers a landmark, 3 a pose): its `r` (row-major, `cols` columns) when it is not free or
/// not [`MapFactor::regauged`]. A free factor's density does not change when its variables move
/// rigidly together, so its `R` has the rigid motions at its linearisation point for null space;
/// a regauged one, linearised elsewhere, takes those of `point` instead (`R` times the projection
/// onto their complement), so that the gradient of the density at `point` has a right-hand side
/// ([`right_hand_side`]).
pub(crate) fn information_at(f: &MapFactor, kinds: &[SharedVariable], point: &[f64]) -> Vec<f64> {
    let cols = f.cols();
    if !(f.free && f.regauged) || cols == 0 {
        return f.r.clone();
    }
    let n = rigid_motions(kinds, point, cols);
    let Some(gram) = (n.transpose() * &n).try_inverse() else { return f.r.clone() };
    // Row by row, R − (R N) (NᵀN)⁻¹ Nᵀ in place: no matrix but the result is allocated (merges
    // do this for every regauged factor).
    let mut r = f.r.clone();
    for row in r.chunks_exact_mut(cols) {
        let mut v = [0.0; 3];
        for (j, x) in row.iter().enumerate() {
            for (k, vk) in v.iter_mut().enumerate() {
                *vk += x * n[(j, k)];
            }
        }
        let w: [f64; 3] = std::array::from_fn(|k| (0..3).map(|l| v[l] * gram[(l, k)]).sum());
        for (j, x) in row.iter_mut().enumerate() {
            *x -= (0..3).map(|k| w[k] * n[(j, k)]).sum::<f64>();
        }
    }
    r
}

/// The rigid motions of variables of `kinds` at `point` as tangent vectors (`cols x 3`: a
/// translation along x, along y, a turn about the frame's origin). A landmark `l` moves by `δl`
/// itself; a pose `p` (whose chart is `p ∘ δ`) by `Ad(p⁻¹)`, i.e. the motion seen from the pose.
pub(super) fn rigid_motions(kinds: &[SharedVariable], point: &[f64], cols: usize) -> DMatrix<f64> {
    let mut n = DMatrix::zeros(cols, 3);
    let mut row = 0;
    for v in kinds {
        let e = &point[row..row + v.dim()];
        match v {
            SharedVariable::Landmark(_) => {
                let (x, y) = (e[0], e[1]);
                n[(row, 0)] = 1.0;
                n[(row, 2)] = -y;
                n[(row + 1, 1)] = 1.0;
                n[(row + 1, 2)] = x;
            }
            SharedVariable::Pose(_) => {
                let (x, y, (s, c)) = (e[0], e[1], e[2].sin_cos());
                n[(row, 0)] = c;
                n[(row, 1)] = s;
                n[(row, 2)] = s * x - c * y;
                n[(row + 1, 0)] = -s;
                n[(row + 1, 1)] = c;
                n[(row + 1, 2)] = c * x + s * y;
                n[(row + 2, 2)] = 1.0;
            }
        }
        row += v.dim();
    }
    n
}

/// A right-hand side `d` with `Rᵀ d = g` for the information `r` (row-major, `cols` columns):
/// the factor `‖R δ − d‖²` then has the gradient `−g` at `δ = 0`. `None` when no `d` gives `g`
/// to [`GRADIENT_TOLERANCE`] of `scale`.
fn right_hand_side(r: &[f64], cols: usize, g: &DVector<f64>, scale: f64) -> Option<Vec<f64>> {
    let d = DVector::from_vec(least_squares_rhs(r, cols, g.as_slice()));
    let off = (DMatrix::from_row_slice(r.len() / cols, cols, r).transpose() * &d - g).norm();
    (d.iter().all(|x| x.is_finite()) && off <= GRADIENT_TOLERANCE * scale).then(|| d.as_slice().to_vec())
}

/// Solves `R₁ᵀ x = b` in place, `R₁` the leading `n x n` triangle of the upper trapezoidal `r`
/// (row-major, `cols` columns), by forward substitution (`R₁ᵀ` is lower triangular); `b` holds
/// at least `n` numbers, and only its first `n` change.
pub(super) fn solve_leading_transposed(r: &[f64], cols: usize, n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut acc = b[i];
        for j in 0..i {
            acc -= r[j * cols + i] * b[j];
        }
        b[i] = acc / r[i * cols + i];
    }
}

/// The right-hand side `d` closest to `Rᵀ d = g` (least squares) for the information `r`
/// (row-major, `cols` columns): by substitution when `R` is upper triangular, else by a QR of
/// `Rᵀ` with column pivoting that leaves out the rows of `R` that depend on others (a free
/// segment's `R` lacks the rank of its rigid motions); NaN where there is none.
pub(super) fn least_squares_rhs(r: &[f64], cols: usize, g: &[f64]) -> Vec<f64> {
    let rows = r.len() / cols;
    let upper_square =
        rows == cols && (0..rows).all(|i| r[i * cols + i] != 0.0 && (0..i).all(|j| r[i * cols + j] == 0.0));
    if upper_square {
        let mut d = g.to_vec();
        solve_leading_transposed(r, cols, rows, &mut d);
        return d;
    }
    // Rᵀ P = Q T, the pivots of T in decreasing size: d = P y with T y = Qᵀ g on the rank.
    let rt = faer::Mat::from_fn(cols, rows, |i, j| r[j * cols + i]);
    let qr = rt.col_piv_qr();
    let (q, t) = (qr.compute_thin_Q(), qr.thin_R());
    let size = t.nrows().min(t.ncols());
    let largest = (0..size).fold(0.0f64, |m, i| m.max(t[(i, i)].abs()));
    let rank = (0..size).take_while(|&i| t[(i, i)].abs() > 1e-12 * largest).count();
    let mut y = faer::Mat::<f64>::zeros(rows, 1);
    for i in (0..rank).rev() {
        let mut acc: f64 = (0..cols).map(|k| q[(k, i)] * g[k]).sum();
        for j in i + 1..rank {
            acc -= t[(i, j)] * y[(j, 0)];
        }
        y[(i, 0)] = acc / t[(i, i)];
    }
    let mut d = faer::Mat::<f64>::zeros(rows, 1);
    faer::perm::permute_rows(d.as_mut(), y.as_ref(), qr.P().inverse());
    (0..rows).map(|i| d[(i, 0)]).collect()
}

/// `f` (a new linearisation at `map`'s estimates) with the information `old_r` of an earlier
/// version's factor on the same variables, [`MapFactor::regauged`] when free, and the
/// right-hand side that keeps `f`'s gradient; `None` when there is none.
pub(super) fn with_information(f: &MapFactor, old_r: &[f64], map: &ContributedMap) -> Option<MapFactor> {
    let cols = f.cols();
    if cols == 0 || !old_r.len().is_multiple_of(cols) {
        return None;
    }
    // Its right-hand side, of the old number of rows, follows below.
    let rows = old_r.len() / cols;
    let kept = MapFactor { r: old_r.to_vec(), d: vec![0.0; rows], regauged: f.free, ..f.clone() };
    let r = information_at(&kept, &kinds(&kept, map), &kept.linearised_at(map));
    let new_r = DMatrix::from_row_slice(f.rows(), cols, &f.r);
    let new_d = DVector::from_column_slice(&f.d);
    let g = new_r.transpose() * &new_d;
    let scale = new_r.norm() * new_d.norm();
    let d = right_hand_side(&r, cols, &g, scale)?;
    Some(MapFactor { d, ..kept })
}

/// The kinds of `f`'s variables (one of `map`'s factors), in column order.
pub(crate) fn kinds(f: &MapFactor, map: &ContributedMap) -> Vec<SharedVariable> {
    f.variables.iter().map(|&i| map.variables[i]).collect()
}

/// Gives each factor of `map` linearised anew (no [`MapFactor::point`]) the information of the
/// previous version's factor of the same segment (same variables, same measurements) while the
/// segment's shape holds within `r` ([`Relinearise::holds`]) since that information was computed
/// ([`Support::information`]), and the right-hand side that keeps the new factor's gradient. A
/// dense map (no supports) does so while the robot's whole linearisation point holds from
/// `previous`'s to `point`.
pub(super) fn keep_information(
    map: &mut ContributedMap,
    supports: &mut [Support],
    point: &factorgraph::Values,
    previous: &Condensation,
    r: Relinearise,
) {
    let old = &previous.map;
    let sparse = !supports.is_empty() || !previous.supports.is_empty();
    if sparse && (previous.supports.len() != old.factors.len() || supports.len() != map.factors.len()) {
        return;
    }
    if !sparse && !r.holds(&previous.point, point, false) {
        return;
    }
    let mut by_variables: BTreeMap<Vec<SharedVariable>, Vec<usize>> = BTreeMap::new();
    for (k, f) in old.factors.iter().enumerate() {
        by_variables.entry(kinds(f, old)).or_default().push(k);
    }
    for k in 0..map.factors.len() {
        let f = &map.factors[k];
        // A factor kept from elsewhere, or one that already has an earlier information (a
        // refitted part's), stays as it is.
        if f.point.is_some() || supports.get(k).is_some_and(|s| s.information.is_some()) {
            continue;
        }
        let Some(candidates) = by_variables.get(&kinds(f, map)) else { continue };
        let same = candidates.iter().copied().find(|&c| {
            let of = &old.factors[c];
            of.free == f.free
                && (!sparse || {
                    let (os, s) = (&previous.supports[c], &supports[k]);
                    let origin = os.information.as_ref().unwrap_or(&os.point);
                    os.measurements == s.measurements && r.holds(origin, &s.point, f.free)
                })
        });
        if let Some(c) = same
            && let Some(kept) = with_information(f, &old.factors[c].r, map)
        {
            map.factors[k] = kept;
            if let Some(os) = previous.supports.get(c) {
                supports[k].information = Some(os.information.clone().unwrap_or_else(|| os.point.clone()));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The box scenario's first robot condensed with keyframes every 10 poses.
    fn sparse_box() -> Condensation {
        crate::distributed::refit::tests::sparse_box().1
    }

    #[test]
    fn a_free_factor_has_the_rigid_motions_for_null_space() {
        let c = sparse_box();
        let free: Vec<&MapFactor> = c.map.factors.iter().filter(|f| f.free && f.cols() > 3).collect();
        assert!(!free.is_empty());
        for f in free {
            let r = DMatrix::from_row_slice(f.rows(), f.cols(), &f.r);
            let n = rigid_motions(&kinds(f, &c.map), &f.linearised_at(&c.map), f.cols());
            let moved = (&r * &n).norm() / (r.norm() * n.norm());
            assert!(moved < 1e-12, "a rigid motion changes a free factor by {moved:e}");
        }
    }

    #[test]
    fn kept_information_keeps_the_gradient() {
        let c = sparse_box();
        for f in &c.map.factors {
            let cols = f.cols();
            let r = DMatrix::from_row_slice(f.rows(), cols, &f.r);
            // Another information on the same variables: this one, a little changed (a free one
            // keeps its null space, as an earlier linearisation's would have its own).
            let mut other = f.r.clone();
            for (k, v) in other.iter_mut().enumerate() {
                *v *= 1.0 + 1e-3 * ((k % 7) as f64 - 3.0);
            }
            let Some(kept) = with_information(f, &other, &c.map) else {
                panic!("no right-hand side for a factor of {} x {cols}", f.rows())
            };
            let gradient = |r: &DMatrix<f64>, d: &[f64]| r.transpose() * DVector::from_column_slice(d);
            let want = gradient(&r, &f.d);
            assert_eq!(kept.r, other, "the information is kept as it was");
            let at = information_at(&kept, &kinds(&kept, &c.map), &kept.linearised_at(&c.map));
            let got = gradient(&DMatrix::from_row_slice(kept.rows(), cols, &at), &kept.d);
            assert!((got - &want).norm() <= 1e-9 * want.norm().max(1e-12), "gradient changed");
        }
    }

    #[test]
    fn a_factor_not_free_keeps_its_information_as_it_is() {
        let c = sparse_box();
        let f = c.map.factors.iter().find(|f| !f.free).expect("the segment with the FIX pose");
        let regauged = MapFactor { regauged: true, ..f.clone() };
        assert_eq!(information_at(&regauged, &kinds(f, &c.map), &f.linearised_at(&c.map)), f.r);
    }
}
