//! Import of the DLR Spatial Cognition data set (the `.circles` landmark file and the reference
//! trajectory `truth.txt`) into a chain.
//!
//! `STEP dX dY dθ cXX cXY cYY cXθ cYθ cθθ` leads from the previous pose to the next one (the
//! covariance in the data set's order, inverted into g2o's); the `LANDMARK_C pX pY quality cXX cXY
//! cYY id` lines after it are sightings from the pose it reached, kept as points in the robot
//! frame with their inverted covariance (`EDGE_SE2_XY`). The robot frame has the robot moving
//! along -y; odometry and sightings share it, so it is used as it is. Pose `k` gets the id
//! `pose_id_offset + k`, above every landmark id.
//!
//! `truth.txt` is the data set's own least-squares estimate of the trajectory (not an independent
//! measurement); only its first three numbers per line are read.

use super::chain::{Chain, Step, format_error, information2, information3, numbers, records};
use crate::error::{Result, Slam2dError};
use crate::format::RobotMeasurement;
use crate::geometry::{Point2, Pose2};
use nalgebra::{Matrix2, Matrix3};
use std::collections::BTreeSet;
use std::path::Path;

/// Ids of the data set's landmarks with known association errors (its README: sightings more
/// than 0.5 m from their id's mean): 179 and 331 are two landmarks each; 191, 310, 22, 27, 186
/// and 217 have stray sightings.
pub const DLR_MISASSOCIATED: [u64; 8] = [179, 331, 191, 310, 22, 27, 186, 217];

/// Import settings.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DlrOptions {
    /// Landmark ids whose sightings are dropped.
    pub drop_landmarks: BTreeSet<u64>,
}

/// Pose ids start here unless a landmark id is as large; then at the next power of ten above it.
const POSE_ID_OFFSET: u64 = 100_000;

/// Reads a `.circles` file from `text` (`path` names it in messages).
///
/// # Errors
/// [`Slam2dError::Format`] naming the line: a wrong field count, a number that is not finite, a
/// landmark id that is not a non-negative integer, a covariance that is not positive definite.
/// [`Slam2dError::Scenario`] for a file without `STEP` records.
pub fn parse_dlr(path: &Path, text: &str, options: &DlrOptions) -> Result<Chain> {
    let error = |line: usize, message: String| format_error(path, line, message);
    let mut steps = Vec::new();
    // (pose index, landmark, point, information)
    let mut seen: Vec<(usize, u64, Point2, Matrix2<f64>)> = Vec::new();
    for (line, tag, fields) in records(path, text, &[("STEP", 9), ("LANDMARK_C", 7)])? {
        let v = numbers(path, line, &fields[..if tag == "STEP" { 9 } else { 6 }])?;
        if tag == "STEP" {
            let (dx, dy, dt) = (v[0], v[1], v[2]);
            let (cxx, cxy, cyy, cxt, cyt, ctt) = (v[3], v[4], v[5], v[6], v[7], v[8]);
            let c = Matrix3::new(cxx, cxy, cxt, cxy, cyy, cyt, cxt, cyt, ctt);
            let information = information3(c)
                .ok_or_else(|| error(line, "the step covariance is not positive definite".into()))?;
            steps.push(Step { z: Pose2::new(dx, dy, dt), information });
        } else {
            let id = fields[6].parse::<u64>().map_err(|_| {
                error(line, format!("landmark id {:?} is not a non-negative integer", fields[6]))
            })?;
            if options.drop_landmarks.contains(&id) {
                continue;
            }
            let (px, py, cxx, cxy, cyy) = (v[0], v[1], v[3], v[4], v[5]);
            let information = information2(Matrix2::new(cxx, cxy, cxy, cyy))
                .ok_or_else(|| error(line, "the sighting covariance is not positive definite".into()))?;
            seen.push((steps.len(), id, Point2::new(px, py), information));
        }
    }
    if steps.is_empty() {
        return Err(Slam2dError::Scenario { path: path.to_path_buf(), message: "no STEP records".into() });
    }
    let largest = seen.iter().map(|s| s.1).max().unwrap_or(0);
    let mut offset = Some(POSE_ID_OFFSET);
    while let Some(o) = offset.filter(|o| *o <= largest) {
        offset = o.checked_mul(10);
    }
    let Some(offset) = offset.filter(|o| o.checked_add(steps.len() as u64).is_some()) else {
        return Err(Slam2dError::Scenario {
            path: path.to_path_buf(),
            message: format!("landmark id {largest} leaves no room for pose ids above it"),
        });
    };
    let pose_ids = (0..=steps.len() as u64).map(|k| offset + k).collect();
    let sightings = seen
        .into_iter()
        .map(|(p, l, z, information)| {
            (p, RobotMeasurement::PointInPose { i: offset + p as u64, l, z, information })
        })
        .collect();
    Ok(Chain { source: path.to_path_buf(), pose_ids, steps, sightings, reference: None })
}

/// Reads the reference trajectory `truth.txt`: one `[x, y, θ, …]` line per pose.
///
/// # Errors
/// [`Slam2dError::Format`] naming a line that is not a bracketed list of at least three finite
/// numbers.
pub fn parse_dlr_reference(path: &Path, text: &str) -> Result<Vec<Pose2>> {
    let mut out = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let error = |message: String| Slam2dError::Format { path: path.to_path_buf(), line: n + 1, message };
        let inner = line
            .strip_prefix('[')
            .and_then(|l| l.strip_suffix(']'))
            .ok_or_else(|| error("expected a list [x, y, theta, ...]".into()))?;
        let mut numbers = inner.split(',').map(str::trim);
        let mut xyt = [0.0; 3];
        for x in &mut xyt {
            let f = numbers.next().unwrap_or("");
            *x = match f.parse::<f64>() {
                Ok(v) if v.is_finite() => v,
                _ => return Err(error(format!("{f:?} is not a finite number"))),
            };
        }
        out.push(Pose2::new(xyt[0], xyt[1], xyt[2]));
    }
    Ok(out)
}

/// Attaches the reference trajectory to the chain.
///
/// # Errors
/// [`Slam2dError::Scenario`] if it does not have one pose per chain pose.
pub fn with_reference(mut chain: Chain, path: &Path, reference: Vec<Pose2>) -> Result<Chain> {
    if reference.len() != chain.len() {
        return Err(Slam2dError::Scenario {
            path: path.to_path_buf(),
            message: format!(
                "{} poses, but {} has {} ({} STEP records)",
                reference.len(),
                chain.source.display(),
                chain.len(),
                chain.steps.len()
            ),
        });
    }
    chain.reference = Some(reference);
    Ok(chain)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "STEP\t0.1\t-0.15\t0.01\t1.6E-05\t0\t1.4E-05\t0\t0\t0.00026\n\
                        LANDMARK_C\t-0.25\t-3.1\t0.93\t0.0017\t0.00016\t0.0037\t6\t\t\n\
                        LANDMARK_C\t0.4\t-3.0\t0.82\t0.0017\t0.0\t0.0036\t23001\t\t\n";

    #[test]
    fn reads_steps_and_sightings_from_the_pose_reached() {
        let c = parse_dlr(Path::new("d"), TEXT, &DlrOptions::default()).unwrap();
        assert_eq!(c.pose_ids, vec![100_000, 100_001]);
        assert!((c.steps[0].information[(2, 2)] - 1.0 / 0.00026).abs() < 1e-6);
        assert_eq!(c.sightings.len(), 2);
        assert!(matches!(c.sightings[1], (1, RobotMeasurement::PointInPose { i: 100_001, l: 23001, .. })));
        let drop = DlrOptions { drop_landmarks: [6].into() };
        assert_eq!(parse_dlr(Path::new("d"), TEXT, &drop).unwrap().sightings.len(), 1);
        let big = TEXT.replace("23001", "4000000");
        assert_eq!(parse_dlr(Path::new("d"), &big, &DlrOptions::default()).unwrap().pose_ids[0], 10_000_000);
    }

    #[test]
    fn reference_poses_are_read_and_counted() {
        let t = "[0.0, 0.0, 0.0, 0.0]\n[1.5, -2, 0.25, 1e-5]\n";
        let r = parse_dlr_reference(Path::new("t"), t).unwrap();
        assert_eq!(r[1], Pose2::new(1.5, -2.0, 0.25));
        let c = parse_dlr(Path::new("d"), TEXT, &DlrOptions::default()).unwrap();
        assert!(with_reference(c.clone(), Path::new("t"), r).is_ok());
        let e = with_reference(c, Path::new("t"), vec![Pose2::identity()]).unwrap_err().to_string();
        assert!(e.contains("t: 1 poses, but d has 2"), "{e}");
        let e = parse_dlr_reference(Path::new("t"), "[1, 2]\n").unwrap_err().to_string();
        assert!(e.contains("t:1: \"\" is not a finite number"), "{e}");
    }

    #[test]
    fn bad_lines_are_named() {
        let check = |text: &str, want: &str| {
            let e = parse_dlr(Path::new("d"), text, &DlrOptions::default()).unwrap_err().to_string();
            assert!(e.contains(want), "{e} lacks {want}");
        };
        check("STEP 1 2\n", "d:1: STEP takes 9 fields, found 2");
        check("STEP 0 0 0 1 0 1 0 0 1\nLANDMARK_C 1 1 0.9 1 0 1 x\n", "d:2: landmark id \"x\"");
        check("STEP 0 0 0 1 2 1 0 0 1\n", "d:1: the step covariance is not positive definite");
        check("STEP 0 0 inf 1 0 1 0 0 1\n", "d:1: \"inf\" is not a finite number");
        check("LANDMARK_C 1 1 0.9 1 0 1 3\n", "no STEP records");
        check("ODOMETRY 1\n", "d:1: unknown record \"ODOMETRY\"");
    }
}
