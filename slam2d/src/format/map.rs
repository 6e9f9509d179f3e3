//! A global map: landmarks and base frames, as `VERTEX_XY` lines and `# base` comments, and
//! optionally each landmark's marginal covariance as `# covariance` comments.

use super::lines::{Line, Parser, parse_points, read_text, write_text};
use super::robot::valid_robot_name;
use crate::error::Result;
#[cfg(doc)]
use crate::error::Slam2dError;
use crate::geometry::{Point2, Pose2};
use nalgebra::Matrix2;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// A global map: landmarks and base frames in the global frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GlobalMap {
    /// Every global landmark.
    pub landmarks: BTreeMap<u64, Point2>,
    /// Per robot: the pose of its local frame in the global frame (the inverse of the paper's T^r).
    pub bases: BTreeMap<String, Pose2>,
}

impl GlobalMap {
    /// The largest change between two maps: of a landmark, or of a base frame's origin
    /// (anything present in only one of them counts as infinite). Feedback rounds stop once the
    /// map moves by less than a tolerance.
    pub fn largest_change(&self, other: &GlobalMap) -> f64 {
        if self.landmarks.len() != other.landmarks.len() || self.bases.len() != other.bases.len() {
            return f64::INFINITY;
        }
        let mut change = 0.0f64;
        for (j, p) in &self.landmarks {
            change = change.max(other.landmarks.get(j).map_or(f64::INFINITY, |q| (p - q).norm()));
        }
        for (r, x) in &self.bases {
            change = change.max(
                other.bases.get(r).map_or(f64::INFINITY, |y| (x.translation() - y.translation()).norm()),
            );
        }
        change
    }
}

/// Parses a global map file (`VERTEX_XY` lines and `# base NAME x y theta` comments).
///
/// # Errors
/// [`Slam2dError::Format`] naming the line.
pub fn parse_map(path: &Path, text: &str) -> Result<GlobalMap> {
    let p = Parser { path };
    let mut map = GlobalMap::default();
    for (i, raw) in text.lines().enumerate() {
        let fields: Vec<&str> = raw.split_whitespace().collect();
        if fields.first() == Some(&"#") && fields.get(1) == Some(&"base") {
            let l = Line { number: i + 1, fields: fields[1..].to_vec() };
            p.arity(&l, 4, "NAME x y theta")?;
            let name = l.fields[1];
            if !valid_robot_name(name) {
                return Err(p.err(l.number, format!("invalid robot name {name:?}")));
            }
            let pose = Pose2::new(p.num(&l, 2)?, p.num(&l, 3)?, p.num(&l, 4)?);
            if map.bases.insert(name.to_string(), pose).is_some() {
                return Err(p.err(l.number, format!("duplicate base line for {name}")));
            }
        }
    }
    map.landmarks = parse_points(path, text)?;
    Ok(map)
}

/// The landmark covariances of a map file: `# covariance ID cxx cxy cyy` comments (m²), each
/// of a landmark the file has, once.
///
/// # Errors
/// [`Slam2dError::Format`] naming the line: a wrong field count, a number that is not finite, a
/// matrix that is not a covariance (positive definite), a landmark the file lacks, a repeat.
pub fn parse_map_covariances(path: &Path, text: &str) -> Result<BTreeMap<u64, Matrix2<f64>>> {
    let p = Parser { path };
    let landmarks = parse_points(path, text)?;
    let mut out = BTreeMap::new();
    for (i, raw) in text.lines().enumerate() {
        let fields: Vec<&str> = raw.split_whitespace().collect();
        if fields.first() != Some(&"#") || fields.get(1) != Some(&"covariance") {
            continue;
        }
        let l = Line { number: i + 1, fields: fields[1..].to_vec() };
        p.arity(&l, 4, "ID cxx cxy cyy")?;
        let id = p.id(&l, 1)?;
        let c = p.info2(&l, 2)?;
        if !landmarks.contains_key(&id) {
            return Err(p.err(l.number, format!("covariance of landmark {id}, which the map does not have")));
        }
        if out.insert(id, c).is_some() {
            return Err(p.err(l.number, format!("a second covariance of landmark {id}")));
        }
    }
    Ok(out)
}

/// Reads a map file.
///
/// # Errors
/// As [`parse_map`]; [`Slam2dError::Io`].
pub fn read_map(path: &Path) -> Result<GlobalMap> {
    parse_map(path, &read_text(path)?)
}

/// A global map's text.
pub fn format_map(m: &GlobalMap, header: &str) -> String {
    format_map_with_covariances(m, &BTreeMap::new(), header)
}

/// A global map's text with a `# covariance ID cxx cxy cyy` line after each landmark that has one.
pub fn format_map_with_covariances(
    m: &GlobalMap,
    covariances: &BTreeMap<u64, Matrix2<f64>>,
    header: &str,
) -> String {
    let mut s = String::new();
    for h in header.lines() {
        let _ = writeln!(s, "# {h}");
    }
    for (name, b) in &m.bases {
        let _ = writeln!(s, "# base {name} {} {} {}", b.x, b.y, b.theta);
    }
    for (id, p) in &m.landmarks {
        let _ = writeln!(s, "VERTEX_XY {id} {} {}", p.x, p.y);
        if let Some(c) = covariances.get(id) {
            let _ = writeln!(s, "# covariance {id} {} {} {}", c[(0, 0)], c[(0, 1)], c[(1, 1)]);
        }
    }
    s
}

/// Writes a map file.
///
/// # Errors
/// [`Slam2dError::Io`].
pub fn write_map(path: &Path, m: &GlobalMap, header: &str) -> Result<()> {
    write_text(path, &format_map(m, header))
}

/// Writes a map file with its landmarks' covariances ([`format_map_with_covariances`]).
///
/// # Errors
/// [`Slam2dError::Io`].
pub fn write_map_with_covariances(
    path: &Path,
    m: &GlobalMap,
    covariances: &BTreeMap<u64, Matrix2<f64>>,
    header: &str,
) -> Result<()> {
    write_text(path, &format_map_with_covariances(m, covariances, header))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariances_round_trip_and_bad_ones_are_named() {
        let m = GlobalMap { landmarks: [(3, Point2::new(1.0, 2.0))].into(), bases: BTreeMap::new() };
        let c: BTreeMap<u64, Matrix2<f64>> = [(3, Matrix2::new(0.25, 0.01, 0.01, 0.5))].into();
        let text = format_map_with_covariances(&m, &c, "h");
        assert_eq!(parse_map(Path::new("m"), &text).unwrap(), m);
        assert_eq!(parse_map_covariances(Path::new("m"), &text).unwrap(), c);
        let check = |line: &str, want: &str| {
            let t = format!("VERTEX_XY 3 1 2\n{line}\n");
            let e = parse_map_covariances(Path::new("m"), &t).unwrap_err().to_string();
            assert!(e.contains(want), "{e} lacks {want}");
        };
        check("# covariance 4 1 0 1", "m:2: covariance of landmark 4, which the map does not have");
        check("# covariance 3 1 0", "m:2: covariance takes 4 fields");
        check("# covariance 3 1 2 1", "m:2:");
        check("# covariance 3 1 0 1\n# covariance 3 1 0 1", "m:3: a second covariance of landmark 3");
    }
}
