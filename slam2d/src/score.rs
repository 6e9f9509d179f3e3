//! Scoring and base-frame initialisation.
//!
//! Landmark error is the RMSE over landmarks in both the estimate and the truth after the
//! least-squares SE(2) alignment of the estimate onto the truth (Horn/Umeyama without scale);
//! pose error (ATE) is the same over pose positions.

use crate::geometry::{Point2, Pose2, align, align_robust};
use std::collections::{BTreeMap, BTreeSet};

/// An alignment score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// RMSE after alignment.
    pub rmse: f64,
    /// Largest error after alignment.
    pub max: f64,
    /// Points compared.
    pub count: usize,
    /// The alignment applied to the estimate.
    pub alignment: Pose2,
}

/// Aligned RMSE of `estimate` against `truth` over their common ids; `None` with fewer than two.
pub fn aligned_error<K: Ord + Copy>(
    estimate: &BTreeMap<K, Point2>,
    truth: &BTreeMap<K, Point2>,
) -> Option<Score> {
    let common: Vec<K> = estimate.keys().filter(|k| truth.contains_key(k)).copied().collect();
    let from: Vec<Point2> = common.iter().map(|k| estimate[k]).collect();
    let to: Vec<Point2> = common.iter().map(|k| truth[k]).collect();
    let a = align(&from, &to)?;
    let mut sq = 0.0;
    let mut max = 0.0f64;
    for (p, q) in from.iter().zip(&to) {
        let e = (a.transform_from(p) - q).norm();
        sq += e * e;
        max = max.max(e);
    }
    Some(Score { rmse: (sq / common.len() as f64).sqrt(), max, count: common.len(), alignment: a })
}

/// Largest and RMS difference between two maps over their common ids, as they stand (no alignment).
pub fn raw_difference<K: Ord + Copy>(a: &BTreeMap<K, Point2>, b: &BTreeMap<K, Point2>) -> (f64, f64, usize) {
    let mut max = 0.0f64;
    let mut sq = 0.0;
    let mut n = 0;
    for (k, p) in a {
        if let Some(q) = b.get(k) {
            let e = (p - q).norm();
            max = max.max(e);
            sq += e * e;
            n += 1;
        }
    }
    (max, if n > 0 { (sq / n as f64).sqrt() } else { 0.0 }, n)
}

/// The result of base-frame initialisation.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseFrames {
    /// Per robot (by index): the pose of its local frame in the anchor's frame, if placed.
    pub bases: Vec<Option<Pose2>>,
    /// The order in which robots were placed (anchor first).
    pub order: Vec<usize>,
    /// Global landmark estimates from the placed robots (first placer wins).
    pub landmarks: BTreeMap<u64, Point2>,
}

impl BaseFrames {
    /// Indices of robots that could not be placed.
    pub fn unplaced(&self) -> Vec<usize> {
        self.bases.iter().enumerate().filter(|(_, b)| b.is_none()).map(|(i, _)| i).collect()
    }
}

/// Base-frame initialisation: breadth-first from `anchor`, each step places the unplaced robot
/// sharing the most landmarks (at least two) with those placed, by closed-form least-squares
/// alignment of its landmark estimates onto theirs. Robots that never share two landmarks stay
/// unplaced.
pub fn initialise_base_frames(local_landmarks: &[BTreeMap<u64, Point2>], anchor: usize) -> BaseFrames {
    place_base_frames(local_landmarks, anchor, align)
}

/// [`initialise_base_frames`] with [`align_robust`]: a few wrong associations do not throw a
/// robot's frame off. Least squares stays the default: on long drifting runs the local maps
/// are bent, not wrong, and the least-median fit follows one half of a map at the other's
/// expense.
pub fn initialise_base_frames_robust(local_landmarks: &[BTreeMap<u64, Point2>], anchor: usize) -> BaseFrames {
    place_base_frames(local_landmarks, anchor, align_robust)
}

fn place_base_frames(
    local_landmarks: &[BTreeMap<u64, Point2>],
    anchor: usize,
    align: fn(&[Point2], &[Point2]) -> Option<Pose2>,
) -> BaseFrames {
    let n = local_landmarks.len();
    let mut bases: Vec<Option<Pose2>> = vec![None; n];
    let mut global: BTreeMap<u64, Point2> = BTreeMap::new();
    let mut order = Vec::new();
    if anchor >= n {
        return BaseFrames { bases, order, landmarks: global };
    }
    bases[anchor] = Some(Pose2::identity());
    order.push(anchor);
    global.extend(local_landmarks[anchor].iter().map(|(k, v)| (*k, *v)));
    let mut degenerate = vec![false; n];
    loop {
        let mut best: Option<(usize, usize)> = None;
        for r in 0..n {
            if bases[r].is_some() || degenerate[r] {
                continue;
            }
            let shared = local_landmarks[r].keys().filter(|k| global.contains_key(k)).count();
            if shared >= 2 && best.is_none_or(|(_, s)| shared > s) {
                best = Some((r, shared));
            }
        }
        let Some((r, _)) = best else { break };
        let common: BTreeSet<u64> =
            local_landmarks[r].keys().filter(|k| global.contains_key(k)).copied().collect();
        let from: Vec<Point2> = common.iter().map(|k| local_landmarks[r][k]).collect();
        let to: Vec<Point2> = common.iter().map(|k| global[k]).collect();
        match align(&from, &to) {
            Some(b) => {
                for (k, v) in &local_landmarks[r] {
                    global.entry(*k).or_insert_with(|| b.transform_from(v));
                }
                bases[r] = Some(b);
                order.push(r);
            }
            None => degenerate[r] = true,
        }
    }
    BaseFrames { bases, order, landmarks: global }
}
/// Landmark RMSE of `map` against `scenario`'s truth after SE(2) alignment (`None` without truth
/// or with fewer than two landmarks in common).
pub fn landmark_rmse(map: &crate::format::GlobalMap, scenario: &crate::format::Scenario) -> Option<f64> {
    scenario.truth_landmarks.as_ref().and_then(|t| aligned_error(&map.landmarks, t)).map(|s| s.rmse)
}

/// How well association rejection found the wrong associations injected into a scenario
/// ([`crate::sim::inject_wrong_associations`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssociationScore {
    /// Wrong associations injected.
    pub injected: usize,
    /// Copies released.
    pub released: usize,
    /// Released copies that were wrong.
    pub right: usize,
}

impl AssociationScore {
    /// Scores the copies `released` ((robot, landmark id in its file)) against the `wrong` ones.
    pub fn of<'a>(
        wrong: &[crate::sim::WrongAssociation],
        released: impl IntoIterator<Item = (&'a str, u64)>,
    ) -> Self {
        let truth: BTreeSet<(&str, u64)> = wrong.iter().map(|w| (w.robot.as_str(), w.written)).collect();
        let found: BTreeSet<(&str, u64)> = released.into_iter().collect();
        AssociationScore {
            injected: truth.len(),
            released: found.len(),
            right: found.intersection(&truth).count(),
        }
    }

    /// Right releases over releases (1 when nothing was released).
    pub fn precision(&self) -> f64 {
        if self.released == 0 { 1.0 } else { self.right as f64 / self.released as f64 }
    }

    /// Right releases over wrong associations (1 when none was injected).
    pub fn recall(&self) -> f64 {
        if self.injected == 0 { 1.0 } else { self.right as f64 / self.injected as f64 }
    }
}

/// Error of a map's base frames against the truth: each robot's `FIX` pose placed by its base
/// frame against its true position, after the SE(2) alignment that fits them best. `None` with
/// fewer than two robots that have both.
pub fn base_frame_error(scenario: &crate::format::Scenario, map: &crate::format::GlobalMap) -> Option<Score> {
    let mut from = BTreeMap::new();
    let mut to = BTreeMap::new();
    for (i, r) in scenario.robots.iter().enumerate() {
        if let (Some(b), Some(t), Some(x)) = (
            map.bases.get(&r.name),
            scenario.truth_poses.get(&r.name).and_then(|t| t.get(&r.fix)),
            r.poses.get(&r.fix),
        ) {
            from.insert(i, b.compose(x).translation());
            to.insert(i, t.translation());
        }
    }
    aligned_error(&from, &to)
}
