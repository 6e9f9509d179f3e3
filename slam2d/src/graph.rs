//! Factor graphs from scenario files: one robot's graph in its own frame, and the keys used for
//! multi-robot graphs.
//!
//! Keys: landmark `j` is `l{j}` (landmark ids are global); robot `r`'s pose `i` is `x{i}`
//! in its own graph and `x{label}{i}` (label `r + 1`) in multi-robot graphs; robot `r`'s base
//! frame `T^r` is `t{label}0` and its copy of landmark `j` is `l{label}{j}`.

use crate::error::{Result, Slam2dError};
use crate::factors::{
    BearingRange, Between, PointDisplacement, PointInPose, PointPrior, PoseError, PosePrior,
};
use crate::format::{RobotFile, RobotMeasurement, SharedFile, SharedMeasurement};
use crate::geometry::{Point2, Pose2};
use factorgraph::{
    Factor, GaussianFactorGraph, GncParams, Key, LevenbergMarquardt, LmParams, NoiseModel,
    NonlinearFactorGraph, OptimizationReport, RobustKernel, Values, marginal_covariance, optimize_gnc,
};
use nalgebra::{DMatrix, Matrix2, Matrix3};
use std::collections::{BTreeMap, BTreeSet};

/// Landmark `j`'s key.
///
/// # Errors
/// If the id does not fit a key (48 bits).
pub fn landmark_key(j: u64) -> Result<Key> {
    Ok(Key::try_symbol('l', j)?)
}

/// Robot number `label`'s pose `i` (label 0: a single-robot graph).
///
/// # Errors
/// If the id does not fit a key.
pub fn pose_key(label: u8, i: u64) -> Result<Key> {
    Ok(Key::try_labeled('x', label, i)?)
}

/// The label of robot index `r` in multi-robot graphs (`r + 1`).
///
/// # Errors
/// [`Slam2dError::TooManyRobots`] beyond 255 robots.
pub fn robot_label(r: usize) -> Result<u8> {
    u8::try_from(r + 1).map_err(|_| Slam2dError::TooManyRobots { count: r + 1 })
}

/// Options for turning measurements into factors.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FactorOptions {
    /// Robust kernel on landmark observations (`BR`, `EDGE_SE2_XY`), none by default.
    pub robust: Option<RobustKernel>,
    /// Graduated non-convexity with the Geman-McClure kernel of this scale (in sigmas) on
    /// landmark observations; overrides `robust`. A graph built with these options carries the
    /// final kernel (`μ = 1`); the solvers reach its optimum through [`optimize_graph`].
    pub gnc: Option<f64>,
    /// How the pose factors (`EDGE_SE2`, `EDGE_PRIOR_SE2`) measure their error: the error
    /// pose's coordinates by default (g2o's `EdgeSE2`), or its logarithm (GTSAM's default).
    pub pose_error: PoseError,
}

impl std::fmt::Display for FactorOptions {
    /// `none`, the kernel (`Cauchy { k: 1.0 }`), or `gnc (Geman-McClure, k = 3)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.gnc, self.robust) {
            (Some(k), _) => write!(f, "gnc (Geman-McClure, k = {k})"),
            (None, Some(kernel)) => write!(f, "{kernel:?}"),
            (None, None) => f.write_str("none"),
        }
    }
}

impl FactorOptions {
    /// The kernel the observations carry in the final problem.
    pub fn kernel(&self) -> Option<RobustKernel> {
        match self.gnc {
            Some(k) => Some(RobustKernel::GemanMcClure { k, mu: 1.0 }),
            None => self.robust,
        }
    }
}

/// The local graph of one robot, in its own frame, with its initial values and the fixed key.
///
/// # Errors
/// Invalid ids or noise.
pub fn local_graph(
    robot: &RobotFile,
    options: &FactorOptions,
) -> Result<(NonlinearFactorGraph, Values, Key)> {
    let mut graph = NonlinearFactorGraph::new();
    for f in robot_factors(robot, 0, PriorFrame::Local, options)? {
        graph.add_boxed(f);
    }
    let mut values = Values::new();
    for (id, p) in &robot.poses {
        values.insert(pose_key(0, *id)?, *p);
    }
    let used = graph.keys();
    for (id, p) in robot.initial_landmarks() {
        let k = landmark_key(id)?;
        if used.contains(&k) {
            values.insert(k, p);
        }
    }
    Ok((graph, values, pose_key(0, robot.fix)?))
}

/// Minimises the graph `build(options)` from `values`, holding `fixed`: Levenberg-Marquardt with
/// `lm`, or, with [`FactorOptions::gnc`], graduated non-convexity ending with `lm`. Returns the
/// final graph (to linearise consistently), the report and the iterations over all solves.
///
/// # Errors
/// The builder's and the optimiser's errors.
pub fn optimize_graph(
    mut build: impl FnMut(&FactorOptions) -> Result<NonlinearFactorGraph>,
    options: &FactorOptions,
    values: Values,
    fixed: &BTreeSet<Key>,
    lm: &LmParams,
) -> Result<(NonlinearFactorGraph, OptimizationReport, usize)> {
    match options.gnc {
        None => {
            let graph = build(options)?;
            let report = LevenbergMarquardt::new(lm.clone()).optimize_with_fixed(&graph, values, fixed)?;
            let n = report.iterations.len();
            Ok((graph, report, n))
        }
        Some(k) => {
            let params = GncParams { k, last: lm.clone(), ..GncParams::default() }
                .with_linear_solver(lm.linear_solver);
            let (graph, r) = optimize_gnc(
                |kernel| build(&FactorOptions { robust: Some(kernel), gnc: None, ..*options }),
                values,
                fixed,
                &params,
            )?;
            Ok((graph, r.report, r.total_iterations))
        }
    }
}

fn info_noise(m: DMatrix<f64>) -> Result<NoiseModel> {
    Ok(NoiseModel::from_information(&m)?)
}

fn observation_noise(noise: NoiseModel, options: &FactorOptions) -> Result<NoiseModel> {
    Ok(match options.kernel() {
        Some(k) => noise.with_robust(k)?,
        None => noise,
    })
}

/// How a robot's `EDGE_PRIOR_SE2` (a prior in its local frame) enters a graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PriorFrame {
    /// The graph is in this robot's frame: the prior is used as is.
    Local,
    /// The graph is in another frame: the prior becomes the equivalent relative-pose factor
    /// from the robot's `FIX` pose, `local(fix⁻¹ z, x_fix⁻¹ x)`, which is exact because the
    /// local frame is defined by that pose.
    RelativeToFix,
}

/// The factors of one robot's measurements, with poses keyed by `label`.
///
/// # Errors
/// Invalid ids or noise.
pub fn robot_factors(
    robot: &RobotFile,
    label: u8,
    prior_frame: PriorFrame,
    options: &FactorOptions,
) -> Result<Vec<Box<dyn Factor>>> {
    let mut out: Vec<Box<dyn Factor>> = Vec::with_capacity(robot.measurements.len());
    let fix_value = robot.poses.get(&robot.fix).copied().unwrap_or_else(Pose2::identity);
    for m in &robot.measurements {
        match m {
            RobotMeasurement::Between { i, j, z, information } => {
                let noise = info_noise(DMatrix::from_column_slice(3, 3, information.as_slice()))?;
                out.push(Box::new(
                    Between::new(pose_key(label, *i)?, pose_key(label, *j)?, *z, noise)
                        .with_error(options.pose_error),
                ));
            }
            RobotMeasurement::PosePrior { i, z, information } => {
                let noise = info_noise(DMatrix::from_column_slice(3, 3, information.as_slice()))?;
                match prior_frame {
                    PriorFrame::Local => out.push(Box::new(
                        PosePrior::new(pose_key(label, *i)?, *z, noise).with_error(options.pose_error),
                    )),
                    PriorFrame::RelativeToFix => {
                        if *i == robot.fix {
                            // A prior on the pose that defines the frame carries no information.
                            continue;
                        }
                        let rel = fix_value.between(z);
                        out.push(Box::new(
                            Between::new(pose_key(label, robot.fix)?, pose_key(label, *i)?, rel, noise)
                                .with_error(options.pose_error),
                        ));
                    }
                }
            }
            RobotMeasurement::BearingRange { i, l, bearing, range, bearing_sigma, range_sigma } => {
                let noise =
                    observation_noise(NoiseModel::from_sigmas(&[*bearing_sigma, *range_sigma])?, options)?;
                out.push(Box::new(BearingRange::new(
                    pose_key(label, *i)?,
                    landmark_key(*l)?,
                    *bearing,
                    *range,
                    noise,
                )));
            }
            RobotMeasurement::PointInPose { i, l, z, information } => {
                let noise = observation_noise(
                    info_noise(DMatrix::from_column_slice(2, 2, information.as_slice()))?,
                    options,
                )?;
                out.push(Box::new(PointInPose::new(pose_key(label, *i)?, landmark_key(*l)?, *z, noise)));
            }
        }
    }
    Ok(out)
}

/// The factors of `shared.g2o` (global frame), to be counted once.
///
/// # Errors
/// Invalid ids or noise.
pub fn shared_factors(shared: &SharedFile) -> Result<Vec<Box<dyn Factor>>> {
    let mut out: Vec<Box<dyn Factor>> = Vec::new();
    for m in &shared.measurements {
        match m {
            SharedMeasurement::Displacement { a, b, z, information } => {
                let noise = info_noise(DMatrix::from_column_slice(2, 2, information.as_slice()))?;
                out.push(Box::new(PointDisplacement::new(landmark_key(*a)?, landmark_key(*b)?, *z, noise)));
            }
            SharedMeasurement::PointPrior { a, z, information } => {
                let noise = info_noise(DMatrix::from_column_slice(2, 2, information.as_slice()))?;
                out.push(Box::new(PointPrior::new(landmark_key(*a)?, *z, noise)));
            }
        }
    }
    Ok(out)
}

/// Inserts a robot's initial poses (through its base frame `base`) into `values`.
///
/// # Errors
/// Invalid ids.
pub fn insert_poses(values: &mut Values, robot: &RobotFile, label: u8, base: &Pose2) -> Result<()> {
    for (id, p) in &robot.poses {
        values.insert(pose_key(label, *id)?, base.compose(p));
    }
    Ok(())
}

/// Initial estimates for shared-only points: `VERTEX_XY` of `shared.g2o`, else propagated along
/// `EDGE_XY_XY` from points already initialised (breadth-first, in file order).
pub fn initialise_shared_points(shared: &SharedFile, known: &mut BTreeMap<u64, Point2>) {
    for (id, p) in &shared.points {
        known.entry(*id).or_insert(*p);
    }
    loop {
        let mut changed = false;
        for m in &shared.measurements {
            if let SharedMeasurement::Displacement { a, b, z, .. } = m {
                match (known.get(a).copied(), known.get(b).copied()) {
                    (Some(pa), None) => {
                        known.insert(*b, pa + z);
                        changed = true;
                    }
                    (None, Some(pb)) => {
                        known.insert(*a, pb - z);
                        changed = true;
                    }
                    _ => {}
                }
            }
        }
        if !changed {
            return;
        }
    }
}

/// The error of a graph at its optimum and the graph's degrees of freedom (residual
/// rows less free variable dimensions). With a noise model that is right, twice the error is
/// about the degrees of freedom: a χ² draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// Error at the optimum (`½ Σ ‖W r‖²` without robust kernels).
    pub error: f64,
    /// Residual rows less free variable dimensions.
    pub dof: usize,
}

impl Fit {
    /// The fit of `values` to `graph` (its `fixed` keys held).
    ///
    /// # Errors
    /// A key of `values` the graph's variables do not have.
    pub fn of(
        graph: &NonlinearFactorGraph,
        values: &Values,
        fixed: &BTreeSet<Key>,
        error: f64,
    ) -> Result<Self> {
        let rows: usize = graph.factors().iter().map(|f| f.dim()).sum();
        let mut free = 0;
        for k in values.keys().filter(|k| !fixed.contains(k)) {
            free += values.dim(k)?;
        }
        Ok(Fit { error, dof: rows.saturating_sub(free) })
    }

    /// Above this many times its degrees of freedom in (twice the) error, a solve without robust
    /// kernels has most likely stopped in a wrong basin: a χ² draw with ν degrees of freedom is
    /// ν ± √(2ν).
    pub const WRONG_BASIN_PER_DOF: f64 = 3.0;

    /// Whether [`Fit::normalised`] exceeds [`Fit::WRONG_BASIN_PER_DOF`]: for a solve without
    /// robust kernels, a likely wrong basin (or noise models far too tight).
    pub fn likely_wrong_basin(&self) -> bool {
        self.normalised() > Self::WRONG_BASIN_PER_DOF
    }

    /// `2 · error / dof`: about 1 at the optimum of data whose noise model is right.
    pub fn normalised(&self) -> f64 {
        2.0 * self.error / self.dof.max(1) as f64
    }

    /// Whether `next`, the optimum of this data plus more, continues this optimum plausibly.
    /// At the optima of nested data, twice the rise of the error is a χ² draw with as many
    /// degrees of freedom as were added: `next` is admitted if the rise is within eight of that
    /// draw's standard deviations, plus 16 for small additions, scaled by this fit's
    /// [`Fit::normalised`] (if above 1) so that a noise model too tight by a constant factor
    /// passes too. An optimiser that stopped in a wrong basin leaves a rise far larger than that
    /// (docs/RESULTS.md has a case: 1.2e6 against 2.27e4 admitted).
    pub fn admits(&self, next: &Fit) -> bool {
        let added = next.dof.saturating_sub(self.dof) as f64;
        let scale = self.normalised().max(1.0);
        2.0 * (next.error - self.error) <= scale * (added + 8.0 * (2.0 * added).sqrt() + 16.0)
    }
}

/// Marginal covariances at a solution.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SolutionCovariances {
    /// Each landmark's 2x2 covariance, in the output frame.
    pub landmarks: BTreeMap<u64, Matrix2<f64>>,
    /// Each base frame's 3x3 covariance (x, y, θ) in the base frame's own coordinates: a base
    /// `B` perturbed is `B ∘ (dx, dy, dθ)`, as a pose is retracted.
    pub bases: BTreeMap<String, Matrix3<f64>>,
}

pub use crate::geometry::adjoint;

/// Marginal covariances from a linearisation at the solution (`linear`, in the solve's frame),
/// in one joint marginal: the landmarks' turned into the output frame by `to_out`, and each
/// base frame's from its variable's through `jacobian` (the base's body perturbation per unit
/// of the variable's tangent).
///
/// # Errors
/// A singular linearisation (a landmark or base frame the data do not determine).
pub fn solution_covariances(
    linear: &GaussianFactorGraph,
    landmark_keys: &[(u64, Key)],
    base_keys: &[(String, Key, Matrix3<f64>)],
    to_out: &Pose2,
) -> Result<SolutionCovariances> {
    let keys: Vec<Key> = landmark_keys.iter().map(|(_, k)| *k).chain(base_keys.iter().map(|b| b.1)).collect();
    let joint = marginal_covariance(linear, &keys)?;
    let rot = to_out.rotation();
    let mut out = SolutionCovariances::default();
    for (i, (j, _)) in landmark_keys.iter().enumerate() {
        let c = Matrix2::from_fn(|a, b| joint[(2 * i + a, 2 * i + b)]);
        out.landmarks.insert(*j, rot * c * rot.transpose());
    }
    let offset = 2 * landmark_keys.len();
    for (i, (name, _, jacobian)) in base_keys.iter().enumerate() {
        let c = Matrix3::from_fn(|a, b| joint[(offset + 3 * i + a, offset + 3 * i + b)]);
        out.bases.insert(name.clone(), jacobian * c * jacobian.transpose());
    }
    Ok(out)
}
