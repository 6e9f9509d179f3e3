//! The paper's method (section II-C): each robot condenses its own measurements into a
//! *contributed map*, and any robot merges the contributed maps it holds into a global map by
//! solving a constrained factor graph.
//!
//! **Local module** ([`condense`]): optimise the robot's graph in its own frame (its `FIX` pose
//! held), relinearise at the optimum `X*`, and partially eliminate every variable that is not
//! shared (by default: all poses). What remains is the exact Gaussian density on the shared
//! variables implied by everything the robot measured: `‖R_r (s − s*) − d_r‖²`, with `R_r` dense
//! upper triangular ([`ContributedMap`]).
//!
//! **Global module** ([`merge`]): from any set of contributed maps (newest version per robot),
//! build the graph of the paper's Fig. 3c: a base frame `T^r` per robot (the global origin in
//! `r`'s frame), a global landmark `l_j` for every landmark in any map, the robot's copies `l^r_j`
//! under its condensed factor, the hard constraint `T^r ⊕ l_j = l^r_j` for each (robot,
//! landmark) ([`FrameConstraint`], eq. 4), `shared.g2o`'s factors once, and the anchor's `T` held
//! at the identity. The base frames are initialised by closed-form alignment
//! ([`crate::score::initialise_base_frames`]); the problem is solved by [`sqp`] (direct
//! elimination by default). Robots sharing fewer than two landmarks with the rest are left out
//! and named.

use crate::error::{Result, Slam2dError};
use crate::factors::{BearingRange as BearingRangeFactor, PointInPose as PointInPoseFactor};
use crate::format::{GlobalMap, RobotFile, RobotMeasurement, Scenario, SharedFile};
use crate::geometry::{Point2, Pose2, frame_transform};
use crate::graph::{
    FactorOptions, Fit, PriorFrame, initialise_shared_points, landmark_key, optimize_graph, pose_key,
    robot_factors, shared_factors,
};
use crate::incremental::Initialisation;
use crate::score::{BaseFrames, initialise_base_frames, initialise_base_frames_robust};
use factorgraph::{
    Factor, GaussianFactorGraph, JacobianFactor, Key, LevenbergMarquardt, LinearSolverKind, LinearizedFactor,
    LmParams, NoiseModel, NonlinearFactorGraph, Values, eliminate_partial, marginal_covariance,
};
use faer::Mat;
use nalgebra::{DMatrix, DVector, Matrix2};
use sqp::{ConstrainedFactorGraph, Constraint, QpBackend, Sqp, SqpParams, SqpReport};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// A variable a robot shares with the team.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
pub enum SharedVariable {
    /// Landmark `j` (ids are global).
    Landmark(u64),
    /// One of the robot's own poses, kept in its frame (e.g. the latest, for cooperative
    /// localisation); it belongs to that robot only, so the global graph needs no constraint for it.
    Pose(u64),
}

impl SharedVariable {
    /// Tangent dimension.
    pub fn dim(self) -> usize {
        match self {
            SharedVariable::Landmark(_) => 2,
            SharedVariable::Pose(_) => 3,
        }
    }
}

/// What a robot shares besides its landmarks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Partition {
    /// Also share the robot's latest pose (highest id).
    pub latest_pose: bool,
    /// Keyframes: own poses kept in the contributed map, which makes it sparse.
    pub keyframes: Keyframes,
}

/// Which of its own poses a robot keeps in its contributed map.
///
/// Eliminating every pose (the paper's method) leaves one dense factor on all the robot's
/// landmarks: O(m²) numbers. Keeping keyframes cuts the trajectory into segments; eliminating
/// the poses between them leaves one factor per segment, over its two boundary keyframes and the
/// landmarks it saw, so the map grows about linearly. Either way it is the exact density of the
/// robot's measurements on what it keeps; keyframes belong to their robot only, so the merge
/// needs no constraint for them, and the merged landmarks are the same.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Keyframes {
    /// No keyframes: one dense factor per connected component (the paper's method).
    #[default]
    None,
    /// Every `n`-th pose in id order (the `FIX` pose, held fixed, excepted).
    Every(usize),
    /// The keyframes that minimise a model of the map's size (dynamic programming over cut
    /// points, segments of up to 1000 poses), or none when the dense map is smaller; in a close
    /// call both are computed and the smaller kept. With [`LocalOptions::relinearise`], a new
    /// version keeps the previous one's keyframes and cuts only the new part of the trajectory,
    /// so that old segments can repeat.
    Auto,
}

impl Keyframes {
    /// The keyframe ids of `robot` for `Every(n)`.
    fn ids(robot: &RobotFile, n: usize) -> Vec<u64> {
        robot
            .poses
            .keys()
            .enumerate()
            .filter(|(i, id)| (i + 1) % n.max(1) == 0 && **id != robot.fix)
            .map(|(_, id)| *id)
            .collect()
    }

    /// Keyframes that minimise the size of the sparse map, by dynamic programming over cut
    /// points along the trajectory (poses in id order, segments of at most `longest` poses).
    /// A segment between keyframes `a` and `b` leaves one factor over them and the landmarks seen
    /// strictly between them, of `c (c + 1) / 2 + c` numbers with `c = 3·2 + 2·|L|` columns;
    /// each keyframe costs its variable and the sightings made from it (kept as 2 x 5 factors).
    /// The `FIX` pose (held) ends the first segment for free. Landmarks cost the same in any
    /// partition and are left out. With `after`, a keyframe already chosen, only the poses after
    /// it are cut. Returns the keyframes (empty when none pays off) with the model's sizes of
    /// their map and of the dense map.
    fn smallest(robot: &RobotFile, longest: usize, after: Option<u64>) -> (Vec<u64>, f64, f64) {
        let ids: Vec<u64> = robot.poses.keys().copied().collect();
        let n = ids.len();
        if n < 3 {
            return (Vec::new(), 0.0, 0.0);
        }
        let rank: BTreeMap<u64, usize> = ids.iter().enumerate().map(|(i, id)| (*id, i)).collect();
        let mut landmark_index: BTreeMap<u64, usize> = BTreeMap::new();
        let mut seen: Vec<Vec<usize>> = vec![Vec::new(); n];
        for m in &robot.measurements {
            if let (
                Some(j),
                RobotMeasurement::BearingRange { i, .. } | RobotMeasurement::PointInPose { i, .. },
            ) = (m.landmark(), m)
                && let Some(&p) = rank.get(i)
            {
                let next = landmark_index.len();
                seen[p].push(*landmark_index.entry(j).or_insert(next));
            }
        }
        let factor = |keyframes: usize, landmarks: usize| -> f64 {
            let c = (3 * keyframes + 2 * landmarks) as f64;
            c * (c + 1.0) / 2.0 + c + (keyframes + landmarks) as f64
        };
        let keyframe_cost = |p: usize| 4.0 + 14.0 * seen[p].len() as f64;
        // The FIX pose is the first in id order for every simulated and imported robot; a robot
        // whose FIX is elsewhere is cut into plain id order all the same (the map stays exact).
        let start_id = after.unwrap_or(robot.fix);
        let start = rank.get(&start_id).copied().unwrap_or(0);
        // The FIX pose is held and costs nothing as a boundary; a kept keyframe is a variable.
        let boundary = |a: usize| usize::from(a != start || after.is_some());
        // best[b]: the cheapest cut of poses start..=b with a keyframe at b (the FIX pose: 0).
        let mut best = vec![f64::INFINITY; n];
        let mut from = vec![usize::MAX; n];
        best[start] = 0.0;
        let mut stamp = vec![usize::MAX; landmark_index.len()];
        for b in start + 1..n {
            let mut distinct = 0;
            for a in (start.max(b.saturating_sub(longest))..b).rev() {
                if a + 1 < b {
                    for &l in &seen[a + 1] {
                        if stamp[l] != b {
                            stamp[l] = b;
                            distinct += 1;
                        }
                    }
                }
                let boundaries = boundary(a) + 1;
                let cost = best[a] + factor(boundaries, distinct) + keyframe_cost(b);
                if cost < best[b] {
                    best[b] = cost;
                    from[b] = a;
                }
            }
        }
        // The tail after the last keyframe k (k = start: no keyframe, the dense map).
        let mut in_tail = vec![false; landmark_index.len()];
        let mut distinct = 0;
        let mut total = (f64::INFINITY, start);
        let mut dense = f64::INFINITY;
        for k in (start..n).rev() {
            if k + 1 < n {
                for &l in &seen[k + 1] {
                    if !in_tail[l] {
                        in_tail[l] = true;
                        distinct += 1;
                    }
                }
            }
            let tail = if k + 1 == n { 0.0 } else { factor(boundary(k), distinct) };
            if k == start {
                dense = tail;
            }
            if best[k] + tail < total.0 {
                total = (best[k] + tail, k);
            }
        }
        let mut keyframes = Vec::new();
        let mut k = total.1;
        while k != start && k != usize::MAX {
            keyframes.push(ids[k]);
            k = from[k];
        }
        keyframes.reverse();
        (keyframes, total.0, dense)
    }
}

/// A dense Gaussian factor `‖R (s ⊖ s*) − d‖²` over some of a map's variables. On the wire an
/// upper-trapezoidal `R` (as the dense and segment factors are) travels without its zeros.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "WireFactor", try_from = "WireFactor")]
pub struct MapFactor {
    /// Indices into [`ContributedMap::variables`], in column order.
    pub variables: Vec<usize>,
    /// Row-major `rows × cols` square-root information (upper triangular for a dense map).
    pub r: Vec<f64>,
    /// Right-hand side (length `rows`).
    pub d: Vec<f64>,
    /// The density is unchanged when all its variables move rigidly together (it has no
    /// measurement from the held `FIX` pose and no prior), so it can be carried along with them.
    pub free: bool,
    /// Where the factor was linearised, when not at the map's estimates: the values of its
    /// variables in column order (2 numbers a landmark, 3 a pose). A factor kept from an older
    /// version has one; [`ContributedMap::at_estimates`] carries it to the map's estimates.
    pub point: Option<Vec<f64>>,
}

impl MapFactor {
    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.d.len()
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        if self.d.is_empty() { 0 } else { self.r.len() / self.d.len() }
    }

    /// Whether `R` is upper trapezoidal (zero below the diagonal).
    pub fn is_upper(&self) -> bool {
        let cols = self.cols();
        (0..self.rows()).all(|i| (0..i.min(cols)).all(|j| self.r[i * cols + j] == 0.0))
    }

    /// Numbers that travel: `R` (from the diagonal on when upper trapezoidal), `d`, and the
    /// variable indices.
    pub fn floats(&self) -> usize {
        let (rows, cols) = (self.rows(), self.cols());
        let stored =
            if self.is_upper() { (0..rows).map(|i| cols.saturating_sub(i)).sum() } else { rows * cols };
        stored + rows + self.variables.len() + self.point.as_ref().map_or(0, |p| 1 + p.len())
    }

    /// Where the factor, one of `map`'s, was linearised: its own [`MapFactor::point`], or else
    /// the map's estimates of its variables.
    pub fn linearised_at(&self, map: &ContributedMap) -> Vec<f64> {
        self.point.clone().unwrap_or_else(|| {
            self.variables.iter().flat_map(|&i| map.estimates[i].iter().copied()).collect()
        })
    }
}

/// `f`, linearised at `point`, carried to the estimates of its variables (see
/// [`ContributedMap::at_estimates`]).
fn carried(f: &MapFactor, point: &[f64], variables: &[SharedVariable], estimates: &[Vec<f64>]) -> MapFactor {
    let (rows, cols) = (f.rows(), f.cols());
    let mut from = Vec::with_capacity(f.variables.len());
    let mut to = Vec::with_capacity(f.variables.len());
    let mut offset = 0;
    for &i in &f.variables {
        from.push(Point2::new(point[offset], point[offset + 1]));
        to.push(Point2::new(estimates[i][0], estimates[i][1]));
        offset += variables[i].dim();
    }
    let g = match (f.free, &f.variables[..]) {
        (false, _) | (_, []) => Pose2::identity(),
        (true, &[i]) if variables[i].dim() == 3 => {
            let e = &estimates[i];
            Pose2::new(e[0], e[1], e[2]).compose(&Pose2::new(point[0], point[1], point[2]).inverse())
        }
        (true, _) => crate::geometry::align(&from, &to).unwrap_or_else(|| {
            let t = to[0] - from[0];
            Pose2::new(t.x, t.y, 0.0)
        }),
    };
    let (c, s) = (g.theta.cos(), g.theta.sin());
    let mut r = f.r.clone();
    let mut d = f.d.clone();
    let mut offset = 0;
    for &i in &f.variables {
        let e = &estimates[i];
        let shift: Vec<f64> = if variables[i].dim() == 2 {
            // δl = Rot(θ)ᵀ δl' for l = g l': the block's columns turn by θ.
            for row in 0..rows {
                let (a, b) = (r[row * cols + offset], r[row * cols + offset + 1]);
                r[row * cols + offset] = a * c - b * s;
                r[row * cols + offset + 1] = a * s + b * c;
            }
            let moved = g.transform_from(&Point2::new(point[offset], point[offset + 1]));
            vec![e[0] - moved.x, e[1] - moved.y]
        } else {
            // The chart is left-invariant: a pose block is unchanged by g.
            let moved = g.compose(&Pose2::new(point[offset], point[offset + 1], point[offset + 2]));
            moved.between(&Pose2::new(e[0], e[1], e[2])).coords().to_vec()
        };
        for row in 0..rows {
            d[row] -= shift.iter().enumerate().map(|(k, v)| r[row * cols + offset + k] * v).sum::<f64>();
        }
        offset += shift.len();
    }
    MapFactor { variables: f.variables.clone(), r, d, free: f.free, point: None }
}

/// A [`MapFactor`] as it travels: `R` row by row, from the diagonal on when `upper`.
#[derive(serde::Serialize, serde::Deserialize)]
struct WireFactor {
    variables: Vec<usize>,
    cols: usize,
    upper: bool,
    r: Vec<f64>,
    d: Vec<f64>,
    #[serde(default)]
    free: bool,
    #[serde(default)]
    point: Option<Vec<f64>>,
}

impl From<MapFactor> for WireFactor {
    fn from(f: MapFactor) -> Self {
        let (rows, cols, upper) = (f.rows(), f.cols(), f.is_upper());
        let r = if upper {
            (0..rows).flat_map(|i| f.r[i * cols + i.min(cols)..(i + 1) * cols].iter().copied()).collect()
        } else {
            f.r
        };
        WireFactor { variables: f.variables, cols, upper, r, d: f.d, free: f.free, point: f.point }
    }
}

impl TryFrom<WireFactor> for MapFactor {
    type Error = String;
    fn try_from(w: WireFactor) -> std::result::Result<Self, String> {
        let rows = w.d.len();
        // Every row of R stores at least its last column (upper) or all of them: so a column
        // count beyond the numbers sent is malformed, and the sizes below cannot overflow.
        if rows > 0 && w.cols > w.r.len() {
            return Err(format!("a factor claims {} columns but sends {} numbers", w.cols, w.r.len()));
        }
        let stored: usize =
            if w.upper { (0..rows).map(|i| w.cols.saturating_sub(i)).sum() } else { rows * w.cols };
        if w.r.len() != stored {
            return Err(format!(
                "a factor of {rows} x {} stores {} numbers, expected {stored}",
                w.cols,
                w.r.len()
            ));
        }
        let r = if w.upper {
            let mut r = vec![0.0; rows * w.cols];
            let mut k = 0;
            for i in 0..rows {
                for j in i.min(w.cols)..w.cols {
                    r[i * w.cols + j] = w.r[k];
                    k += 1;
                }
            }
            r
        } else {
            w.r
        };
        Ok(MapFactor { variables: w.variables, r, d: w.d, free: w.free, point: w.point })
    }
}

/// A landmark measurement taken from the robot's `FIX` pose, carried in a contributed map as it
/// was measured ([`ContributedMap::sightings`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Sighting {
    /// A `BR` line.
    BearingRange {
        /// Landmark.
        landmark: u64,
        /// Bearing (radians).
        bearing: f64,
        /// Range.
        range: f64,
        /// Bearing sigma.
        bearing_sigma: f64,
        /// Range sigma.
        range_sigma: f64,
    },
    /// An `EDGE_SE2_XY` line.
    PointInPose {
        /// Landmark.
        landmark: u64,
        /// The point in the pose's frame.
        z: [f64; 2],
        /// Information matrix, upper triangle `[xx, xy, yy]`.
        information: [f64; 3],
    },
}

impl Sighting {
    /// The landmark seen.
    pub fn landmark(&self) -> u64 {
        match self {
            Sighting::BearingRange { landmark, .. } | Sighting::PointInPose { landmark, .. } => *landmark,
        }
    }

    /// Numbers that travel (the landmark id included).
    pub fn floats(&self) -> usize {
        match self {
            Sighting::BearingRange { .. } => 5,
            Sighting::PointInPose { .. } => 6,
        }
    }

    /// The landmark as measured, in the frame of the pose it was seen from.
    pub fn point(&self) -> Point2 {
        match self {
            Sighting::BearingRange { bearing, range, .. } => {
                Point2::new(range * bearing.cos(), range * bearing.sin())
            }
            Sighting::PointInPose { z, .. } => Point2::new(z[0], z[1]),
        }
    }

    /// The sighting of `m`, if it is a landmark observation from pose `from`.
    fn of(m: &RobotMeasurement, from: u64) -> Option<Sighting> {
        match m {
            RobotMeasurement::BearingRange { i, l, bearing, range, bearing_sigma, range_sigma }
                if *i == from =>
            {
                Some(Sighting::BearingRange {
                    landmark: *l,
                    bearing: *bearing,
                    range: *range,
                    bearing_sigma: *bearing_sigma,
                    range_sigma: *range_sigma,
                })
            }
            RobotMeasurement::PointInPose { i, l, z, information } if *i == from => {
                Some(Sighting::PointInPose {
                    landmark: *l,
                    z: [z.x, z.y],
                    information: [information[(0, 0)], information[(0, 1)], information[(1, 1)]],
                })
            }
            _ => None,
        }
    }

    /// The measurement factor from pose `x` to landmark `l`.
    fn factor(&self, x: Key, l: Key) -> Result<Box<dyn Factor>> {
        Ok(match self {
            Sighting::BearingRange { bearing, range, bearing_sigma, range_sigma, .. } => {
                Box::new(BearingRangeFactor::new(
                    x,
                    l,
                    *bearing,
                    *range,
                    NoiseModel::from_sigmas(&[*bearing_sigma, *range_sigma])?,
                ))
            }
            Sighting::PointInPose { z, information, .. } => {
                let info = DMatrix::from_row_slice(
                    2,
                    2,
                    &[information[0], information[1], information[1], information[2]],
                );
                Box::new(PointInPoseFactor::new(
                    x,
                    l,
                    Point2::new(z[0], z[1]),
                    NoiseModel::from_information(&info)?,
                ))
            }
        })
    }
}

/// A robot's contributed map `M_r`: the exact density on its shared variables.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ContributedMap {
    /// The robot.
    pub robot: String,
    /// Monotone version (a timestamp); a newer one replaces an older one.
    pub version: u64,
    /// The shared variables, in a fixed order (landmarks by id, then poses).
    pub variables: Vec<SharedVariable>,
    /// Their local estimates `s*` (the linearisation point), in the robot's frame: 2 numbers per
    /// landmark, 3 per pose.
    pub estimates: Vec<Vec<f64>>,
    /// The factors: one dense factor per connected component of the density (the paper's method
    /// gives one for a robot that moves; a stationary robot's independent sightings give one each).
    pub factors: Vec<MapFactor>,
    /// Landmarks seen only from the robot's `FIX` pose, as measured, where that is smaller than
    /// their density ([`Keyframes::Auto`]): a single `BR` sighting is 5 numbers, its density 9.
    /// The merge uses them as the nonlinear factors they are, from [`ContributedMap::origin`].
    #[serde(default)]
    pub sightings: Vec<Sighting>,
    /// The `FIX` pose the sightings were taken from: its id and `[x, y, θ]` in the robot's frame.
    #[serde(default)]
    pub origin: Option<(u64, [f64; 3])>,
}

impl ContributedMap {
    /// Landmark ids in this map.
    pub fn landmark_ids(&self) -> Vec<u64> {
        let mut ids: Vec<u64> = self
            .variables
            .iter()
            .filter_map(|v| if let SharedVariable::Landmark(j) = v { Some(*j) } else { None })
            .collect();
        let seen: BTreeSet<u64> = self.sightings.iter().map(Sighting::landmark).collect();
        ids.extend(seen);
        ids
    }

    /// The local estimate of landmark `j` (for a sighted one, where its first sighting puts it).
    pub fn landmark_estimate(&self, j: u64) -> Option<Point2> {
        if let Some(i) = self.variables.iter().position(|v| *v == SharedVariable::Landmark(j)) {
            return Some(Point2::new(self.estimates[i][0], self.estimates[i][1]));
        }
        let s = self.sightings.iter().find(|s| s.landmark() == j)?;
        Some(self.origin_pose()?.transform_from(&s.point()))
    }

    /// The pose the sightings were taken from.
    fn origin_pose(&self) -> Option<Pose2> {
        self.origin.map(|(_, x)| Pose2::new(x[0], x[1], x[2]))
    }

    /// Numbers that travel: the estimates and, per factor, its upper triangle (a dense factor's
    /// lower part is zero) and right-hand side. Ids are counted too.
    pub fn floats(&self) -> usize {
        let est: usize = self.estimates.iter().map(|e| e.len()).sum();
        let fac: usize = self.factors.iter().map(MapFactor::floats).sum();
        let sightings: usize = self.sightings.iter().map(Sighting::floats).sum::<usize>()
            + if self.origin.is_some() { 4 } else { 0 };
        est + fac + self.variables.len() + sightings
    }

    /// Size in bytes as it would travel (8 bytes a number, plus name and version).
    pub fn size_bytes(&self) -> usize {
        8 * self.floats() + self.robot.len() + 16
    }

    /// The map with every factor expressed at the map's estimates. A factor kept from an older
    /// version ([`MapFactor::point`]) is carried there: first, when it is free, rigidly with its
    /// variables (by the rigid transform that best fits its point to the estimates, under which
    /// its density is unchanged), then by moving its linearisation point the rest of the way
    /// (exact for landmarks, to first order for poses). A map without such factors is returned
    /// as it is.
    ///
    /// # Errors
    /// An inconsistent map ([`Self::validate`]).
    pub fn at_estimates(&self) -> Result<std::borrow::Cow<'_, ContributedMap>> {
        if self.factors.iter().all(|f| f.point.is_none()) {
            return Ok(std::borrow::Cow::Borrowed(self));
        }
        self.validate()?;
        let mut map = self.clone();
        for f in &mut map.factors {
            if let Some(point) = f.point.take() {
                *f = carried(f, &point, &self.variables, &self.estimates);
            }
        }
        Ok(std::borrow::Cow::Owned(map))
    }

    /// Checks internal consistency (sizes, finiteness).
    ///
    /// # Errors
    /// [`Slam2dError::InvalidParameter`] naming what is inconsistent.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |m: &str| Err(Slam2dError::InvalidParameter(format!("contributed map of {}: {m}", self.robot)));
        if self.variables.len() != self.estimates.len() {
            return bad("variables and estimates differ in number");
        }
        for (v, e) in self.variables.iter().zip(&self.estimates) {
            if v.dim() != e.len() || e.iter().any(|x| !x.is_finite()) {
                return bad("an estimate has the wrong size or a non-finite number");
            }
        }
        for f in &self.factors {
            if f.variables.iter().any(|&i| i >= self.variables.len()) {
                return bad("a factor names a variable out of range");
            }
            let cols: usize = f.variables.iter().map(|&i| self.variables[i].dim()).sum();
            if f.r.len() != f.rows() * cols || f.r.iter().chain(&f.d).any(|x| !x.is_finite()) {
                return bad("a factor has the wrong size or a non-finite number");
            }
            if f.point.as_ref().is_some_and(|p| p.len() != cols || p.iter().any(|x| !x.is_finite())) {
                return bad("a factor's linearisation point has the wrong size or a non-finite number");
            }
        }
        if !self.sightings.is_empty() && self.origin.is_none_or(|(_, x)| x.iter().any(|v| !v.is_finite())) {
            return bad("sightings without a finite origin pose");
        }
        for sighting in &self.sightings {
            let ok = match sighting {
                Sighting::BearingRange { bearing, range, bearing_sigma, range_sigma, .. } => {
                    bearing.is_finite() && range.is_finite() && *bearing_sigma > 0.0 && *range_sigma > 0.0
                }
                Sighting::PointInPose { z, information, .. } => {
                    z.iter().all(|v| v.is_finite())
                        && information[0] > 0.0
                        && information[0] * information[2] - information[1] * information[1] > 0.0
                }
            };
            if !ok {
                return bad("a sighting has a non-finite number or a noise that is not positive definite");
            }
            if self.variables.contains(&SharedVariable::Landmark(sighting.landmark())) {
                return bad("a sighted landmark is also a variable of the density");
            }
        }
        Ok(())
    }
}

/// Settings of the local module.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalOptions {
    /// Levenberg-Marquardt for the robot's own graph (default: tight tolerances, sparse Cholesky).
    pub lm: LmParams,
    /// What to share besides landmarks.
    pub partition: Partition,
    /// Robust kernels on observations.
    pub factors: FactorOptions,
    /// How the robot's estimate is initialised (default: from the file).
    pub init: Initialisation,
    /// Relinearise with thresholds ([`condense_after`], sparse maps): a segment's factor stays as
    /// it was in the robot's previous condensation while the segment keeps its shape within these
    /// (default `None`: every condensation is linearised at the optimum, the paper's method).
    pub relinearise: Option<Relinearise>,
    /// Segments held back, newest first (needs keyframes; default 0): with 1, a map covers the
    /// measurements up to the robot's last keyframe only, so that a segment travels once it is
    /// complete rather than again at every version while it grows; with 2, up to the keyframe
    /// before, so that a segment travels once the robot has moved on past it (most of its
    /// landmarks are then as well known as they will be), and so on. The map is linearised at
    /// the optimum of all the robot's data. The keyframes the previous version published stay;
    /// those of the segments held back are cut anew, but a version never covers less than the
    /// one before.
    pub held_segments: usize,
    /// Start the optimiser from the previous condensation's optimum ([`condense_after`]), the
    /// new part of the trajectory hung off it by dead reckoning, instead of from the robot's
    /// initial estimate. Long runs condense about twice as fast (a robot of city at 2000 poses:
    /// 3 LM iterations instead of 16, 0.54 of the time). Off by default: a condensation then
    /// depends on its data alone, so an asynchronous run ends with the offline solve's maps to
    /// round-off; on, they agree to the optimiser's stop (about 1e-7 here). Either way, when the
    /// previous condensation's [`Fit`] does not admit the optimum reached, the other start is
    /// solved too and the lower error kept ([`Condensation::retried`]): on city at 2 robots x
    /// 8000 steps, robot 0's warm start at 3030 poses ended in a wrong basin ([`Fit::normalised`]
    /// 28.0, against 1.00 from dead reckoning), and the run's map 0.58 m in shape from the
    /// centralized optimum until the cold start was tried too (6.2 mm after). Without warm
    /// starts the same robot's cold starts failed the check at 44 versions between 3100 and
    /// 7510 poses, where the warm start was kept (its last version, at 8000 poses, passed).
    pub warm_start: bool,
}

/// Thresholds of relinearisation (after iSAM2's fluid relinearisation): a segment of a sparse
/// map is relinearised when one of its variables (private poses included) has moved by more
/// than these since the segment's linearisation point, once the rigid motion of the whole
/// segment is taken out ([`Relinearise::holds`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relinearise {
    /// Largest translation kept (m).
    pub translation: f64,
    /// Largest rotation kept (rad).
    pub rotation: f64,
}

impl Default for Relinearise {
    /// 5 cm and 1.5 mrad of change of shape. The rotation is the tight one: 1.5 mrad turns a
    /// landmark 20 m away by 3 cm. Chosen on five seeds of `city` (4 robots x 500 steps, two
    /// segments held back): the team's map ends as close to the centralized one as the paper's
    /// (within 5%, closer on two seeds) on all five, at 1 mrad too, but not at 2 mrad; the bytes
    /// are below half the naive approach's on all five, and at 1 mrad on four (the README's
    /// Numbers, `cargo run --release -p tests --example thresholds`).
    fn default() -> Self {
        Relinearise { translation: 0.05, rotation: 0.0015 }
    }
}

impl Relinearise {
    /// No thresholds: a segment, once linearised, keeps its factor for as long as its variables and
    /// measurements stay the same, however far it moves. On `city` 2 robots x 2000 steps the map's
    /// shape stays within 2 mm of the centralized one (as the paper's), but the whole map turns
    /// about the anchor's first pose by up to 1.6 mrad (the README's Numbers, `cargo run --release
    /// -p tests --example thresholds -- --long`).
    pub fn never() -> Self {
        Relinearise { translation: f64::INFINITY, rotation: f64::INFINITY }
    }

    /// Whether a segment linearised at `old` may stay as it is at `new` (the same variables):
    /// every variable moved by less than the thresholds, after the rigid motion that best fits
    /// the positions of `old` to `new` when the segment is `free` (its density does not change
    /// under that motion, and a receiver carries the factor along, see
    /// [`ContributedMap::at_estimates`]).
    pub fn holds(&self, old: &Values, new: &Values, free: bool) -> bool {
        if !old.keys().eq(new.keys()) {
            return false;
        }
        let position = |v: &Values, k: Key| -> Option<Point2> {
            v.get::<Point2>(k).ok().copied().or_else(|| v.get::<Pose2>(k).ok().map(Pose2::translation))
        };
        let (Some(from), Some(to)) = (
            old.keys().map(|k| position(old, k)).collect::<Option<Vec<_>>>(),
            new.keys().map(|k| position(new, k)).collect::<Option<Vec<_>>>(),
        ) else {
            return false;
        };
        let g = match (free, from.first(), to.first()) {
            (true, Some(a), Some(b)) => {
                crate::geometry::align(&from, &to).unwrap_or_else(|| Pose2::new(b.x - a.x, b.y - a.y, 0.0))
            }
            _ => Pose2::identity(),
        };
        old.keys().zip(from.iter().zip(&to)).all(|(k, (a, b))| {
            let turned = match (old.get::<Pose2>(k), new.get::<Pose2>(k)) {
                (Ok(x), Ok(y)) => crate::geometry::wrap_angle(g.theta + x.theta - y.theta).abs(),
                _ => 0.0,
            };
            (g.transform_from(a) - b).norm() <= self.translation && turned <= self.rotation
        })
    }
}

impl Default for LocalOptions {
    fn default() -> Self {
        LocalOptions {
            lm: LmParams::tight().with_linear_solver(LinearSolverKind::SparseCholesky),
            partition: Partition::default(),
            factors: FactorOptions::default(),
            init: Initialisation::default(),
            relinearise: None,
            held_segments: 0,
            warm_start: false,
        }
    }
}

/// A robot's condensation: its contributed map plus what the robot keeps for itself.
#[derive(Debug, Clone)]
pub struct Condensation {
    /// The contributed map.
    pub map: ContributedMap,
    /// The local optimum `X*` (poses and landmarks in the robot's frame).
    pub optimum: Values,
    /// The linearisation point of this condensation (`X*`, or a point from global feedback).
    pub point: Values,
    /// The Bayes net over the eliminated (private) variables given the shared ones.
    pub bayes_net: factorgraph::BayesNet,
    /// Error of the robot's graph at the linearisation point.
    pub local_error: f64,
    /// LM iterations.
    pub iterations: usize,
    /// Seconds spent (optimisation and partial elimination).
    pub seconds: f64,
    /// Raw measurement numbers of the robot (what the naive approach sends).
    pub raw_floats: usize,
    /// How many of the robot's measurements the map covers: all of them, unless
    /// [`LocalOptions::held_segments`] held back the newest segments'.
    pub covered: usize,
    /// Whether measurements were held back (then the next condensation keeps the keyframes this
    /// one published, whether it holds segments back or not).
    pub held_back: bool,
    /// For a sparse map, what each factor summarises, in factor order (empty for a dense map).
    pub supports: Vec<Support>,
    /// How well the local optimum `X*` explains the robot's data: a later condensation's
    /// optimum must continue it plausibly ([`Fit::admits`]).
    pub fit: Fit,
    /// Whether the optimiser's first start (warm or cold, [`LocalOptions::warm_start`]) gave an
    /// optimum the previous condensation's fit did not admit, so the other start was solved too
    /// and the lower error kept ([`condense_after`]).
    pub retried: bool,
}

/// What one factor of a sparse map summarises: the robot keeps it to decide whether the factor
/// of a later version can stay as it is.
#[derive(Debug, Clone)]
pub struct Support {
    /// Where every variable the factor depends on was linearised: its own and the private
    /// poses eliminated into it.
    pub point: Values,
    /// How many of the robot's measurements it summarises.
    pub measurements: usize,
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

/// The local module: optimise, relinearise at the optimum, partially eliminate the private
/// variables, and package the density on the shared ones.
///
/// # Errors
/// Optimiser errors; [`factorgraph::FactorGraphError::RankDeficient`] (wrapped) if a shared
/// landmark is not determined by the robot's measurements.
pub fn condense(robot: &RobotFile, version: u64, options: &LocalOptions) -> Result<Condensation> {
    condense_after(robot, version, options, None)
}

/// [`condense`] for a robot that condensed before (`previous`, of an older part of the same
/// data). The map is linearised at the robot's optimum, except that, with
/// [`LocalOptions::relinearise`] and a sparse map, a segment whose linearisation point holds
/// ([`Relinearise::holds`]: same variables, same measurements, shape within the thresholds)
/// keeps the previous version's factor bit for bit, with the point it was linearised at
/// ([`MapFactor::point`]); a receiver carries it to the map's estimates
/// ([`ContributedMap::at_estimates`]). A new version then repeats most of the previous one,
/// and travels as a [`crate::delta::MapDelta`] of the parts that changed. With
/// [`LocalOptions::held_segments`], the map covers only the measurements up to a keyframe
/// ([`Condensation::covered`]).
///
/// The optimiser starts from the robot's initialisation, or, with [`LocalOptions::warm_start`],
/// from `previous`'s optimum. If `previous`'s [`Fit`] does not admit the optimum reached (its
/// error rose far more than the added data explain: the optimiser stopped in a wrong basin),
/// the other start is solved too and the optimum of lower error kept.
///
/// # Errors
/// As [`condense`].
pub fn condense_after(
    robot: &RobotFile,
    version: u64,
    options: &LocalOptions,
    previous: Option<&Condensation>,
) -> Result<Condensation> {
    let start = Instant::now();
    // Two starts: the initialisation (cold), and, after a previous condensation, its optimum
    // with the new part hung off it (warm). The option picks the first; the other is solved
    // too only if the previous fit does not admit the first one's optimum (a wrong basin).
    let cold = options.init.apply(robot)?;
    let warm = match previous {
        Some(p) => {
            let mut w = cold.clone();
            warm_start(&mut w, &p.optimum)?;
            Some(w)
        }
        None => None,
    };
    let (first, other) = match (options.warm_start, warm) {
        (true, Some(w)) => (w, Some(cold)),
        (_, w) => (cold, w),
    };
    let mut solved = solve_local(&first, options)?;
    let mut initialised = first;
    let mut retried = false;
    if let (Some(p), Some(other)) = (previous, other)
        && !p.fit.admits(&solved.fit)
    {
        retried = true;
        // The first start's optimum stands if the other start fails to solve.
        if let Ok(second) = solve_local(&other, options) {
            let iterations = solved.iterations + second.iterations;
            if second.fit.error < solved.fit.error {
                solved = second;
                initialised = other;
            }
            solved.iterations = iterations;
        }
    }
    let robot = &initialised;
    let LocalSolve { graph, report, iterations, fit, fixed } = solved;
    // Auto also sends the landmarks seen only from the FIX pose as measured, where smaller.
    let raw = if options.partition.keyframes == Keyframes::Auto {
        sighted_landmarks(robot)
    } else {
        BTreeSet::new()
    };
    let mut shared: Vec<SharedVariable> = robot
        .landmark_ids()
        .into_iter()
        .filter(|j| !raw.contains(j))
        .filter(|j| landmark_key(*j).map(|k| report.values.contains(k)).unwrap_or(false))
        .map(SharedVariable::Landmark)
        .collect();
    if options.partition.latest_pose
        && let Some((&last, _)) = robot.poses.iter().next_back()
        && last != robot.fix
    {
        shared.push(SharedVariable::Pose(last));
    }
    let with_keyframes = |ids: Vec<u64>| -> Vec<SharedVariable> {
        let mut s = shared.clone();
        for id in ids {
            if !s.contains(&SharedVariable::Pose(id)) {
                s.push(SharedVariable::Pose(id));
            }
        }
        s
    };
    let point = report.values.clone();
    if options.held_segments > 0 {
        return condense_closed(robot, (&graph, &fixed), point, report.values, version, options, previous)
            .map(|c| Condensation {
                local_error: report.final_error,
                iterations,
                seconds: start.elapsed().as_secs_f64(),
                fit,
                retried,
                ..c
            });
    }
    // One linearisation serves every candidate partition.
    let linear = graph.linearize(&point, &fixed)?;
    let (mut map, bayes_net, mut supports) = match options.partition.keyframes {
        Keyframes::None => condense_at(robot, &linear, &point, &shared, version, false, &raw)?,
        Keyframes::Every(n) => {
            if n == 0 {
                return Err(Slam2dError::InvalidParameter("keyframes every 0 poses".into()));
            }
            condense_at(
                robot,
                &linear,
                &point,
                &with_keyframes(Keyframes::ids(robot, n)),
                version,
                true,
                &raw,
            )?
        }
        Keyframes::Auto => {
            // With relinearisation the previous version's keyframes stay (so its segments can
            // repeat) and only the new part of the trajectory is cut.
            // So do those of a condensation that held back its open segment.
            let kept: Vec<u64> = match previous {
                Some(p)
                    if (options.relinearise.is_some() || p.held_back) && !options.partition.latest_pose =>
                {
                    kept_keyframes(robot, Some(p))
                }
                _ => Vec::new(),
            };
            if let Some(&last) = kept.last() {
                let mut ids = kept.clone();
                ids.extend(Keyframes::smallest(robot, 1000, Some(last)).0);
                condense_at(robot, &linear, &point, &with_keyframes(ids), version, true, &raw)?
            } else {
                // The model of the size picks the keyframes (it agreed with the measured sizes
                // of every candidate tried: dense, the chosen cut, every 10 … 640 poses). The
                // dense map is computed too only in a close call (within 20%), as it costs O(m³).
                let (ids, cut, dense) = Keyframes::smallest(robot, 1000, None);
                if ids.is_empty() {
                    condense_at(robot, &linear, &point, &shared, version, false, &raw)?
                } else {
                    let sparse =
                        condense_at(robot, &linear, &point, &with_keyframes(ids), version, true, &raw)?;
                    if cut < 0.8 * dense {
                        sparse
                    } else {
                        let full = condense_at(robot, &linear, &point, &shared, version, false, &raw)?;
                        if full.0.floats() <= sparse.0.floats() { full } else { sparse }
                    }
                }
            }
        }
    };
    if let (Some(r), Some(p)) = (options.relinearise, previous) {
        keep_factors(&mut map, &mut supports, p, r);
    }
    Ok(Condensation {
        map,
        point,
        optimum: report.values,
        bayes_net,
        local_error: report.final_error,
        iterations,
        seconds: start.elapsed().as_secs_f64(),
        raw_floats: robot.raw_floats(),
        covered: robot.measurements.len(),
        held_back: false,
        supports,
        fit,
        retried,
    })
}

/// The robot's graph solved from `robot`'s initial values.
struct LocalSolve {
    graph: NonlinearFactorGraph,
    report: factorgraph::OptimizationReport,
    iterations: usize,
    fit: Fit,
    fixed: BTreeSet<Key>,
}

fn solve_local(robot: &RobotFile, options: &LocalOptions) -> Result<LocalSolve> {
    let (_, values, fix) = local_graph(robot, &FactorOptions::default())?;
    let fixed: BTreeSet<Key> = [fix].into();
    let (graph, report, iterations) =
        optimize_graph(|f| Ok(local_graph(robot, f)?.0), &options.factors, values, &fixed, &options.lm)?;
    let fit = Fit::of(&graph, &report.values, &fixed, report.final_error)?;
    Ok(LocalSolve { graph, report, iterations, fit, fixed })
}

/// Starts `robot`'s poses and landmarks from `optimum`, a previous condensation's optimum of an
/// older part of the same data. A pose or landmark it lacks keeps its initial value, moved
/// rigidly with the latest earlier pose it has (its offset from that pose is kept), so that a
/// new part of the trajectory hangs off the old part's optimum. The optimiser then only has to
/// take in the new measurements, not solve the whole trajectory again from dead reckoning.
fn warm_start(robot: &mut RobotFile, optimum: &Values) -> Result<()> {
    // The rigid correction of the latest pose seen so far that the optimum has.
    let mut correction: Option<Pose2> = None;
    for (id, pose) in robot.poses.iter_mut() {
        match optimum.get::<Pose2>(pose_key(0, *id)?) {
            Ok(best) => {
                correction = Some(best.compose(&pose.inverse()));
                *pose = *best;
            }
            Err(_) => {
                if let Some(c) = correction {
                    *pose = c.compose(pose);
                }
            }
        }
    }
    for (j, point) in robot.landmarks.iter_mut() {
        match optimum.get::<Point2>(landmark_key(*j)?) {
            Ok(best) => *point = *best,
            Err(_) => {
                if let Some(c) = correction {
                    *point = c.transform_from(point);
                }
            }
        }
    }
    Ok(())
}

/// The keyframes a new condensation keeps from `previous`: those of its map (the segments it
/// held back are cut anew) still in `robot`.
fn kept_keyframes(robot: &RobotFile, previous: Option<&Condensation>) -> Vec<u64> {
    previous.map_or_else(Vec::new, |p| {
        pose_variables(&p.map).into_iter().filter(|id| robot.poses.contains_key(id)).collect()
    })
}

/// The pose variables of `map`, in id order.
fn pose_variables(map: &ContributedMap) -> Vec<u64> {
    let mut ids: Vec<u64> = map
        .variables
        .iter()
        .filter_map(|v| if let SharedVariable::Pose(id) = v { Some(*id) } else { None })
        .collect();
    ids.sort_unstable();
    ids
}

/// The keyframes of a condensation of `robot` holding back segments
/// ([`LocalOptions::held_segments`] > 0) after `previous`, and the last keyframe its map covers
/// (`None`: none yet). They depend on the structure of the data only, not on its values.
fn closed_keyframes(
    robot: &RobotFile,
    options: &LocalOptions,
    previous: Option<&Condensation>,
) -> Result<(Vec<u64>, Option<u64>)> {
    if options.partition.latest_pose {
        return Err(Slam2dError::InvalidParameter(
            "held segments and sharing the latest pose exclude each other: the latest pose is held back"
                .into(),
        ));
    }
    // The keyframes published before stay; those of the segments held back are cut anew with
    // what the robot knows now, but a version never ends before the one it follows.
    let mut keyframes = kept_keyframes(robot, previous);
    let published = keyframes.last().copied();
    match options.partition.keyframes {
        Keyframes::None => {
            return Err(Slam2dError::InvalidParameter(
                "holding back segments needs keyframes (every n poses, or auto)".into(),
            ));
        }
        Keyframes::Every(0) => return Err(Slam2dError::InvalidParameter("keyframes every 0 poses".into())),
        Keyframes::Every(n) => keyframes = Keyframes::ids(robot, n),
        Keyframes::Auto => {
            keyframes.extend(Keyframes::smallest(robot, 1000, keyframes.iter().max().copied()).0)
        }
    }
    keyframes.sort_unstable();
    keyframes.dedup();
    keyframes.retain(|id| *id != robot.fix);
    let last = keyframes.len().checked_sub(options.held_segments).map(|i| keyframes[i]).max(published);
    Ok((keyframes, last))
}

/// Whether a map that covers the poses up to keyframe `last` covers `m` (all its poses are at
/// or before `last`; nothing when `last` is `None`).
fn ends_by(m: &RobotMeasurement, last: Option<u64>) -> bool {
    m.poses().all(|i| Some(i) <= last)
}

/// How many of `robot`'s measurements [`condense_after`] would cover ([`Condensation::covered`]),
/// without optimising: all of them, unless [`LocalOptions::held_segments`] holds the newest
/// segments back. The keyframes depend on the structure of the data only, so a robot can tell
/// cheaply whether a new condensation would publish anything new (one that covers what the last
/// version covered repeats it).
///
/// # Errors
/// The option errors of [`condense_after`] (holding back segments without keyframes, or with
/// the latest pose shared).
pub fn coverage(robot: &RobotFile, options: &LocalOptions, previous: Option<&Condensation>) -> Result<usize> {
    if options.held_segments == 0 {
        return Ok(robot.measurements.len());
    }
    let (_, last) = closed_keyframes(robot, options, previous)?;
    Ok(robot.measurements.iter().filter(|m| ends_by(m, last)).count())
}

/// [`condense_after`] holding back the newest segments: the keyframes (the previous ones, plus a
/// cut of the poses after them), then the density of the measurements up to the keyframe that
/// ends the last segment not held back ([`LocalOptions::held_segments`]), from the robot's
/// `graph` (with its fixed keys) linearised at `point`: only the measurements covered are
/// linearised. Its timing fields are left to the caller; with no keyframe yet, the map is empty
/// and covers nothing.
fn condense_closed(
    robot: &RobotFile,
    (graph, fixed): (&NonlinearFactorGraph, &BTreeSet<Key>),
    point: Values,
    optimum: Values,
    version: u64,
    options: &LocalOptions,
    previous: Option<&Condensation>,
) -> Result<Condensation> {
    let (keyframes, last) = closed_keyframes(robot, options, previous)?;
    let closed = robot.with_measurements(
        &robot.poses.keys().copied().filter(|id| Some(*id) <= last).collect(),
        robot.measurements.iter().filter(|m| ends_by(m, last)).cloned().collect(),
    );
    let seen = closed.landmark_ids();
    let keys: BTreeSet<Key> = closed
        .poses
        .keys()
        .map(|i| pose_key(0, *i))
        .chain(seen.iter().map(|j| landmark_key(*j)))
        .collect::<Result<_>>()?;
    let restrict = |values: &Values| {
        let mut out = Values::new();
        for (k, v) in values.iter().filter(|(k, _)| keys.contains(k)) {
            out.insert_boxed(k, v.clone_boxed());
        }
        out
    };
    let point = restrict(&point);
    let covered = closed.measurements.len();
    let mut condensation = Condensation {
        map: ContributedMap {
            robot: robot.name.clone(),
            version,
            variables: vec![],
            estimates: vec![],
            factors: vec![],
            sightings: vec![],
            origin: None,
        },
        point,
        optimum,
        bayes_net: factorgraph::BayesNet::default(),
        local_error: 0.0,
        iterations: 0,
        seconds: 0.0,
        raw_floats: robot.raw_floats(),
        covered,
        held_back: covered < robot.measurements.len(),
        supports: Vec::new(),
        fit: Fit { error: 0.0, dof: 0 },
        retried: false,
    };
    if last.is_none() || covered == 0 {
        return Ok(condensation);
    }
    let mut part = GaussianFactorGraph::new();
    for f in graph.factors().iter().filter(|f| f.keys().iter().all(|k| keys.contains(k))) {
        if let Some(l) = f.linearize(&condensation.point, fixed)? {
            part.add(l);
        }
    }
    let raw = sighted_landmarks(&closed);
    let mut shared: Vec<SharedVariable> =
        seen.iter().filter(|j| !raw.contains(j)).map(|j| SharedVariable::Landmark(*j)).collect();
    shared.extend(keyframes.iter().filter(|id| Some(**id) <= last).map(|id| SharedVariable::Pose(*id)));
    let (mut map, bayes_net, mut supports) =
        condense_at(&closed, &part, &condensation.point, &shared, version, true, &raw)?;
    if let (Some(r), Some(p)) = (options.relinearise, previous) {
        keep_factors(&mut map, &mut supports, p, r);
    }
    condensation.map = map;
    condensation.bayes_net = bayes_net;
    condensation.supports = supports;
    Ok(condensation)
}

/// Keeps, in place of a new factor, the previous version's factor of the same segment (same
/// variables, same measurements) while the segment's linearisation point holds
/// ([`Relinearise::holds`]): the old factor stays bit for bit, with the point it was linearised
/// at ([`MapFactor::point`]), and so does its support.
fn keep_factors(map: &mut ContributedMap, supports: &mut [Support], previous: &Condensation, r: Relinearise) {
    let old = &previous.map;
    if previous.supports.len() != old.factors.len() || supports.len() != map.factors.len() {
        return;
    }
    let mut by_variables: BTreeMap<Vec<SharedVariable>, Vec<usize>> = BTreeMap::new();
    for (k, f) in old.factors.iter().enumerate() {
        by_variables.entry(f.variables.iter().map(|&i| old.variables[i]).collect()).or_default().push(k);
    }
    for (f, support) in map.factors.iter_mut().zip(supports.iter_mut()) {
        let vars: Vec<SharedVariable> = f.variables.iter().map(|&i| map.variables[i]).collect();
        let Some(candidates) = by_variables.get(&vars) else { continue };
        let same = candidates.iter().copied().find(|&k| {
            let (of, os) = (&old.factors[k], &previous.supports[k]);
            of.free == f.free
                && os.measurements == support.measurements
                && r.holds(&os.point, &support.point, f.free)
        });
        if let Some(k) = same {
            let of = &old.factors[k];
            *f = MapFactor {
                variables: f.variables.clone(),
                point: Some(of.linearised_at(old)),
                ..of.clone()
            };
            *support = previous.supports[k].clone();
        }
    }
}

fn shared_key(v: &SharedVariable) -> Result<Key> {
    match v {
        SharedVariable::Landmark(j) => landmark_key(*j),
        SharedVariable::Pose(i) => pose_key(0, *i),
    }
}

/// Takes the robot's graph linearised at `point`, partially eliminates every variable not in
/// `shared`, and packages the remaining density: one dense factor per connected component, or,
/// `sparse`, one dense factor per connected part of the private variables (a segment between
/// keyframes, over its boundary keyframes and the landmarks it saw) plus the measurements
/// between kept variables as they are, each with its [`Support`]. Also returns the Bayes net
/// over the eliminated variables, which gives them from the shared ones.
#[allow(clippy::too_many_arguments)]
fn condense_at(
    robot: &RobotFile,
    linear: &GaussianFactorGraph,
    point: &Values,
    shared: &[SharedVariable],
    version: u64,
    sparse: bool,
    raw: &BTreeSet<u64>,
) -> Result<(ContributedMap, factorgraph::BayesNet, Vec<Support>)> {
    let shared_keys: Vec<Key> = shared.iter().map(shared_key).collect::<Result<_>>()?;
    let shared_set: BTreeSet<Key> = shared_keys.iter().copied().collect();
    // Landmarks sent as their sightings leave the density (their factors touch nothing else:
    // the FIX pose is held).
    let filtered;
    let linear = if raw.is_empty() {
        linear
    } else {
        let raw_keys: BTreeSet<Key> = raw.iter().map(|j| landmark_key(*j)).collect::<Result<_>>()?;
        let mut g = GaussianFactorGraph::new();
        for f in linear.factors() {
            if !f.keys().iter().any(|k| raw_keys.contains(k)) {
                g.add(f.clone());
            }
        }
        filtered = g;
        &filtered
    };
    let (sightings, origin) = sightings_of(robot, point, raw)?;
    let dims = linear.dims()?;
    let private: Vec<Key> = dims.keys().copied().filter(|k| !shared_set.contains(k)).collect();
    let index_of: BTreeMap<Key, usize> = shared_keys.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let (factors, net, supports) = if sparse {
        sparse_factors(linear, &private, &index_of, point)?
    } else {
        let (net, rest) = eliminate_partial(linear, &private)?;
        (dense_components(rest, &shared_keys, &index_of)?, net, Vec::new())
    };
    let map = ContributedMap {
        robot: robot.name.clone(),
        version,
        variables: shared.to_vec(),
        estimates: shared_estimates(&shared_keys, shared, point)?,
        factors,
        sightings,
        origin,
    };
    Ok((map, net, supports))
}

/// The sparse density: each connected part of the `private` variables (linked by factors)
/// eliminated on its own into one dense factor over the shared variables it touches, and every
/// factor between shared variables only kept as it is; with their supports. A part is free
/// unless it holds a unary factor: in a robot's own graph only a measurement from the held
/// `FIX` pose or a prior gives one.
#[allow(clippy::type_complexity)]
fn sparse_factors(
    linear: &GaussianFactorGraph,
    private: &[Key],
    index_of: &BTreeMap<Key, usize>,
    point: &Values,
) -> Result<(Vec<MapFactor>, factorgraph::BayesNet, Vec<Support>)> {
    let slot: BTreeMap<Key, usize> = private.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let root = linked_roots(linear.factors(), &slot);
    let support_point = |keys: &BTreeSet<Key>| -> Result<Values> {
        let mut out = Values::new();
        for k in keys {
            out.insert_boxed(*k, point.get_dyn(*k)?.clone_boxed());
        }
        Ok(out)
    };
    let mut parts: BTreeMap<usize, (GaussianFactorGraph, bool)> = BTreeMap::new();
    let mut factors = Vec::new();
    let mut supports = Vec::new();
    for f in linear.factors() {
        match f.keys().iter().find_map(|k| slot.get(k).copied()) {
            Some(i) => {
                let part = parts.entry(root[i]).or_insert_with(|| (GaussianFactorGraph::new(), true));
                part.0.add(f.clone());
                part.1 &= f.keys().len() > 1;
            }
            None => {
                factors.push(MapFactor {
                    variables: f.keys().iter().map(|k| index_of[k]).collect(),
                    r: row_major(f.matrix()),
                    d: f.rhs().to_vec(),
                    free: f.keys().len() > 1,
                    point: None,
                });
                supports.push(Support {
                    point: support_point(&f.keys().iter().copied().collect())?,
                    measurements: 1,
                });
            }
        }
    }
    let mut net = factorgraph::BayesNet::default();
    for (graph, free) in parts.into_values() {
        let keys: BTreeSet<Key> = graph.factors().iter().flat_map(|f| f.keys().iter().copied()).collect();
        let eliminated: Vec<Key> = keys.iter().copied().filter(|k| slot.contains_key(k)).collect();
        let (part_net, rest) = eliminate_partial(&graph, &eliminated)?;
        net.append(part_net);
        let mut columns: Vec<Key> = rest.dims()?.into_keys().collect();
        if columns.is_empty() {
            continue;
        }
        columns.sort_by_key(|k| index_of[k]);
        let (r, d) = combined(&rest, &columns)?;
        factors.push(MapFactor {
            variables: columns.iter().map(|k| index_of[k]).collect(),
            r,
            d,
            free,
            point: None,
        });
        supports.push(Support { point: support_point(&keys)?, measurements: graph.factors().len() });
    }
    Ok((factors, net, supports))
}

/// The factors of `graph` as one upper-trapezoidal factor over `columns` (all its keys), by a
/// QR factorisation of their stacked rows, as row-major `R` and `d`. Unlike
/// [`GaussianFactorGraph::to_dense_factor`] it accepts a rank-deficient density (a free
/// segment's is, along the rigid motions of its variables).
fn combined(graph: &GaussianFactorGraph, columns: &[Key]) -> Result<(Vec<f64>, Vec<f64>)> {
    let dims = graph.dims()?;
    let mut offset = BTreeMap::new();
    let mut cols = 0;
    for k in columns {
        offset.insert(*k, cols);
        cols += dims[k];
    }
    // [A | b]: the last column of R holds Qᵀb.
    let rows: usize = graph.factors().iter().map(|f| f.rows()).sum();
    let mut aug = Mat::<f64>::zeros(rows, cols + 1);
    let mut row = 0;
    for f in graph.factors() {
        for (i, k) in f.keys().iter().enumerate() {
            aug.as_mut().get_mut(row..row + f.rows(), offset[k]..offset[k] + dims[k]).copy_from(f.block(i));
        }
        for (r, v) in f.rhs().iter().enumerate() {
            aug[(row + r, cols)] = *v;
        }
        row += f.rows();
    }
    let r = aug.qr().thin_R().to_owned();
    let kept = rows.min(cols);
    Ok((
        (0..kept)
            .flat_map(|i| (0..cols).map(move |j| (i, j)))
            .map(|(i, j)| if j < i { 0.0 } else { r[(i, j)] })
            .collect(),
        (0..kept).map(|i| r[(i, cols)]).collect(),
    ))
}

/// Union-find over the items of `index` (numbered `0..index.len()`) linked by sharing a
/// factor: each item's root, the same for every item of a connected part.
fn linked_roots(factors: &[factorgraph::JacobianFactor], index: &BTreeMap<Key, usize>) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..index.len()).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    for f in factors {
        let ids: Vec<usize> = f.keys().iter().filter_map(|k| index.get(k).copied()).collect();
        for w in ids.windows(2) {
            let (a, b) = (find(&mut parent, w[0]), find(&mut parent, w[1]));
            parent[a.max(b)] = a.min(b);
        }
    }
    (0..parent.len()).map(|i| find(&mut parent, i)).collect()
}

/// A matrix's entries, row by row.
fn row_major(a: faer::MatRef<'_, f64>) -> Vec<f64> {
    (0..a.nrows()).flat_map(|i| (0..a.ncols()).map(move |j| a[(i, j)])).collect()
}

/// One dense factor per connected component of what elimination left: the density is block
/// diagonal across components (e.g. a stationary robot's independent sightings), and densifying
/// across them would only add zeros.
fn dense_components(
    rest: GaussianFactorGraph,
    shared_keys: &[Key],
    index_of: &BTreeMap<Key, usize>,
) -> Result<Vec<MapFactor>> {
    let root = linked_roots(rest.factors(), index_of);
    let mut components: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (i, r) in root.iter().enumerate() {
        components.entry(*r).or_default().push(i);
    }
    let mut by_component: BTreeMap<usize, GaussianFactorGraph> = BTreeMap::new();
    for f in rest.into_factors() {
        let Some(first) = f.keys().iter().find_map(|k| index_of.get(k).copied()) else { continue };
        by_component.entry(root[first]).or_default().add(f);
    }
    let mut factors = Vec::with_capacity(components.len());
    for (root, members) in &components {
        let keys: Vec<Key> = members.iter().map(|&i| shared_keys[i]).collect();
        let Some(graph) = by_component.get(root) else {
            return Err(factorgraph::FactorGraphError::RankDeficient { near: keys[0] }.into());
        };
        let dense = graph.to_dense_factor(&keys)?;
        factors.push(MapFactor {
            variables: members.clone(),
            r: row_major(dense.r.as_ref()),
            d: dense.d,
            free: false,
            point: None,
        });
    }
    Ok(factors)
}

/// Landmarks worth sending as measured: seen only from the robot's `FIX` pose, by sightings
/// smaller in all (5 numbers a `BR`, 6 an `EDGE_SE2_XY`) than the 9 numbers of a lone landmark's
/// density (id, estimate, 3 of `R`, 2 of `d`, its column).
fn sighted_landmarks(robot: &RobotFile) -> BTreeSet<u64> {
    let mut size: BTreeMap<u64, Option<usize>> = BTreeMap::new();
    for m in &robot.measurements {
        let Some(j) = m.landmark() else { continue };
        let entry = size.entry(j).or_insert(Some(0));
        *entry = match (Sighting::of(m, robot.fix), *entry) {
            (Some(s), Some(n)) => Some(n + s.floats()),
            _ => None,
        };
    }
    size.into_iter().filter_map(|(j, n)| n.filter(|n| *n < 9).map(|_| j)).collect()
}

/// The sightings of the landmarks in `raw`, and the `FIX` pose they were taken from.
#[allow(clippy::type_complexity)]
fn sightings_of(
    robot: &RobotFile,
    point: &Values,
    raw: &BTreeSet<u64>,
) -> Result<(Vec<Sighting>, Option<(u64, [f64; 3])>)> {
    if raw.is_empty() {
        return Ok((Vec::new(), None));
    }
    let sightings: Vec<Sighting> = robot
        .measurements
        .iter()
        .filter_map(|m| Sighting::of(m, robot.fix))
        .filter(|s| raw.contains(&s.landmark()))
        .collect();
    let fix = match point.get::<Pose2>(pose_key(0, robot.fix)?) {
        Ok(x) => *x,
        Err(_) => robot.poses.get(&robot.fix).copied().unwrap_or_else(Pose2::identity),
    };
    Ok((sightings, Some((robot.fix, fix.coords()))))
}

/// The linearisation point of the shared variables, as a map stores it.
fn shared_estimates(keys: &[Key], shared: &[SharedVariable], point: &Values) -> Result<Vec<Vec<f64>>> {
    Ok(keys
        .iter()
        .zip(shared)
        .map(|(k, v)| match v {
            SharedVariable::Landmark(_) => point.get::<Point2>(*k).map(|p| vec![p.x, p.y]),
            SharedVariable::Pose(_) => point.get::<Pose2>(*k).map(|p| p.coords().to_vec()),
        })
        .collect::<factorgraph::Result<Vec<_>>>()?)
}

/// Relinearisation with global feedback: re-condenses the robot's own measurements at a better
/// linearisation point taken from a global map. Its landmarks are the global landmarks seen
/// through its base frame (`T^r ⊕ l_j`); its poses (and other private variables) follow from
/// back-substituting the Bayes net of the previous condensation with the landmarks' change. The
/// result is still the density of the robot's own measurements only, a new version that
/// replaces the old one. Merged by [`merge_step`] from `global`, the maps give one Gauss-Newton
/// step of the whole team's problem through the Schur complement; iterated, the merged map
/// converges to the centralized optimum.
///
/// # Errors
/// [`Slam2dError::InvalidParameter`] if `global` has no base frame for this robot; factor-graph
/// errors.
pub fn recondense(
    robot: &RobotFile,
    previous: &Condensation,
    global: &GlobalMap,
    version: u64,
    options: &LocalOptions,
) -> Result<Condensation> {
    let start = Instant::now();
    let base = global.bases.get(&robot.name).ok_or_else(|| {
        Slam2dError::InvalidParameter(format!("the global map has no base frame for {}", robot.name))
    })?;
    let to_local = base.inverse();
    let mut delta = factorgraph::VectorValues::new();
    for v in &previous.map.variables {
        let k = shared_key(v)?;
        let d = match v {
            SharedVariable::Landmark(j) => match global.landmarks.get(j) {
                Some(g) => {
                    let old: &Point2 = previous.point.get(k)?;
                    let new = to_local.transform_from(g);
                    vec![new.x - old.x, new.y - old.y]
                }
                None => vec![0.0; 2],
            },
            SharedVariable::Pose(_) => vec![0.0; 3],
        };
        delta.insert(k, d);
    }
    let full = previous.bayes_net.back_substitute_given(delta)?;
    let start_point = previous.point.retract(&full)?;
    let (graph, _, fix) = local_graph(robot, &options.factors)?;
    let fixed: BTreeSet<Key> = [fix].into();
    // With its landmarks held at the team's estimate, the robot's poses (keyframes too: the
    // global map does not carry them) are solved exactly, not just stepped: the fixed point is
    // the same, and the state is then one the merge's Gauss-Newton step can start from.
    let mut held = fixed.clone();
    for v in &previous.map.variables {
        if let SharedVariable::Landmark(_) = v {
            held.insert(shared_key(v)?);
        }
    }
    // Sightings travel as measured, whatever the linearisation point.
    let raw: BTreeSet<u64> = previous.map.sightings.iter().map(Sighting::landmark).collect();
    for j in &raw {
        held.insert(landmark_key(*j)?);
    }
    let point =
        LevenbergMarquardt::new(options.lm.clone()).optimize_with_fixed(&graph, start_point, &held)?.values;
    let (map, bayes_net, supports) = condense_at(
        robot,
        &graph.linearize(&point, &fixed)?,
        &point,
        &previous.map.variables,
        version,
        options.partition.keyframes != Keyframes::None
            && previous.map.variables.iter().any(|v| matches!(v, SharedVariable::Pose(_))),
        &raw,
    )?;
    Ok(Condensation {
        map,
        local_error: graph.error(&point)?,
        point,
        optimum: previous.optimum.clone(),
        bayes_net,
        iterations: 0,
        seconds: start.elapsed().as_secs_f64(),
        raw_floats: robot.raw_floats(),
        covered: robot.measurements.len(),
        held_back: false,
        supports,
        fit: previous.fit,
        retried: false,
    })
}

/// The frame-of-reference constraint `T^r ⊕ l_j − l^r_j = 0` (paper, eq. 4).
#[derive(Debug, Clone)]
pub struct FrameConstraint {
    keys: [Key; 3],
}

impl FrameConstraint {
    /// Over `[T^r, l_j, l^r_j]`.
    pub fn new(base: Key, global: Key, local: Key) -> Self {
        FrameConstraint { keys: [base, global, local] }
    }
}

impl Constraint for FrameConstraint {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn dim(&self) -> usize {
        2
    }
    fn evaluate(
        &self,
        values: &Values,
        jacobians: bool,
    ) -> factorgraph::Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let t: &Pose2 = values.get(self.keys[0])?;
        let l: &Point2 = values.get(self.keys[1])?;
        let lr: &Point2 = values.get(self.keys[2])?;
        let (p, jt, jl) = frame_transform(t, l);
        let c = p - lr;
        let jac = if jacobians {
            vec![
                DMatrix::from_column_slice(2, 3, jt.as_slice()),
                DMatrix::from_column_slice(2, 2, jl.as_slice()),
                -DMatrix::identity(2, 2),
            ]
        } else {
            vec![]
        };
        Ok((DVector::from_column_slice(c.as_slice()), jac))
    }
}

/// Settings of the global module.
#[derive(Debug, Clone, PartialEq)]
pub struct MergeOptions {
    /// The robot whose frame the map is expressed in (default: first by name among the maps).
    pub anchor: Option<String>,
    /// The robot whose local frame `shared.g2o` is written in (the scenario's first robot by
    /// name). If its map is not among those merged, the shared factors cannot be placed and are
    /// left out.
    pub shared_frame: Option<String>,
    /// SQP settings (backend: direct elimination by default).
    pub sqp: SqpParams,
    /// Compute each landmark's marginal covariance (skipped above this many landmarks, as the
    /// joint covariance is dense).
    pub covariance_limit: usize,
    /// Reject wrong inter-robot associations: after each merge, every robot's copy of the two
    /// landmarks worst explained ([`CopyTest::d2`]) is tried released; the one whose release
    /// lowers the objective `χ²` most is released if that drop exceeds this threshold, and so on
    /// until no release passes (default `None`: every association is kept, the paper's method). The
    /// drop of a right association is about χ²(2); see [`association_threshold`]. The kept
    /// associations stay hard constraints.
    pub reject_associations: Option<f64>,
}

impl Default for MergeOptions {
    fn default() -> Self {
        MergeOptions {
            anchor: None,
            shared_frame: None,
            sqp: SqpParams::default(),
            covariance_limit: 600,
            reject_associations: None,
        }
    }
}

/// The χ²(2) quantile with false-alarm probability `p`: `−2 ln p` (for `p = 1e-6`, 27.6).
pub fn association_threshold(p: f64) -> f64 {
    -2.0 * p.ln()
}

/// How well the merged map explains one robot's copy of a landmark.
#[derive(Debug, Clone, PartialEq)]
pub struct CopyTest {
    /// The robot.
    pub robot: String,
    /// The landmark.
    pub landmark: u64,
    /// `eᵀ Σ⁻¹ e`, with `e = T^r ⊕ l_j − l̂^r_j` the merged landmark seen in the robot's frame
    /// minus the robot's own estimate, and `Σ` the marginal covariance of that estimate in the
    /// robot's contributed map: about χ²(2) for a right association, large for a wrong one.
    /// The screen that picks which copies to try.
    pub d2: f64,
    /// For a released copy, how much the merge's objective `χ²` dropped when it was released
    /// (about χ²(2) for a right association); 0 for a copy that was only tested.
    pub drop: f64,
}

impl MergeOptions {
    /// Sets the QP backend.
    pub fn with_backend(mut self, b: QpBackend) -> Self {
        self.sqp.backend = b;
        self
    }
}

/// A merged global map.
#[derive(Debug, Clone)]
pub struct MergeResult {
    /// Landmarks and base frames, in the anchor's frame.
    pub map: GlobalMap,
    /// Marginal covariance of each landmark (empty above [`MergeOptions::covariance_limit`]).
    pub covariances: BTreeMap<u64, Matrix2<f64>>,
    /// The maps merged: (robot, version).
    pub merged: Vec<(String, u64)>,
    /// Robots left out because they share fewer than two landmarks with the rest.
    pub excluded: Vec<String>,
    /// Whether `shared.g2o`'s factors were used.
    pub used_shared: bool,
    /// The SQP report.
    pub report: SqpReport,
    /// Seconds spent.
    pub seconds: f64,
    /// Robot copies released as wrong associations, in the order they were found, with their
    /// statistic when released (empty unless [`MergeOptions::reject_associations`]).
    pub rejected: Vec<CopyTest>,
    /// Merges solved: 1 without rejection; with it, every trial, and a last one for the
    /// covariances.
    pub merges: usize,
}

/// What both formulations of the global module share: the newest map per robot, the anchors,
/// the base-frame initialisation and the initial global landmarks.
struct MergePlan<'a> {
    robots: Vec<&'a ContributedMap>,
    out_anchor: usize,
    solve_anchor: usize,
    use_shared: bool,
    frames: BaseFrames,
    landmarks: BTreeMap<u64, Point2>,
}

impl<'a> MergePlan<'a> {
    fn new(maps: &'a [ContributedMap], shared: Option<&SharedFile>, options: &MergeOptions) -> Result<Self> {
        let mut newest: BTreeMap<String, &ContributedMap> = BTreeMap::new();
        for m in maps {
            m.validate()?;
            if newest.get(&m.robot).is_none_or(|old| old.version < m.version) {
                newest.insert(m.robot.clone(), m);
            }
        }
        if newest.is_empty() {
            return Err(Slam2dError::InvalidParameter("no contributed maps to merge".into()));
        }
        if newest.len() > 255 {
            return Err(Slam2dError::InvalidParameter("at most 255 robots can be merged".into()));
        }
        let robots: Vec<&ContributedMap> = newest.values().copied().collect();
        let index_of = |name: &str| robots.iter().position(|m| m.robot == name);
        let out_anchor = match &options.anchor {
            Some(a) => index_of(a).ok_or_else(|| Slam2dError::UnknownRobot(a.clone()))?,
            None => 0,
        };
        let shared_robot = options.shared_frame.as_deref().and_then(index_of);
        let use_shared = shared.is_some() && shared_robot.is_some();
        let solve_anchor = if use_shared { shared_robot.unwrap_or(out_anchor) } else { out_anchor };
        let local: Vec<BTreeMap<u64, Point2>> = robots
            .iter()
            .map(|m| {
                m.landmark_ids().into_iter().filter_map(|j| m.landmark_estimate(j).map(|p| (j, p))).collect()
            })
            .collect();
        let frames = if options.reject_associations.is_some() {
            initialise_base_frames_robust(&local, solve_anchor)
        } else {
            initialise_base_frames(&local, solve_anchor)
        };
        let mut landmarks = frames.landmarks.clone();
        if use_shared && let Some(s) = shared {
            initialise_shared_points(s, &mut landmarks);
        }
        Ok(MergePlan { robots, out_anchor, solve_anchor, use_shared, frames, landmarks })
    }

    /// Overwrites the initial base frames and global landmarks with those of `from` (a global map
    /// in the output anchor's frame) where it has them, expressed in the solve anchor's frame.
    fn insert_start(&self, values: &mut Values, from: &GlobalMap) -> Result<()> {
        let solve_robot = &self.robots[self.solve_anchor].robot;
        let Some(anchor_base) = from.bases.get(solve_robot) else {
            return Err(Slam2dError::InvalidParameter(format!(
                "the starting global map has no base frame for the anchor {solve_robot}"
            )));
        };
        let to_solve = anchor_base.inverse();
        for &r in &self.frames.order {
            let key = base_key(Self::label(r)?);
            if let Some(b) = from.bases.get(&self.robots[r].robot)
                && values.contains(key)
            {
                // Values hold the paper's T^r (global to local): the inverse of a base.
                values.insert(key, to_solve.compose(b).inverse());
            }
        }
        for (j, p) in &from.landmarks {
            let key = landmark_key(*j)?;
            if values.contains(key) {
                values.insert(key, to_solve.transform_from(p));
            }
        }
        Ok(())
    }

    /// Robot `r`'s label in the global graph's keys.
    fn label(r: usize) -> Result<u8> {
        u8::try_from(r + 1).map_err(|_| Slam2dError::InvalidParameter("too many robots".into()))
    }

    /// Initial values of the global landmarks among `used`.
    fn insert_landmarks(&self, values: &mut Values, used: &BTreeSet<Key>) -> Result<()> {
        for (j, p) in &self.landmarks {
            let k = landmark_key(*j)?;
            if used.contains(&k) {
                values.insert(k, *p);
            }
        }
        Ok(())
    }

    /// The solution as a map in the output anchor's frame, and the transform that took it there.
    fn global_map(&self, values: &Values) -> Result<(GlobalMap, Pose2)> {
        let base_of = |r: usize| -> Option<Pose2> {
            let label = Self::label(r).ok()?;
            values.get::<Pose2>(base_key(label)).ok().map(|t| t.inverse())
        };
        let to_out = base_of(self.out_anchor)
            .ok_or_else(|| {
                Slam2dError::InvalidParameter(format!(
                    "anchor {} could not be placed",
                    self.robots[self.out_anchor].robot
                ))
            })?
            .inverse();
        let mut map = GlobalMap::default();
        for &r in &self.frames.order {
            if let Some(b) = base_of(r) {
                map.bases.insert(self.robots[r].robot.clone(), to_out.compose(&b));
            }
        }
        for j in self.landmarks.keys() {
            if let Ok(p) = values.get::<Point2>(landmark_key(*j)?) {
                map.landmarks.insert(*j, to_out.transform_from(p));
            }
        }
        Ok((map, to_out))
    }
}

fn base_key(label: u8) -> Key {
    Key::labeled('t', label, 0)
}

/// The global module: merges contributed maps (the newest version per robot) into a global map.
///
/// # Errors
/// [`Slam2dError::InvalidParameter`] for no maps or an inconsistent map, [`Slam2dError::UnknownRobot`]
/// for an anchor without a map; SQP errors.
pub fn merge(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
) -> Result<MergeResult> {
    let start = Instant::now();
    let Some(threshold) = options.reject_associations else {
        let (mut result, _) =
            merge_releasing(maps, shared, options, &BTreeSet::new(), None, true, Solve::Converge)?;
        result.seconds = start.elapsed().as_secs_f64();
        return Ok(result);
    };
    let mut released: BTreeSet<(String, u64)> = BTreeSet::new();
    let mut rejected = Vec::new();
    // The marginals depend on the maps only: once, for every trial merge.
    let marginals: Marginals = maps
        .iter()
        .map(|m| Ok(((m.robot.clone(), m.version), landmark_marginals(m)?)))
        .collect::<Result<_>>()?;
    let (mut current, mut tests) =
        merge_releasing(maps, shared, options, &released, Some(&marginals), false, Solve::Converge)?;
    let mut merges = 1;
    loop {
        // Each robot keeps at least three associations, so its base frame stays determined.
        let mut kept: BTreeMap<&str, usize> = BTreeMap::new();
        for t in &tests {
            *kept.entry(t.robot.as_str()).or_default() += 1;
        }
        let mut screened: Vec<&CopyTest> = tests.iter().collect();
        screened.sort_by(|a, b| b.d2.total_cmp(&a.d2));
        let suspects: BTreeSet<u64> =
            screened.iter().take(ASSOCIATION_CANDIDATES).map(|t| t.landmark).collect();
        // The screen (d²) can blame a precise right copy that an imprecise wrong one bent, so
        // every copy of a suspect landmark is tried; the decision is the exact drop of the
        // objective when a copy is released.
        let candidates: Vec<&CopyTest> =
            tests.iter().filter(|t| suspects.contains(&t.landmark) && kept[t.robot.as_str()] > 3).collect();
        let mut best: Option<(f64, CopyTest, MergeResult, Vec<CopyTest>)> = None;
        for c in candidates {
            let mut trial = released.clone();
            trial.insert((c.robot.clone(), c.landmark));
            let (result, trial_tests) =
                merge_releasing(maps, shared, options, &trial, Some(&marginals), false, Solve::Converge)?;
            merges += 1;
            let drop = current.report.objective - result.report.objective;
            if best.as_ref().is_none_or(|b| drop > b.0) {
                best = Some((drop, CopyTest { drop, ..c.clone() }, result, trial_tests));
            }
        }
        match best {
            Some((drop, copy, result, trial_tests)) if drop > threshold => {
                released.insert((copy.robot.clone(), copy.landmark));
                rejected.push(copy);
                current = result;
                tests = trial_tests;
            }
            _ => {
                // Covariances were skipped in the trials; the final merge computes them.
                (current, _) =
                    merge_releasing(maps, shared, options, &released, None, true, Solve::Converge)?;
                current.rejected = rejected;
                current.merges = merges + 1;
                current.seconds = start.elapsed().as_secs_f64();
                return Ok(current);
            }
        }
    }
}

/// One Gauss-Newton step of the global module from the global map `from`: the merge's QP with
/// the contributed maps and the frame-of-reference constraints linearised at `from` (base frames
/// and landmarks; each robot's copies at its map's estimates), taken in full. `from` is in the
/// output anchor's frame and must place the anchor; robots or landmarks it lacks start where
/// [`merge`] would start them. Copies released as wrong associations stay released
/// (`released`: robot and landmark).
///
/// This is the merge that relinearisation with global feedback needs: when every map was
/// re-condensed at `from` ([`recondense`]), the step is exactly one Gauss-Newton step of the
/// whole team's problem (the Schur complement of its linearisation at `from`), and rounds of it
/// converge as centralized Gauss-Newton does. A merge to convergence ([`merge`]) instead finds the
/// minimum of the linearised maps under the exact (nonlinear) constraints, which mixes orders and
/// converges, as rounds, only linearly (measured on hallway: a factor 0.4 a round against 0.003 for
/// the step).
///
/// # Errors
/// As [`merge`]; [`Slam2dError::InvalidParameter`] if `from` has no base frame for the anchor.
pub fn merge_step(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    from: &GlobalMap,
    released: &BTreeSet<(String, u64)>,
) -> Result<MergeResult> {
    let start = Instant::now();
    let (mut result, _) =
        merge_releasing(maps, shared, options, released, None, true, Solve::StepFrom(from))?;
    result.seconds = start.elapsed().as_secs_f64();
    Ok(result)
}

/// How [`merge_releasing`] solves its problem.
#[derive(Clone, Copy)]
enum Solve<'a> {
    /// SQP to convergence from the initial base frames.
    Converge,
    /// One full Gauss-Newton step from this global map.
    StepFrom(&'a GlobalMap),
}

/// Landmarks (those with the largest screening statistics) whose copies are tried before each
/// release.
const ASSOCIATION_CANDIDATES: usize = 2;

/// Marginal covariance of each landmark estimate of a contributed map, in the robot's frame:
/// the inverse of the information `RᵀR` of the factor (connected component) that holds it.
/// Landmarks carried as [`ContributedMap::sightings`] have none (association tests skip them).
///
/// # Errors
/// An inconsistent map, or a singular information (a landmark the robot does not determine).
pub fn landmark_marginals(map: &ContributedMap) -> Result<BTreeMap<u64, Matrix2<f64>>> {
    map.validate()?;
    let map = map.at_estimates()?;
    let dims: Vec<usize> = map.variables.iter().map(|v| v.dim()).collect();
    let mut out = BTreeMap::new();
    for f in &map.factors {
        let cols: usize = f.variables.iter().map(|&i| dims[i]).sum();
        let r = DMatrix::from_row_slice(f.rows(), cols, &f.r);
        let info = r.transpose() * &r;
        let cov = info.cholesky().map(|c| c.inverse()).ok_or_else(|| {
            Slam2dError::InvalidParameter(format!(
                "{}'s contributed map has a singular information",
                map.robot
            ))
        })?;
        let mut offset = 0;
        for &i in &f.variables {
            if let SharedVariable::Landmark(j) = map.variables[i] {
                out.insert(j, cov.fixed_view::<2, 2>(offset, offset).into_owned());
            }
            offset += dims[i];
        }
    }
    Ok(out)
}

/// Landmark marginals ([`landmark_marginals`]) of each contributed map, by (robot, version).
type Marginals = BTreeMap<(String, u64), BTreeMap<u64, Matrix2<f64>>>;

/// One merge with the copies in `released` not tied to their global landmark; with `test` (the
/// maps' marginals), the statistic of every kept copy; with `with_covariances`, the landmarks' marginal covariances.
#[allow(clippy::too_many_arguments)]
fn merge_releasing(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    released: &BTreeSet<(String, u64)>,
    test: Option<&Marginals>,
    with_covariances: bool,
    solve: Solve<'_>,
) -> Result<(MergeResult, Vec<CopyTest>)> {
    let plan = MergePlan::new(maps, shared, options)?;
    let (robots, frames, solve_anchor) = (&plan.robots, &plan.frames, plan.solve_anchor);
    let mut problem = ConstrainedFactorGraph::new();
    let mut values = Values::new();
    if plan.use_shared
        && let Some(s) = shared
    {
        for f in shared_factors(s)? {
            problem.soft.add_boxed(f);
        }
    }
    for &r in &frames.order {
        let m = robots[r].at_estimates()?;
        let m = m.as_ref();
        let label = MergePlan::label(r)?;
        let t_key = base_key(label);
        values.insert(t_key, frames.bases[r].unwrap_or_else(Pose2::identity).inverse());
        if r == solve_anchor {
            problem.fixed.insert(t_key);
        }
        for j in m.landmark_ids() {
            if !released.contains(&(m.robot.clone(), j)) {
                problem.add_constraint(FrameConstraint::new(
                    t_key,
                    landmark_key(j)?,
                    Key::try_labeled('l', label, j)?,
                ));
            }
        }
        let (_, point) = map_variables(m, label)?;
        for f in map_factors(m, label)? {
            problem.soft.add_boxed(f);
        }
        if let Some(k) = origin_key(m, label)? {
            problem.fixed.insert(k);
        }
        for (k, v) in point.iter() {
            values.insert_boxed(k, v.clone_boxed());
        }
    }
    plan.insert_landmarks(&mut values, &problem.keys())?;
    let report = match solve {
        Solve::Converge => Sqp::new(options.sqp.clone()).optimize(&problem, values)?,
        Solve::StepFrom(from) => {
            plan.insert_start(&mut values, from)?;
            Sqp::new(options.sqp.clone()).gauss_newton_step(&problem, values)?
        }
    };
    let (map, to_out) = plan.global_map(&report.values)?;
    let landmark_keys: Vec<(u64, Key)> =
        map.landmarks.keys().map(|j| landmark_key(*j).map(|k| (*j, k))).collect::<Result<_>>()?;
    let mut covariances = BTreeMap::new();
    if with_covariances && landmark_keys.len() <= options.covariance_limit {
        let mut linear = GaussianFactorGraph::new();
        for f in problem.soft.linearize(&report.values, &problem.fixed)?.into_factors() {
            linear.add(f);
        }
        for c in &problem.constraints {
            let (value, jac) = c.evaluate(&report.values, true)?;
            let blocks: Vec<(Key, Mat<f64>)> = c
                .keys()
                .iter()
                .zip(&jac)
                .filter(|(k, _)| !problem.fixed.contains(k))
                .map(|(k, j)| (*k, factorgraph::linalg::to_faer(j)))
                .collect();
            linear.add(JacobianFactor::new(
                blocks,
                value.iter().map(|v| -v).collect(),
                vec![true; value.len()],
            )?);
        }
        let keys: Vec<Key> = landmark_keys.iter().map(|(_, k)| *k).collect();
        let joint = marginal_covariance(&linear, &keys)?;
        let rot = to_out.rotation();
        for (i, (j, _)) in landmark_keys.iter().enumerate() {
            let c = Matrix2::new(
                joint[(2 * i, 2 * i)],
                joint[(2 * i, 2 * i + 1)],
                joint[(2 * i + 1, 2 * i)],
                joint[(2 * i + 1, 2 * i + 1)],
            );
            covariances.insert(*j, rot * c * rot.transpose());
        }
    }
    let mut tests = Vec::new();
    if let Some(all) = test {
        for &r in &frames.order {
            let m = robots[r];
            let label = MergePlan::label(r)?;
            let Ok(t) = report.values.get::<Pose2>(base_key(label)) else { continue };
            let Some(marginals) = all.get(&(m.robot.clone(), m.version)) else { continue };
            for j in m.landmark_ids() {
                if released.contains(&(m.robot.clone(), j)) {
                    continue;
                }
                let (Ok(l), Some(own), Some(cov)) = (
                    report.values.get::<Point2>(landmark_key(j)?),
                    m.landmark_estimate(j),
                    marginals.get(&j),
                ) else {
                    continue;
                };
                let e = frame_transform(t, l).0 - own;
                let d2 = cov.cholesky().map_or(f64::INFINITY, |c| e.dot(&c.solve(&e)));
                tests.push(CopyTest { robot: m.robot.clone(), landmark: j, d2, drop: 0.0 });
            }
        }
    }
    let result = MergeResult {
        map,
        covariances,
        merged: frames.order.iter().map(|&r| (robots[r].robot.clone(), robots[r].version)).collect(),
        excluded: frames.unplaced().into_iter().map(|r| robots[r].robot.clone()).collect(),
        used_shared: plan.use_shared,
        report,
        seconds: 0.0,
        rejected: Vec::new(),
        merges: 1,
    };
    Ok((result, tests))
}

/// Options of a whole distributed solve.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DistributedOptions {
    /// The local module.
    pub local: LocalOptions,
    /// The global module.
    pub merge: MergeOptions,
    /// Rounds of relinearisation with global feedback ([`recondense`]) after the first merge
    /// (default 0: the paper's method).
    pub feedback_rounds: usize,
}

/// Every robot's condensation and one merge of all of them.
#[derive(Debug, Clone)]
pub struct DistributedSolution {
    /// Per robot, in name order.
    pub condensations: Vec<Condensation>,
    /// The merge of all contributed maps (after the last feedback round).
    pub merged: MergeResult,
    /// The global map after the first merge and after each feedback round.
    pub history: Vec<GlobalMap>,
}

impl DistributedSolution {
    /// Bytes of all contributed maps.
    pub fn contributed_bytes(&self) -> usize {
        self.condensations.iter().map(|c| c.map.size_bytes()).sum()
    }

    /// Bytes of all raw measurements (8 a number).
    pub fn raw_bytes(&self) -> usize {
        self.condensations.iter().map(|c| 8 * c.raw_floats).sum()
    }

    /// Every merged robot's trajectory in the global map's frame: its local optimum seen through
    /// its base frame (`B_r ∘ x`). The merge does not refine poses, so these are the robots' own
    /// estimates, placed.
    pub fn trajectories(&self) -> BTreeMap<String, BTreeMap<u64, Pose2>> {
        placed_trajectories(&self.condensations, &self.merged.map)
    }
}

/// Every robot's trajectory (its condensation's linearisation point) placed in `map`'s frame by
/// its base frame (`B_r ∘ x`); robots `map` does not place are left out.
pub fn placed_trajectories(
    condensations: &[Condensation],
    map: &GlobalMap,
) -> BTreeMap<String, BTreeMap<u64, Pose2>> {
    let mut out = BTreeMap::new();
    for c in condensations {
        let Some(base) = map.bases.get(&c.map.robot) else { continue };
        let traj: BTreeMap<u64, Pose2> = c
            .point
            .keys()
            .filter(|k| k.chr() == 'x' && k.label() == 0)
            .filter_map(|k| c.point.get::<Pose2>(k).ok().map(|x| (k.index(), base.compose(x))))
            .collect();
        out.insert(c.map.robot.clone(), traj);
    }
    out
}

/// Condenses every robot and merges all maps (offline, as if every slot were full).
///
/// # Errors
/// As [`condense`] and [`merge`].
pub fn solve_distributed(scenario: &Scenario, options: &DistributedOptions) -> Result<DistributedSolution> {
    let condensations: Vec<Condensation> =
        scenario.robots.iter().map(|r| condense(r, 1, &options.local)).collect::<Result<_>>()?;
    let maps: Vec<ContributedMap> = condensations.iter().map(|c| c.map.clone()).collect();
    let mut merge_options = options.merge.clone();
    if merge_options.shared_frame.is_none() {
        merge_options.shared_frame = scenario.robots.first().map(|r| r.name.clone());
    }
    let mut merged = merge(&maps, scenario.shared.as_ref(), &merge_options)?;
    let mut history = vec![merged.map.clone()];
    let mut condensations = condensations;
    for round in 0..options.feedback_rounds {
        let version = 2 + round as u64;
        condensations = scenario
            .robots
            .iter()
            .zip(&condensations)
            .map(|(r, c)| {
                if merged.map.bases.contains_key(&r.name) {
                    recondense(r, c, &merged.map, version, &options.local)
                } else {
                    Ok(c.clone())
                }
            })
            .collect::<Result<_>>()?;
        let maps: Vec<ContributedMap> = condensations.iter().map(|c| c.map.clone()).collect();
        let rejected = merged.rejected.clone();
        let released = rejected.iter().map(|c| (c.robot.clone(), c.landmark)).collect();
        merged = merge_step(&maps, scenario.shared.as_ref(), &merge_options, &merged.map, &released)?;
        merged.rejected = rejected;
        history.push(merged.map.clone());
    }
    Ok(DistributedSolution { condensations, merged, history })
}

/// A map's variables in robot `label`'s namespace of the global graph: their keys with
/// dimensions, and the linearisation point (the robot's local estimates).
fn map_variables(map: &ContributedMap, label: u8) -> Result<(Vec<(Key, usize)>, Values)> {
    let mut point = Values::new();
    let mut keys = Vec::with_capacity(map.variables.len());
    for (v, e) in map.variables.iter().zip(&map.estimates) {
        let k = match v {
            SharedVariable::Landmark(j) => {
                let k = Key::try_labeled('l', label, *j)?;
                point.insert(k, Point2::new(e[0], e[1]));
                k
            }
            SharedVariable::Pose(i) => {
                let k = Key::try_labeled('x', label, *i)?;
                point.insert(k, Pose2::new(e[0], e[1], e[2]));
                k
            }
        };
        keys.push((k, v.dim()));
    }
    if let (Some(k), Some(x)) = (origin_key(map, label)?, map.origin_pose()) {
        point.insert(k, x);
        for j in map.sightings.iter().map(Sighting::landmark).collect::<BTreeSet<u64>>() {
            if let Some(p) = map.landmark_estimate(j) {
                point.insert(Key::try_labeled('l', label, j)?, p);
            }
        }
    }
    Ok((keys, point))
}

/// The key (in robot `label`'s namespace) of the pose a map's sightings were taken from: a
/// graph built from [`map_factors`] must hold it fixed at [`ContributedMap::origin`].
///
/// # Errors
/// An id that does not fit a key.
pub fn origin_key(map: &ContributedMap, label: u8) -> Result<Option<Key>> {
    match map.origin {
        Some((id, _)) if !map.sightings.is_empty() => Ok(Some(Key::try_labeled('x', label, id)?)),
        _ => Ok(None),
    }
}

/// The factors of a contributed map as nonlinear factors over its keys in robot `label`'s
/// namespace: `‖R (s ⊖ s*) − d‖²` held at the robot's estimates, and its sightings as the
/// measurement factors they are, from the pose at [`origin_key`].
///
/// # Errors
/// Inconsistent maps.
pub fn map_factors(map: &ContributedMap, label: u8) -> Result<Vec<Box<dyn Factor>>> {
    map.validate()?;
    let map = map.at_estimates()?;
    let map = map.as_ref();
    let (keys, point) = map_variables(map, label)?;
    let mut out: Vec<Box<dyn Factor>> = Vec::new();
    for f in &map.factors {
        let cols: usize = f.variables.iter().map(|&i| keys[i].1).sum();
        let a = Mat::from_fn(f.rows(), cols, |i, j| f.r[i * cols + j]);
        let fkeys: Vec<(Key, usize)> = f.variables.iter().map(|&i| keys[i]).collect();
        out.push(Box::new(LinearizedFactor::new(
            JacobianFactor::from_matrix(&fkeys, a, f.d.clone(), vec![])?,
            &point,
        )?));
    }
    if let Some(x) = origin_key(map, label)? {
        for sighting in &map.sightings {
            out.push(sighting.factor(x, Key::try_labeled('l', label, sighting.landmark())?)?);
        }
    }
    Ok(out)
}

/// A factor of a contributed map with its frame constraints substituted:
/// `‖R (δ) − d‖²` where a landmark column's `δ` is `T ⊕ l − s*` (the global landmark `l` seen
/// in the robot's frame through its base frame `T`) and a keyframe column's is `x ⊖ x*`, with the
/// constant Jacobian `R` as [`LinearizedFactor`] has. This is the formulation of GTSAM's
/// reference solutions: constraints eliminated by substitution, an unconstrained problem.
struct SubstitutedMapFactor {
    /// `[T, …]` when the factor has a landmark column, then one key per column block.
    keys: Vec<Key>,
    blocks: Vec<SubstitutedBlock>,
    r: DMatrix<f64>,
    d: DVector<f64>,
    noise: factorgraph::NoiseModel,
}

enum SubstitutedBlock {
    Landmark(Point2),
    Pose(Pose2),
}

impl SubstitutedBlock {
    fn dim(&self) -> usize {
        match self {
            SubstitutedBlock::Landmark(_) => 2,
            SubstitutedBlock::Pose(_) => 3,
        }
    }
}

impl Factor for SubstitutedMapFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &factorgraph::NoiseModel {
        &self.noise
    }
    fn evaluate(&self, values: &Values, jacobians: bool) -> factorgraph::Result<factorgraph::Evaluation> {
        let has_base = self.blocks.iter().any(|b| matches!(b, SubstitutedBlock::Landmark(_)));
        let first = usize::from(has_base);
        let t = if has_base { Some(*values.get::<Pose2>(self.keys[0])?) } else { None };
        let rows = self.r.nrows();
        let mut delta = DVector::zeros(self.r.ncols());
        let mut jt = DMatrix::zeros(rows, 3);
        let mut out = Vec::with_capacity(self.keys.len());
        if has_base && jacobians {
            out.push(DMatrix::zeros(rows, 3));
        }
        let mut col = 0;
        for (block, key) in self.blocks.iter().zip(&self.keys[first..]) {
            let cols = self.r.columns(col, block.dim());
            match (block, t) {
                (SubstitutedBlock::Landmark(e), Some(t)) => {
                    let l: &Point2 = values.get(*key)?;
                    let (p, dt, dl) = frame_transform(&t, l);
                    delta[col] = p.x - e.x;
                    delta[col + 1] = p.y - e.y;
                    if jacobians {
                        jt += cols * dt;
                        let jl = cols * dl;
                        out.push(DMatrix::from_column_slice(rows, 2, jl.as_slice()));
                    }
                }
                (SubstitutedBlock::Pose(e), _) => {
                    let x: &Pose2 = values.get(*key)?;
                    let local = factorgraph::Manifold::local(e, x);
                    delta.rows_mut(col, 3).copy_from_slice(&local);
                    if jacobians {
                        out.push(cols.into_owned());
                    }
                }
                (SubstitutedBlock::Landmark(_), None) => unreachable!("a landmark block implies a base key"),
            }
            col += block.dim();
        }
        if has_base && jacobians {
            out[0] = jt;
        }
        let residual = &self.r * delta - &self.d;
        Ok(factorgraph::Evaluation { residual, jacobians: if jacobians { out } else { vec![] } })
    }
}

/// A sighting with its frame constraint substituted: the measurement factor from the robot's
/// origin pose (held) to `T ⊕ l`, the global landmark seen in the robot's frame, over `[T, l]`.
struct SubstitutedSighting {
    keys: [Key; 2],
    inner: Box<dyn Factor>,
    origin: (Key, Pose2),
    copy: Key,
}

impl Factor for SubstitutedSighting {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &factorgraph::NoiseModel {
        self.inner.noise_model()
    }
    fn evaluate(&self, values: &Values, jacobians: bool) -> factorgraph::Result<factorgraph::Evaluation> {
        let t: &Pose2 = values.get(self.keys[0])?;
        let l: &Point2 = values.get(self.keys[1])?;
        let (local, dt, dl) = frame_transform(t, l);
        let mut inner_values = Values::new();
        inner_values.insert(self.origin.0, self.origin.1);
        inner_values.insert(self.copy, local);
        let e = self.inner.evaluate(&inner_values, jacobians)?;
        let jacobians = if jacobians {
            // The inner factor's keys are [origin, copy]; the copy is T ⊕ l.
            let j = &e.jacobians[1];
            let dt = DMatrix::from_column_slice(2, 3, dt.as_slice());
            let dl = DMatrix::from_column_slice(2, 2, dl.as_slice());
            vec![j * dt, j * dl]
        } else {
            vec![]
        };
        Ok(factorgraph::Evaluation { residual: e.residual, jacobians })
    }
}

/// The global module by substitution instead of SQP: each factor of a contributed map becomes
/// `‖R δ − d‖²` with its landmark columns `T^r ⊕ l − s*` (see `SubstitutedMapFactor`) and its
/// keyframe columns as they are, and the unconstrained problem over base frames, landmarks and
/// keyframes is solved by Levenberg-Marquardt (sparse Cholesky), then Gauss-Newton to a step
/// below `polish_step_tol`. The same optimum as [`merge`] (a cross-check), without the copies and
/// constraints: on sparse maps of long runs it is the faster merge. It is also the formulation of
/// GTSAM's reference solutions.
///
/// # Errors
/// Optimiser errors.
pub fn merge_by_substitution(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    polish_step_tol: f64,
) -> Result<GlobalMap> {
    let plan = MergePlan::new(maps, shared, options)?;
    let (robots, frames) = (&plan.robots, &plan.frames);
    let mut graph = NonlinearFactorGraph::new();
    let mut values = Values::new();
    let mut fixed = BTreeSet::new();
    if plan.use_shared
        && let Some(s) = shared
    {
        for f in shared_factors(s)? {
            graph.add_boxed(f);
        }
    }
    for &r in &frames.order {
        let m = robots[r].at_estimates()?;
        let m = m.as_ref();
        let label = MergePlan::label(r)?;
        let t_key = base_key(label);
        values.insert(t_key, frames.bases[r].unwrap_or_else(Pose2::identity).inverse());
        if r == plan.solve_anchor {
            fixed.insert(t_key);
        }
        if let (Some(x), Some(origin)) = (origin_key(m, label)?, m.origin_pose()) {
            for sighting in &m.sightings {
                let copy = Key::try_labeled('l', label, sighting.landmark())?;
                graph.add(SubstitutedSighting {
                    keys: [t_key, landmark_key(sighting.landmark())?],
                    inner: sighting.factor(x, copy)?,
                    origin: (x, origin),
                    copy,
                });
            }
        }
        for f in &m.factors {
            let mut keys = Vec::with_capacity(f.variables.len() + 1);
            let mut blocks = Vec::with_capacity(f.variables.len());
            for &i in &f.variables {
                let e = &m.estimates[i];
                match m.variables[i] {
                    SharedVariable::Landmark(j) => {
                        keys.push(landmark_key(j)?);
                        blocks.push(SubstitutedBlock::Landmark(Point2::new(e[0], e[1])));
                    }
                    SharedVariable::Pose(id) => {
                        let k = Key::try_labeled('x', label, id)?;
                        let x = Pose2::new(e[0], e[1], e[2]);
                        values.insert(k, x);
                        keys.push(k);
                        blocks.push(SubstitutedBlock::Pose(x));
                    }
                }
            }
            if blocks.iter().any(|b| matches!(b, SubstitutedBlock::Landmark(_))) {
                keys.insert(0, t_key);
            }
            graph.add(SubstitutedMapFactor {
                keys,
                blocks,
                r: DMatrix::from_row_slice(f.rows(), f.cols(), &f.r),
                d: DVector::from_column_slice(&f.d),
                noise: factorgraph::NoiseModel::unit(f.rows().max(1))?,
            });
        }
    }
    plan.insert_landmarks(&mut values, &graph.keys())?;
    let lm = LmParams::tight().with_linear_solver(LinearSolverKind::SparseCholesky);
    let mut report = LevenbergMarquardt::new(lm.clone()).optimize_with_fixed(&graph, values, &fixed)?;
    if polish_step_tol > 0.0 {
        let gn = LmParams {
            relative_error_tol: 0.0,
            absolute_error_tol: 0.0,
            step_tol: polish_step_tol,
            max_iterations: 30,
            ..lm
        };
        report = factorgraph::GaussNewton::new(gn).optimize_with_fixed(&graph, report.values, &fixed)?;
    }
    let (map, _) = plan.global_map(&report.values)?;
    Ok(map)
}

#[cfg(test)]
mod tests {
    use super::*;
    use factorgraph::testing::assert_jacobians_match;

    /// The substituted factors' Jacobians against numerical differentiation: base frame and
    /// landmarks away from the linearisation point (so every chain-rule term is exercised); a
    /// keyframe at its linearisation point, where the constant Jacobian `R` of a linearised
    /// factor is the derivative (elsewhere it is the convention of `LinearizedFactor`).
    #[test]
    fn substituted_factors_have_the_numerical_jacobians() {
        let (t_key, l1, l2, x) =
            (base_key(1), landmark_key(1).unwrap(), landmark_key(2).unwrap(), Key::labeled('x', 1, 5));
        let mut values = Values::new();
        values.insert(t_key, Pose2::new(0.7, -1.2, 0.9));
        values.insert(l1, Point2::new(3.0, 4.0));
        values.insert(l2, Point2::new(-2.0, 1.5));
        values.insert(x, Pose2::new(0.8, 2.1, -0.3));
        let r = DMatrix::from_fn(7, 7, |i, j| if j >= i { 1.0 + 0.1 * (i + 2 * j) as f64 } else { 0.0 });
        let f = SubstitutedMapFactor {
            keys: vec![t_key, l1, l2, x],
            blocks: vec![
                SubstitutedBlock::Landmark(Point2::new(1.0, 1.0)),
                SubstitutedBlock::Landmark(Point2::new(-1.0, 0.5)),
                SubstitutedBlock::Pose(Pose2::new(0.8, 2.1, -0.3)),
            ],
            r,
            d: DVector::from_fn(7, |i, _| 0.1 * i as f64),
            noise: NoiseModel::unit(7).unwrap(),
        };
        assert_jacobians_match(&f, &values, 1e-6, 1e-6);
        let copy = Key::labeled('l', 1, 1);
        let origin = (Key::labeled('x', 1, 0), Pose2::new(0.2, 0.1, 0.3));
        for sighting in [
            Sighting::BearingRange {
                landmark: 1,
                bearing: 0.4,
                range: 5.0,
                bearing_sigma: 0.02,
                range_sigma: 0.1,
            },
            Sighting::PointInPose { landmark: 1, z: [3.0, 1.0], information: [100.0, 10.0, 50.0] },
        ] {
            let f = SubstitutedSighting {
                keys: [t_key, l1],
                inner: sighting.factor(origin.0, copy).unwrap(),
                origin,
                copy,
            };
            assert_jacobians_match(&f, &values, 1e-6, 1e-6);
        }
    }

    /// A segment's factor and support from the box scenario (keyframes every 10 poses): the
    /// first free factor over at least two landmarks and two keyframes.
    fn free_segment() -> (RobotFile, Condensation, usize) {
        let scenario = crate::simulate(
            crate::ScenarioKind::Box,
            &crate::SimParams::for_kind(crate::ScenarioKind::Box),
            3,
        )
        .unwrap();
        let robot = scenario.robots[0].clone();
        let mut options = LocalOptions::default();
        options.partition.keyframes = Keyframes::Every(10);
        let c = condense(&robot, 1, &options).unwrap();
        let i = c
            .map
            .factors
            .iter()
            .position(|f| {
                let poses = f.variables.iter().filter(|&&j| c.map.variables[j].dim() == 3).count();
                f.free && poses >= 2 && f.variables.len() >= poses + 2
            })
            .unwrap();
        (robot, c, i)
    }

    /// `RᵀR` and `Rᵀd` of a factor: what it says, whatever the rotation of its rows.
    fn normal_equations(f: &MapFactor) -> (DMatrix<f64>, DVector<f64>) {
        let r = DMatrix::from_row_slice(f.rows(), f.cols(), &f.r);
        let d = DVector::from_column_slice(&f.d);
        (r.transpose() * &r, r.transpose() * d)
    }

    /// Carrying a free segment's factor along a rigid motion of its variables gives the factor
    /// the robot would compute there: relinearise the whole segment (private poses too) at the
    /// moved point, and the two agree to round-off.
    #[test]
    fn a_free_factor_carried_rigidly_equals_the_one_relinearised_there() {
        let (robot, c, i) = free_segment();
        let g = Pose2::new(2.0, -1.0, 0.3);
        let mut moved = c.point.clone();
        for k in c.supports[i].point.keys() {
            if let Ok(p) = c.point.get::<Point2>(k) {
                moved.insert(k, g.transform_from(p));
            } else {
                moved.insert(k, g.compose(c.point.get::<Pose2>(k).unwrap()));
            }
        }
        let (graph, _, fix) = local_graph(&robot, &FactorOptions::default()).unwrap();
        let linear = graph.linearize(&moved, &[fix].into()).unwrap();
        let (fresh, _, _) =
            condense_at(&robot, &linear, &moved, &c.map.variables, 1, true, &BTreeSet::new()).unwrap();
        let there = fresh.factors.iter().find(|f| f.variables == c.map.factors[i].variables).unwrap();
        // The old factor with its point, in a map whose estimates are the moved point.
        let mut map = c.map.clone();
        map.factors[i].point = Some(
            c.map.factors[i].variables.iter().flat_map(|&j| c.map.estimates[j].iter().copied()).collect(),
        );
        map.estimates = fresh.estimates.clone();
        let carried = map.at_estimates().unwrap().factors[i].clone();
        let ((a, b), (a2, b2)) = (normal_equations(&carried), normal_equations(there));
        let scale = a.amax();
        assert!((&a - &a2).amax() < 1e-9 * scale, "information differs by {:e}", (&a - &a2).amax());
        assert!((&b - &b2).amax() < 1e-9 * scale.max(b.amax()), "Rᵀd differs by {:e}", (&b - &b2).amax());
        // Anchored factors are only shifted; the rest of the map is untouched.
        for (k, f) in map.factors.iter().enumerate().filter(|(k, _)| *k != i) {
            assert_eq!(f, &c.map.factors[k]);
        }
    }

    /// A segment's point holds under a rigid motion of all of it when it is free, and not when it
    /// is anchored; a change of its shape beyond the thresholds breaks it either way.
    #[test]
    fn a_segment_holds_under_rigid_motion_only_when_free() {
        let (_, c, i) = free_segment();
        let old = &c.supports[i].point;
        let g = Pose2::new(0.5, 0.2, 0.05);
        let mut rigid = Values::new();
        let mut bent = Values::new();
        for (n, k) in old.keys().enumerate() {
            let nudge = if n == 0 { 0.03 } else { 0.0 };
            if let Ok(p) = old.get::<Point2>(k) {
                rigid.insert(k, g.transform_from(p));
                bent.insert(k, g.transform_from(&(p + Point2::new(nudge, 0.0))));
            } else {
                let x = old.get::<Pose2>(k).unwrap();
                rigid.insert(k, g.compose(x));
                bent.insert(k, g.compose(&Pose2::new(x.x + nudge, x.y, x.theta)));
            }
        }
        let r = Relinearise { translation: 0.01, rotation: 0.001 };
        assert!(r.holds(old, old, false) && r.holds(old, &rigid, true));
        assert!(!r.holds(old, &rigid, false), "an anchored segment moved by 0.5 m");
        assert!(!r.holds(old, &bent, true), "a landmark moved 3 cm against the others");
        let never = Relinearise::never();
        assert!(never.holds(old, &bent, true) && never.holds(old, &bent, false));
        let mut fewer = old.clone();
        fewer.remove(old.keys().next().unwrap());
        assert!(!never.holds(old, &fewer, true), "the variables differ");
    }
}
