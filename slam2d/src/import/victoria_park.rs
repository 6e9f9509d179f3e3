//! Import of Victoria Park (the iSAM/GTSAM `victoria_park.txt`) into a chain.
//!
//! `ODOMETRY i j dx dy dθ c11 c12 c13 c22 c23 c33` (covariance, g2o order) become steps with the
//! inverted covariance; `LANDMARK i l dx dy c11 c12 c22` (the landmark in pose `i`'s frame)
//! become, by default, bearing-range sightings read as GTSAM's `load2D` reads them: bearing
//! `atan2(dy, dx)`, range `hypot(dx, dy)`, and, for the isotropic covariance `c11 = c22` the file
//! carries, `σ_b = sqrt(c11 / 10)`, `σ_r = sqrt(c11)` (the covariance taken as the uncertainty
//! at 10 m). [`VictoriaParkOptions::cartesian`] keeps the point and its covariance instead.
//! Poses and landmarks share one numbering in the file and never collide; the ids are kept.

use super::chain::{Chain, Step, format_error, information2, information3, numbers, records};
use crate::error::{Result, Slam2dError};
use crate::format::RobotMeasurement;
use crate::geometry::{Point2, Pose2};
use nalgebra::{Matrix2, Matrix3};
use std::collections::BTreeMap;
use std::path::Path;

/// How the sightings are read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VictoriaParkOptions {
    /// Point-in-pose sightings with the file's covariance (`EDGE_SE2_XY`), instead of GTSAM's
    /// bearing-range reading.
    pub cartesian: bool,
}

/// GTSAM's `load2D` accepts an isotropic landmark covariance up to this difference of `c11`, `c22`.
const ISOTROPIC_TOLERANCE: f64 = 1e-4;

/// Reads `victoria_park.txt` from `text` (`path` names it in messages).
///
/// # Errors
/// [`Slam2dError::Format`] naming the line: a wrong field count, a number that is not finite, an
/// id that is not a non-negative integer, odometry that does not continue the chain from its
/// last pose, a sighting from a pose not yet reached, a covariance that is not positive
/// definite (or, for the bearing-range reading, not isotropic), a landmark id that is also a
/// pose id. [`Slam2dError::Scenario`] for a file without odometry.
pub fn parse_victoria_park(path: &Path, text: &str, options: VictoriaParkOptions) -> Result<Chain> {
    let error = |line: usize, message: String| format_error(path, line, message);
    let mut pose_index: BTreeMap<u64, usize> = BTreeMap::new();
    let mut pose_ids: Vec<u64> = Vec::new();
    let mut steps = Vec::new();
    let mut sightings = Vec::new();
    let mut landmark_line: BTreeMap<u64, usize> = BTreeMap::new();
    for (line, tag, fields) in records(path, text, &[("ODOMETRY", 11), ("LANDMARK", 7)])? {
        let id = |k: usize, what: &str| -> Result<u64> {
            fields[k]
                .parse::<u64>()
                .map_err(|_| error(line, format!("{what} {:?} is not a non-negative integer", fields[k])))
        };
        let values = numbers(path, line, &fields[2..])?;
        let (i, j) = (id(0, "pose")?, id(1, if tag == "ODOMETRY" { "pose" } else { "landmark" })?);
        if tag == "ODOMETRY" {
            if pose_ids.is_empty() {
                pose_index.insert(i, 0);
                pose_ids.push(i);
            }
            let last = pose_ids[pose_ids.len() - 1];
            if i != last {
                return Err(error(line, format!("odometry from pose {i}: the chain's last pose is {last}")));
            }
            if pose_index.contains_key(&j) {
                return Err(error(line, format!("odometry reaches pose {j} a second time")));
            }
            let (dx, dy, dt) = (values[0], values[1], values[2]);
            let (c11, c12, c13, c22, c23, c33) =
                (values[3], values[4], values[5], values[6], values[7], values[8]);
            let c = Matrix3::new(c11, c12, c13, c12, c22, c23, c13, c23, c33);
            let information = information3(c)
                .ok_or_else(|| error(line, "the odometry covariance is not positive definite".into()))?;
            pose_index.insert(j, pose_ids.len());
            pose_ids.push(j);
            steps.push(Step { z: Pose2::new(dx, dy, dt), information });
        } else {
            let Some(&p) = pose_index.get(&i) else {
                return Err(error(
                    line,
                    format!("sighting from pose {i}, which no odometry has reached yet"),
                ));
            };
            let (dx, dy, c11, c12, c22) = (values[0], values[1], values[2], values[3], values[4]);
            let c = Matrix2::new(c11, c12, c12, c22);
            let m = if options.cartesian {
                let information = information2(c)
                    .ok_or_else(|| error(line, "the landmark covariance is not positive definite".into()))?;
                RobotMeasurement::PointInPose { i, l: j, z: Point2::new(dx, dy), information }
            } else {
                if (c11 - c22).abs() >= ISOTROPIC_TOLERANCE || c12 != 0.0 || c11 <= 0.0 {
                    return Err(error(
                        line,
                        format!(
                            "covariance ({c11} {c12} {c22}) is not isotropic, so GTSAM's bearing-range reading does \
                             not apply: import with --cartesian"
                        ),
                    ));
                }
                let range = dx.hypot(dy);
                if range == 0.0 {
                    return Err(error(line, "a sighting at range 0 has no bearing".into()));
                }
                RobotMeasurement::BearingRange {
                    i,
                    l: j,
                    bearing: dy.atan2(dx),
                    range,
                    bearing_sigma: (c11 / 10.0).sqrt(),
                    range_sigma: c11.sqrt(),
                }
            };
            landmark_line.entry(j).or_insert(line);
            sightings.push((p, m));
        }
    }
    if steps.is_empty() {
        return Err(Slam2dError::Scenario {
            path: path.to_path_buf(),
            message: "no ODOMETRY records".into(),
        });
    }
    if let Some((l, line)) = landmark_line.iter().find(|(l, _)| pose_index.contains_key(l)) {
        return Err(error(*line, format!("landmark {l} has the id of a pose")));
    }
    Ok(Chain { source: path.to_path_buf(), pose_ids, steps, sightings, reference: None })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "ODOMETRY 0 1 1 0 0.1 0.0001 0 0 4e-06 0 4e-06\n\
                        LANDMARK 1 2 3 4 0.4 0 0.4\n\
                        ODOMETRY 1 3 1 0 0 0.0001 0 0 4e-06 0 4e-06\n";

    #[test]
    fn reads_odometry_and_gtsam_bearing_range() {
        let c = parse_victoria_park(Path::new("vp"), TEXT, VictoriaParkOptions::default()).unwrap();
        assert_eq!(c.pose_ids, vec![0, 1, 3]);
        assert!((c.steps[0].information[(0, 0)] - 1e4).abs() < 1e-6);
        assert!((c.steps[0].information[(2, 2)] - 2.5e5).abs() < 1e-3);
        let RobotMeasurement::BearingRange { i, l, bearing, range, bearing_sigma, range_sigma } =
            c.sightings[0].1
        else {
            panic!()
        };
        assert_eq!((i, l, c.sightings[0].0), (1, 2, 1));
        assert!((range - 5.0).abs() < 1e-15 && (bearing - 4f64.atan2(3.0)).abs() < 1e-15);
        assert!((bearing_sigma - 0.2).abs() < 1e-15 && (range_sigma - 0.4f64.sqrt()).abs() < 1e-15);
        let c = parse_victoria_park(Path::new("vp"), TEXT, VictoriaParkOptions { cartesian: true }).unwrap();
        assert!(
            matches!(c.sightings[0].1, RobotMeasurement::PointInPose { information, .. } if (information[(0, 0)] - 2.5).abs() < 1e-12)
        );
    }

    #[test]
    fn bad_lines_are_named() {
        let check = |text: &str, want: &str| {
            let e = parse_victoria_park(Path::new("vp"), text, VictoriaParkOptions::default())
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{e} lacks {want}");
        };
        check("ODOMETRY 0 1 1 0 0\n", "vp:1: ODOMETRY takes 11 fields, found 5");
        check("ODOMETRY 0 1 1 0 nan 1 0 0 1 0 1\n", "vp:1: \"nan\" is not a finite number");
        check(
            "ODOMETRY 0 1 1 0 0 1 0 0 1 0 1\nODOMETRY 0 2 1 0 0 1 0 0 1 0 1\n",
            "vp:2: odometry from pose 0: the chain's last pose is 1",
        );
        check("ODOMETRY 0 1 1 0 0 1 0 0 -1 0 1\n", "vp:1: the odometry covariance is not positive definite");
        check("ODOMETRY 0 1 1 0 0 1 0 0 1 0 1\nLANDMARK 5 9 1 1 1 0 1\n", "vp:2: sighting from pose 5");
        check(
            "ODOMETRY 0 1 1 0 0 1 0 0 1 0 1\nLANDMARK 1 9 1 1 1 0 2\n",
            "vp:2: covariance (1 0 2) is not isotropic",
        );
        check(
            "ODOMETRY 0 1 1 0 0 1 0 0 1 0 1\nLANDMARK 1 0 1 1 1 0 1\n",
            "vp:2: landmark 0 has the id of a pose",
        );
        check("POINT 1 2\n", "vp:1: unknown record \"POINT\"");
        check("LANDMARK -1 2 1 1 1 0 1\n", "vp:1: pose \"-1\" is not a non-negative integer");
        check("\n", "no ODOMETRY records");
    }
}
