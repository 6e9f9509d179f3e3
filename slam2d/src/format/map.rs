//! A global map: landmarks and base frames, as `VERTEX_XY` lines and `# base` comments.

use super::lines::{Line, Parser, parse_points, read_text, write_text};
use super::robot::valid_robot_name;
use crate::error::Result;
#[cfg(doc)]
use crate::error::Slam2dError;
use crate::geometry::{Point2, Pose2};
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

/// Reads a map file.
///
/// # Errors
/// As [`parse_map`]; [`Slam2dError::Io`].
pub fn read_map(path: &Path) -> Result<GlobalMap> {
    parse_map(path, &read_text(path)?)
}

/// A global map's text.
pub fn format_map(m: &GlobalMap, header: &str) -> String {
    let mut s = String::new();
    for h in header.lines() {
        let _ = writeln!(s, "# {h}");
    }
    for (name, b) in &m.bases {
        let _ = writeln!(s, "# base {name} {} {} {}", b.x, b.y, b.theta);
    }
    for (id, p) in &m.landmarks {
        let _ = writeln!(s, "VERTEX_XY {id} {} {}", p.x, p.y);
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
