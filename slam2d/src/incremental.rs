//! Initial estimates that do not need luck: a robot's graph solved over growing windows, in
//! time (pose id) order.
//!
//! Dead reckoning from commanded velocities can drift by metres and radians over a run; a batch
//! solve started there may settle in a wrong minimum (a map bent around a wrong heading). Here
//! the graph grows `window` poses at a time: each new pose is placed by its odometry from the
//! current estimate of its predecessor, each new landmark from its first observation through
//! the current estimate of the observing pose, and the graph so far is re-optimised (with a
//! robust kernel, so that a gross outlier cannot bend the young map). Heading drift never
//! accumulates beyond one window before the landmarks correct it. The result is an initial
//! estimate for the final solve (the caller's kernel and tolerances).

use crate::error::Result;
use crate::format::{RobotFile, RobotMeasurement};
use crate::geometry::Pose2;
use crate::graph::{FactorOptions, landmark_key, pose_key};
use factorgraph::{LevenbergMarquardt, LinearSolverKind, LmParams, RobustKernel};
use std::collections::{BTreeMap, BTreeSet};

/// Settings of [`incremental_estimate`].
#[derive(Debug, Clone, PartialEq)]
pub struct IncrementalOptions {
    /// Poses added between re-optimisations (default 25).
    pub window: usize,
    /// Poses (the latest) free in each re-optimisation (default 100); older poses are held at
    /// their estimates, and so are the landmarks only they observe (those observations drop out
    /// of the window's solve), so each window costs about the same however long the run.
    pub horizon: usize,
    /// Observations from held poses kept per free landmark in each re-optimisation, the latest
    /// (default 20): they tie the window to the map behind it, and a landmark seen all along
    /// does not bring every one of its sightings into every window.
    pub held_observations: usize,
    /// The optimiser after each window (default: at most 8 iterations, relative tolerance 1e-4,
    /// sparse Cholesky).
    pub lm: LmParams,
    /// Kernel on observations in the window solves (default Cauchy, k = 1).
    pub kernel: Option<RobustKernel>,
}

impl Default for IncrementalOptions {
    fn default() -> Self {
        IncrementalOptions {
            window: 25,
            horizon: 100,
            held_observations: 20,
            lm: LmParams::default()
                .with_max_iterations(8)
                .with_tolerances(1e-4, 1e-6)
                .with_linear_solver(LinearSolverKind::SparseCholesky),
            kernel: Some(RobustKernel::Cauchy { k: 1.0 }),
        }
    }
}

impl IncrementalOptions {
    /// The settings of the second start that a condensation solves when dead reckoning left its
    /// first in a wrong basin: the defaults with a horizon of 50 poses. That start need only lie
    /// in the right basin. Measured on the 76 robots of eight simulated cities (4 x 500 to
    /// 16 x 2000): 0.69 of the defaults' time (the estimate and the solve from it), every solve
    /// from it at the defaults' optimum, and starts as good (at most 5.3 times the noise's error
    /// per degree of freedom, against 6.3). Windows of 50 poses left starts at 300.
    pub fn second_start() -> Self {
        IncrementalOptions { horizon: 50, ..Self::default() }
    }
}

/// How a solver initialises a robot's poses and landmarks.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum Initialisation {
    /// The file's `VERTEX_SE2` values (dead reckoning) and landmarks from first observations.
    #[default]
    FromFile,
    /// [`incremental_estimate`].
    Incremental(IncrementalOptions),
}

impl std::fmt::Display for Initialisation {
    /// `file`, or `incremental (window N)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Initialisation::FromFile => f.write_str("file"),
            Initialisation::Incremental(o) => write!(f, "incremental (window {})", o.window),
        }
    }
}

impl Initialisation {
    /// `robot` with its initial poses and landmarks replaced as this initialisation says.
    ///
    /// # Errors
    /// As [`incremental_estimate`].
    pub fn apply(&self, robot: &RobotFile) -> Result<RobotFile> {
        match self {
            Initialisation::FromFile => Ok(robot.clone()),
            Initialisation::Incremental(o) => incremental_estimate(robot, o),
        }
    }
}

/// The robot's file with `VERTEX_SE2` and `VERTEX_XY` values replaced by the incremental
/// estimate (in the same local frame: the `FIX` pose keeps its value).
///
/// # Errors
/// [`crate::Slam2dError::InvalidParameter`] for a zero window; the optimiser's errors.
pub fn incremental_estimate(robot: &RobotFile, options: &IncrementalOptions) -> Result<RobotFile> {
    if options.window == 0 {
        return Err(crate::Slam2dError::InvalidParameter(
            "the incremental window must be at least 1 pose".into(),
        ));
    }
    let ids: Vec<u64> = robot.poses.keys().copied().collect();
    if ids.is_empty() {
        return Ok(robot.clone());
    }
    let rank: BTreeMap<u64, usize> = ids.iter().enumerate().map(|(r, id)| (*id, r)).collect();
    // When each measurement becomes available: the rank of its latest pose (unknown poses last).
    let available = |m: &RobotMeasurement| -> usize {
        let r = |i: &u64| rank.get(i).copied().unwrap_or(usize::MAX);
        match m {
            RobotMeasurement::Between { i, j, .. } => r(i).max(r(j)),
            RobotMeasurement::PosePrior { i, .. }
            | RobotMeasurement::PointInPose { i, .. }
            | RobotMeasurement::BearingRange { i, .. } => r(i),
        }
    };
    let mut order: Vec<(usize, usize)> =
        robot.measurements.iter().enumerate().map(|(n, m)| (available(m), n)).collect();
    order.sort_unstable();

    let edges = odometry_edges(robot);
    let factors = FactorOptions { robust: options.kernel, ..FactorOptions::default() };
    let mut poses: BTreeMap<u64, Pose2> = BTreeMap::new();
    let mut landmarks = robot.landmarks.clone();
    // The measurements available so far, in the order they became available (`order`), with
    // when each did; by landmark, where its sightings are among them; where the priors are.
    // Each window then touches only what it solves: the cost of a window does not grow with
    // the run.
    let mut known: Vec<&RobotMeasurement> = Vec::new();
    let mut known_at: Vec<usize> = Vec::new();
    let mut sightings: BTreeMap<u64, Vec<usize>> = BTreeMap::new();
    let mut priors: Vec<usize> = Vec::new();
    let mut end = 0;
    while end < ids.len() {
        let new_end = (end + options.window).min(ids.len());
        for r in end..new_end {
            let id = ids[r];
            poses.insert(id, place_pose(robot, &edges, id, r, &ids, &poses));
        }
        end = new_end;
        while let Some(&(at, n)) = order.get(known.len())
            && at < end
        {
            let m = &robot.measurements[n];
            match m.landmark() {
                Some(l) => sightings.entry(l).or_default().push(known.len()),
                None if matches!(m, RobotMeasurement::PosePrior { .. }) => priors.push(known.len()),
                None => {}
            }
            known.push(m);
            known_at.push(at);
        }
        // Odometry among held poses carries nothing for this solve: what became available from
        // the cutoff on (a free pose's sightings and odometry) is the window's.
        let cutoff = end.saturating_sub(options.horizon.max(options.window));
        let free = known_at.partition_point(|&at| at < cutoff);
        let r = |id: &u64| rank.get(id).copied().unwrap_or(usize::MAX);
        // Landmarks a free pose observes; the others, seen from held poses only, are held
        // too, and their observations carry nothing for this solve. Of a free landmark's
        // observations from held poses, the latest `held_observations`; and every prior.
        let free_landmarks: BTreeSet<u64> = known[free..].iter().filter_map(|m| m.landmark()).collect();
        let mut kept: Vec<usize> = (free..known.len()).collect();
        for l in &free_landmarks {
            let seen = &sightings[l];
            let held = &seen[..seen.partition_point(|&n| n < free)];
            kept.extend(&held[held.len().saturating_sub(options.held_observations)..]);
        }
        kept.extend(priors.iter().filter(|&&n| n < free));
        kept.sort_unstable();
        // The window's measurements in the order they became available, with the estimates of
        // the poses and landmarks they touch. The gauge: the robot's FIX pose once it is in,
        // else the first pose.
        let mut active = RobotFile {
            name: robot.name.clone(),
            poses: BTreeMap::new(),
            landmarks: BTreeMap::new(),
            fix: if poses.contains_key(&robot.fix) { robot.fix } else { ids[0] },
            measurements: kept.iter().map(|&n| known[n].clone()).collect(),
            times: BTreeMap::new(),
        };
        for m in &active.measurements {
            for i in m.poses() {
                if let Some(p) = poses.get(&i) {
                    active.poses.insert(i, *p);
                }
            }
            if let Some(p) = m.landmark().and_then(|l| landmarks.get(&l).map(|p| (l, *p))) {
                active.landmarks.insert(p.0, p.1);
            }
        }
        let (graph, mut values, fix) = crate::graph::local_graph(&active, &factors)?;
        // Poses no factor touches yet stay as placed.
        let used = graph.keys();
        let idle: Vec<_> = values.keys().filter(|k| !used.contains(k)).collect();
        for k in idle {
            values.remove(k);
        }
        if used.is_empty() {
            continue;
        }
        // Held poses (and the gauge) that no kept factor touches drop out; the odometry edge
        // across the cutoff keeps the window anchored to a held pose.
        let mut fixed: BTreeSet<_> = BTreeSet::new();
        if used.contains(&fix) {
            fixed.insert(fix);
        }
        for id in active.poses.keys() {
            let k = pose_key(0, *id)?;
            if r(id) < cutoff && used.contains(&k) {
                fixed.insert(k);
            }
        }
        let report =
            LevenbergMarquardt::new(options.lm.clone()).optimize_with_fixed(&graph, values, &fixed)?;
        for (id, p) in &mut active.poses {
            if let Ok(v) = report.values.get::<Pose2>(pose_key(0, *id)?) {
                *p = *v;
            }
        }
        for j in active.landmark_ids() {
            if let Ok(v) = report.values.get(landmark_key(j)?) {
                landmarks.insert(j, *v);
            }
        }
        poses.extend(active.poses);
    }
    // Re-express in the robot's frame: its FIX pose at its file value.
    let to_file = match (robot.poses.get(&robot.fix), poses.get(&robot.fix)) {
        (Some(file), Some(est)) => file.compose(&est.inverse()),
        _ => Pose2::identity(),
    };
    let mut out = robot.clone();
    out.poses = poses.into_iter().map(|(id, p)| (id, to_file.compose(&p))).collect();
    out.landmarks = landmarks.into_iter().map(|(j, p)| (j, to_file.transform_from(&p))).collect();
    // Keep only landmarks the file defines or observes (no invented ones).
    let known = robot.landmark_ids();
    out.landmarks.retain(|j, _| known.contains(j));
    Ok(out)
}

/// Odometry edges by pose: for pose `j`, each `(i, z)` with `x_j = x_i ∘ z`.
type Edges = BTreeMap<u64, Vec<(u64, Pose2)>>;

fn odometry_edges(robot: &RobotFile) -> Edges {
    let mut edges: Edges = BTreeMap::new();
    for m in &robot.measurements {
        if let RobotMeasurement::Between { i, j, z, .. } = m {
            edges.entry(*j).or_default().push((*i, *z));
            edges.entry(*i).or_default().push((*j, z.inverse()));
        }
    }
    edges
}

/// The first estimate of pose `id` (rank `r`): through an odometry edge from an already placed
/// pose (the latest such), else the file's relative placement from the previous pose.
fn place_pose(
    robot: &RobotFile,
    edges: &Edges,
    id: u64,
    r: usize,
    ids: &[u64],
    placed: &BTreeMap<u64, Pose2>,
) -> Pose2 {
    let from_edge = edges
        .get(&id)
        .into_iter()
        .flatten()
        .filter_map(|(other, z)| placed.get(other).map(|x| (*other, x.compose(z))))
        .max_by_key(|(other, _)| *other);
    if let Some((_, x)) = from_edge {
        return x;
    }
    let file = robot.poses[&id];
    match r.checked_sub(1).map(|p| ids[p]) {
        Some(prev) => match (placed.get(&prev), robot.poses.get(&prev)) {
            (Some(x_prev), Some(f_prev)) => x_prev.compose(&f_prev.between(&file)),
            _ => file,
        },
        None => file,
    }
}
