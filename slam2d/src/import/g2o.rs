//! Import of a plain g2o 2D pose graph into a one-robot scenario.
//!
//! Reads `VERTEX_SE2 id x y θ` and `EDGE_SE2 i j dx dy dθ I11 I12 I13 I22 I23 I33` (g2o's order,
//! information matrices), TORO's `VERTEX2` and `EDGE2 i j dx dy dθ I11 I12 I22 I33 I13 I23` (its
//! own order of the same upper triangle), and `FIX id`. Edges may run backwards (`j < i`) and
//! two edges may join the same poses; both are kept as they are. A file without vertex lines
//! (M3500, CSAIL) starts from the composed odometry chain, as GTSAM's `readG2o` leaves it to its
//! caller to do: pose `k + 1` is pose `k` composed with the first edge between `k` and `k + 1`
//! (inverted when it runs backwards), from the lowest id at the origin.

use super::chain::{format_error, numbers, records};
use crate::error::{Result, Slam2dError};
use crate::format::{RobotFile, RobotMeasurement, Scenario, valid_robot_name};
use crate::geometry::Pose2;
use nalgebra::Matrix3;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// A pose graph read from a g2o file.
#[derive(Debug, Clone)]
pub struct PoseGraph {
    /// The graph as one robot's file.
    pub robot: RobotFile,
    /// Whether the initial values were composed from the odometry chain (the file has no vertex
    /// lines).
    pub composed: bool,
    /// Edges between consecutive ids (the odometry chain), and the others (loop closures).
    pub chain_edges: usize,
    /// Edges that are not between consecutive ids.
    pub other_edges: usize,
}

impl PoseGraph {
    /// The one-robot scenario of this graph.
    pub fn into_scenario(self) -> Scenario {
        Scenario {
            robots: vec![self.robot],
            shared: None,
            truth_landmarks: None,
            truth_poses: BTreeMap::new(),
        }
    }
}

/// Reads a g2o pose graph from `text` (`path` names it in messages) as robot `name`.
///
/// # Errors
/// [`Slam2dError::Format`] naming the line: a record other than those above (landmark lines
/// included: a scenario's robot files take those as they are), a wrong field count, a number
/// that is not finite, an id that is not a non-negative integer, a pose given twice, an edge from
/// a pose to itself, an information matrix that is not positive definite, an edge or `FIX` on a
/// pose without a vertex in a file that has vertices; in a file without vertices, a pose that the
/// odometry chain does not reach. [`Slam2dError::Scenario`] for a file without edges, or a
/// `name` that is not a robot name.
pub fn parse_g2o(path: &Path, text: &str, name: &str) -> Result<PoseGraph> {
    let error = |line: usize, message: String| format_error(path, line, message);
    if !valid_robot_name(name) {
        return Err(Slam2dError::Scenario {
            path: path.to_path_buf(),
            message: format!("{name:?} is not a robot name ([A-Za-z0-9_-], 1 to 64 characters)"),
        });
    }
    let kinds = [("VERTEX_SE2", 4), ("VERTEX2", 4), ("EDGE_SE2", 11), ("EDGE2", 11), ("FIX", 1)];
    let mut poses: BTreeMap<u64, Pose2> = BTreeMap::new();
    let mut fix: Option<(u64, usize)> = None;
    let mut edges: Vec<(usize, u64, u64, Pose2, Matrix3<f64>)> = Vec::new();
    for (line, tag, fields) in records(path, text, &kinds)? {
        let id = |k: usize| -> Result<u64> {
            fields[k]
                .parse::<u64>()
                .map_err(|_| error(line, format!("pose id {:?} is not a non-negative integer", fields[k])))
        };
        match tag {
            "VERTEX_SE2" | "VERTEX2" => {
                let i = id(0)?;
                let v = numbers(path, line, &fields[1..])?;
                if poses.insert(i, Pose2::new(v[0], v[1], v[2])).is_some() {
                    return Err(error(line, format!("pose {i} is given a second time")));
                }
            }
            "FIX" => fix = Some((id(0)?, line)),
            _ => {
                let (i, j) = (id(0)?, id(1)?);
                if i == j {
                    return Err(error(line, format!("an edge from pose {i} to itself")));
                }
                let v = numbers(path, line, &fields[2..])?;
                // The upper triangle: g2o row by row; TORO xx, xy, yy, θθ, xθ, yθ.
                let (i11, i12, i13, i22, i23, i33) = if tag == "EDGE_SE2" {
                    (v[3], v[4], v[5], v[6], v[7], v[8])
                } else {
                    (v[3], v[4], v[7], v[5], v[8], v[6])
                };
                let information = Matrix3::new(i11, i12, i13, i12, i22, i23, i13, i23, i33);
                if information.cholesky().is_none() {
                    return Err(error(line, "the information matrix is not positive definite".into()));
                }
                edges.push((line, i, j, Pose2::new(v[0], v[1], v[2]), information));
            }
        }
    }
    if edges.is_empty() {
        return Err(Slam2dError::Scenario {
            path: path.to_path_buf(),
            message: "no EDGE_SE2 or EDGE2 lines".into(),
        });
    }
    let composed = poses.is_empty();
    if composed {
        poses = composed_chain(path, &edges)?;
    } else {
        for &(line, i, j, ..) in &edges {
            if let Some(k) = [i, j].into_iter().find(|k| !poses.contains_key(k)) {
                return Err(error(line, format!("an edge on pose {k}, which has no VERTEX_SE2 line")));
            }
        }
    }
    let fix = match fix {
        Some((k, line)) if !poses.contains_key(&k) => {
            return Err(error(line, format!("FIX names pose {k}, which the graph does not have")));
        }
        Some((k, _)) => k,
        None => poses.keys().next().copied().unwrap_or_default(),
    };
    let chain_edges = edges.iter().filter(|(_, i, j, ..)| i.abs_diff(*j) == 1).count();
    let measurements = edges
        .iter()
        .map(|&(_, i, j, z, information)| RobotMeasurement::Between { i, j, z, information })
        .collect();
    let robot = RobotFile {
        name: name.to_string(),
        poses,
        landmarks: BTreeMap::new(),
        fix,
        measurements,
        times: BTreeMap::new(),
    };
    Ok(PoseGraph { robot, composed, chain_edges, other_edges: edges.len() - chain_edges })
}

/// Initial poses composed along the odometry chain, from the lowest id at the origin.
fn composed_chain(
    path: &Path,
    edges: &[(usize, u64, u64, Pose2, Matrix3<f64>)],
) -> Result<BTreeMap<u64, Pose2>> {
    let ids: BTreeSet<u64> = edges.iter().flat_map(|(_, i, j, ..)| [*i, *j]).collect();
    let mut step: BTreeMap<u64, Pose2> = BTreeMap::new();
    for &(_, i, j, z, _) in edges {
        if j == i + 1 {
            step.entry(i).or_insert(z);
        } else if i == j + 1 {
            step.entry(j).or_insert_with(|| z.inverse());
        }
    }
    let mut poses = BTreeMap::new();
    let mut ids = ids.into_iter();
    // The caller has at least one edge, so at least two ids.
    let Some(first) = ids.next() else { return Ok(poses) };
    let mut last = (first, Pose2::identity());
    poses.insert(first, last.1);
    for k in ids {
        let from = last.0;
        let z = step.get(&from).filter(|_| k == from + 1).ok_or_else(|| {
            let line = edges.iter().find(|(_, i, j, ..)| *i == k || *j == k).map_or(0, |e| e.0);
            format_error(
                path,
                line,
                format!(
                    "the file has no VERTEX_SE2 lines, so its poses are composed along the odometry chain, \
                     but no edge joins pose {k} to pose {}",
                    k - 1
                ),
            )
        })?;
        let pose = last.1.compose(z);
        poses.insert(k, pose);
        last = (k, pose);
    }
    Ok(poses)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<PoseGraph> {
        parse_g2o(Path::new("g.g2o"), text, "g")
    }

    const SQUARE: &str = "EDGE_SE2 0 1 1 0 1.5707963267948966 1 0 0 1 0 1\n\
                          EDGE_SE2 1 2 1 0 1.5707963267948966 1 0 0 1 0 1\n\
                          EDGE_SE2 3 2 0 1 -1.5707963267948966 1 0 0 1 0 1\n\
                          EDGE_SE2 3 0 1 0 1.5707963267948966 1 0 0 1 0 1\n";

    #[test]
    fn a_file_without_vertices_starts_from_the_composed_chain() {
        let g = parse(SQUARE).unwrap();
        assert!(g.composed);
        assert_eq!((g.chain_edges, g.other_edges), (3, 1));
        let p = &g.robot.poses;
        assert!((p[&1].x - 1.0).abs() < 1e-12 && p[&1].y.abs() < 1e-12);
        assert!((p[&2].x - 1.0).abs() < 1e-12 && (p[&2].y - 1.0).abs() < 1e-12);
        // Pose 3 through the backward edge 3 -> 2, inverted.
        assert!(p[&3].x.abs() < 1e-12 && (p[&3].y - 1.0).abs() < 1e-12, "{:?}", p[&3]);
        assert_eq!(g.robot.fix, 0);
    }

    #[test]
    fn toro_and_g2o_orders_give_the_same_information() {
        let g2o =
            parse("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 100 2 3 200 4 300\n").unwrap();
        let toro = parse("VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nEDGE2 0 1 1 0 0 100 2 200 300 3 4\n").unwrap();
        assert_eq!(g2o.robot.measurements, toro.robot.measurements);
        let RobotMeasurement::Between { information, .. } = &g2o.robot.measurements[0] else { panic!() };
        assert_eq!((information[(0, 2)], information[(1, 2)], information[(2, 2)]), (3.0, 4.0, 300.0));
    }

    #[test]
    fn what_is_refused_is_named_with_its_line() {
        let cases = [
            ("VERTEX_SE2 0 0 0 0\nVERTEX_XY 5 1 2\n", "g.g2o:2", "unknown record"),
            (
                "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n",
                "g.g2o:2",
                "pose 1, which has no VERTEX_SE2",
            ),
            ("EDGE_SE2 0 0 1 0 0 1 0 0 1 0 1\n", "g.g2o:1", "to itself"),
            ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 0 1 0 0\n", "g.g2o:2", "second time"),
            ("EDGE_SE2 0 1 1 0 0 1 0 0 1 0 -1\n", "g.g2o:1", "not positive definite"),
            ("EDGE_SE2 0 1 1 0 x 1 0 0 1 0 1\n", "g.g2o:1", "x"),
            ("EDGE_SE2 0 1 1 0 0 1 0 0 1 0\n", "g.g2o:1", "takes 11 fields"),
            (
                "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 2 3 1 0 0 1 0 0 1 0 1\n",
                "g.g2o:2",
                "no edge joins pose 2",
            ),
            ("EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nFIX 7\n", "g.g2o:2", "FIX names pose 7"),
        ];
        for (text, place, what) in cases {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(place) && e.contains(what), "{e:?} should name {place} and {what:?}");
        }
        assert!(parse("# nothing\n").unwrap_err().to_string().contains("no EDGE_SE2"));
        assert!(parse_g2o(Path::new("g.g2o"), SQUARE, "bad name").is_err());
    }
}
