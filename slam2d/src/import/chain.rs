//! One vehicle's data as a single odometry chain, and its cut into consecutive segments, one
//! robot each, for the single-robot data sets (Victoria Park, DLR).

use crate::error::{Result, Slam2dError};
use crate::format::{RobotFile, RobotMeasurement, Scenario};
use crate::geometry::Pose2;
use nalgebra::Matrix3;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One odometry step: pose `k + 1` seen from pose `k`.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Relative pose.
    pub z: Pose2,
    /// Information matrix (g2o order: x, y, θ).
    pub information: Matrix3<f64>,
}

/// A single vehicle's data: poses `0..=steps.len()` joined by odometry, and landmark sightings.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// The file it was read from, for messages.
    pub source: PathBuf,
    /// The id of pose `k` in the files written (pose and landmark ids never coincide).
    pub pose_ids: Vec<u64>,
    /// `steps[k]` leads from pose `k` to pose `k + 1`.
    pub steps: Vec<Step>,
    /// Landmark sightings (`PointInPose` or `BearingRange`) with the index of the pose that made
    /// each, in file order.
    pub sightings: Vec<(usize, RobotMeasurement)>,
    /// A reference trajectory in the world frame, one pose per chain pose, if the data set has one.
    pub reference: Option<Vec<Pose2>>,
}

/// The poses `[start, end)` of the chain that one robot gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// First pose index.
    pub start: usize,
    /// One past the last pose index.
    pub end: usize,
}

impl Chain {
    /// Number of poses.
    pub fn len(&self) -> usize {
        self.pose_ids.len()
    }

    /// Whether the chain has no poses.
    pub fn is_empty(&self) -> bool {
        self.pose_ids.is_empty()
    }

    /// Distinct landmark ids sighted.
    pub fn landmarks(&self) -> BTreeSet<u64> {
        self.sightings.iter().filter_map(|(_, m)| m.landmark()).collect()
    }

    /// `k` consecutive segments of (nearly) equal pose counts.
    ///
    /// # Errors
    /// [`Slam2dError::InvalidParameter`] if `k` is zero or exceeds the number of poses.
    pub fn segments(&self, k: usize) -> Result<Vec<Segment>> {
        let n = self.len();
        if k == 0 || k > n {
            return Err(Slam2dError::InvalidParameter(format!(
                "--robots must lie in 1..={n} (the poses of {}), got {k}",
                self.source.display()
            )));
        }
        Ok((0..k).map(|s| Segment { start: s * n / k, end: (s + 1) * n / k }).collect())
    }

    /// The robot files of the `k` segments, named `{prefix}1..{prefix}k` (zero-padded to sort):
    /// each re-based at its first pose (`FIX`ed at the origin), initial poses by dead reckoning,
    /// the odometry between segments dropped, landmark ids global. With a reference trajectory,
    /// also each robot's reference poses (world frame) by name.
    ///
    /// # Errors
    /// [`Slam2dError::InvalidParameter`] for a bad `k`; [`Slam2dError::Scenario`] naming a robot
    /// that shares fewer than two distinct landmarks with the others (its map could not be
    /// placed), with the ids it does share.
    pub fn split(&self, k: usize, prefix: &str) -> Result<Split> {
        let segments = self.segments(k)?;
        let width = k.to_string().len();
        let names: Vec<String> = (1..=k).map(|s| format!("{prefix}{s:0width$}")).collect();
        let mut owner = vec![0usize; self.len()];
        for (s, seg) in segments.iter().enumerate() {
            owner[seg.start..seg.end].fill(s);
        }
        let mut measurements: Vec<Vec<RobotMeasurement>> = vec![Vec::new(); k];
        for (s, seg) in segments.iter().enumerate() {
            for p in seg.start..seg.end.saturating_sub(1) {
                let step = &self.steps[p];
                measurements[s].push(RobotMeasurement::Between {
                    i: self.pose_ids[p],
                    j: self.pose_ids[p + 1],
                    z: step.z,
                    information: step.information,
                });
            }
        }
        // Sightings after the odometry, in file order, so that a reader sees the chain first.
        for (p, m) in &self.sightings {
            measurements[owner[*p]].push(m.clone());
        }
        if k > 1 {
            check_shared(&names, &measurements, &self.source)?;
        }
        let mut robots = Vec::with_capacity(k);
        let mut reference = BTreeMap::new();
        for ((seg, name), measurements) in segments.iter().zip(&names).zip(measurements) {
            let mut poses = BTreeMap::new();
            let mut at = Pose2::identity();
            for p in seg.start..seg.end {
                if p > seg.start {
                    at = at.compose(&self.steps[p - 1].z);
                }
                poses.insert(self.pose_ids[p], at);
            }
            if let Some(truth) = &self.reference {
                reference.insert(
                    name.clone(),
                    (seg.start..seg.end).map(|p| (self.pose_ids[p], truth[p])).collect(),
                );
            }
            robots.push(RobotFile {
                name: name.clone(),
                poses,
                landmarks: BTreeMap::new(),
                fix: self.pose_ids[seg.start],
                measurements,
                times: BTreeMap::new(),
            });
        }
        Ok(Split { robots, reference })
    }
}

/// The robots of a cut chain and their reference trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// One robot per segment, in name order.
    pub robots: Vec<RobotFile>,
    /// Reference poses per robot name (world frame), when the data set has them.
    pub reference: BTreeMap<String, BTreeMap<u64, Pose2>>,
}

impl Split {
    /// The scenario: the robots, and the reference trajectories as `truth_<NAME>.g2o`.
    pub fn into_scenario(self) -> Scenario {
        Scenario { robots: self.robots, truth_poses: self.reference, ..Scenario::default() }
    }
}

/// Every robot must share at least two distinct landmarks with the others, or nothing fixes
/// its base frame.
fn check_shared(
    names: &[String],
    measurements: &[Vec<RobotMeasurement>],
    source: &std::path::Path,
) -> Result<()> {
    let seen: Vec<BTreeSet<u64>> =
        measurements.iter().map(|ms| ms.iter().filter_map(|m| m.landmark()).collect()).collect();
    for (s, mine) in seen.iter().enumerate() {
        let others: BTreeSet<u64> =
            seen.iter().enumerate().filter(|(o, _)| *o != s).flat_map(|(_, l)| l.iter().copied()).collect();
        let shared: Vec<u64> = mine.intersection(&others).copied().collect();
        if shared.len() < 2 {
            return Err(Slam2dError::Scenario {
                path: source.to_path_buf(),
                message: format!(
                    "robot {} shares {} landmark(s) with the others ({:?}); at least two are needed to place \
                     its map: use fewer robots",
                    names[s],
                    shared.len(),
                    shared
                ),
            });
        }
    }
    Ok(())
}

/// The records of a single-vehicle data file: for each line that is not blank or a `#` comment,
/// its 1-based number, its tag (one of `kinds`, each with its count of fields after the tag) and
/// its fields after the tag.
///
/// # Errors
/// [`Slam2dError::Format`] naming the line: an unknown tag, a wrong field count.
pub(crate) fn records<'t>(
    path: &Path,
    text: &'t str,
    kinds: &[(&str, usize)],
) -> Result<Vec<(usize, &'t str, Vec<&'t str>)>> {
    let mut out = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = n + 1;
        let fields: Vec<&str> = raw.split_whitespace().collect();
        let Some((&tag, rest)) = fields.split_first() else { continue };
        if tag.starts_with('#') {
            continue;
        }
        let Some(&(_, count)) = kinds.iter().find(|(k, _)| *k == tag) else {
            let names: Vec<&str> = kinds.iter().map(|k| k.0).collect();
            return Err(format_error(
                path,
                line,
                format!("unknown record {tag:?} (expected {})", names.join(" or ")),
            ));
        };
        if rest.len() != count {
            return Err(format_error(
                path,
                line,
                format!("{tag} takes {count} fields, found {}", rest.len()),
            ));
        }
        out.push((line, tag, rest.to_vec()));
    }
    Ok(out)
}

/// `fields` as finite numbers.
///
/// # Errors
/// [`Slam2dError::Format`] naming the line and the first field that is not a finite number.
pub(crate) fn numbers(path: &Path, line: usize, fields: &[&str]) -> Result<Vec<f64>> {
    fields
        .iter()
        .map(|f| match f.parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(format_error(path, line, format!("{f:?} is not a finite number"))),
        })
        .collect()
}

/// A [`Slam2dError::Format`] of `path` at `line`.
pub(crate) fn format_error(path: &Path, line: usize, message: String) -> Slam2dError {
    Slam2dError::Format { path: path.to_path_buf(), line, message }
}

/// The information matrix of covariance `c`, if `c` is symmetric positive definite.
pub(crate) fn information3(c: Matrix3<f64>) -> Option<Matrix3<f64>> {
    c.cholesky().map(|ch| ch.inverse()).filter(|i| i.iter().all(|v| v.is_finite()))
}

/// The information matrix of covariance `c`, if `c` is symmetric positive definite.
pub(crate) fn information2(c: nalgebra::Matrix2<f64>) -> Option<nalgebra::Matrix2<f64>> {
    c.cholesky().map(|ch| ch.inverse()).filter(|i| i.iter().all(|v| v.is_finite()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point2;
    use nalgebra::Matrix2;

    fn chain(n: usize, sightings: &[(usize, u64)]) -> Chain {
        Chain {
            source: "x".into(),
            pose_ids: (0..n as u64).map(|k| 1000 + k).collect(),
            steps: (1..n)
                .map(|_| Step { z: Pose2::new(1.0, 0.0, 0.1), information: Matrix3::identity() })
                .collect(),
            sightings: sightings
                .iter()
                .map(|&(p, l)| {
                    (
                        p,
                        RobotMeasurement::PointInPose {
                            i: 1000 + p as u64,
                            l,
                            z: Point2::new(1.0, 0.0),
                            information: Matrix2::identity(),
                        },
                    )
                })
                .collect(),
            reference: None,
        }
    }

    #[test]
    fn segments_cover_the_chain_in_order() {
        let c = chain(10, &[]);
        let s = c.segments(3).unwrap();
        assert_eq!(
            s,
            vec![Segment { start: 0, end: 3 }, Segment { start: 3, end: 6 }, Segment { start: 6, end: 10 }]
        );
        assert!(c.segments(0).is_err() && c.segments(11).is_err());
    }

    #[test]
    fn split_rebases_each_segment_and_drops_the_step_between() {
        let c = chain(6, &[(0, 1), (1, 2), (3, 1), (4, 2)]);
        let split = c.split(2, "seg").unwrap();
        let [a, b] = &split.robots[..] else { panic!() };
        assert_eq!((a.name.as_str(), b.name.as_str()), ("seg1", "seg2"));
        assert_eq!((a.fix, b.fix), (1000, 1003));
        assert_eq!(b.poses[&1003], Pose2::identity());
        let p = b.poses[&1005];
        let want = Pose2::new(1.0, 0.0, 0.1).compose(&Pose2::new(1.0, 0.0, 0.1));
        assert!((p.x - want.x).abs() < 1e-15 && (p.theta - want.theta).abs() < 1e-15);
        let between = |r: &RobotFile| {
            r.measurements.iter().filter(|m| matches!(m, RobotMeasurement::Between { .. })).count()
        };
        assert_eq!((between(a), between(b)), (2, 2));
    }

    #[test]
    fn a_segment_sharing_one_landmark_is_named() {
        let c = chain(6, &[(0, 1), (1, 2), (3, 1), (4, 7)]);
        let e = c.split(2, "seg").unwrap_err().to_string();
        assert!(e.contains("robot seg1 shares 1 landmark(s) with the others ([1])"), "{e}");
    }
}
