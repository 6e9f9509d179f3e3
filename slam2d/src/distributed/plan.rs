//! What both formulations of the global module share: the newest map per robot, the anchors,
//! the base-frame initialisation and the initial global landmarks.

use super::map::ContributedMap;
use super::merge_result::{CopyTest, Marginals};
use super::options::MergeOptions;
use crate::error::{Result, Slam2dError};
use crate::format::{GlobalMap, SharedFile};
use crate::geometry::{Point2, Pose2, frame_transform};
use crate::graph::{initialise_shared_points, landmark_key, shared_factors};
use crate::score::{BaseFrames, initialise_base_frames, initialise_base_frames_robust};
use factorgraph::{Factor, Key, Values};
use nalgebra::Matrix3;
use std::collections::{BTreeMap, BTreeSet};

/// What both formulations of the global module share: the newest map per robot, the anchors,
/// the base-frame initialisation and the initial global landmarks.
pub(super) struct MergePlan<'a> {
    pub(super) robots: Vec<&'a ContributedMap>,
    pub(super) out_anchor: usize,
    pub(super) solve_anchor: usize,
    pub(super) use_shared: bool,
    pub(super) frames: BaseFrames,
    pub(super) landmarks: BTreeMap<u64, Point2>,
    /// Where the solve frame's origin sits in the solve anchor's frame ([`MergePlan::centered`]);
    /// `None`: at the anchor's origin.
    pub(super) center: Option<Point2>,
}

impl<'a> MergePlan<'a> {
    pub(super) fn new(
        maps: &'a [ContributedMap],
        shared: Option<&SharedFile>,
        options: &MergeOptions,
    ) -> Result<Self> {
        let mut newest: BTreeMap<String, &ContributedMap> = BTreeMap::new();
        for m in maps {
            m.validate()?;
            if newest.get(&m.robot).is_none_or(|old| old.version < m.version) {
                newest.insert(m.robot.clone(), m);
            }
        }
        if newest.is_empty() {
            return Err(Slam2dError::NoMaps);
        }
        if newest.len() > 255 {
            return Err(Slam2dError::TooManyRobots { count: newest.len() });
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
        Ok(MergePlan { robots, out_anchor, solve_anchor, use_shared, frames, landmarks, center: None })
    }

    /// The plan with the solve frame's origin moved to the centroid of the initial global
    /// landmarks, so that base frames do not carry the lever arm of coordinates far from the
    /// anchor's origin (GPS-referenced frames are 1e6 m out): rotations then act on small
    /// coordinates, and a Gauss-Newton step on the normal equations keeps its precision. The
    /// solution is expressed in the output anchor's frame as before. Not with `shared.g2o`,
    /// whose factors are written in the anchor's frame.
    pub(super) fn centered(mut self) -> Self {
        if !self.use_shared && !self.landmarks.is_empty() {
            let sum = self.landmarks.values().fold(Point2::zeros(), |s, p| s + p);
            self.center = Some(sum / self.landmarks.len() as f64);
        }
        self
    }

    /// `T^r` of the original solve frame made relative to the centred one.
    fn centred_base(&self, t: Pose2) -> Pose2 {
        match self.center {
            Some(c) => t.compose(&Pose2::new(c.x, c.y, 0.0)),
            None => t,
        }
    }

    /// A point of the original solve frame in the centred one.
    fn centred_point(&self, p: Point2) -> Point2 {
        match self.center {
            Some(c) => p - c,
            None => p,
        }
    }

    /// Overwrites the initial base frames and global landmarks with those of `from` (a global map
    /// in the output anchor's frame) where it has them, expressed in the solve anchor's frame.
    pub(super) fn insert_start(&self, values: &mut Values, from: &GlobalMap) -> Result<()> {
        let solve_robot = &self.robots[self.solve_anchor].robot;
        let Some(anchor_base) = from.bases.get(solve_robot) else {
            return Err(Slam2dError::Unplaced {
                robot: solve_robot.clone(),
                reason: "the starting global map has no base frame for this anchor".into(),
            });
        };
        let to_solve = anchor_base.inverse();
        for &r in &self.frames.order {
            let key = base_key(Self::label(r)?);
            if let Some(b) = from.bases.get(&self.robots[r].robot)
                && values.contains(key)
            {
                // Values hold the paper's T^r (global to local): the inverse of a base.
                values.insert(key, self.centred_base(to_solve.compose(b).inverse()));
            }
        }
        for (j, p) in &from.landmarks {
            let key = landmark_key(*j)?;
            if values.contains(key) {
                values.insert(key, self.centred_point(to_solve.transform_from(p)));
            }
        }
        Ok(())
    }

    /// `shared.g2o`'s factors, when the merge uses them ([`MergePlan::use_shared`]).
    ///
    /// # Errors
    /// Invalid ids or noise in the shared file.
    pub(super) fn shared_factors(&self, shared: Option<&SharedFile>) -> Result<Vec<Box<dyn Factor>>> {
        match shared {
            Some(s) if self.use_shared => shared_factors(s),
            _ => Ok(Vec::new()),
        }
    }

    /// Robot `r`'s base frame `T^r` in the graph: its label and key, its initial value inserted
    /// into `values`, and the key added to `fixed` for the solve anchor.
    ///
    /// # Errors
    /// More robots than labels.
    pub(super) fn insert_base(
        &self,
        r: usize,
        values: &mut Values,
        fixed: &mut BTreeSet<Key>,
    ) -> Result<(u8, Key)> {
        let label = Self::label(r)?;
        let key = base_key(label);
        values.insert(key, self.centred_base(self.frames.bases[r].unwrap_or_else(Pose2::identity).inverse()));
        if r == self.solve_anchor {
            fixed.insert(key);
        }
        Ok((label, key))
    }

    /// Robot `r`'s label in the global graph's keys.
    pub(super) fn label(r: usize) -> Result<u8> {
        u8::try_from(r + 1).map_err(|_| Slam2dError::TooManyRobots { count: r + 1 })
    }

    /// Initial values of the global landmarks among `used`.
    pub(super) fn insert_landmarks(&self, values: &mut Values, used: &BTreeSet<Key>) -> Result<()> {
        for (j, p) in &self.landmarks {
            let k = landmark_key(*j)?;
            if used.contains(&k) {
                values.insert(k, self.centred_point(*p));
            }
        }
        Ok(())
    }

    /// The solution as a map in the output anchor's frame, and the transform that took it there.
    pub(super) fn global_map(&self, values: &Values) -> Result<(GlobalMap, Pose2)> {
        let base_of = |r: usize| -> Option<Pose2> {
            let label = Self::label(r).ok()?;
            values.get::<Pose2>(base_key(label)).ok().map(|t| t.inverse())
        };
        let to_out = base_of(self.out_anchor)
            .ok_or_else(|| Slam2dError::Unplaced {
                robot: self.robots[self.out_anchor].robot.clone(),
                reason: "the anchor's base frame is not in the solution".into(),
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

    /// The base-frame variables of the placed robots that are not held fixed, with the Jacobian
    /// of each base (`B = T⁻¹`) by its variable `T`: `-Ad_T`, for [`solution_covariances`](crate::graph::solution_covariances).
    pub(super) fn base_keys(
        &self,
        values: &Values,
        fixed: &BTreeSet<Key>,
    ) -> Result<Vec<(String, Key, Matrix3<f64>)>> {
        let mut out = Vec::new();
        for &r in &self.frames.order {
            let key = base_key(Self::label(r)?);
            if fixed.contains(&key) {
                continue;
            }
            if let Ok(t) = values.get::<Pose2>(key) {
                out.push((self.robots[r].robot.clone(), key, -crate::graph::adjoint(t)));
            }
        }
        Ok(out)
    }

    /// How well the solution `values` explains every kept copy (robot, landmark), against each
    /// map's marginals (`all`, by robot and version): the screen of association rejection.
    pub(super) fn copy_tests(
        &self,
        values: &Values,
        all: &Marginals,
        released: &BTreeSet<(String, u64)>,
    ) -> Result<Vec<CopyTest>> {
        let mut tests = Vec::new();
        for &r in &self.frames.order {
            let m = self.robots[r];
            for j in m.landmark_ids() {
                if released.contains(&(m.robot.clone(), j)) {
                    continue;
                }
                if let Some(d2) = self.copy_d2(r, values, all, j)? {
                    tests.push(CopyTest { robot: m.robot.clone(), landmark: j, d2, drop: 0.0 });
                }
            }
        }
        Ok(tests)
    }

    /// [`CopyTest::d2`] of `robot`'s copy of landmark `j` in the solution `values`, released or
    /// not; infinite where it cannot be computed (no marginal, or the robot or landmark is not
    /// in the solution).
    ///
    /// # Errors
    /// An id beyond the keys' range.
    pub(super) fn copy_statistic(
        &self,
        values: &Values,
        all: &Marginals,
        robot: &str,
        j: u64,
    ) -> Result<f64> {
        match self.robots.iter().position(|m| m.robot == robot) {
            Some(r) => Ok(self.copy_d2(r, values, all, j)?.unwrap_or(f64::INFINITY)),
            None => Ok(f64::INFINITY),
        }
    }

    /// `eᵀ Σ⁻¹ e` of robot `r`'s copy of `j` ([`CopyTest::d2`]), `None` where a part is missing.
    fn copy_d2(&self, r: usize, values: &Values, all: &Marginals, j: u64) -> Result<Option<f64>> {
        let m = self.robots[r];
        let Ok(t) = values.get::<Pose2>(base_key(MergePlan::label(r)?)) else { return Ok(None) };
        let Some(marginals) = all.get(&(m.robot.clone(), m.version)) else { return Ok(None) };
        let (Ok(l), Some(own), Some(cov)) =
            (values.get::<Point2>(landmark_key(j)?), m.landmark_estimate(j), marginals.get(&j))
        else {
            return Ok(None);
        };
        let e = frame_transform(t, l).0 - own;
        Ok(Some(cov.cholesky().map_or(f64::INFINITY, |c| e.dot(&c.solve(&e)))))
    }
}

pub(super) fn base_key(label: u8) -> Key {
    Key::labeled('t', label, 0)
}
