//! Landmark ids that name more than one place, split by a chain's reference trajectory.

use super::chain::Chain;
use crate::error::{Result, Slam2dError};
use crate::format::RobotMeasurement;
use crate::geometry::Point2;
use std::collections::BTreeMap;

/// An id whose sightings fell into more than one place.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitId {
    /// The id as the file has it; its largest cluster keeps it.
    pub id: u64,
    /// Sightings that kept the id.
    pub kept: usize,
    /// Each other cluster: its new id and its sightings.
    pub moved: Vec<(u64, usize)>,
}

/// Gives each cluster of an id's sightings but its largest a new id. The sightings are placed
/// in the world by the chain's reference trajectory and clustered in file order: a sighting
/// joins the cluster whose mean is nearest, if that is within `radius`, and starts a new one
/// otherwise. New ids count up from one above the largest landmark id, in the order of the ids
/// split.
///
/// The reference is an estimate made with its own association (DLR's `truth.txt`), so this
/// borrows that association: what it splits is what the reference already separated.
///
/// # Errors
/// [`Slam2dError::InvalidParameter`] for a radius that is not positive;
/// [`Slam2dError::Scenario`] naming the chain's file if it has no reference trajectory, or if
/// the new ids would reach the pose ids.
pub fn split_by_reference(chain: &mut Chain, radius: f64) -> Result<Vec<SplitId>> {
    if !(radius.is_finite() && radius > 0.0) {
        return Err(Slam2dError::InvalidParameter(format!("split radius {radius} m: must be > 0")));
    }
    let scenario = |message: String| Slam2dError::Scenario { path: chain.source.clone(), message };
    let Some(reference) = &chain.reference else {
        return Err(scenario("splitting ids needs the reference trajectory".into()));
    };
    // Per id: clusters as (sum of points, sightings' indices).
    let mut clusters: BTreeMap<u64, Vec<(Point2, Vec<usize>)>> = BTreeMap::new();
    for (k, (pose, m)) in chain.sightings.iter().enumerate() {
        let (Some((_, l, local)), Some(from)) = (m.sighted_point(), reference.get(*pose)) else {
            continue;
        };
        let p = from.transform_from(&local);
        let cs = clusters.entry(l).or_default();
        let nearest = cs
            .iter_mut()
            .map(|c| {
                let d = (c.0 / c.1.len() as f64 - p).norm();
                (d, c)
            })
            .filter(|(d, _)| *d <= radius)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match nearest {
            Some((_, c)) => {
                c.0 += p;
                c.1.push(k);
            }
            None => cs.push((p, vec![k])),
        }
    }
    let mut next = clusters.keys().next_back().map_or(0, |l| l + 1);
    let first_pose = chain.pose_ids.iter().copied().min().unwrap_or(u64::MAX);
    let mut out = Vec::new();
    for (id, mut cs) in clusters.into_iter().filter(|(_, cs)| cs.len() > 1) {
        // The largest keeps the id (the first of equals).
        let largest = (0..cs.len()).max_by_key(|&i| (cs[i].1.len(), std::cmp::Reverse(i))).unwrap_or(0);
        let kept = cs.remove(largest).1.len();
        let mut moved = Vec::new();
        for (_, members) in cs {
            if next >= first_pose {
                return Err(scenario(format!("splitting landmark {id}: new ids would reach the pose ids")));
            }
            for &k in &members {
                if let RobotMeasurement::PointInPose { l, .. } | RobotMeasurement::BearingRange { l, .. } =
                    &mut chain.sightings[k].1
                {
                    *l = next;
                }
            }
            moved.push((next, members.len()));
            next += 1;
        }
        out.push(SplitId { id, kept, moved });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose2;
    use crate::import::Step;
    use nalgebra::{Matrix2, Matrix3};
    use std::path::PathBuf;

    fn chain(points: &[(u64, f64, f64)], reference: bool) -> Chain {
        let seen = |(l, x, y): &(u64, f64, f64)| {
            let z = Point2::new(*x, *y);
            (1, RobotMeasurement::PointInPose { i: 101, l: *l, z, information: Matrix2::identity() })
        };
        Chain {
            source: PathBuf::from("c"),
            pose_ids: vec![100, 101],
            steps: vec![Step { z: Pose2::new(1.0, 0.0, 0.0), information: Matrix3::identity() }],
            sightings: points.iter().map(seen).collect(),
            reference: reference.then(|| vec![Pose2::identity(), Pose2::new(1.0, 0.0, 0.5)]),
        }
    }

    #[test]
    fn the_smaller_cluster_gets_a_new_id() {
        let mut c = chain(
            &[(5, 0.0, 0.0), (5, 3.0, 0.0), (5, 0.1, 0.0), (7, 1.0, 1.0), (5, 3.1, 0.0), (5, 0.0, 0.1)],
            true,
        );
        let split = split_by_reference(&mut c, 0.5).unwrap();
        assert_eq!(split, vec![SplitId { id: 5, kept: 3, moved: vec![(8, 2)] }]);
        let ids: Vec<u64> = c.sightings.iter().filter_map(|(_, m)| m.landmark()).collect();
        assert_eq!(ids, vec![5, 8, 5, 7, 8, 5]);
        // Within the radius nothing is split.
        let mut c = chain(&[(5, 0.0, 0.0), (5, 0.4, 0.0)], true);
        assert!(split_by_reference(&mut c, 0.5).unwrap().is_empty());
    }

    #[test]
    fn without_a_reference_or_a_radius_it_says_why() {
        let e = split_by_reference(&mut chain(&[(5, 0.0, 0.0)], false), 0.5).unwrap_err().to_string();
        assert!(e.contains("c: splitting ids needs the reference trajectory"), "{e}");
        let e = split_by_reference(&mut chain(&[(5, 0.0, 0.0)], true), 0.0).unwrap_err().to_string();
        assert!(e.contains("split radius 0 m"), "{e}");
        let mut c = chain(&[(99, 0.0, 0.0), (99, 5.0, 0.0)], true);
        let e = split_by_reference(&mut c, 0.5).unwrap_err().to_string();
        assert!(e.contains("splitting landmark 99: new ids would reach the pose ids"), "{e}");
    }
}
