//! The planar SLAM factors, one per line type of the scenario format, each a typed
//! [`Residual`] (so a [`factorgraph::Factor`]).
//!
//! Residuals (unwhitened; Jacobians with respect to GTSAM's `Pose2` chart, see [`crate::geometry`]):
//!
//! | factor | line | residual |
//! |---|---|---|
//! | [`PosePrior`] | `EDGE_PRIOR_SE2` | `local(z, x)` |
//! | [`Between`] | `EDGE_SE2` | `local(z, x_i⁻¹ x_j)` |
//! | [`BearingRange`] | `BR` | `(wrap(bearing(x, l) − z_b), range(x, l) − z_r)` |
//! | [`PointInPose`] | `EDGE_SE2_XY` | `x⁻¹ ⊕ l − z` |
//! | [`PointDisplacement`] | `EDGE_XY_XY` | `(b − a) − z` |
//! | [`PointPrior`] | `EDGE_PRIOR_XY` | `a − z` |
//!
//! With [`PoseError::Logmap`] the two pose factors take `Log(z⁻¹ x)` and `Log(z⁻¹ x_i⁻¹ x_j)`
//! instead (GTSAM's objective).

use crate::geometry::{Point2, Pose2, adjoint, logmap_jacobian, wrap_angle};
use factorgraph::{FactorGraphError, Key, NoiseModel, Out, Residual, Result};
use nalgebra::{Matrix2, Matrix3, SMatrix, Vector2, Vector3};

/// `∂ local(E ∘ P(δ)) / ∂δ` at 0 for GTSAM's chart: `diag(R_E, 1)`.
fn right_jacobian(e: &Pose2) -> Matrix3<f64> {
    let mut j = Matrix3::identity();
    j.fixed_view_mut::<2, 2>(0, 0).copy_from(&e.rotation());
    j
}

/// How a pose factor measures its error pose `E = z⁻¹ h(x)`. Both vanish with `E` and agree to
/// second order in it; they differ where residuals are large (loop closures of a pose graph far
/// from its optimum), and so do their optima.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseError {
    /// The coordinates `(x, y, θ)` of `E`: g2o's `EdgeSE2`, and GTSAM's `Pose2` chart when built
    /// without `GTSAM_POSE2_EXPMAP`.
    #[default]
    Coordinates,
    /// SE(2)'s logarithm `Log(E)` ([`Pose2::logmap`]): GTSAM's `BetweenFactor<Pose2>` and
    /// `PriorFactor<Pose2>` in its default build, for like-for-like comparisons with it.
    Logmap,
}

/// Prior on a pose: `local(z, x)` (or `Log(z⁻¹ x)`, see [`PoseError`]).
#[derive(Debug, Clone)]
pub struct PosePrior {
    keys: [Key; 1],
    /// The prior mean.
    pub z: Pose2,
    noise: NoiseModel,
    error: PoseError,
}

impl PosePrior {
    /// A prior with the given noise (3 rows: x, y, θ).
    pub fn new(key: Key, z: Pose2, noise: NoiseModel) -> Self {
        PosePrior { keys: [key], z, noise, error: PoseError::Coordinates }
    }

    /// The same prior measuring its error as `error` says.
    pub fn with_error(mut self, error: PoseError) -> Self {
        self.error = error;
        self
    }
}

impl Residual for PosePrior {
    type Variables = (Pose2,);
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn residual(&self, (x,): (&Pose2,), out: &mut Out<'_>) -> Result<()> {
        let e = self.z.between(x);
        match self.error {
            PoseError::Coordinates => {
                out.residual(&Vector3::from(e.coords()));
                out.jacobian(0, &right_jacobian(&e));
            }
            PoseError::Logmap => {
                let xi = e.logmap();
                out.residual(&xi);
                if out.wants_jacobians() {
                    out.jacobian(0, &logmap_jacobian(&xi));
                }
            }
        }
        Ok(())
    }
}

/// Relative pose (odometry, loop closure): `local(z, x_i⁻¹ x_j)` (or `Log(z⁻¹ x_i⁻¹ x_j)`, see
/// [`PoseError`]).
#[derive(Debug, Clone)]
pub struct Between {
    keys: [Key; 2],
    /// The measured relative pose.
    pub z: Pose2,
    noise: NoiseModel,
    error: PoseError,
}

impl Between {
    /// Pose `j` seen from pose `i` is `z`.
    pub fn new(i: Key, j: Key, z: Pose2, noise: NoiseModel) -> Self {
        Between { keys: [i, j], z, noise, error: PoseError::Coordinates }
    }

    /// The same factor measuring its error as `error` says.
    pub fn with_error(mut self, error: PoseError) -> Self {
        self.error = error;
        self
    }
}

impl Residual for Between {
    type Variables = (Pose2, Pose2);
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn residual(&self, (xi, xj): (&Pose2, &Pose2), out: &mut Out<'_>) -> Result<()> {
        let h = xi.between(xj);
        let e = self.z.between(&h);
        if self.error == PoseError::Logmap {
            let xi = e.logmap();
            out.residual(&xi);
            if out.wants_jacobians() {
                // x_j ← x_j ∘ P(δ): E ← E P(δ); x_i ← x_i ∘ P(δ): E ← E (h⁻¹ P(δ)⁻¹ h).
                let jr = logmap_jacobian(&xi);
                out.jacobian(0, &(-(jr * adjoint(&h.inverse()))));
                out.jacobian(1, &jr);
            }
            return Ok(());
        }
        out.residual(&Vector3::from(e.coords()));
        if out.wants_jacobians() {
            // x_i ← x_i ∘ P(δ): E ← z⁻¹ P(δ)⁻¹ h.
            let rzt = self.z.rotation().transpose();
            let mut ji = Matrix3::zeros();
            ji.fixed_view_mut::<2, 2>(0, 0).copy_from(&(-rzt));
            ji.fixed_view_mut::<2, 1>(0, 2).copy_from(&(rzt * Point2::new(h.y, -h.x)));
            ji[(2, 2)] = -1.0;
            out.jacobian(0, &ji);
            out.jacobian(1, &right_jacobian(&e));
        }
        Ok(())
    }
}

/// Where `l` appears from `x`, and `∂d/∂x` (2×3), `∂d/∂l` (2×2) for `d = x⁻¹ ⊕ l`.
fn relative_point(x: &Pose2, l: &Point2) -> (Point2, SMatrix<f64, 2, 3>, Matrix2<f64>) {
    let d = x.transform_to(l);
    let mut jx = SMatrix::<f64, 2, 3>::zeros();
    jx.fixed_view_mut::<2, 2>(0, 0).copy_from(&(-Matrix2::identity()));
    jx[(0, 2)] = d.y;
    jx[(1, 2)] = -d.x;
    (d, jx, x.rotation().transpose())
}

/// Bearing and range from a pose to a point (GTSAM's `BearingRangeFactor<Pose2, Point2>`).
#[derive(Debug, Clone)]
pub struct BearingRange {
    keys: [Key; 2],
    /// Measured bearing (radians).
    pub bearing: f64,
    /// Measured range.
    pub range: f64,
    noise: NoiseModel,
}

impl BearingRange {
    /// Landmark `l` seen from pose `x` at `bearing`, `range`; noise rows (bearing, range).
    pub fn new(x: Key, l: Key, bearing: f64, range: f64, noise: NoiseModel) -> Self {
        BearingRange { keys: [x, l], bearing, range, noise }
    }
}

impl Residual for BearingRange {
    type Variables = (Pose2, Point2);
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn residual(&self, (x, l): (&Pose2, &Point2), out: &mut Out<'_>) -> Result<()> {
        let (d, jx, jl) = relative_point(x, l);
        let r2 = d.norm_squared();
        if r2 < 1e-24 {
            return Err(FactorGraphError::NonFinite {
                what: format!(
                    "bearing from {} to {}: the landmark sits on the pose",
                    self.keys[0], self.keys[1]
                ),
            });
        }
        let r = r2.sqrt();
        out.residual(&Vector2::new(wrap_angle(d.y.atan2(d.x) - self.bearing), r - self.range));
        if out.wants_jacobians() {
            let dd = Matrix2::new(-d.y / r2, d.x / r2, d.x / r, d.y / r);
            out.jacobian(0, &(dd * jx));
            out.jacobian(1, &(dd * jl));
        }
        Ok(())
    }
}

/// A point observed in a pose's frame: `x⁻¹ ⊕ l − z`.
#[derive(Debug, Clone)]
pub struct PointInPose {
    keys: [Key; 2],
    /// The point as measured in the pose's frame.
    pub z: Point2,
    noise: NoiseModel,
}

impl PointInPose {
    /// Landmark `l` at `z` in pose `x`'s frame.
    pub fn new(x: Key, l: Key, z: Point2, noise: NoiseModel) -> Self {
        PointInPose { keys: [x, l], z, noise }
    }
}

impl Residual for PointInPose {
    type Variables = (Pose2, Point2);
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn residual(&self, (x, l): (&Pose2, &Point2), out: &mut Out<'_>) -> Result<()> {
        let (d, jx, jl) = relative_point(x, l);
        out.residual(&(d - self.z));
        out.jacobian(0, &jx);
        out.jacobian(1, &jl);
        Ok(())
    }
}

/// Displacement between two points: `(b − a) − z`.
#[derive(Debug, Clone)]
pub struct PointDisplacement {
    keys: [Key; 2],
    /// The measured displacement.
    pub z: Point2,
    noise: NoiseModel,
}

impl PointDisplacement {
    /// `b − a = z`.
    pub fn new(a: Key, b: Key, z: Point2, noise: NoiseModel) -> Self {
        PointDisplacement { keys: [a, b], z, noise }
    }
}

impl Residual for PointDisplacement {
    type Variables = (Point2, Point2);
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn residual(&self, (a, b): (&Point2, &Point2), out: &mut Out<'_>) -> Result<()> {
        out.residual(&(b - a - self.z));
        out.jacobian(0, &-Matrix2::identity());
        out.jacobian(1, &Matrix2::identity());
        Ok(())
    }
}

/// Prior on a point: `a − z`.
#[derive(Debug, Clone)]
pub struct PointPrior {
    keys: [Key; 1],
    /// The prior mean.
    pub z: Point2,
    noise: NoiseModel,
}

impl PointPrior {
    /// `a = z`.
    pub fn new(a: Key, z: Point2, noise: NoiseModel) -> Self {
        PointPrior { keys: [a], z, noise }
    }
}

impl Residual for PointPrior {
    type Variables = (Point2,);
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn residual(&self, (a,): (&Point2,), out: &mut Out<'_>) -> Result<()> {
        out.residual(&(a - self.z));
        out.jacobian(0, &Matrix2::identity());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use factorgraph::testing::assert_jacobians_match;
    use factorgraph::{Factor, LevenbergMarquardt, LmParams, NonlinearFactorGraph, Values};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::PI;

    fn x(i: u64) -> Key {
        Key::symbol('x', i)
    }
    fn l(i: u64) -> Key {
        Key::symbol('l', i)
    }

    fn random_pose(rng: &mut ChaCha8Rng, theta: Option<f64>) -> Pose2 {
        Pose2::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            theta.unwrap_or_else(|| rng.random_range(-PI..PI)),
        )
    }

    /// Every factor's analytic Jacobians against central differences, at random points and at
    /// headings within 1e-3 of ±π (where wrapping could break a naive implementation).
    #[test]
    fn jacobians_match_numerical_differentiation() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let noise3 = NoiseModel::from_sigmas(&[0.1, 0.2, 0.05]).unwrap();
        let noise2 = NoiseModel::isotropic(2, 0.1).unwrap();
        for trial in 0..60 {
            let theta = match trial % 3 {
                0 => None,
                1 => Some(PI - 1e-3),
                _ => Some(-PI + 1e-3),
            };
            let p0 = random_pose(&mut rng, theta);
            let p1 = random_pose(&mut rng, theta.map(|t| -t));
            let pt = Point2::new(rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0));
            let pt2 = Point2::new(rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0));
            let z = random_pose(&mut rng, theta);
            let mut v = Values::new();
            v.insert(x(0), p0);
            v.insert(x(1), p1);
            v.insert(l(0), pt);
            v.insert(l(1), pt2);
            let zb = wrap_angle(p0.bearing(&pt) + if trial % 2 == 0 { 0.01 } else { PI - 0.01 });
            let factors: Vec<Box<dyn Factor>> = vec![
                Box::new(PosePrior::new(x(0), z, noise3.clone())),
                Box::new(Between::new(x(0), x(1), z, noise3.clone())),
                Box::new(BearingRange::new(x(0), l(0), zb, 3.0, noise2.clone())),
                Box::new(PointInPose::new(x(0), l(0), pt2, noise2.clone())),
                Box::new(PointDisplacement::new(l(0), l(1), pt2, noise2.clone())),
                Box::new(PointPrior::new(l(0), pt2, noise2.clone())),
                Box::new(PosePrior::new(x(0), z, noise3.clone()).with_error(PoseError::Logmap)),
                Box::new(Between::new(x(0), x(1), z, noise3.clone()).with_error(PoseError::Logmap)),
                // Near the identity, where the logarithm's series take over.
                Box::new(
                    PosePrior::new(x(0), p0.compose(&Pose2::new(1e-3, -2e-3, 3e-5)), noise3.clone())
                        .with_error(PoseError::Logmap),
                ),
                Box::new(
                    Between::new(
                        x(0),
                        x(1),
                        p0.between(&p1).compose(&Pose2::new(0.5, 0.2, -2e-5)),
                        noise3.clone(),
                    )
                    .with_error(PoseError::Logmap),
                ),
            ];
            for f in &factors {
                assert_jacobians_match(f.as_ref(), &v, 1e-6, 2e-6);
            }
        }
    }

    /// Robust observations: the linearisation (Jacobians whitened and scaled by the kernel's
    /// weight) has the gradient of the robust loss, for inliers and gross outliers alike.
    #[test]
    fn robust_linearisations_have_the_gradient_of_the_robust_loss() {
        use factorgraph::RobustKernel;
        use factorgraph::testing::assert_gradient_matches;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let kernels = [
            RobustKernel::Huber { k: 1.345 },
            RobustKernel::Cauchy { k: 1.0 },
            RobustKernel::GemanMcClure { k: 3.0, mu: 1.0 },
            RobustKernel::GemanMcClure { k: 3.0, mu: 40.0 },
        ];
        for trial in 0..24 {
            let kernel = kernels[trial % kernels.len()];
            let noise = NoiseModel::from_sigmas(&[0.02, 0.1]).unwrap().with_robust(kernel).unwrap();
            let p0 = random_pose(&mut rng, None);
            let pt = Point2::new(rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0));
            // Residuals from a fraction of a sigma to dozens of sigmas.
            let off = [0.3, 2.0, 30.0][trial % 3];
            let zb = wrap_angle(p0.bearing(&pt) + 0.02 * off);
            let zr = p0.range(&pt) + 0.1 * off;
            let mut v = Values::new();
            v.insert(x(0), p0);
            v.insert(l(0), pt);
            let local = p0.transform_to(&pt) + Point2::new(0.1 * off, -0.05 * off);
            let factors: Vec<Box<dyn Factor>> = vec![
                Box::new(BearingRange::new(x(0), l(0), zb, zr, noise.clone())),
                Box::new(PointInPose::new(
                    x(0),
                    l(0),
                    local,
                    NoiseModel::isotropic(2, 0.1).unwrap().with_robust(kernel).unwrap(),
                )),
            ];
            for f in &factors {
                assert_gradient_matches(f.as_ref(), &v, 1e-6, 1e-5);
            }
        }
    }

    /// Zero error at the ideal point, for each factor.
    #[test]
    fn zero_error_at_the_ideal_point() {
        let p0 = Pose2::new(1.0, -2.0, 2.9);
        let p1 = Pose2::new(-4.0, 0.5, -3.0);
        let pt = Point2::new(3.0, 4.0);
        let mut v = Values::new();
        v.insert(x(0), p0);
        v.insert(x(1), p1);
        v.insert(l(0), pt);
        v.insert(l(1), pt * 2.0);
        let n3 = NoiseModel::unit(3).unwrap();
        let n2 = NoiseModel::unit(2).unwrap();
        let factors: Vec<Box<dyn Factor>> = vec![
            Box::new(PosePrior::new(x(0), p0, n3.clone())),
            Box::new(Between::new(x(0), x(1), p0.between(&p1), n3)),
            Box::new(BearingRange::new(x(0), l(0), p0.bearing(&pt), p0.range(&pt), n2.clone())),
            Box::new(PointInPose::new(x(0), l(0), p0.transform_to(&pt), n2.clone())),
            Box::new(PointDisplacement::new(l(0), l(1), pt, n2.clone())),
            Box::new(PointPrior::new(l(0), pt, n2)),
        ];
        for f in &factors {
            assert!(f.error(&v).unwrap() < 1e-24);
        }
    }

    /// A tiny SLAM problem converges to its exact solution: a fixed pose, an odometry step and
    /// two landmarks seen by bearing and range from both poses.
    #[test]
    fn a_tiny_problem_converges() {
        let truth = [Pose2::new(0.0, 0.0, 0.0), Pose2::new(2.0, 0.0, PI / 2.0)];
        let marks = [Point2::new(1.0, 3.0), Point2::new(4.0, 1.0)];
        let mut g = NonlinearFactorGraph::new();
        let n3 = NoiseModel::from_sigmas(&[0.1, 0.1, 0.01]).unwrap();
        let nbr = NoiseModel::from_sigmas(&[0.01, 0.05]).unwrap();
        g.add(PosePrior::new(x(0), truth[0], n3.clone()));
        g.add(Between::new(x(0), x(1), truth[0].between(&truth[1]), n3));
        for (i, p) in truth.iter().enumerate() {
            for (j, m) in marks.iter().enumerate() {
                g.add(BearingRange::new(x(i as u64), l(j as u64), p.bearing(m), p.range(m), nbr.clone()));
            }
        }
        let mut v = Values::new();
        v.insert(x(0), Pose2::new(0.1, -0.1, 0.05));
        v.insert(x(1), Pose2::new(1.7, 0.3, 1.4));
        v.insert(l(0), Point2::new(1.4, 2.5));
        v.insert(l(1), Point2::new(3.6, 1.5));
        let r = LevenbergMarquardt::new(LmParams::tight()).optimize(&g, v).unwrap();
        assert!(r.final_error < 1e-16, "{}", r.final_error);
        let got: &Point2 = r.values.get(l(1)).unwrap();
        assert!((got - marks[1]).norm() < 1e-8);
    }
}
