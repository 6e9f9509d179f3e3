//! Information in single precision: each factor's square-root information `R` rounded to 32-bit
//! floats, so that it travels in 4 bytes a number instead of 8, with the right-hand side (in
//! double precision) that keeps the factor's gradient at its linearisation point exactly
//! ([`LocalOptions::single_precision`](super::LocalOptions::single_precision)); the part of the
//! error that no value of the factor's variables explains stays as it was.
//!
//! The rounded `R` is the information of a slightly different Gaussian (each entry off by at most
//! 6e-8 of itself): it sets how a merge weighs the maps, and so how fast the feedback rounds
//! contract, but not where they end, which only the gradients decide. A free factor's rounded `R`
//! loses the exact null space of the rigid motions, so it is marked
//! [`MapFactor::regauged`] and takes that null space back wherever it is used, as a factor that
//! kept an earlier linearisation's information does.

use super::kept_information::{
    GRADIENT_TOLERANCE, information_at, kinds, rigid_motions, solve_leading_transposed, with_information,
};
use super::map::{ContributedMap, MapFactor};
use nalgebra::{DMatrix, DVector};

/// Rounds the information of every factor of `map` to single precision, each with the
/// right-hand side that keeps its gradient; a factor stays as it is when it already is single,
/// when an entry would leave the range of 32-bit floats (overflow, or an underflow that loses
/// digits of an entry that counts), or when no right-hand side gives its gradient (to the
/// tolerance of kept information). An entry below double precision's round-off of the factor's
/// largest one is noise of the elimination, and becomes zero.
pub(super) fn round_information(map: &mut ContributedMap) {
    for k in 0..map.factors.len() {
        let f = &map.factors[k];
        if f.is_single() {
            continue;
        }
        let negligible = f64::EPSILON * f.r.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let Some(rounded) = f.r.iter().map(|&x| to_single(x, negligible)).collect::<Option<Vec<f64>>>()
        else {
            continue;
        };
        let (kinds, point) = (kinds(f, map), f.linearised_at(map));
        // The factor with the information it has where it is used (a regauged one's, projected).
        let mut plain = f.clone();
        if f.regauged {
            plain.r = information_at(f, &kinds, &point);
            plain.regauged = false;
        }
        let gradient = DMatrix::from_row_slice(f.rows(), f.cols(), &plain.r).transpose()
            * DVector::from_column_slice(&plain.d);
        if let Some(d) = free_trapezoid_rhs(&plain, &rounded, &kinds, &point, &gradient) {
            map.factors[k] = MapFactor { r: rounded, d, regauged: true, ..plain };
        } else if let Some(mut single) = with_information(&plain, &rounded, map) {
            keep_constant(&plain.d, &mut single, map);
            map.factors[k] = single;
        }
    }
}

/// The right-hand side of the most common factor, a free segment's: `R` upper trapezoidal, its
/// leading `cols − 3` rows of full rank (a leading triangle `R₁` nonsingular, then the three
/// columns of the rigid motions `N`), any rows below them (round-off: the free density has no
/// more rank) holding constants of the error, which stay. Regauged, `R` is used as `R (I − P)`,
/// `P` the projection onto `N`, so any `d` with `Rᵀd = g + N c` gives the gradient `g` (which is
/// orthogonal to `N`): with `t` the gradient left to the leading rows (`g` less the rows below's
/// share), `d₁ = R₁⁻ᵀ(t₁ + N₁c)`, and the 3 x 3 system of the last three columns gives `c`. Substitutions alone, no factorisation; `None` when `f` is not such a factor or the
/// gradient is not kept to [`GRADIENT_TOLERANCE`].
fn free_trapezoid_rhs(
    f: &MapFactor,
    rounded: &[f64],
    kinds: &[super::map::SharedVariable],
    point: &[f64],
    g: &DVector<f64>,
) -> Option<Vec<f64>> {
    let (rows, cols) = (f.rows(), f.cols());
    let rank = cols.checked_sub(3).filter(|&r| r > 0 && r <= rows)?;
    let upper = (0..rank)
        .all(|i| rounded[i * cols + i] != 0.0 && (0..i).all(|j| rounded[i * cols + j] == 0.0))
        && (rank..rows).all(|i| (0..rank).all(|j| rounded[i * cols + j] == 0.0));
    if !f.free || !upper {
        return None;
    }
    let n = rigid_motions(kinds, point, cols);
    // The gradient the leading rows must give: g less that of the rows below, whose d stays.
    let mut target = g.clone();
    for i in rank..rows {
        for j in 0..cols {
            target[j] -= rounded[i * cols + j] * f.d[i];
        }
    }
    let mut a: Vec<f64> = target.as_slice()[..rank].to_vec();
    solve_leading_transposed(rounded, cols, rank, &mut a);
    let mut b: Vec<Vec<f64>> = (0..3).map(|k| (0..rank).map(|i| n[(i, k)]).collect()).collect();
    for column in &mut b {
        solve_leading_transposed(rounded, cols, rank, column);
    }
    // The last three equations: R₂ᵀ(a + B c) = target₂ + N₂ c.
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut rhs = nalgebra::Vector3::<f64>::zeros();
    for e in 0..3 {
        let col = rank + e;
        let r2 = |i: usize| rounded[i * cols + col];
        rhs[e] = target[col] - (0..rank).map(|i| r2(i) * a[i]).sum::<f64>();
        for k in 0..3 {
            m[(e, k)] = (0..rank).map(|i| r2(i) * b[k][i]).sum::<f64>() - n[(col, k)];
        }
    }
    let c = m.lu().solve(&rhs)?;
    let mut d: Vec<f64> = (0..rank).map(|i| a[i] + (0..3).map(|k| b[k][i] * c[k]).sum::<f64>()).collect();
    d.extend_from_slice(&f.d[rank..]);
    // Rᵀd − g must be a rigid motion: N c.
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let off = (0..cols)
        .map(|j| {
            let rt_d: f64 = (0..rows).map(|i| rounded[i * cols + j] * d[i]).sum();
            rt_d - g[j] - (0..3).map(|k| n[(j, k)] * c[k]).sum::<f64>()
        })
        .map(|x| x * x)
        .sum::<f64>()
        .sqrt();
    (d.iter().all(|x| x.is_finite()) && off <= GRADIENT_TOLERANCE * norm(&f.r) * norm(&f.d)).then_some(d)
}

/// Puts back into `single` (a factor whose right-hand side explains only its gradient) the part
/// of the error that no value of its variables explains, `d` outside the range of its
/// information, as the original right-hand side `d` had it: a merge's objective, and so its
/// relative stopping rule, stays that of the double maps. That part lies in the left null space
/// of the information, where it changes no gradient.
fn keep_constant(d: &[f64], single: &mut MapFactor, map: &ContributedMap) {
    let norm2 = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
    // A right-hand side that explains a gradient moves by the rounding of R (some 1e-7 of
    // itself): only a loss well above that is a constant.
    let lost = norm2(d) - norm2(&single.d);
    if lost <= 1e-6 * norm2(d) {
        return;
    }
    let r = information_at(single, &kinds(single, map), &single.linearised_at(map));
    let svd = DMatrix::from_row_slice(single.rows(), single.cols(), &r).svd(true, false);
    let (Some(u), largest) = (svd.u, svd.singular_values.max()) else { return };
    let d = DVector::from_column_slice(d);
    let mut outside = d.clone();
    for (k, &s) in svd.singular_values.iter().enumerate() {
        if s > 1e-12 * largest {
            let column = u.column(k);
            outside -= column * column.dot(&d);
        }
    }
    for (x, o) in single.d.iter_mut().zip(outside.iter()) {
        *x += o;
    }
}

/// Whether `x` rounds to a 32-bit float with all its 24 bits: zero, or a normal float's range.
fn representable(x: f64) -> bool {
    x == 0.0 || (f64::from(f32::MIN_POSITIVE)..=f64::from(f32::MAX)).contains(&x.abs())
}

/// `x` rounded to single precision; zero when it is not [`representable`] but at most
/// `negligible`; `None` when it is neither.
fn to_single(x: f64, negligible: f64) -> Option<f64> {
    if representable(x) {
        Some(f64::from(x as f32))
    } else if x.abs() <= negligible {
        Some(0.0)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The box scenario's first robot condensed with keyframes every 10 poses.
    fn sparse_box() -> ContributedMap {
        crate::distributed::refit::tests::sparse_box().1.map
    }

    /// The gradient `−Rᵀd` of each factor of `map` where it is used, at its linearisation point.
    fn gradients(map: &ContributedMap) -> Vec<DVector<f64>> {
        map.factors
            .iter()
            .map(|f| {
                let r = information_at(f, &kinds(f, map), &f.linearised_at(map));
                DMatrix::from_row_slice(f.rows(), f.cols(), &r).transpose() * DVector::from_column_slice(&f.d)
            })
            .collect()
    }

    #[test]
    fn rounded_information_keeps_every_gradient() {
        let map = sparse_box();
        let mut single = map.clone();
        round_information(&mut single);
        assert!(single.factors.iter().all(MapFactor::is_single), "every factor rounds");
        // Free segments take the substitutions, not the factorisation.
        let by_substitution = map
            .factors
            .iter()
            .filter(|f| {
                let (kinds, point) = (kinds(f, &map), f.linearised_at(&map));
                let rounded: Vec<f64> = f.r.iter().map(|&x| f64::from(x as f32)).collect();
                let g = DMatrix::from_row_slice(f.rows(), f.cols(), &f.r).transpose()
                    * DVector::from_column_slice(&f.d);
                free_trapezoid_rhs(f, &rounded, &kinds, &point, &g).is_some()
            })
            .count();
        assert!(by_substitution > 0, "no free segment took the substitutions");
        for (f, (want, got)) in map.factors.iter().zip(gradients(&map).iter().zip(gradients(&single))) {
            let scale = DMatrix::from_row_slice(f.rows(), f.cols(), &f.r).norm() * f.d.len().max(1) as f64;
            assert!((got - want).norm() <= 1e-12 * scale * want.norm().max(1.0), "gradient changed");
        }
        for (f, s) in map.factors.iter().zip(&single.factors) {
            // The error at the linearisation point, the constant no value explains included: to
            // the rounding of R (each d that explains a gradient moves with it).
            let norm2 = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
            let (want, got) = (norm2(&f.d), norm2(&s.d));
            assert!((got - want).abs() <= 1e-6 * want, "‖d‖² {got} against {want}");
            assert_eq!(s.regauged, f.free, "a free factor takes its null space back where it is used");
            let off = f.r.iter().zip(&s.r).map(|(a, b)| (a - b).abs() / a.abs().max(f64::MIN_POSITIVE));
            assert!(off.fold(0.0, f64::max) <= 6e-8, "each entry within single precision");
        }
    }

    #[test]
    fn single_information_travels_in_four_bytes_and_comes_back_the_same() {
        let map = sparse_box();
        let mut single = map.clone();
        round_information(&mut single);
        let (double_bytes, single_bytes) =
            (postcard::to_allocvec(&map).unwrap().len(), postcard::to_allocvec(&single).unwrap().len());
        assert!(single_bytes * 10 < double_bytes * 7, "{single_bytes} bytes against {double_bytes}");
        let back: ContributedMap = postcard::from_bytes(&postcard::to_allocvec(&single).unwrap()).unwrap();
        assert_eq!(back, single);
        assert!(single.floats() < map.floats());
        // Rounding again changes nothing.
        let mut again = single.clone();
        round_information(&mut again);
        assert_eq!(again, single);
    }

    #[test]
    fn round_off_below_the_single_range_becomes_zero_and_tiny_information_stays_double() {
        let map = sparse_box();
        let mut single = map.clone();
        round_information(&mut single);
        let k = map
            .factors
            .iter()
            .position(|f| f.rows() > 1 && f.cols() > 1 && f.r[f.cols()] == 0.0)
            .expect("a factor with a zero below its diagonal");
        // The elimination's round-off below the diagonal, far below f32's range and far below
        // the factor's own entries: it rounds to zero, and the factor rounds as without it.
        let mut noisy = map.clone();
        let cols = noisy.factors[k].cols();
        noisy.factors[k].r[cols] = 1.2e-43;
        round_information(&mut noisy);
        let (got, want) = (&noisy.factors[k], &single.factors[k]);
        assert!(got.is_single());
        assert_eq!(got.r, want.r);
        for (a, b) in got.d.iter().zip(&want.d) {
            assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "d {a} against {b}");
        }
        // A factor whose information is itself that small keeps its digits in double.
        let mut tiny = map.clone();
        for x in &mut tiny.factors[k].r {
            *x *= 1e-40;
        }
        let before = tiny.factors[k].clone();
        round_information(&mut tiny);
        assert_eq!(tiny.factors[k], before);
    }

    #[test]
    fn out_of_range_entries_stay_double() {
        assert!(representable(0.0) && representable(-1e30) && representable(1e-30));
        assert!(!representable(1e40) && !representable(1e-40) && !representable(f64::NAN));
    }
}
