//! The paper's naive approach (section II-B): one global graph with every robot's poses and
//! measurements, solved by Levenberg-Marquardt.
//!
//! The default anchor (first robot by name) keeps its `FIX` pose fixed, which defines the global
//! frame (and the frame of `shared.g2o`). Other robots' poses are free and initialised through
//! their base frames ([`crate::score::initialise_base_frames`] on their initial landmark
//! estimates); their `EDGE_PRIOR_SE2` lines become relative factors from their `FIX` pose
//! ([`crate::graph::PriorFrame::RelativeToFix`]). A different anchor only changes the frame the
//! result is expressed in: the optimum is the same up to that rigid transform.

use crate::error::{Result, Slam2dError};
use crate::format::{GlobalMap, RobotFile, Scenario, SharedFile};
use crate::geometry::{Point2, Pose2};
use crate::graph::{
    FactorOptions, Fit, PriorFrame, SolutionCovariances, adjoint, initialise_shared_points, insert_poses,
    landmark_key, optimize_graph, pose_key, robot_factors, robot_label, shared_factors, solution_covariances,
};
use crate::incremental::Initialisation;
use crate::score::initialise_base_frames;
use factorgraph::{
    GaussNewton, LinearSolverKind, LmParams, NonlinearFactorGraph, OptimizationReport, Values, VectorValues,
};
use nalgebra::{Matrix2, Matrix3};
use std::collections::{BTreeMap, BTreeSet};

/// Options of the centralized solve.
#[derive(Debug, Clone, PartialEq)]
pub struct CentralizedOptions {
    /// The robot whose frame the result is expressed in (default: first by name).
    pub anchor: Option<String>,
    /// Levenberg-Marquardt settings (default: [`LmParams::tight`], as the reference solutions,
    /// with the sparse Cholesky back end: there are no hard rows here, and it is the faster one).
    pub lm: LmParams,
    /// After LM, Gauss-Newton steps until `‖δ‖_∞` falls below this (0: none, the default).
    pub polish_step_tol: f64,
    /// Factor options (robust kernels).
    pub factors: FactorOptions,
    /// How each robot's estimate is initialised before the base frames are placed (default:
    /// from the file).
    pub init: Initialisation,
    /// Compute each landmark's and base frame's marginal covariance when the map has at most
    /// this many landmarks (the joint covariance is dense; default 0: none, so that the
    /// centralized solve, the baseline of every comparison, costs what it did; the merges' limit
    /// is 600).
    pub covariance_limit: usize,
}

impl Default for CentralizedOptions {
    fn default() -> Self {
        CentralizedOptions {
            anchor: None,
            lm: LmParams::tight().with_linear_solver(LinearSolverKind::SparseCholesky),
            polish_step_tol: 0.0,
            factors: FactorOptions::default(),
            init: Initialisation::default(),
            covariance_limit: 0,
        }
    }
}

/// The centralized solution.
#[derive(Debug, Clone)]
pub struct CentralizedSolution {
    /// Landmarks and base frames in the anchor's frame.
    pub map: GlobalMap,
    /// Each landmark's marginal covariance in the anchor's frame (empty above
    /// [`CentralizedOptions::covariance_limit`]).
    pub covariances: BTreeMap<u64, Matrix2<f64>>,
    /// Each base frame's marginal covariance but the first robot's (held fixed), in the base's
    /// own coordinates ([`SolutionCovariances::bases`]); computed with the landmarks'.
    pub base_covariances: BTreeMap<String, Matrix3<f64>>,
    /// Every placed robot's trajectory in the anchor's frame.
    pub trajectories: BTreeMap<String, BTreeMap<u64, Pose2>>,
    /// The optimiser's report (values in the default anchor's frame).
    pub report: OptimizationReport,
    /// Robots left out because they share fewer than two landmarks with the others.
    pub unplaced: Vec<String>,
    /// `‖Aᵀb‖_∞` of the whitened linearisation at the solution: the gradient norm.
    pub gradient_norm: f64,
    /// Number of factors in the graph.
    pub factor_count: usize,
    /// Seconds spent in the optimiser alone (LM and the optional Gauss-Newton polish).
    pub optimize_seconds: f64,
    /// The error at the solution against the graph's degrees of freedom: far above 1 per
    /// degree of freedom ([`Fit::normalised`], [`Fit::likely_wrong_basin`]), the solve most
    /// likely stopped in a wrong basin.
    pub fit: Fit,
}

/// Builds and solves the centralized graph.
///
/// # Errors
/// [`Slam2dError::UnknownRobot`] for an unknown anchor, [`Slam2dError::Unplaced`] if the
/// chosen anchor cannot be placed; the optimiser's errors.
pub fn solve_centralized(scenario: &Scenario, options: &CentralizedOptions) -> Result<CentralizedSolution> {
    let anchor_out = match &options.anchor {
        Some(name) => scenario.robot_index(name)?,
        None => 0,
    };
    let robots: Vec<RobotFile> =
        scenario.robots.iter().map(|r| options.init.apply(r)).collect::<Result<_>>()?;
    let local: Vec<BTreeMap<u64, Point2>> = robots.iter().map(|r| r.initial_landmarks()).collect();
    let frames = initialise_base_frames(&local, 0);
    let build =
        |factors: &FactorOptions| global_graph(&robots, &frames.order, scenario.shared.as_ref(), factors);
    let mut values = Values::new();
    let mut fixed = BTreeSet::new();
    for &r in &frames.order {
        let robot = &robots[r];
        let label = robot_label(r)?;
        let base = frames.bases[r].unwrap_or_else(Pose2::identity);
        insert_poses(&mut values, robot, label, &base)?;
        if r == 0 {
            fixed.insert(pose_key(label, robot.fix)?);
        }
    }
    let mut landmarks = frames.landmarks.clone();
    if let Some(shared) = &scenario.shared {
        initialise_shared_points(shared, &mut landmarks);
    }
    let used = build(&FactorOptions::default())?.keys();
    for (id, p) in &landmarks {
        let k = landmark_key(*id)?;
        if used.contains(&k) {
            values.insert(k, *p);
        }
    }
    let started = std::time::Instant::now();
    let (graph, mut report, _) = optimize_graph(build, &options.factors, values, &fixed, &options.lm)?;
    if options.polish_step_tol > 0.0 {
        let gn = LmParams {
            relative_error_tol: 0.0,
            absolute_error_tol: 0.0,
            step_tol: options.polish_step_tol,
            max_iterations: 20,
            ..options.lm.clone()
        };
        let polished = GaussNewton::new(gn).optimize_with_fixed(&graph, report.values.clone(), &fixed)?;
        report.final_error = polished.final_error;
        report.iterations.extend(polished.iterations);
        report.values = polished.values;
    }
    let optimize_seconds = started.elapsed().as_secs_f64();
    let linear = graph.linearize(&report.values, &fixed)?;
    let gradient_norm = linear.gradient(&VectorValues::new()).norm_inf();
    let fit = Fit::of(&graph, &report.values, &fixed, report.final_error)?;

    // Express the result in the chosen anchor's frame.
    let base_of = |r: usize| -> Result<Option<Pose2>> {
        let robot = &scenario.robots[r];
        let key = pose_key(robot_label(r)?, robot.fix)?;
        Ok(match report.values.get::<Pose2>(key) {
            Ok(x) => Some(x.compose(&robot.poses[&robot.fix].inverse())),
            Err(_) => None,
        })
    };
    let to_out = match base_of(anchor_out)? {
        Some(b) => b.inverse(),
        None => {
            return Err(Slam2dError::Unplaced {
                robot: scenario.robots[anchor_out].name.clone(),
                reason: "the anchor shares fewer than two landmarks with the others".into(),
            });
        }
    };
    let mut map = GlobalMap::default();
    let mut trajectories = BTreeMap::new();
    for &r in &frames.order {
        let robot = &scenario.robots[r];
        if let Some(b) = base_of(r)? {
            map.bases.insert(robot.name.clone(), to_out.compose(&b));
        }
        let label = robot_label(r)?;
        let mut traj = BTreeMap::new();
        for id in robot.poses.keys() {
            if let Ok(x) = report.values.get::<Pose2>(pose_key(label, *id)?) {
                traj.insert(*id, to_out.compose(x));
            }
        }
        trajectories.insert(robot.name.clone(), traj);
    }
    for id in landmarks.keys() {
        if let Ok(p) = report.values.get::<Point2>(landmark_key(*id)?) {
            map.landmarks.insert(*id, to_out.transform_from(p));
        }
    }
    let mut covariances = SolutionCovariances::default();
    if !map.landmarks.is_empty() && map.landmarks.len() <= options.covariance_limit {
        let keys: Vec<(u64, factorgraph::Key)> =
            map.landmarks.keys().map(|j| Ok((*j, landmark_key(*j)?))).collect::<Result<_>>()?;
        // A base B = X ∘ P⁻¹ (X the FIX pose's variable, P its value in the robot's file).
        let mut bases = Vec::new();
        for &r in &frames.order {
            let robot = &scenario.robots[r];
            let key = pose_key(robot_label(r)?, robot.fix)?;
            if !fixed.contains(&key) && report.values.get::<Pose2>(key).is_ok() {
                bases.push((robot.name.clone(), key, adjoint(&robot.poses[&robot.fix])));
            }
        }
        covariances = solution_covariances(&linear, &keys, &bases, &to_out)?;
    }
    let unplaced = frames.unplaced().into_iter().map(|r| scenario.robots[r].name.clone()).collect();
    Ok(CentralizedSolution {
        map,
        covariances: covariances.landmarks,
        base_covariances: covariances.bases,
        trajectories,
        report,
        unplaced,
        gradient_norm,
        factor_count: graph.len(),
        optimize_seconds,
        fit,
    })
}

/// The centralized objective (the error [`solve_centralized`] minimises) at a solution given
/// as every robot's trajectory and the landmarks, both in any one frame: how far a distributed
/// solution is from the centralized optimum, in the units of [`CentralizedSolution::report`]'s
/// final error.
///
/// # Errors
/// [`Slam2dError::InvalidParameter`] if a robot's trajectory lacks one of its poses or a landmark some
/// measurement sees is missing.
pub fn centralized_error(
    scenario: &Scenario,
    factors: &FactorOptions,
    trajectories: &BTreeMap<String, BTreeMap<u64, Pose2>>,
    landmarks: &BTreeMap<u64, Point2>,
) -> Result<f64> {
    let first = &scenario.robots[0];
    let Some(x) = trajectories.get(&first.name).and_then(|t| t.get(&first.fix)) else {
        return Err(Slam2dError::InvalidParameter(format!(
            "the solution has no trajectory of robot {}",
            first.name
        )));
    };
    // Into the first robot's frame, where global_graph puts its pose priors.
    let to_first = first.poses[&first.fix].compose(&x.inverse());
    let all: Vec<usize> = (0..scenario.robots.len()).collect();
    let graph = global_graph(&scenario.robots, &all, scenario.shared.as_ref(), factors)?;
    let mut values = Values::new();
    for (r, robot) in scenario.robots.iter().enumerate() {
        let trajectory = trajectories.get(&robot.name);
        for id in robot.poses.keys() {
            let Some(x) = trajectory.and_then(|t| t.get(id)) else {
                return Err(Slam2dError::InvalidParameter(format!(
                    "the solution has no pose {id} of robot {}",
                    robot.name
                )));
            };
            values.insert(pose_key(robot_label(r)?, *id)?, to_first.compose(x));
        }
    }
    for k in graph.keys() {
        if k.chr() == 'l' {
            let Some(p) = landmarks.get(&k.index()) else {
                return Err(Slam2dError::InvalidParameter(format!(
                    "the solution has no landmark {}",
                    k.index()
                )));
            };
            values.insert(k, to_first.transform_from(p));
        }
    }
    Ok(graph.error(&values)?)
}

/// The centralized graph of robots `order` (indices into `robots`, robot 0 the frame of the
/// global graph: its pose priors are in its local frame, the others' relative to their FIX) and
/// the shared factors.
fn global_graph(
    robots: &[RobotFile],
    order: &[usize],
    shared: Option<&SharedFile>,
    factors: &FactorOptions,
) -> Result<NonlinearFactorGraph> {
    let mut graph = NonlinearFactorGraph::new();
    for &r in order {
        let prior_frame = if r == 0 { PriorFrame::Local } else { PriorFrame::RelativeToFix };
        for f in robot_factors(&robots[r], robot_label(r)?, prior_frame, factors)? {
            graph.add_boxed(f);
        }
    }
    if let Some(shared) = shared {
        for f in shared_factors(shared)? {
            graph.add_boxed(f);
        }
    }
    Ok(graph)
}

/// The id of robot `r`'s pose `i` in an exported global graph: `(r + 1) · 10⁷ + i`.
pub fn exported_pose_id(r: usize, i: u64) -> u64 {
    (r as u64 + 1) * 10_000_000 + i
}

/// Writes the centralized graph exactly as [`solve_centralized`] builds it (same factors, noise,
/// anchor and initial values, all in the global frame) as one g2o file that another solver
/// (GTSAM) can read: `VERTEX_SE2`/`VERTEX_XY` with the initial values, `FIX` for the anchor's
/// fixed pose, and the factor lines with pose ids from [`exported_pose_id`]. Returns the number
/// of factor lines.
///
/// # Errors
/// Landmark ids of 10⁷ and above (they would collide with pose ids); I/O errors.
pub fn export_global_graph(scenario: &Scenario, path: &std::path::Path) -> Result<usize> {
    use crate::format::{RobotMeasurement, format_robot_measurement, format_shared_measurement};
    use std::fmt::Write as _;
    let local: Vec<BTreeMap<u64, Point2>> = scenario.robots.iter().map(|r| r.initial_landmarks()).collect();
    let frames = initialise_base_frames(&local, 0);
    let mut landmarks = frames.landmarks.clone();
    if let Some(shared) = &scenario.shared {
        initialise_shared_points(shared, &mut landmarks);
    }
    if landmarks.keys().any(|j| *j >= 10_000_000) {
        return Err(Slam2dError::InvalidParameter("landmark ids must be below 10^7 to export".into()));
    }
    let mut s = String::from("# cfgslam centralized graph, global frame (anchor: first robot by name)\n");
    let mut edges = String::new();
    let mut count = 0;
    let mut used_landmarks = std::collections::BTreeSet::new();
    for &r in &frames.order {
        let robot = &scenario.robots[r];
        let base = frames.bases[r].unwrap_or_else(Pose2::identity);
        for (id, p) in &robot.poses {
            let g = base.compose(p);
            let _ = writeln!(s, "VERTEX_SE2 {} {} {} {}", exported_pose_id(r, *id), g.x, g.y, g.theta);
        }
        if r == 0 {
            let _ = writeln!(s, "FIX {}", exported_pose_id(r, robot.fix));
        }
        let fix_value = robot.poses.get(&robot.fix).copied().unwrap_or_else(Pose2::identity);
        let id = |i: u64| exported_pose_id(r, i);
        for m in &robot.measurements {
            used_landmarks.extend(m.landmark());
            match m {
                // As in the centralized graph: a non-anchor robot's prior in its local frame is
                // the equivalent relative-pose factor from its FIX pose.
                RobotMeasurement::PosePrior { i, z, information } if r != 0 => {
                    if *i == robot.fix {
                        continue;
                    }
                    let rel = RobotMeasurement::Between {
                        i: robot.fix,
                        j: *i,
                        z: fix_value.between(z),
                        information: *information,
                    };
                    format_robot_measurement(&mut edges, &rel, id);
                }
                _ => format_robot_measurement(&mut edges, m, id),
            }
            count += 1;
        }
    }
    if let Some(shared) = &scenario.shared {
        for m in &shared.measurements {
            used_landmarks.extend(m.points());
            format_shared_measurement(&mut edges, m);
            count += 1;
        }
    }
    for (j, p) in &landmarks {
        if used_landmarks.contains(j) {
            let _ = writeln!(s, "VERTEX_XY {j} {} {}", p.x, p.y);
        }
    }
    s.push_str(&edges);
    crate::format::write_atomic(path, &s)
        .map_err(|source| Slam2dError::Io { path: path.to_path_buf(), source })?;
    Ok(count)
}
