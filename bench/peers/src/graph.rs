//! The centralized graph `cfgslam solve --method centralized --export-graph G` writes: read into
//! plain numbers, so each peer builds its own problem from the same factors and start.

use std::collections::BTreeMap;
use std::fmt;

use nalgebra::{Matrix2, Matrix3};

/// A pose `(x, y, θ)`.
pub type Pose = [f64; 3];
/// A point `(x, y)`.
pub type Point = [f64; 2];

/// One factor of the exported graph, with its information matrix.
#[derive(Debug, Clone)]
pub enum Factor {
    /// `EDGE_SE2 i j x y θ info(6)`: pose `j` seen from pose `i`.
    Between { i: u64, j: u64, z: Pose, info: Matrix3<f64> },
    /// `EDGE_PRIOR_SE2 i x y θ info(6)`.
    PosePrior { i: u64, z: Pose, info: Matrix3<f64> },
    /// `BR i j bearing range σ_bearing σ_range`.
    BearingRange { i: u64, j: u64, bearing: f64, range: f64, sigmas: [f64; 2] },
    /// `EDGE_XY_XY a b dx dy info(3)`: `b − a`.
    PointBetween { a: u64, b: u64, z: Point, info: Matrix2<f64> },
    /// `EDGE_PRIOR_XY a x y info(3)`.
    PointPrior { a: u64, z: Point, info: Matrix2<f64> },
}

/// The whole graph: start values, factors and the pose held fixed (`FIX`).
#[derive(Debug, Default)]
pub struct Graph {
    /// Start of every pose, by id.
    pub poses: BTreeMap<u64, Pose>,
    /// Start of every point, by id.
    pub points: BTreeMap<u64, Point>,
    /// The factors, in file order.
    pub factors: Vec<Factor>,
    /// The pose held at its start.
    pub fixed: Option<u64>,
    /// Whether the pose factors measure their error by SE(2)'s logarithm (cfgslam's
    /// `--pose-error logmap`, GTSAM's default) instead of the error pose's coordinates.
    pub logmap: bool,
}

/// What is wrong with the file, and where.
#[derive(Debug)]
pub struct ReadError {
    /// `file:line`.
    pub at: String,
    /// What is wrong there.
    pub what: String,
}

impl fmt::Display for ReadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.at, self.what)
    }
}

impl std::error::Error for ReadError {}

fn info3(a: &[f64]) -> Matrix3<f64> {
    Matrix3::new(a[0], a[1], a[2], a[1], a[3], a[4], a[2], a[4], a[5])
}

fn info2(a: &[f64]) -> Matrix2<f64> {
    Matrix2::new(a[0], a[1], a[1], a[2])
}

impl Graph {
    /// Reads `path`; every line it does not know is refused with its place.
    pub fn read(path: &str) -> Result<Graph, ReadError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ReadError { at: path.to_string(), what: e.to_string() })?;
        let mut graph = Graph::default();
        for (n, line) in text.lines().enumerate() {
            let at = || format!("{path}:{}", n + 1);
            let fields: Vec<&str> = line.split_whitespace().collect();
            let Some(&tag) = fields.first() else { continue };
            if tag.starts_with('#') {
                continue;
            }
            let numbers = |count: usize| -> Result<Vec<f64>, ReadError> {
                if fields.len() != count + 1 {
                    return Err(ReadError {
                        at: at(),
                        what: format!("{tag} takes {count} numbers, found {}", fields.len() - 1),
                    });
                }
                fields[1..]
                    .iter()
                    .map(|s| {
                        s.parse::<f64>()
                            .map_err(|_| ReadError { at: at(), what: format!("`{s}` is not a number") })
                    })
                    .collect()
            };
            let id = |v: f64| -> Result<u64, ReadError> {
                if v >= 0.0 && v.fract() == 0.0 {
                    Ok(v as u64)
                } else {
                    Err(ReadError { at: at(), what: format!("`{v}` is not an id") })
                }
            };
            match tag {
                "VERTEX_SE2" => {
                    let v = numbers(4)?;
                    graph.poses.insert(id(v[0])?, [v[1], v[2], v[3]]);
                }
                "VERTEX_XY" => {
                    let v = numbers(3)?;
                    graph.points.insert(id(v[0])?, [v[1], v[2]]);
                }
                "FIX" => graph.fixed = Some(id(numbers(1)?[0])?),
                "EDGE_SE2" => {
                    let v = numbers(11)?;
                    graph.factors.push(Factor::Between {
                        i: id(v[0])?,
                        j: id(v[1])?,
                        z: [v[2], v[3], v[4]],
                        info: info3(&v[5..]),
                    });
                }
                "EDGE_PRIOR_SE2" => {
                    let v = numbers(10)?;
                    graph.factors.push(Factor::PosePrior {
                        i: id(v[0])?,
                        z: [v[1], v[2], v[3]],
                        info: info3(&v[4..]),
                    });
                }
                "BR" => {
                    let v = numbers(6)?;
                    graph.factors.push(Factor::BearingRange {
                        i: id(v[0])?,
                        j: id(v[1])?,
                        bearing: v[2],
                        range: v[3],
                        sigmas: [v[4], v[5]],
                    });
                }
                "EDGE_XY_XY" => {
                    let v = numbers(7)?;
                    graph.factors.push(Factor::PointBetween {
                        a: id(v[0])?,
                        b: id(v[1])?,
                        z: [v[2], v[3]],
                        info: info2(&v[4..]),
                    });
                }
                "EDGE_PRIOR_XY" => {
                    let v = numbers(6)?;
                    graph.factors.push(Factor::PointPrior {
                        a: id(v[0])?,
                        z: [v[1], v[2]],
                        info: info2(&v[3..]),
                    });
                }
                other => {
                    return Err(ReadError {
                        at: at(),
                        what: format!("`{other}` is not a factor the peers are given"),
                    });
                }
            }
        }
        for f in &graph.factors {
            let (poses, points): (&[u64], &[u64]) = match f {
                Factor::Between { i, j, .. } => (&[*i, *j], &[]),
                Factor::PosePrior { i, .. } => (std::slice::from_ref(i), &[]),
                Factor::BearingRange { i, j, .. } => (std::slice::from_ref(i), std::slice::from_ref(j)),
                Factor::PointBetween { a, b, .. } => (&[], &[*a, *b]),
                Factor::PointPrior { a, .. } => (&[], std::slice::from_ref(a)),
            };
            if let Some(k) = poses.iter().find(|k| !graph.poses.contains_key(k)) {
                return Err(ReadError {
                    at: path.to_string(),
                    what: format!("a factor names pose {k}, which has no VERTEX_SE2"),
                });
            }
            if let Some(k) = points.iter().find(|k| !graph.points.contains_key(k)) {
                return Err(ReadError {
                    at: path.to_string(),
                    what: format!("a factor names point {k}, which has no VERTEX_XY"),
                });
            }
        }
        Ok(graph)
    }
}
