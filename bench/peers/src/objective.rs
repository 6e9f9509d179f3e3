//! cfgslam's residuals, written once over any real scalar so that each peer differentiates them
//! its own way (factrs' forward dual vectors, tiny-solver's dynamic duals), and its objective
//! `½ Σ ‖W r‖²` in plain `f64` to judge where each library ends.
//!
//! The residuals are those of `slam2d::factors`: a relative pose's error is the coordinates
//! `(x, y, θ)` of `z⁻¹ (x_i⁻¹ x_j)` (g2o's `EdgeSE2`), or with `logmap` its SE(2) logarithm
//! (cfgslam's `--pose-error logmap`, GTSAM's `Pose2::Logmap`); a bearing is wrapped to `(−π, π]`.

use std::collections::BTreeMap;

use nalgebra::{Matrix2, Matrix3, RealField, SMatrix};

use crate::graph::{Factor, Graph, Point, Pose};

fn c<T: RealField>(v: f64) -> T {
    nalgebra::convert(v)
}

/// `atan2(sin a, cos a)`: `a` wrapped, smooth wherever it is not ±π.
fn wrap<T: RealField>(a: T) -> T {
    a.clone().sin().atan2(a.cos())
}

/// `p` seen from the pose `(t, θ)`: `R(θ)ᵀ (p − t)`.
fn to_frame<T: RealField>(x: &[T; 3], p: [T; 2]) -> [T; 2] {
    let (s, co) = x[2].clone().sin_cos();
    let dx = p[0].clone() - x[0].clone();
    let dy = p[1].clone() - x[1].clone();
    [co.clone() * dx.clone() + s.clone() * dy.clone(), co * dy - s * dx]
}

/// SE(2)'s logarithm of the pose `e = (x, y, θ)`, `θ` wrapped: `(V(θ)⁻¹ (x, y), θ)` with
/// `V(θ)⁻¹ = [[a, θ/2], [−θ/2, a]]`, `a = (θ/2) cot(θ/2)` (its series `1 − θ²/12` below 1e-4).
fn logmap<T: RealField>(e: [T; 3]) -> [T; 3] {
    let [x, y, th] = e;
    let half = th.clone() * c(0.5);
    let a = if th.clone().abs() < c(1e-4) {
        T::one() - th.clone() * th.clone() / c(12.0)
    } else {
        half.clone() * half.clone().cos() / half.clone().sin()
    };
    [a.clone() * x.clone() + half.clone() * y.clone(), a * y - half * x, th]
}

/// The coordinates of `z⁻¹ (x_i⁻¹ x_j)`, or with `logmap` their SE(2) logarithm.
pub fn between<T: RealField>(z: &Pose, xi: &[T; 3], xj: &[T; 3], logmap_error: bool) -> [T; 3] {
    let h = to_frame(xi, [xj[0].clone(), xj[1].clone()]);
    let th = xj[2].clone() - xi[2].clone();
    let zc = [c::<T>(z[0]), c(z[1]), c(z[2])];
    let e = to_frame(&zc, h);
    let e = [e[0].clone(), e[1].clone(), wrap(th - zc[2].clone())];
    if logmap_error { logmap(e) } else { e }
}

/// The coordinates of `z⁻¹ x`, or with `logmap` their SE(2) logarithm.
pub fn pose_prior<T: RealField>(z: &Pose, x: &[T; 3], logmap_error: bool) -> [T; 3] {
    let zc = [c::<T>(z[0]), c(z[1]), c(z[2])];
    let e = to_frame(&zc, [x[0].clone(), x[1].clone()]);
    let e = [e[0].clone(), e[1].clone(), wrap(x[2].clone() - zc[2].clone())];
    if logmap_error { logmap(e) } else { e }
}

/// Bearing and range of `l` from `x`, less the measured ones.
pub fn bearing_range<T: RealField>(bearing: f64, range: f64, x: &[T; 3], l: &[T; 2]) -> [T; 2] {
    let d = to_frame(x, l.clone());
    let b = d[1].clone().atan2(d[0].clone());
    let r = (d[0].clone() * d[0].clone() + d[1].clone() * d[1].clone()).sqrt();
    [wrap(b - c(bearing)), r - c(range)]
}

/// `b − a − z`.
pub fn point_between<T: RealField>(z: &Point, a: &[T; 2], b: &[T; 2]) -> [T; 2] {
    [b[0].clone() - a[0].clone() - c(z[0]), b[1].clone() - a[1].clone() - c(z[1])]
}

/// `a − z`.
pub fn point_prior<T: RealField>(z: &Point, a: &[T; 2]) -> [T; 2] {
    [a[0].clone() - c(z[0]), a[1].clone() - c(z[1])]
}

/// The upper triangular `W` with `Wᵀ W = info`, or `None` if `info` is not positive definite.
pub fn sqrt_information<const N: usize>(info: &SMatrix<f64, N, N>) -> Option<SMatrix<f64, N, N>> {
    info.cholesky().map(|l| l.l().transpose())
}

/// `W r`.
pub fn whiten<T: RealField, const N: usize>(w: &SMatrix<f64, N, N>, r: [T; N]) -> [T; N] {
    std::array::from_fn(|k| (k..N).fold(T::zero(), |acc, m| acc + c::<T>(w[(k, m)]) * r[m].clone()))
}

/// Every factor's whitening, computed once; `Err` names the first factor whose information is
/// not positive definite.
pub struct Whitening {
    /// One per factor: 3×3 for poses, 2×2 for the others (the upper left block of a 3×3).
    pub w: Vec<Matrix3<f64>>,
}

impl Whitening {
    /// The whitening of every factor of `graph`.
    pub fn of(graph: &Graph) -> Result<Whitening, String> {
        let pad = |m: Matrix2<f64>| {
            let mut out = Matrix3::zeros();
            out.fixed_view_mut::<2, 2>(0, 0).copy_from(&m);
            out
        };
        let w = graph
            .factors
            .iter()
            .enumerate()
            .map(|(k, f)| {
                let w = match f {
                    Factor::Between { info, .. } | Factor::PosePrior { info, .. } => sqrt_information(info),
                    Factor::PointBetween { info, .. } | Factor::PointPrior { info, .. } => {
                        sqrt_information(info).map(pad)
                    }
                    Factor::BearingRange { sigmas, .. } => (sigmas[0] > 0.0 && sigmas[1] > 0.0)
                        .then(|| pad(Matrix2::new(1.0 / sigmas[0], 0.0, 0.0, 1.0 / sigmas[1]))),
                };
                w.ok_or_else(|| format!("factor {k} ({f:?}): its information is not positive definite"))
            })
            .collect::<Result<_, _>>()?;
        Ok(Whitening { w })
    }

    /// The 2×2 whitening of factor `k`.
    pub fn w2(&self, k: usize) -> Matrix2<f64> {
        self.w[k].fixed_view::<2, 2>(0, 0).into_owned()
    }
}

/// cfgslam's objective `½ Σ ‖W r‖²` at the given values (the fixed pose contributes nothing of
/// its own: it is a hard constraint).
pub fn cost(
    graph: &Graph,
    white: &Whitening,
    poses: &BTreeMap<u64, Pose>,
    points: &BTreeMap<u64, Point>,
) -> f64 {
    let sq = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    graph
        .factors
        .iter()
        .enumerate()
        .map(|(k, f)| {
            0.5 * match f {
                Factor::Between { i, j, z, .. } => {
                    sq(&whiten(&white.w[k], between(z, &poses[i], &poses[j], graph.logmap)))
                }
                Factor::PosePrior { i, z, .. } => {
                    sq(&whiten(&white.w[k], pose_prior(z, &poses[i], graph.logmap)))
                }
                Factor::BearingRange { i, j, bearing, range, .. } => {
                    sq(&whiten(&white.w2(k), bearing_range(*bearing, *range, &poses[i], &points[j])))
                }
                Factor::PointBetween { a, b, z, .. } => {
                    sq(&whiten(&white.w2(k), point_between(z, &points[a], &points[b])))
                }
                Factor::PointPrior { a, z, .. } => sq(&whiten(&white.w2(k), point_prior(z, &points[a]))),
            }
        })
        .sum()
}
