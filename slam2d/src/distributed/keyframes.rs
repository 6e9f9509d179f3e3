//! Which of its own poses a robot keeps in its contributed map (sparse maps).

use crate::error::ParseError;
use crate::format::{RobotFile, RobotMeasurement};
use std::collections::BTreeMap;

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
    /// call both are computed and the smaller kept. With [`LocalOptions::relinearise`](super::LocalOptions::relinearise), a new
    /// version keeps the previous one's keyframes and cuts only the new part of the trajectory,
    /// so that old segments can repeat.
    Auto,
}

impl Keyframes {
    /// The keyframe ids of `robot` for `Every(n)`.
    pub(super) fn ids(robot: &RobotFile, n: usize) -> Vec<u64> {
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
    pub(super) fn smallest(robot: &RobotFile, longest: usize, after: Option<u64>) -> (Vec<u64>, f64, f64) {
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
                // Every cost is at least the segment's factor with one boundary, which only
                // grows as `a` moves back: once that alone reaches the best, no cut further
                // back is cheaper.
                if factor(1, distinct) + keyframe_cost(b) >= best[b] {
                    break;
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

impl std::str::FromStr for Keyframes {
    type Err = ParseError;

    /// `none`, `auto`, or a positive number `N` (every `N`-th pose).
    fn from_str(text: &str) -> std::result::Result<Self, ParseError> {
        match text.trim() {
            "none" => Ok(Keyframes::None),
            "auto" => Ok(Keyframes::Auto),
            n => match n.parse::<usize>() {
                Ok(n) if n > 0 => Ok(Keyframes::Every(n)),
                _ => Err(ParseError(format!(
                    "keyframes: expected none, auto or a positive number, got {text:?}"
                ))),
            },
        }
    }
}

impl std::fmt::Display for Keyframes {
    /// As [`FromStr`](std::str::FromStr) reads it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Keyframes::None => f.write_str("none"),
            Keyframes::Auto => f.write_str("auto"),
            Keyframes::Every(n) => write!(f, "{n}"),
        }
    }
}
