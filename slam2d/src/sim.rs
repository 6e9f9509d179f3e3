//! Deterministic (seeded) simulators of the paper's scenarios, writing the shared format.
//!
//! * [`ScenarioKind::Box`]: four robots drive around a square enclosing a circle of landmarks
//!   (paper, Fig. 6).
//! * [`ScenarioKind::Hallway`]: two robots drive towards each other down a hallway lined with two
//!   rows of landmarks (Fig. 7).
//! * [`ScenarioKind::Tracking`]: three stationary robots track a moving object through a field of
//!   rectangular occluders that block lines of sight (Fig. 8); the object's positions are the
//!   shared variables, its motion model goes in `shared.g2o`.
//! * [`ScenarioKind::City`]: `R` robots drive `K` steps on a street grid among `M` landmarks, for
//!   scale.
//!
//! Each robot's local frame is its first pose; its initial estimates are dead reckoning, and the
//! landmarks' initial estimates come from their first observation. Pose ids are
//! `1_000_000 + step`. The world frame is the first robot's first pose, so that world, global
//! frame and `shared.g2o`'s frame coincide. Odometry noise is applied in GTSAM's chart:
//! `z = (x_k⁻¹ x_{k+1}) ∘ Pose2(n)`, `n ~ N(0, diag(σ_xy², σ_xy², σ_θ²))`.

use crate::error::{Result, Slam2dError};
use crate::format::{RobotFile, RobotMeasurement, Scenario, SharedFile, SharedMeasurement};
use crate::geometry::{Point2, Pose2, wrap_angle};
use nalgebra::{Matrix2, Matrix3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeMap, BTreeSet};
use std::f64::consts::PI;

/// First pose id of every robot: pose ids are `POSE_ID_BASE + step`.
pub const POSE_ID_BASE: u64 = 1_000_000;

/// The simulated scenario families.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScenarioKind {
    /// Four robots around a circle of landmarks.
    Box,
    /// Two robots towards each other down a hallway.
    Hallway,
    /// Three stationary robots tracking a moving object among occluders.
    Tracking,
    /// Many robots on a street grid.
    City,
}

impl ScenarioKind {
    /// The lower-case name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ScenarioKind::Box => "box",
            ScenarioKind::Hallway => "hallway",
            ScenarioKind::Tracking => "tracking",
            ScenarioKind::City => "city",
        }
    }
}

/// How landmarks are observed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObservationModel {
    /// `BR` lines (bearing and range).
    BearingRange,
    /// `EDGE_SE2_XY` lines (a point in the pose's frame).
    PointInPose,
}

/// Simulation parameters; [`SimParams::for_kind`] gives each scenario's defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    /// Number of robots.
    pub robots: usize,
    /// Steps per robot (tracking: steps of the moving object).
    pub steps: usize,
    /// Number of landmarks (box, hallway, city).
    pub landmarks: usize,
    /// Distance travelled per step (m).
    pub step_length: f64,
    /// Odometry translation sigma (m).
    pub odometry_sigma: f64,
    /// Odometry heading sigma (rad).
    pub odometry_theta_sigma: f64,
    /// Bearing sigma (rad).
    pub bearing_sigma: f64,
    /// Range sigma (m).
    pub range_sigma: f64,
    /// Point-in-pose sigma (m), for [`ObservationModel::PointInPose`].
    pub xy_sigma: f64,
    /// Motion-model sigma of the tracked object (m).
    pub motion_sigma: f64,
    /// Sensor range (m).
    pub max_range: f64,
    /// Field of view (degrees, centred on the heading; 360 for all around).
    pub fov_degrees: f64,
    /// Observation model.
    pub observation: ObservationModel,
}

impl SimParams {
    /// The defaults of a scenario kind.
    pub fn for_kind(kind: ScenarioKind) -> Self {
        let base = SimParams {
            robots: 4,
            steps: 80,
            landmarks: 24,
            step_length: 1.0,
            odometry_sigma: 0.05,
            odometry_theta_sigma: 0.01,
            bearing_sigma: 0.02,
            range_sigma: 0.1,
            xy_sigma: 0.1,
            motion_sigma: 0.1,
            max_range: 15.0,
            fov_degrees: 360.0,
            observation: ObservationModel::BearingRange,
        };
        match kind {
            ScenarioKind::Box => base,
            ScenarioKind::Hallway => SimParams { robots: 2, landmarks: 62, ..base },
            ScenarioKind::Tracking => {
                SimParams { robots: 3, steps: 200, landmarks: 0, max_range: 40.0, step_length: 0.25, ..base }
            }
            ScenarioKind::City => SimParams { robots: 4, steps: 500, landmarks: 200, ..base },
        }
    }

    /// Checks ranges.
    ///
    /// # Errors
    /// [`Slam2dError::InvalidParameter`] naming the field.
    pub fn validate(&self, kind: ScenarioKind) -> Result<()> {
        let positive = [
            ("step_length", self.step_length),
            ("odometry_sigma", self.odometry_sigma),
            ("odometry_theta_sigma", self.odometry_theta_sigma),
            ("bearing_sigma", self.bearing_sigma),
            ("range_sigma", self.range_sigma),
            ("xy_sigma", self.xy_sigma),
            ("motion_sigma", self.motion_sigma),
            ("max_range", self.max_range),
        ];
        crate::error::require_positive(&positive)?;
        if !(self.fov_degrees > 0.0 && self.fov_degrees <= 360.0) {
            return Err(Slam2dError::InvalidParameter(format!(
                "fov must be in (0, 360], got {}",
                self.fov_degrees
            )));
        }
        if self.robots == 0 || self.robots > 255 {
            return Err(Slam2dError::InvalidParameter(format!(
                "robots must be 1..=255, got {}",
                self.robots
            )));
        }
        if self.steps < 2 {
            return Err(Slam2dError::InvalidParameter("steps must be at least 2".into()));
        }
        if self.steps as u64 >= POSE_ID_BASE || self.landmarks as u64 >= POSE_ID_BASE {
            return Err(Slam2dError::InvalidParameter(format!(
                "steps and landmarks must be below {POSE_ID_BASE}"
            )));
        }
        if kind != ScenarioKind::Tracking && self.landmarks < 2 {
            return Err(Slam2dError::InvalidParameter("at least two landmarks are needed".into()));
        }
        if kind == ScenarioKind::Box && self.robots != 4 {
            return Err(Slam2dError::InvalidParameter("box has four robots".into()));
        }
        Ok(())
    }
}

struct Noise(ChaCha8Rng);

impl Noise {
    fn gauss(&mut self, sigma: f64) -> f64 {
        let u1: f64 = self.0.random_range(f64::EPSILON..1.0);
        let u2: f64 = self.0.random();
        sigma * (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }
}

/// An axis-aligned rectangle that blocks lines of sight: `(x0, y0, x1, y1)`.
pub type Occluder = [f64; 4];

fn segment_hits_box(a: &Point2, b: &Point2, o: &Occluder) -> bool {
    // Liang-Barsky clipping of the segment against the rectangle.
    let d = b - a;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-d.x, a.x - o[0]), (d.x, o[2] - a.x), (-d.y, a.y - o[1]), (d.y, o[3] - a.y)] {
        if p == 0.0 {
            if q < 0.0 {
                return false;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

struct World {
    trajectories: Vec<Vec<Pose2>>,
    landmarks: BTreeMap<u64, Point2>,
    occluders: Vec<Occluder>,
}

fn box_world(p: &SimParams) -> World {
    let radius = 10.0;
    let half = 15.0;
    let landmarks = (0..p.landmarks)
        .map(|j| {
            let a = 2.0 * PI * j as f64 / p.landmarks as f64;
            (j as u64, Point2::new(radius * a.cos(), radius * a.sin()))
        })
        .collect();
    let corners = [(-half, -half, 0.0), (half, -half, PI / 2.0), (half, half, PI), (-half, half, -PI / 2.0)];
    let side = 2.0 * half;
    let trajectories = corners
        .iter()
        .map(|&(x, y, th)| {
            let mut pose = Pose2::new(x, y, th);
            let mut travelled = 0.0;
            let mut out = vec![pose];
            for _ in 1..p.steps {
                pose = pose.compose(&Pose2::new(p.step_length, 0.0, 0.0));
                travelled += p.step_length;
                if travelled + 1e-9 >= side {
                    travelled = 0.0;
                    pose = Pose2::new(pose.x, pose.y, pose.theta + PI / 2.0);
                }
                out.push(pose);
            }
            out
        })
        .collect();
    World { trajectories, landmarks, occluders: vec![] }
}

fn hallway_world(p: &SimParams) -> World {
    let per_row = p.landmarks.div_ceil(2);
    let length = p.step_length * p.steps as f64;
    let spacing = length / per_row as f64;
    let landmarks = (0..p.landmarks)
        .map(|j| {
            let row = j % 2;
            let col = j / 2;
            (j as u64, Point2::new(spacing * (col as f64 + 0.5), if row == 0 { 2.5 } else { -2.5 }))
        })
        .collect();
    let starts = [Pose2::new(0.0, 0.4, 0.0), Pose2::new(length, -0.4, PI)];
    let trajectories = (0..p.robots)
        .map(|r| {
            let mut pose = starts[r % 2];
            let mut out = vec![pose];
            for k in 1..p.steps {
                let wiggle = 0.02 * ((k as f64) * 0.3 + r as f64).sin();
                pose = pose.compose(&Pose2::new(p.step_length, 0.0, wiggle));
                out.push(pose);
            }
            out
        })
        .collect();
    World { trajectories, landmarks, occluders: vec![] }
}

fn tracking_world(p: &SimParams) -> World {
    let robots =
        [Pose2::new(0.0, 0.0, 0.0), Pose2::new(36.0, 2.0, PI * 0.75), Pose2::new(18.0, 22.0, -PI / 2.0)];
    let trajectories = (0..p.robots).map(|r| vec![robots[r % 3]]).collect();
    let occluders = vec![[6.0, 8.0, 12.0, 12.0], [17.0, 3.0, 23.0, 7.0], [27.0, 10.0, 33.0, 14.0]];
    // A smooth figure through the field: a Lissajous curve, `step_length` apart on average.
    let mut landmarks = BTreeMap::new();
    let total = p.step_length * p.steps as f64;
    for k in 0..p.steps {
        let s = k as f64 / p.steps as f64;
        let t = 2.0 * PI * s * (total / 60.0).max(1.0);
        landmarks.insert(k as u64, Point2::new(18.0 + 14.0 * t.sin(), 10.0 + 7.0 * (2.0 * t).sin()));
    }
    World { trajectories, landmarks, occluders }
}

fn city_world(p: &SimParams, rng: &mut ChaCha8Rng) -> World {
    let block = 10.0;
    let blocks = ((p.landmarks as f64).sqrt() * 0.8).ceil().max(4.0) as i64;
    let extent = blocks as f64 * block;
    let mut landmarks = BTreeMap::new();
    for j in 0..p.landmarks {
        // Inside a block, away from the streets (which run along multiples of `block`).
        let bx = rng.random_range(0..blocks) as f64 * block;
        let by = rng.random_range(0..blocks) as f64 * block;
        let x = bx + rng.random_range(2.0..block - 2.0);
        let y = by + rng.random_range(2.0..block - 2.0);
        landmarks.insert(j as u64, Point2::new(x, y));
    }
    let per_block = (block / p.step_length).round().max(1.0) as usize;
    let step = block / per_block as f64;
    let mut trajectories = Vec::new();
    for _ in 0..p.robots {
        let ix = rng.random_range(0..=blocks) as f64 * block;
        let iy = rng.random_range(0..=blocks) as f64 * block;
        let heading = rng.random_range(0..4) as f64 * PI / 2.0;
        let mut pose = Pose2::new(ix, iy, heading);
        let mut out = vec![pose];
        let mut since = 0;
        for _ in 1..p.steps {
            if since == per_block {
                since = 0;
                // At an intersection: straight, left or right (never back), staying in the city.
                let mut options = vec![0.0, PI / 2.0, -PI / 2.0];
                options.retain(|turn| {
                    let th = pose.theta + turn;
                    let nx = pose.x + block * th.cos();
                    let ny = pose.y + block * th.sin();
                    (-1e-6..=extent + 1e-6).contains(&nx) && (-1e-6..=extent + 1e-6).contains(&ny)
                });
                let turn = if options.is_empty() { PI } else { options[rng.random_range(0..options.len())] };
                pose = Pose2::new(pose.x, pose.y, pose.theta + turn);
            }
            pose = pose.compose(&Pose2::new(step, 0.0, 0.0));
            since += 1;
            out.push(pose);
        }
        trajectories.push(out);
    }
    World { trajectories, landmarks, occluders: vec![] }
}

/// Landmarks bucketed on a grid for range queries.
struct Grid {
    cell: f64,
    cells: BTreeMap<(i64, i64), Vec<(u64, Point2)>>,
}

impl Grid {
    fn new(points: &BTreeMap<u64, Point2>, cell: f64) -> Self {
        let mut cells: BTreeMap<(i64, i64), Vec<(u64, Point2)>> = BTreeMap::new();
        for (id, p) in points {
            cells
                .entry(((p.x / cell).floor() as i64, (p.y / cell).floor() as i64))
                .or_default()
                .push((*id, *p));
        }
        Grid { cell, cells }
    }

    fn near(&self, c: &Point2, r: f64) -> Vec<(u64, Point2)> {
        let (x0, x1) = (((c.x - r) / self.cell).floor() as i64, ((c.x + r) / self.cell).floor() as i64);
        let (y0, y1) = (((c.y - r) / self.cell).floor() as i64, ((c.y + r) / self.cell).floor() as i64);
        let mut out = Vec::new();
        for x in x0..=x1 {
            for y in y0..=y1 {
                if let Some(v) = self.cells.get(&(x, y)) {
                    out.extend(v.iter().filter(|(_, p)| (p - c).norm() <= r));
                }
            }
        }
        out.sort_by_key(|(id, _)| *id);
        out
    }
}

/// Simulates a scenario.
///
/// # Errors
/// [`Slam2dError::InvalidParameter`] for out-of-range parameters.
pub fn simulate(kind: ScenarioKind, params: &SimParams, seed: u64) -> Result<Scenario> {
    params.validate(kind)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let world = match kind {
        ScenarioKind::Box => box_world(params),
        ScenarioKind::Hallway => hallway_world(params),
        ScenarioKind::Tracking => tracking_world(params),
        ScenarioKind::City => city_world(params, &mut rng),
    };
    // World frame = first robot's first pose.
    let to_world = world.trajectories[0][0].inverse();
    let trajectories: Vec<Vec<Pose2>> =
        world.trajectories.iter().map(|t| t.iter().map(|p| to_world.compose(p)).collect()).collect();
    let landmarks: BTreeMap<u64, Point2> =
        world.landmarks.iter().map(|(k, p)| (*k, to_world.transform_from(p))).collect();
    let occluders: Vec<[Point2; 2]> = world
        .occluders
        .iter()
        .map(|o| {
            [
                to_world.transform_from(&Point2::new(o[0], o[1])),
                to_world.transform_from(&Point2::new(o[2], o[3])),
            ]
        })
        .collect();
    let occluder_boxes: Vec<Occluder> =
        occluders.iter().map(|[a, b]| [a.x.min(b.x), a.y.min(b.y), a.x.max(b.x), a.y.max(b.y)]).collect();
    let mut noise = Noise(rng);
    let grid = Grid::new(&landmarks, params.max_range.max(1.0));
    let half_fov = params.fov_degrees.to_radians() / 2.0;
    let odo_info = Matrix3::from_diagonal(&nalgebra::Vector3::new(
        1.0 / params.odometry_sigma.powi(2),
        1.0 / params.odometry_sigma.powi(2),
        1.0 / params.odometry_theta_sigma.powi(2),
    ));
    let xy_info = Matrix2::identity() / params.xy_sigma.powi(2);
    let mut scenario = Scenario::default();
    let width = params.robots.to_string().len();
    for (r, traj) in trajectories.iter().enumerate() {
        let name = format!("r{r:0width$}");
        let mut robot = RobotFile {
            name: name.clone(),
            poses: BTreeMap::new(),
            landmarks: BTreeMap::new(),
            fix: POSE_ID_BASE,
            measurements: vec![],
            times: BTreeMap::new(),
        };
        let mut estimate = Pose2::identity();
        let mut truth = BTreeMap::new();
        for (k, x) in traj.iter().enumerate() {
            let id = POSE_ID_BASE + k as u64;
            truth.insert(id, *x);
            if k > 0 {
                let rel = traj[k - 1].between(x);
                let n = Pose2::new(
                    noise.gauss(params.odometry_sigma),
                    noise.gauss(params.odometry_sigma),
                    noise.gauss(params.odometry_theta_sigma),
                );
                let z = rel.compose(&n);
                estimate = estimate.compose(&z);
                robot.measurements.push(RobotMeasurement::Between {
                    i: id - 1,
                    j: id,
                    z,
                    information: odo_info,
                });
            }
            robot.poses.insert(id, estimate);
            for (l, p) in grid.near(&x.translation(), params.max_range) {
                let bearing = x.bearing(&p);
                if bearing.abs() > half_fov + 1e-12 {
                    continue;
                }
                if occluder_boxes.iter().any(|o| segment_hits_box(&x.translation(), &p, o)) {
                    continue;
                }
                let (zb, zr) = (
                    wrap_angle(bearing + noise.gauss(params.bearing_sigma)),
                    x.range(&p) + noise.gauss(params.range_sigma),
                );
                if zr <= 0.0 {
                    continue;
                }
                let measurement = match params.observation {
                    ObservationModel::BearingRange => RobotMeasurement::BearingRange {
                        i: id,
                        l,
                        bearing: zb,
                        range: zr,
                        bearing_sigma: params.bearing_sigma,
                        range_sigma: params.range_sigma,
                    },
                    ObservationModel::PointInPose => {
                        let d = x.transform_to(&p);
                        let z = Point2::new(
                            d.x + noise.gauss(params.xy_sigma),
                            d.y + noise.gauss(params.xy_sigma),
                        );
                        RobotMeasurement::PointInPose { i: id, l, z, information: xy_info }
                    }
                };
                robot.measurements.push(measurement);
            }
        }
        robot.landmarks = robot.initial_landmarks();
        scenario.truth_poses.insert(name, truth);
        scenario.robots.push(robot);
    }
    if kind == ScenarioKind::Tracking {
        let info = Matrix2::identity() / params.motion_sigma.powi(2);
        let mut shared = SharedFile::default();
        let ids: Vec<u64> = landmarks.keys().copied().collect();
        for w in ids.windows(2) {
            let d = landmarks[&w[1]] - landmarks[&w[0]];
            let z =
                Point2::new(d.x + noise.gauss(params.motion_sigma), d.y + noise.gauss(params.motion_sigma));
            shared.measurements.push(SharedMeasurement::Displacement {
                a: w[0],
                b: w[1],
                z,
                information: info,
            });
        }
        scenario.shared = Some(shared);
    }
    scenario.truth_landmarks = Some(landmarks);
    Ok(scenario)
}

/// Occluders of a tracking scenario in the world frame, for plotting.
pub fn tracking_occluders() -> Vec<Occluder> {
    vec![[6.0, 8.0, 12.0, 12.0], [17.0, 3.0, 23.0, 7.0], [27.0, 10.0, 33.0, 14.0]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulation_is_deterministic_and_complete() {
        for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::Tracking, ScenarioKind::City] {
            let p = SimParams::for_kind(kind);
            let a = simulate(kind, &p, 5).unwrap();
            let b = simulate(kind, &p, 5).unwrap();
            assert_eq!(a, b, "{kind:?}");
            assert_eq!(a.robots.len(), p.robots);
            for r in &a.robots {
                assert!(!r.measurements.is_empty());
                assert_eq!(r.poses.len(), if kind == ScenarioKind::Tracking { 1 } else { p.steps });
            }
            let c = simulate(kind, &p, 6).unwrap();
            assert_ne!(a, c);
        }
    }

    #[test]
    fn occlusion_blocks_lines_of_sight() {
        let o = [1.0, -1.0, 2.0, 1.0];
        assert!(segment_hits_box(&Point2::new(0.0, 0.0), &Point2::new(3.0, 0.0), &o));
        assert!(!segment_hits_box(&Point2::new(0.0, 2.0), &Point2::new(3.0, 2.0), &o));
        assert!(!segment_hits_box(&Point2::new(0.0, 0.0), &Point2::new(0.9, 0.0), &o));
    }
}

/// A wrong data association injected into a robot's observations: wherever the robot saw
/// landmark `truth`, its file says `written`.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct WrongAssociation {
    /// The robot.
    pub robot: String,
    /// The id in the robot's file.
    pub written: u64,
    /// The landmark it really is.
    pub truth: u64,
}

/// The file next to a scenario that lists its injected wrong associations (not part of the
/// format: readers of the scenario ignore it; scoring uses it).
pub const WRONG_ASSOCIATIONS_FILE: &str = "wrong_associations.txt";

/// Landmarks swapped by [`inject_wrong_associations`] are more than this far apart (m).
pub const MIN_SWAP_DISTANCE: f64 = 1.0;

/// Swaps landmark labels in robot `robot`'s observations: each landmark it observes that another
/// robot also observes is picked with probability `p`; the picked ones are paired at random
/// (each with the next one more than [`MIN_SWAP_DISTANCE`] from it in the truth, where the
/// scenario has one) and the two labels of each pair exchanged. The robot's own map stays self-consistent (only its
/// labels are wrong), so the damage shows only where maps meet: in the merge. Returns the wrong
/// associations, two per swapped pair.
///
/// # Errors
/// [`Slam2dError::InvalidParameter`] for `p` outside [0, 1] or an unknown robot index.
pub fn inject_wrong_associations(
    scenario: &mut Scenario,
    robot: usize,
    p: f64,
    seed: u64,
) -> Result<Vec<WrongAssociation>> {
    if !(0.0..=1.0).contains(&p) {
        return Err(Slam2dError::InvalidParameter(format!("outlier probability must be in [0, 1], got {p}")));
    }
    let Some(target) = scenario.robots.get(robot) else {
        return Err(Slam2dError::InvalidParameter(format!("no robot with index {robot}")));
    };
    let others: BTreeSet<u64> = scenario
        .robots
        .iter()
        .enumerate()
        .filter(|(r, _)| *r != robot)
        .flat_map(|(_, f)| f.landmark_ids())
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0a55_0c1a);
    let mut picked: Vec<u64> =
        target.landmark_ids().into_iter().filter(|j| others.contains(j) && rng.random_bool(p)).collect();
    // Random pairs (an odd one out stays right).
    for i in (1..picked.len()).rev() {
        let k = rng.random_range(0..=i);
        picked.swap(i, k);
    }
    // Pairs of landmarks more than 1 m apart (a swap of near neighbours is not a gross error):
    // each picked landmark goes with the next one left that is far enough, if any.
    let far = |a: u64, b: u64| match &scenario.truth_landmarks {
        Some(truth) => match (truth.get(&a), truth.get(&b)) {
            (Some(p), Some(q)) => (p - q).norm() > MIN_SWAP_DISTANCE,
            _ => true,
        },
        None => true,
    };
    let mut relabel: BTreeMap<u64, u64> = BTreeMap::new();
    let mut left = picked;
    while let Some(a) = left.first().copied() {
        left.remove(0);
        if let Some(i) = left.iter().position(|&b| far(a, b)) {
            let b = left.remove(i);
            relabel.insert(a, b);
            relabel.insert(b, a);
        }
    }
    let file = &mut scenario.robots[robot];
    for m in &mut file.measurements {
        match m {
            RobotMeasurement::BearingRange { l, .. } | RobotMeasurement::PointInPose { l, .. } => {
                if let Some(w) = relabel.get(l) {
                    *l = *w;
                }
            }
            _ => {}
        }
    }
    file.landmarks =
        file.landmarks.iter().map(|(j, p)| (relabel.get(j).copied().unwrap_or(*j), *p)).collect();
    Ok(relabel
        .iter()
        .map(|(truth, written)| WrongAssociation {
            robot: file.name.clone(),
            written: *written,
            truth: *truth,
        })
        .collect())
}

/// Writes [`WRONG_ASSOCIATIONS_FILE`] into `dir`: a line `WRONG_ASSOCIATION robot written truth`
/// per entry.
///
/// # Errors
/// [`Slam2dError::Io`].
pub fn write_wrong_associations(dir: &std::path::Path, wrong: &[WrongAssociation]) -> Result<()> {
    let mut s = String::from("# injected wrong associations: robot, id in its file, true landmark\n");
    for w in wrong {
        s.push_str(&format!("WRONG_ASSOCIATION {} {} {}\n", w.robot, w.written, w.truth));
    }
    let path = dir.join(WRONG_ASSOCIATIONS_FILE);
    crate::format::write_atomic(&path, &s).map_err(|source| Slam2dError::Io { path, source })
}

/// Reads [`WRONG_ASSOCIATIONS_FILE`] from `dir`, `None` if there is none.
///
/// # Errors
/// [`Slam2dError::Io`]; [`Slam2dError::Format`] naming the line.
pub fn read_wrong_associations(dir: &std::path::Path) -> Result<Option<Vec<WrongAssociation>>> {
    let path = dir.join(WRONG_ASSOCIATIONS_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(&path).map_err(|source| Slam2dError::Io { path: path.clone(), source })?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        let parsed = match f.as_slice() {
            ["WRONG_ASSOCIATION", robot, w, t] => w
                .parse()
                .ok()
                .zip(t.parse().ok())
                .map(|(written, truth)| WrongAssociation { robot: robot.to_string(), written, truth }),
            _ => None,
        };
        out.push(parsed.ok_or_else(|| Slam2dError::Format {
            path: path.clone(),
            line: n + 1,
            message: "expected WRONG_ASSOCIATION robot written_id true_id".into(),
        })?);
    }
    Ok(Some(out))
}
