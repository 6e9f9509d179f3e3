//! `shared.g2o`: measurements between landmarks, in the frame of the scenario's first robot.

use super::lines::{Parser, fmt_info2};
use crate::error::Result;
#[cfg(doc)]
use crate::error::Slam2dError;
use crate::geometry::Point2;
use nalgebra::Matrix2;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

/// A factor line of `shared.g2o` (global frame).
#[derive(Debug, Clone, PartialEq)]
pub enum SharedMeasurement {
    /// `EDGE_XY_XY a b dx dy I…`: `b − a = z`.
    Displacement {
        /// From.
        a: u64,
        /// To.
        b: u64,
        /// Displacement.
        z: Point2,
        /// Information matrix.
        information: Matrix2<f64>,
    },
    /// `EDGE_PRIOR_XY a x y I…`.
    PointPrior {
        /// Point.
        a: u64,
        /// Prior mean.
        z: Point2,
        /// Information matrix.
        information: Matrix2<f64>,
    },
}

impl SharedMeasurement {
    /// The points involved.
    pub fn points(&self) -> Vec<u64> {
        match self {
            SharedMeasurement::Displacement { a, b, .. } => vec![*a, *b],
            SharedMeasurement::PointPrior { a, .. } => vec![*a],
        }
    }
}

/// `shared.g2o`: factors between shared variables that belong to no robot.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SharedFile {
    /// Initial estimates (global frame).
    pub points: BTreeMap<u64, Point2>,
    /// The factors, counted once.
    pub measurements: Vec<SharedMeasurement>,
}

/// Parses `shared.g2o`.
///
/// # Errors
/// [`Slam2dError::Format`] naming the line.
pub fn parse_shared_file(path: &Path, text: &str) -> Result<SharedFile> {
    let p = Parser { path };
    let mut shared = SharedFile::default();
    for l in p.lines(text) {
        match l.fields[0] {
            "VERTEX_XY" => {
                p.arity(&l, 3, "id x y")?;
                let id = p.id(&l, 1)?;
                if shared.points.insert(id, Point2::new(p.num(&l, 2)?, p.num(&l, 3)?)).is_some() {
                    return Err(p.err(l.number, format!("duplicate VERTEX_XY {id}")));
                }
            }
            "EDGE_XY_XY" => {
                p.arity(&l, 7, "a b dx dy I11 I12 I22")?;
                let (a, b) = (p.id(&l, 1)?, p.id(&l, 2)?);
                if a == b {
                    return Err(p.err(l.number, format!("EDGE_XY_XY from point {a} to itself")));
                }
                let z = Point2::new(p.num(&l, 3)?, p.num(&l, 4)?);
                let information = p.info2(&l, 5)?;
                shared.measurements.push(SharedMeasurement::Displacement { a, b, z, information });
            }
            "EDGE_PRIOR_XY" => {
                p.arity(&l, 6, "a x y I11 I12 I22")?;
                let a = p.id(&l, 1)?;
                let z = Point2::new(p.num(&l, 2)?, p.num(&l, 3)?);
                let information = p.info2(&l, 4)?;
                shared.measurements.push(SharedMeasurement::PointPrior { a, z, information });
            }
            other => return Err(p.err(l.number, format!("unknown tag {other:?} in shared.g2o"))),
        }
    }
    Ok(shared)
}

/// Appends one `shared.g2o` factor line.
pub fn format_shared_measurement(s: &mut String, m: &SharedMeasurement) {
    match m {
        SharedMeasurement::Displacement { a, b, z, information } => {
            let _ = write!(s, "EDGE_XY_XY {a} {b} {} {}", z.x, z.y);
            fmt_info2(s, information);
        }
        SharedMeasurement::PointPrior { a, z, information } => {
            let _ = write!(s, "EDGE_PRIOR_XY {a} {} {}", z.x, z.y);
            fmt_info2(s, information);
        }
    }
    s.push('\n');
}

/// `shared.g2o`'s text.
pub fn format_shared_file(f: &SharedFile, header: &str) -> String {
    let mut s = String::new();
    for h in header.lines() {
        let _ = writeln!(s, "# {h}");
    }
    for (id, p) in &f.points {
        let _ = writeln!(s, "VERTEX_XY {id} {} {}", p.x, p.y);
    }
    for m in &f.measurements {
        format_shared_measurement(&mut s, m);
    }
    s
}

/// Points of `shared` reachable from `known` through `EDGE_XY_XY` lines (known included).
pub fn reachable_points(shared: &SharedFile, known: &BTreeSet<u64>) -> BTreeSet<u64> {
    let mut reached: BTreeSet<u64> = known.clone();
    loop {
        let before = reached.len();
        for m in &shared.measurements {
            if let SharedMeasurement::Displacement { a, b, .. } = m {
                if reached.contains(a) {
                    reached.insert(*b);
                }
                if reached.contains(b) {
                    reached.insert(*a);
                }
            }
        }
        if reached.len() == before {
            return reached;
        }
    }
}
