//! SE(2) poses and planar points.
//!
//! **Chart.** `Pose2` uses GTSAM's default chart (not the exponential map):
//! `x.retract(v) = x ∘ Pose2(v₀, v₁, v₂)` and `x.local(y) = (t, θ)` of `x⁻¹ ∘ y`, angles wrapped to
//! (−π, π]. Every Jacobian in this crate is with respect to that chart. Factor errors on poses
//! (`EDGE_SE2`, `EDGE_PRIOR_SE2`) are `local(z, h(x))` by default (g2o's `EdgeSE2`; GTSAM built
//! without `GTSAM_POSE2_EXPMAP`), or SE(2)'s logarithm of `z⁻¹ h(x)`
//! ([`crate::factors::PoseError::Logmap`]: GTSAM's default build), whose costs and optima match
//! GTSAM 4.3's.

use factorgraph::Manifold;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use std::f64::consts::PI;

/// A planar point.
pub type Point2 = Vector2<f64>;

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor();
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// `perp(v) = (−v_y, v_x)`: the derivative of `R(φ) v` with respect to `φ` at `φ = 0`.
pub fn perp(v: &Point2) -> Point2 {
    Point2::new(-v.y, v.x)
}

/// A rigid planar transform: rotation by `theta`, then translation `(x, y)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    /// Translation x.
    pub x: f64,
    /// Translation y.
    pub y: f64,
    /// Heading in (−π, π].
    pub theta: f64,
}

impl Pose2 {
    /// A pose; `theta` is wrapped to (−π, π].
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Pose2 { x, y, theta: wrap_angle(theta) }
    }

    /// The identity.
    pub fn identity() -> Self {
        Pose2 { x: 0.0, y: 0.0, theta: 0.0 }
    }

    /// Translation.
    pub fn translation(&self) -> Point2 {
        Point2::new(self.x, self.y)
    }

    /// Rotation matrix.
    pub fn rotation(&self) -> Matrix2<f64> {
        let (s, c) = self.theta.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    /// `self ∘ other`.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let t = self.translation() + self.rotation() * other.translation();
        Pose2::new(t.x, t.y, self.theta + other.theta)
    }

    /// `self⁻¹`.
    pub fn inverse(&self) -> Pose2 {
        let t = -(self.rotation().transpose() * self.translation());
        Pose2::new(t.x, t.y, -self.theta)
    }

    /// `self⁻¹ ∘ other`: `other` seen from `self`.
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.inverse().compose(other)
    }

    /// `R p + t`: a point in this pose's frame expressed in the outer frame.
    pub fn transform_from(&self, p: &Point2) -> Point2 {
        self.rotation() * p + self.translation()
    }

    /// `Rᵀ (p − t)`: a point of the outer frame seen from this pose.
    pub fn transform_to(&self, p: &Point2) -> Point2 {
        self.rotation().transpose() * (p - self.translation())
    }

    /// Bearing of `p` from this pose, in (−π, π].
    pub fn bearing(&self, p: &Point2) -> f64 {
        let d = self.transform_to(p);
        d.y.atan2(d.x)
    }

    /// Distance to `p`.
    pub fn range(&self, p: &Point2) -> f64 {
        (p - self.translation()).norm()
    }

    /// `(x, y, θ)` as an array.
    pub fn coords(&self) -> [f64; 3] {
        [self.x, self.y, self.theta]
    }

    /// SE(2)'s logarithm (GTSAM's `Pose2::Logmap`): the tangent vector `ξ = (v, θ)` whose
    /// exponential `(V(θ) v, θ)` is this pose, `θ ∈ (−π, π]`, `v = V(θ)⁻¹ t`.
    pub fn logmap(&self) -> Vector3<f64> {
        let (a, b) = inverse_v(self.theta);
        Vector3::new(a * self.x + b * self.y, -b * self.x + a * self.y, self.theta)
    }
}

/// `V(θ)⁻¹ = [[a, b], [−b, a]]` of SE(2)'s exponential: `a = (θ/2) cot(θ/2)`, `b = θ/2`.
fn inverse_v(theta: f64) -> (f64, f64) {
    let half = 0.5 * theta;
    // (θ/2) cot(θ/2) = 1 − θ²/12 − θ⁴/720 − …; the series below 1e-4 rad is exact to round-off.
    let a = if theta.abs() < 1e-4 { 1.0 - theta * theta / 12.0 } else { half * half.cos() / half.sin() };
    (a, half)
}

/// The inverse of SE(2)'s right Jacobian at `ξ = (v, θ)`: `Log(Exp(ξ) ∘ Exp(δ)) ≈ ξ + J⁻¹ δ`.
/// A pose retracted by this crate's chart (`x ∘ Pose2(δ)`) moves the same way to first order,
/// so it is also `∂ Log(E ∘ Pose2(δ)) / ∂δ` at 0, `ξ = Log(E)`.
pub fn logmap_jacobian(xi: &Vector3<f64>) -> Matrix3<f64> {
    // J_r = [[A, c], [0, 1]] with A = (1/θ) [[s, 1 − cos], [cos − 1, s]] and
    // c = ((θ v₀ − v₁ + v₁ cos − v₀ s) / θ², (v₀ + θ v₁ − v₀ cos − v₁ s) / θ²), so
    // J_r⁻¹ = [[A⁻¹, −A⁻¹ c], [0, 1]] with A⁻¹ = V(θ)⁻¹ transposed.
    let (v0, v1, theta) = (xi[0], xi[1], xi[2]);
    let (a, b) = inverse_v(theta);
    let a_inv = Matrix2::new(a, -b, b, a);
    let c = if theta.abs() < 1e-4 {
        Vector2::new(-v1 / 2.0 + v0 * theta / 6.0, v0 / 2.0 + v1 * theta / 6.0)
    } else {
        let (s, co) = theta.sin_cos();
        let t2 = theta * theta;
        Vector2::new((theta * v0 - v1 + v1 * co - v0 * s) / t2, (v0 + theta * v1 - v0 * co - v1 * s) / t2)
    };
    let top = -(a_inv * c);
    let mut j = Matrix3::identity();
    j.fixed_view_mut::<2, 2>(0, 0).copy_from(&a_inv);
    j[(0, 2)] = top.x;
    j[(1, 2)] = top.y;
    j
}

/// The adjoint of `t`: for a small motion `δ`, `t ∘ δ ∘ t⁻¹ ≈ Ad_t δ` (x, y, θ order).
pub fn adjoint(t: &Pose2) -> Matrix3<f64> {
    let r = t.rotation();
    Matrix3::new(r[(0, 0)], r[(0, 1)], t.y, r[(1, 0)], r[(1, 1)], -t.x, 0.0, 0.0, 1.0)
}

impl Manifold for Pose2 {
    const DIM: usize = 3;
    fn retract(&self, delta: &[f64]) -> Self {
        self.compose(&Pose2::new(delta[0], delta[1], delta[2]))
    }
    fn local(&self, other: &Self) -> Vec<f64> {
        self.between(other).coords().to_vec()
    }
    fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }
}

/// The frame-of-reference relation of the paper's equation (4), `T ⊕ l = R_T l + t_T`: with
/// `T` the global origin expressed in a robot's frame, it maps a global landmark into that
/// robot's frame. Returns the value and the Jacobians with respect to `T` (GTSAM's chart) and `l`.
pub fn frame_transform(t: &Pose2, l: &Point2) -> (Point2, nalgebra::Matrix2x3<f64>, Matrix2<f64>) {
    let r = t.rotation();
    let mut jt = nalgebra::Matrix2x3::zeros();
    jt.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
    jt.set_column(2, &(r * perp(l)));
    (t.transform_from(l), jt, r)
}

/// Least-squares rigid alignment (Horn / Umeyama without scale): the pose `A` minimising
/// `Σ ‖A ⊕ from_i − to_i‖²`. `None` for fewer than two pairs or coincident points.
pub fn align(from: &[Point2], to: &[Point2]) -> Option<Pose2> {
    if from.len() != to.len() || from.len() < 2 {
        return None;
    }
    let n = from.len() as f64;
    let cf = from.iter().sum::<Point2>() / n;
    let ct = to.iter().sum::<Point2>() / n;
    let (mut sxx, mut sxy, mut syx, mut syy) = (0.0, 0.0, 0.0, 0.0);
    for (p, q) in from.iter().zip(to) {
        let (a, b) = (p - cf, q - ct);
        sxx += a.x * b.x;
        sxy += a.x * b.y;
        syx += a.y * b.x;
        syy += a.y * b.y;
    }
    if (sxx.abs() + sxy.abs() + syx.abs() + syy.abs()) < 1e-300 {
        return None;
    }
    let theta = (sxy - syx).atan2(sxx + syy);
    let rot = Pose2::new(0.0, 0.0, theta).rotation();
    let t = ct - rot * cf;
    Some(Pose2::new(t.x, t.y, theta))
}

/// [`align`] that tolerates wrong correspondences (fewer than half): least median of squares
/// over the transforms that align pairs of correspondences, then [`align`] on the
/// correspondences within 3.5 robust sigmas (1.4826 √median) of that transform. With three or
/// fewer correspondences it is [`align`].
pub fn align_robust(from: &[Point2], to: &[Point2]) -> Option<Pose2> {
    let n = from.len();
    if n != to.len() || n <= 3 {
        return align(from, to);
    }
    // All pairs up to 40 correspondences, else a deterministic spread of about 800 pairs.
    let stride = if n <= 40 { 1 } else { n * (n - 1) / 2 / 800 + 1 };
    let mut best: Option<(f64, Pose2)> = None;
    let mut residuals = vec![0.0; n];
    let mut count = 0usize;
    for i in 0..n {
        for j in (i + 1)..n {
            count += 1;
            if !count.is_multiple_of(stride) || (from[i] - from[j]).norm() < 1e-9 {
                continue;
            }
            let Some(t) = align(&[from[i], from[j]], &[to[i], to[j]]) else { continue };
            for (k, r) in residuals.iter_mut().enumerate() {
                *r = (t.transform_from(&from[k]) - to[k]).norm_squared();
            }
            residuals.sort_by(f64::total_cmp);
            let median = residuals[n / 2];
            if best.is_none_or(|(m, _)| median < m) {
                best = Some((median, t));
            }
        }
    }
    let (median, t) = best?;
    let bound = (3.5 * 1.4826 * median.sqrt()).powi(2).max(1e-18);
    let (f, g): (Vec<Point2>, Vec<Point2>) = from
        .iter()
        .zip(to)
        .filter(|(p, q)| (t.transform_from(p) - *q).norm_squared() <= bound)
        .map(|(p, q)| (*p, *q))
        .unzip();
    if f.len() >= 2 { align(&f, &g) } else { Some(t) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use factorgraph::testing::check_manifold_laws;

    fn close(a: &Pose2, b: &Pose2, tol: f64) -> bool {
        (a.x - b.x).abs() < tol && (a.y - b.y).abs() < tol && wrap_angle(a.theta - b.theta).abs() < tol
    }

    /// Values from GTSAM's `testPose2.cpp` (the numbers are facts; the code is ours).
    #[test]
    fn logmap_and_its_jacobian_match_gtsam() {
        // gtsam.Pose2.Logmap (GTSAM 4.3) of these poses.
        let cases = [
            ((1.0, 2.0, 0.3), [1.292488725838493, 1.8349774516769843, 0.3]),
            ((-3.0, 0.5, 3.1), [0.678283137066361, 4.666119477155607, 3.1]),
            ((0.4, -0.7, -2.0), [0.9568370463737323, -0.04946483115403145, -2.0]),
            // GTSAM gives (2.000000499991106, 0.9999990000509608): its `θ / (2 − 2 cos θ)`
            // cancels at small angles; the series `(θ/2) cot(θ/2) = 1 − θ²/12` gives these.
            ((2.0, 1.0, 1e-6), [2.000000499999833, 0.9999989999999167, 1e-6]),
        ];
        for ((x, y, t), expected) in cases {
            let log = Pose2::new(x, y, t).logmap();
            assert!((log - Vector3::from(expected)).amax() < 1e-14, "{log:?} against {expected:?}");
        }
        // gtsam.Pose2.LogmapDerivative([0.3, -0.4, 1.2]).
        let expected = Matrix3::new(
            0.8770175682468613,
            -0.6,
            -0.16925439206171533,
            0.6,
            0.8770175682468613,
            -0.19099414391771297,
            0.0,
            0.0,
            1.0,
        );
        let j = logmap_jacobian(&Vector3::new(0.3, -0.4, 1.2));
        assert!((j - expected).amax() < 1e-14, "{j}");
    }

    #[test]
    fn gtsam_pose2_reference_values() {
        // TEST(Pose2, compose_a): pose1 = (M_PI/4, (sqrt(0.5), sqrt(0.5))), pose2 = (M_PI/2, (0, 2)).
        let s = 0.5f64.sqrt();
        let pose1 = Pose2::new(s, s, PI / 4.0);
        let pose2 = Pose2::new(0.0, 2.0, PI / 2.0);
        let expected = Pose2::new(-s, 3.0 * s, 3.0 * PI / 4.0);
        assert!(close(&pose1.compose(&pose2), &expected, 1e-12));
        // TEST(Pose2, between): gT1 = (M_PI/2, (1, 2)), gT2 = (M_PI, (-1, 4)); expected (M_PI/2, (2, 2)).
        let g1 = Pose2::new(1.0, 2.0, PI / 2.0);
        let g2 = Pose2::new(-1.0, 4.0, PI);
        assert!(close(&g1.between(&g2), &Pose2::new(2.0, 2.0, PI / 2.0), 1e-12));
        // TEST(Pose2, transformFrom): pose (M_PI/2, (1, 2)), point (2, 1) -> (0, 4).
        let p = Pose2::new(1.0, 2.0, PI / 2.0);
        assert!((p.transform_from(&Point2::new(2.0, 1.0)) - Point2::new(0.0, 4.0)).norm() < 1e-12);
        // TEST(Pose2, transformTo): pose (M_PI/2, (1, 2)), point (-1, 4) -> (2, 2).
        assert!((p.transform_to(&Point2::new(-1.0, 4.0)) - Point2::new(2.0, 2.0)).norm() < 1e-12);
        // TEST(Pose2, bearing): x1 = (0,0,0), x2 = (1, 0, M_PI/2), l1 = (1, 0), l2 = (1, 1):
        // bearing(x1, l1) = 0, bearing(x1, l2) = π/4, bearing(x2, l2) = 0.
        let x1 = Pose2::identity();
        let x2 = Pose2::new(1.0, 0.0, PI / 2.0);
        assert!(x1.bearing(&Point2::new(1.0, 0.0)).abs() < 1e-12);
        assert!((x1.bearing(&Point2::new(1.0, 1.0)) - PI / 4.0).abs() < 1e-12);
        assert!(x2.bearing(&Point2::new(1.0, 1.0)).abs() < 1e-12);
        // TEST(Pose2, range): x2 = (1, 0, π/2), l1 = (1, 0), l2 = (1, 1), x3 = (1, 1, π/4):
        // range(x2, l1) = 0? (GTSAM checks x1-l1 = 1, x1-l2 = √2, x2-l2 = 1).
        assert!((x1.range(&Point2::new(1.0, 0.0)) - 1.0).abs() < 1e-12);
        assert!((x1.range(&Point2::new(1.0, 1.0)) - 2f64.sqrt()).abs() < 1e-12);
        assert!((x2.range(&Point2::new(1.0, 1.0)) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn manifold_laws_hold_including_near_pi() {
        let samples = [
            Pose2::new(1.0, 2.0, 0.3),
            Pose2::new(-3.0, 0.5, PI - 1e-4),
            Pose2::new(0.2, -7.0, -PI + 1e-4),
            Pose2::new(0.0, 0.0, PI),
        ];
        check_manifold_laws(&samples, 1e-9);
    }

    #[test]
    fn wrapping_is_half_open() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(7.0) - (7.0 - 2.0 * PI)).abs() < 1e-12);
    }

    #[test]
    fn robust_alignment_ignores_a_minority_of_wrong_correspondences() {
        let t = Pose2::new(1.5, -2.0, 0.7);
        let from: Vec<Point2> =
            (0..12).map(|i| Point2::new((i as f64 * 1.7).sin() * 5.0, i as f64 * 0.8)).collect();
        let mut to: Vec<Point2> = from.iter().map(|p| t.transform_from(p)).collect();
        to.swap(0, 5);
        to.swap(2, 9);
        to[7] += Point2::new(3.0, -1.0);
        let plain = align(&from, &to).expect("non-degenerate");
        let robust = align_robust(&from, &to).expect("non-degenerate");
        assert!(!close(&plain, &t, 1e-2), "the wrong pairs bias the plain fit");
        assert!(close(&robust, &t, 1e-9), "{robust:?}");
        // Without outliers both agree.
        let clean: Vec<Point2> = from.iter().map(|p| t.transform_from(p)).collect();
        assert!(close(
            &align_robust(&from, &clean).expect("fit"),
            &align(&from, &clean).expect("fit"),
            1e-12
        ));
    }

    #[test]
    fn alignment_recovers_a_rigid_transform() {
        let a = Pose2::new(3.0, -2.0, 2.5);
        let from: Vec<Point2> = (0..6).map(|i| Point2::new(i as f64, (i * i) as f64 * 0.3)).collect();
        let to: Vec<Point2> = from.iter().map(|p| a.transform_from(p)).collect();
        let got = align(&from, &to).unwrap();
        assert!(close(&got, &a, 1e-12));
        assert!(align(&from[..1], &to[..1]).is_none());
    }
}
