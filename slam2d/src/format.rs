//! The shared scenario and map format (`docs/FORMAT.md`): g2o's 2D text format, extended.
//!
//! [`Scenario::load`] reads a directory (`robot_<NAME>.g2o`, optional `shared.g2o`,
//! `truth_landmarks.g2o`, `truth_<NAME>.g2o`); [`Scenario::write`] writes one. Every error names
//! the file, the line and what is wrong, and nothing half-loaded is returned.

use crate::error::{Result, Slam2dError};
use crate::geometry::{Point2, Pose2};
use factorgraph::NoiseModel;
use nalgebra::{DMatrix, Matrix2, Matrix3};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A measurement line of a robot file.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotMeasurement {
    /// `EDGE_SE2 i j dx dy dθ I…`: pose `j` seen from pose `i`.
    Between {
        /// From.
        i: u64,
        /// To.
        j: u64,
        /// Relative pose.
        z: Pose2,
        /// Information matrix.
        information: Matrix3<f64>,
    },
    /// `EDGE_SE2_XY i l dx dy I…`: landmark `l` at `z` in pose `i`'s frame.
    PointInPose {
        /// Pose.
        i: u64,
        /// Landmark.
        l: u64,
        /// The point in the pose's frame.
        z: Point2,
        /// Information matrix.
        information: Matrix2<f64>,
    },
    /// `BR i l bearing range σ_b σ_r`.
    BearingRange {
        /// Pose.
        i: u64,
        /// Landmark.
        l: u64,
        /// Bearing (radians).
        bearing: f64,
        /// Range.
        range: f64,
        /// Bearing sigma.
        bearing_sigma: f64,
        /// Range sigma.
        range_sigma: f64,
    },
    /// `EDGE_PRIOR_SE2 i x y θ I…`: prior on pose `i`, local frame.
    PosePrior {
        /// Pose.
        i: u64,
        /// Prior mean.
        z: Pose2,
        /// Information matrix.
        information: Matrix3<f64>,
    },
}

impl RobotMeasurement {
    /// The landmark this measurement observes, if any.
    pub fn landmark(&self) -> Option<u64> {
        match self {
            RobotMeasurement::PointInPose { l, .. } | RobotMeasurement::BearingRange { l, .. } => Some(*l),
            _ => None,
        }
    }

    /// The poses this measurement involves.
    pub fn poses(&self) -> impl Iterator<Item = u64> {
        let (i, j) = match self {
            RobotMeasurement::Between { i, j, .. } => (*i, Some(*j)),
            RobotMeasurement::PointInPose { i, .. }
            | RobotMeasurement::BearingRange { i, .. }
            | RobotMeasurement::PosePrior { i, .. } => (*i, None),
        };
        std::iter::once(i).chain(j)
    }

    /// Numbers on the line, the measurement's size as raw data (ids included).
    pub fn floats(&self) -> usize {
        match self {
            RobotMeasurement::Between { .. } => 11,
            RobotMeasurement::PointInPose { .. } => 7,
            RobotMeasurement::BearingRange { .. } => 6,
            RobotMeasurement::PosePrior { .. } => 10,
        }
    }
}

/// One robot's file: its poses, landmarks and measurements, all in its own frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotFile {
    /// The robot's name (`robot_<NAME>.g2o`).
    pub name: String,
    /// Initial pose estimates by id.
    pub poses: BTreeMap<u64, Pose2>,
    /// Initial landmark estimates given by `VERTEX_XY` lines.
    pub landmarks: BTreeMap<u64, Point2>,
    /// The pose that defines the local frame (`FIX`, else the lowest pose id).
    pub fix: u64,
    /// The measurements in file order.
    pub measurements: Vec<RobotMeasurement>,
}

impl RobotFile {
    /// Every landmark id this robot observes or defines.
    pub fn landmark_ids(&self) -> BTreeSet<u64> {
        self.measurements.iter().filter_map(|m| m.landmark()).chain(self.landmarks.keys().copied()).collect()
    }

    /// Initial landmark estimates: the `VERTEX_XY` value, else from the first observation
    /// through the initial estimate of the observing pose.
    pub fn initial_landmarks(&self) -> BTreeMap<u64, Point2> {
        let mut out = self.landmarks.clone();
        for m in &self.measurements {
            let (i, l, local) = match m {
                RobotMeasurement::PointInPose { i, l, z, .. } => (*i, *l, *z),
                RobotMeasurement::BearingRange { i, l, bearing, range, .. } => {
                    (*i, *l, Point2::new(range * bearing.cos(), range * bearing.sin()))
                }
                _ => continue,
            };
            if let (false, Some(p)) = (out.contains_key(&l), self.poses.get(&i)) {
                out.insert(l, p.transform_from(&local));
            }
        }
        out
    }

    /// Raw measurement size in numbers (what the naive approach sends).
    pub fn raw_floats(&self) -> usize {
        self.measurements.iter().map(|m| m.floats()).sum()
    }

    /// The part of this robot's data up to its `n`-th pose in id order: those poses, the
    /// measurements among them, and the `VERTEX_XY` values of the landmarks they see (the data
    /// of an earlier version, for `distributed::condense_after`).
    pub fn first_poses(&self, n: usize) -> RobotFile {
        let keep: BTreeSet<u64> = self.poses.keys().take(n).copied().collect();
        let measurements =
            self.measurements.iter().filter(|m| m.poses().all(|i| keep.contains(&i))).cloned().collect();
        self.with_measurements(&keep, measurements)
    }

    /// This robot's data cut down to `measurements` (some of its own) and the poses in `poses`,
    /// with the `VERTEX_XY` values of the landmarks those measurements see.
    pub fn with_measurements(&self, poses: &BTreeSet<u64>, measurements: Vec<RobotMeasurement>) -> RobotFile {
        let seen: BTreeSet<u64> = measurements.iter().filter_map(|m| m.landmark()).collect();
        RobotFile {
            name: self.name.clone(),
            poses: self.poses.iter().filter(|(k, _)| poses.contains(k)).map(|(k, v)| (*k, *v)).collect(),
            landmarks: self
                .landmarks
                .iter()
                .filter(|(k, _)| seen.contains(k))
                .map(|(k, v)| (*k, *v))
                .collect(),
            fix: self.fix,
            measurements,
        }
    }
}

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

/// A scenario directory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scenario {
    /// Robots, ordered by name (byte order); the first is the default anchor.
    pub robots: Vec<RobotFile>,
    /// `shared.g2o`, if present.
    pub shared: Option<SharedFile>,
    /// `truth_landmarks.g2o`, world frame.
    pub truth_landmarks: Option<BTreeMap<u64, Point2>>,
    /// `truth_<NAME>.g2o` per robot, world frame.
    pub truth_poses: BTreeMap<String, BTreeMap<u64, Pose2>>,
}

/// A global map: landmarks and base frames in the global frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GlobalMap {
    /// Every global landmark.
    pub landmarks: BTreeMap<u64, Point2>,
    /// Per robot: the pose of its local frame in the global frame (the inverse of the paper's T^r).
    pub bases: BTreeMap<String, Pose2>,
}

/// Whether `name` is a valid robot name: `[A-Za-z0-9_-]{1,64}`.
pub fn valid_robot_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

struct Line<'a> {
    number: usize,
    fields: Vec<&'a str>,
}

struct Parser<'a> {
    path: &'a Path,
}

impl Parser<'_> {
    fn err(&self, line: usize, message: impl Into<String>) -> Slam2dError {
        Slam2dError::Format { path: self.path.to_path_buf(), line, message: message.into() }
    }

    fn lines<'t>(&self, text: &'t str) -> Vec<Line<'t>> {
        text.lines()
            .enumerate()
            .filter_map(|(i, l)| {
                let t = l.trim();
                if t.is_empty() || t.starts_with('#') {
                    None
                } else {
                    Some(Line { number: i + 1, fields: t.split_whitespace().collect() })
                }
            })
            .collect()
    }

    fn arity(&self, l: &Line<'_>, n: usize, names: &str) -> Result<()> {
        if l.fields.len() != n + 1 {
            return Err(self.err(
                l.number,
                format!("{} takes {n} fields ({names}), found {}", l.fields[0], l.fields.len() - 1),
            ));
        }
        Ok(())
    }

    fn id(&self, l: &Line<'_>, k: usize) -> Result<u64> {
        let s = l.fields[k];
        s.parse::<u64>().map_err(|_| {
            self.err(
                l.number,
                format!("field {k} of {}: {s:?} is not a non-negative integer id", l.fields[0]),
            )
        })
    }

    fn num(&self, l: &Line<'_>, k: usize) -> Result<f64> {
        let s = l.fields[k];
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(self.err(l.number, format!("field {k} of {}: {s:?} is not finite", l.fields[0]))),
            Err(_) => Err(self.err(l.number, format!("field {k} of {}: {s:?} is not a number", l.fields[0]))),
        }
    }

    fn info3(&self, l: &Line<'_>, k: usize) -> Result<Matrix3<f64>> {
        let v: Vec<f64> = (k..k + 6).map(|i| self.num(l, i)).collect::<Result<_>>()?;
        let m = Matrix3::new(v[0], v[1], v[2], v[1], v[3], v[4], v[2], v[4], v[5]);
        self.check_pd(l, DMatrix::from_column_slice(3, 3, m.as_slice()))?;
        Ok(m)
    }

    fn info2(&self, l: &Line<'_>, k: usize) -> Result<Matrix2<f64>> {
        let v: Vec<f64> = (k..k + 3).map(|i| self.num(l, i)).collect::<Result<_>>()?;
        let m = Matrix2::new(v[0], v[1], v[1], v[2]);
        self.check_pd(l, DMatrix::from_column_slice(2, 2, m.as_slice()))?;
        Ok(m)
    }

    fn check_pd(&self, l: &Line<'_>, m: DMatrix<f64>) -> Result<()> {
        NoiseModel::from_information(&m).map(|_| ()).map_err(|_| {
            self.err(l.number, format!("the information matrix of {} is not positive definite", l.fields[0]))
        })
    }

    fn sigma(&self, l: &Line<'_>, k: usize, what: &str) -> Result<f64> {
        let s = self.num(l, k)?;
        if s <= 0.0 {
            return Err(self.err(l.number, format!("{what} sigma must be > 0, found {s}")));
        }
        Ok(s)
    }
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| Slam2dError::Io { path: path.to_path_buf(), source })
}

/// Parses one robot file.
///
/// # Errors
/// [`Slam2dError::Format`] naming the line for every kind of bad input; [`Slam2dError::Io`].
pub fn parse_robot_file(path: &Path, name: &str, text: &str) -> Result<RobotFile> {
    let p = Parser { path };
    let mut poses = BTreeMap::new();
    let mut landmarks = BTreeMap::new();
    let mut fix: Option<(u64, usize)> = None;
    let mut measurements = Vec::new();
    // (pose id, line) references and (landmark id, line) references, checked after the pass.
    let mut pose_refs: Vec<(u64, usize)> = Vec::new();
    let mut landmark_refs: Vec<(u64, usize)> = Vec::new();
    for l in p.lines(text) {
        match l.fields[0] {
            "VERTEX_SE2" => {
                p.arity(&l, 4, "id x y theta")?;
                let id = p.id(&l, 1)?;
                let pose = Pose2::new(p.num(&l, 2)?, p.num(&l, 3)?, p.num(&l, 4)?);
                if poses.insert(id, pose).is_some() {
                    return Err(p.err(l.number, format!("duplicate VERTEX_SE2 {id}")));
                }
            }
            "VERTEX_XY" => {
                p.arity(&l, 3, "id x y")?;
                let id = p.id(&l, 1)?;
                if landmarks.insert(id, Point2::new(p.num(&l, 2)?, p.num(&l, 3)?)).is_some() {
                    return Err(p.err(l.number, format!("duplicate VERTEX_XY {id}")));
                }
                landmark_refs.push((id, l.number));
            }
            "FIX" => {
                p.arity(&l, 1, "id")?;
                let id = p.id(&l, 1)?;
                if fix.is_some() {
                    return Err(p.err(l.number, "a second FIX line (one pose defines the local frame)"));
                }
                fix = Some((id, l.number));
                pose_refs.push((id, l.number));
            }
            "EDGE_SE2" => {
                p.arity(&l, 11, "i j dx dy dtheta I11 I12 I13 I22 I23 I33")?;
                let (i, j) = (p.id(&l, 1)?, p.id(&l, 2)?);
                let z = Pose2::new(p.num(&l, 3)?, p.num(&l, 4)?, p.num(&l, 5)?);
                let information = p.info3(&l, 6)?;
                pose_refs.extend([(i, l.number), (j, l.number)]);
                measurements.push(RobotMeasurement::Between { i, j, z, information });
            }
            "EDGE_SE2_XY" => {
                p.arity(&l, 7, "i l dx dy I11 I12 I22")?;
                let (i, lm) = (p.id(&l, 1)?, p.id(&l, 2)?);
                let z = Point2::new(p.num(&l, 3)?, p.num(&l, 4)?);
                let information = p.info2(&l, 5)?;
                pose_refs.push((i, l.number));
                landmark_refs.push((lm, l.number));
                measurements.push(RobotMeasurement::PointInPose { i, l: lm, z, information });
            }
            "BR" => {
                p.arity(&l, 6, "i l bearing range bearing_sigma range_sigma")?;
                let (i, lm) = (p.id(&l, 1)?, p.id(&l, 2)?);
                let (bearing, range) = (p.num(&l, 3)?, p.num(&l, 4)?);
                if range <= 0.0 {
                    return Err(p.err(l.number, format!("range must be > 0, found {range}")));
                }
                let bearing_sigma = p.sigma(&l, 5, "bearing")?;
                let range_sigma = p.sigma(&l, 6, "range")?;
                pose_refs.push((i, l.number));
                landmark_refs.push((lm, l.number));
                measurements.push(RobotMeasurement::BearingRange {
                    i,
                    l: lm,
                    bearing,
                    range,
                    bearing_sigma,
                    range_sigma,
                });
            }
            "EDGE_PRIOR_SE2" => {
                p.arity(&l, 10, "i x y theta I11 I12 I13 I22 I23 I33")?;
                let i = p.id(&l, 1)?;
                let z = Pose2::new(p.num(&l, 2)?, p.num(&l, 3)?, p.num(&l, 4)?);
                let information = p.info3(&l, 5)?;
                pose_refs.push((i, l.number));
                measurements.push(RobotMeasurement::PosePrior { i, z, information });
            }
            other => {
                return Err(p.err(l.number, format!("unknown tag {other:?} in a robot file")));
            }
        }
    }
    if poses.is_empty() {
        return Err(Slam2dError::Scenario {
            path: path.to_path_buf(),
            message: "robot file has no VERTEX_SE2 lines".into(),
        });
    }
    for (id, line) in pose_refs {
        if !poses.contains_key(&id) {
            return Err(p.err(line, format!("pose {id} has no VERTEX_SE2")));
        }
    }
    for (id, line) in landmark_refs {
        if poses.contains_key(&id) {
            return Err(p.err(line, format!("id {id} is both a pose and a landmark in this file")));
        }
    }
    let fix = match fix {
        Some((id, _)) => id,
        None => *poses.keys().next().unwrap_or(&0),
    };
    Ok(RobotFile { name: name.to_string(), poses, landmarks, fix, measurements })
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

fn parse_points(path: &Path, text: &str) -> Result<BTreeMap<u64, Point2>> {
    let p = Parser { path };
    let mut out = BTreeMap::new();
    for l in p.lines(text) {
        if l.fields[0] != "VERTEX_XY" {
            return Err(p.err(l.number, format!("expected VERTEX_XY, found {:?}", l.fields[0])));
        }
        p.arity(&l, 3, "id x y")?;
        let id = p.id(&l, 1)?;
        if out.insert(id, Point2::new(p.num(&l, 2)?, p.num(&l, 3)?)).is_some() {
            return Err(p.err(l.number, format!("duplicate VERTEX_XY {id}")));
        }
    }
    Ok(out)
}

fn parse_poses(path: &Path, text: &str) -> Result<BTreeMap<u64, Pose2>> {
    let p = Parser { path };
    let mut out = BTreeMap::new();
    for l in p.lines(text) {
        if l.fields[0] != "VERTEX_SE2" {
            return Err(p.err(l.number, format!("expected VERTEX_SE2, found {:?}", l.fields[0])));
        }
        p.arity(&l, 4, "id x y theta")?;
        let id = p.id(&l, 1)?;
        if out.insert(id, Pose2::new(p.num(&l, 2)?, p.num(&l, 3)?, p.num(&l, 4)?)).is_some() {
            return Err(p.err(l.number, format!("duplicate VERTEX_SE2 {id}")));
        }
    }
    Ok(out)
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

fn fmt_info3(s: &mut String, m: &Matrix3<f64>) {
    let _ = write!(s, " {} {} {} {} {} {}", m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 1)], m[(1, 2)], m[(2, 2)]);
}

fn fmt_info2(s: &mut String, m: &Matrix2<f64>) {
    let _ = write!(s, " {} {} {}", m[(0, 0)], m[(0, 1)], m[(1, 1)]);
}

/// Appends one robot-file measurement line, with pose ids mapped by `pose_id` (the identity for
/// a robot file; a renumbering when several robots share one file).
pub fn format_robot_measurement(s: &mut String, m: &RobotMeasurement, pose_id: impl Fn(u64) -> u64) {
    match m {
        RobotMeasurement::Between { i, j, z, information } => {
            let _ = write!(s, "EDGE_SE2 {} {} {} {} {}", pose_id(*i), pose_id(*j), z.x, z.y, z.theta);
            fmt_info3(s, information);
        }
        RobotMeasurement::PointInPose { i, l, z, information } => {
            let _ = write!(s, "EDGE_SE2_XY {} {l} {} {}", pose_id(*i), z.x, z.y);
            fmt_info2(s, information);
        }
        RobotMeasurement::BearingRange { i, l, bearing, range, bearing_sigma, range_sigma } => {
            let _ = write!(s, "BR {} {l} {bearing} {range} {bearing_sigma} {range_sigma}", pose_id(*i));
        }
        RobotMeasurement::PosePrior { i, z, information } => {
            let _ = write!(s, "EDGE_PRIOR_SE2 {} {} {} {}", pose_id(*i), z.x, z.y, z.theta);
            fmt_info3(s, information);
        }
    }
    s.push('\n');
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

/// A robot file's text.
pub fn format_robot_file(r: &RobotFile, header: &str) -> String {
    let mut s = String::new();
    for h in header.lines() {
        let _ = writeln!(s, "# {h}");
    }
    for (id, p) in &r.poses {
        let _ = writeln!(s, "VERTEX_SE2 {id} {} {} {}", p.x, p.y, p.theta);
    }
    for (id, p) in &r.landmarks {
        let _ = writeln!(s, "VERTEX_XY {id} {} {}", p.x, p.y);
    }
    let _ = writeln!(s, "FIX {}", r.fix);
    for m in &r.measurements {
        format_robot_measurement(&mut s, m, |id| id);
    }
    s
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

fn write_text(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|source| Slam2dError::Io { path: path.to_path_buf(), source })
}

/// Writes a map file.
///
/// # Errors
/// [`Slam2dError::Io`].
pub fn write_map(path: &Path, m: &GlobalMap, header: &str) -> Result<()> {
    write_text(path, &format_map(m, header))
}

impl Scenario {
    /// Reads a scenario directory.
    ///
    /// # Errors
    /// [`Slam2dError::Scenario`] for a missing or empty directory, an invalid robot name, or a
    /// `shared.g2o` point that nothing defines; [`Slam2dError::Format`] for a bad line.
    pub fn load(dir: &Path) -> Result<Scenario> {
        let entries =
            std::fs::read_dir(dir).map_err(|source| Slam2dError::Io { path: dir.to_path_buf(), source })?;
        let mut robot_files: BTreeMap<String, PathBuf> = BTreeMap::new();
        let mut truth_files: BTreeMap<String, PathBuf> = BTreeMap::new();
        for e in entries {
            let e = e.map_err(|source| Slam2dError::Io { path: dir.to_path_buf(), source })?;
            let file = e.file_name().to_string_lossy().to_string();
            let Some(stem) = file.strip_suffix(".g2o") else { continue };
            if let Some(name) = stem.strip_prefix("robot_") {
                if !valid_robot_name(name) {
                    return Err(Slam2dError::Scenario {
                        path: e.path(),
                        message: format!("robot name {name:?} must match [A-Za-z0-9_-]{{1,64}}"),
                    });
                }
                robot_files.insert(name.to_string(), e.path());
            } else if let Some(name) = stem.strip_prefix("truth_")
                && name != "landmarks"
                && valid_robot_name(name)
            {
                truth_files.insert(name.to_string(), e.path());
            }
        }
        if robot_files.is_empty() {
            return Err(Slam2dError::Scenario {
                path: dir.to_path_buf(),
                message: "no robot_<NAME>.g2o files".into(),
            });
        }
        let mut scenario = Scenario::default();
        for (name, path) in &robot_files {
            scenario.robots.push(parse_robot_file(path, name, &read_text(path)?)?);
        }
        let shared_path = dir.join("shared.g2o");
        if shared_path.exists() {
            let shared = parse_shared_file(&shared_path, &read_text(&shared_path)?)?;
            let known: BTreeSet<u64> = scenario
                .robots
                .iter()
                .flat_map(|r| r.landmark_ids())
                .chain(shared.points.keys().copied())
                .collect();
            // A point defined only by shared factors is fine if it is reachable by EDGE_XY_XY
            // from a known point (it is then initialised along them); check reachability.
            let reachable = reachable_points(&shared, &known);
            for m in &shared.measurements {
                for pt in m.points() {
                    if !reachable.contains(&pt) {
                        return Err(Slam2dError::Scenario {
                            path: shared_path.clone(),
                            message: format!(
                                "point {pt} is neither observed by a robot, defined by VERTEX_XY, nor linked by EDGE_XY_XY to such a point"
                            ),
                        });
                    }
                }
            }
            scenario.shared = Some(shared);
        }
        let truth_path = dir.join("truth_landmarks.g2o");
        if truth_path.exists() {
            scenario.truth_landmarks = Some(parse_points(&truth_path, &read_text(&truth_path)?)?);
        }
        for (name, path) in truth_files {
            if robot_files.contains_key(&name) {
                scenario.truth_poses.insert(name, parse_poses(&path, &read_text(&path)?)?);
            }
        }
        Ok(scenario)
    }

    /// Writes the scenario into `dir` (created if needed); `header` goes on top of each file as
    /// comments.
    ///
    /// # Errors
    /// [`Slam2dError::Io`].
    pub fn write(&self, dir: &Path, header: &str) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|source| Slam2dError::Io { path: dir.to_path_buf(), source })?;
        for r in &self.robots {
            write_text(
                &dir.join(format!("robot_{}.g2o", r.name)),
                &format_robot_file(r, &format!("{header}\nrobot {}", r.name)),
            )?;
        }
        if let Some(s) = &self.shared {
            write_text(&dir.join("shared.g2o"), &format_shared_file(s, header))?;
        }
        if let Some(t) = &self.truth_landmarks {
            let m = GlobalMap { landmarks: t.clone(), bases: BTreeMap::new() };
            write_text(
                &dir.join("truth_landmarks.g2o"),
                &format_map(&m, &format!("{header}\ntruth, world frame")),
            )?;
        }
        for (name, poses) in &self.truth_poses {
            let mut s = format!("# {header}\n# truth of robot {name}, world frame\n");
            for (id, p) in poses {
                let _ = writeln!(s, "VERTEX_SE2 {id} {} {} {}", p.x, p.y, p.theta);
            }
            write_text(&dir.join(format!("truth_{name}.g2o")), &s)?;
        }
        Ok(())
    }

    /// The robot named `name`.
    ///
    /// # Errors
    /// [`Slam2dError::UnknownRobot`].
    pub fn robot(&self, name: &str) -> Result<&RobotFile> {
        self.robots.iter().find(|r| r.name == name).ok_or_else(|| Slam2dError::UnknownRobot(name.to_string()))
    }

    /// Index of the robot named `name`.
    ///
    /// # Errors
    /// [`Slam2dError::UnknownRobot`].
    pub fn robot_index(&self, name: &str) -> Result<usize> {
        self.robots
            .iter()
            .position(|r| r.name == name)
            .ok_or_else(|| Slam2dError::UnknownRobot(name.to_string()))
    }

    /// Raw measurement numbers over all robots (and `shared.g2o`).
    pub fn raw_floats(&self) -> usize {
        self.robots.iter().map(|r| r.raw_floats()).sum::<usize>()
            + self.shared.as_ref().map_or(0, |s| s.measurements.len() * 7)
    }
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
