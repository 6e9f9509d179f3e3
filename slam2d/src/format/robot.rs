//! A robot's file `robot_<NAME>.g2o`: its poses, its `FIX` pose and its measurements, in its frame.

use super::lines::{Line, Parser, fmt_info2, fmt_info3};
use crate::error::{Result, Slam2dError};
use crate::geometry::{Point2, Pose2};
use nalgebra::{Matrix2, Matrix3};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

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

    /// A landmark observation as (pose, landmark, the landmark's position in the pose's frame).
    pub fn sighted_point(&self) -> Option<(u64, u64, Point2)> {
        match self {
            RobotMeasurement::PointInPose { i, l, z, .. } => Some((*i, *l, *z)),
            RobotMeasurement::BearingRange { i, l, bearing, range, .. } => {
                Some((*i, *l, Point2::new(range * bearing.cos(), range * bearing.sin())))
            }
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
    /// When each pose was taken (seconds, `# time ID SECONDS` lines), on one clock shared by
    /// the scenario's robots; empty for a file without time lines.
    pub times: BTreeMap<u64, f64>,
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
        for (i, l, local) in self.measurements.iter().filter_map(RobotMeasurement::sighted_point) {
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
            times: self.times.iter().filter(|(k, _)| poses.contains(k)).map(|(k, v)| (*k, *v)).collect(),
        }
    }
}

/// Whether `name` is a valid robot name: `[A-Za-z0-9_-]{1,64}`.
pub fn valid_robot_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// One line of a robot file, parsed.
enum RobotLine {
    Pose(u64, Pose2),
    Landmark(u64, Point2),
    Fix(u64),
    Measurement(RobotMeasurement),
}

impl RobotLine {
    /// The pose ids the line refers to (each must have a `VERTEX_SE2`).
    fn pose_refs(&self) -> Vec<u64> {
        match self {
            RobotLine::Fix(id) => vec![*id],
            RobotLine::Measurement(m) => m.poses().collect(),
            _ => vec![],
        }
    }

    /// The landmark id the line refers to (it must not be a pose's).
    fn landmark_ref(&self) -> Option<u64> {
        match self {
            RobotLine::Landmark(id, _) => Some(*id),
            RobotLine::Measurement(m) => m.landmark(),
            _ => None,
        }
    }
}

fn parse_robot_line(p: &Parser<'_>, l: &Line<'_>) -> Result<RobotLine> {
    Ok(match l.fields[0] {
        "VERTEX_SE2" => {
            p.arity(l, 4, "id x y theta")?;
            RobotLine::Pose(p.id(l, 1)?, Pose2::new(p.num(l, 2)?, p.num(l, 3)?, p.num(l, 4)?))
        }
        "VERTEX_XY" => {
            p.arity(l, 3, "id x y")?;
            RobotLine::Landmark(p.id(l, 1)?, Point2::new(p.num(l, 2)?, p.num(l, 3)?))
        }
        "FIX" => {
            p.arity(l, 1, "id")?;
            RobotLine::Fix(p.id(l, 1)?)
        }
        "EDGE_SE2" => {
            p.arity(l, 11, "i j dx dy dtheta I11 I12 I13 I22 I23 I33")?;
            let (i, j) = (p.id(l, 1)?, p.id(l, 2)?);
            let z = Pose2::new(p.num(l, 3)?, p.num(l, 4)?, p.num(l, 5)?);
            RobotLine::Measurement(RobotMeasurement::Between { i, j, z, information: p.info3(l, 6)? })
        }
        "EDGE_SE2_XY" => {
            p.arity(l, 7, "i l dx dy I11 I12 I22")?;
            let (i, lm) = (p.id(l, 1)?, p.id(l, 2)?);
            let z = Point2::new(p.num(l, 3)?, p.num(l, 4)?);
            RobotLine::Measurement(RobotMeasurement::PointInPose { i, l: lm, z, information: p.info2(l, 5)? })
        }
        "BR" => {
            p.arity(l, 6, "i l bearing range bearing_sigma range_sigma")?;
            let (i, lm) = (p.id(l, 1)?, p.id(l, 2)?);
            let (bearing, range) = (p.num(l, 3)?, p.num(l, 4)?);
            if range <= 0.0 {
                return Err(p.err(l.number, format!("range must be > 0, found {range}")));
            }
            let bearing_sigma = p.sigma(l, 5, "bearing")?;
            let range_sigma = p.sigma(l, 6, "range")?;
            RobotLine::Measurement(RobotMeasurement::BearingRange {
                i,
                l: lm,
                bearing,
                range,
                bearing_sigma,
                range_sigma,
            })
        }
        "EDGE_PRIOR_SE2" => {
            p.arity(l, 10, "i x y theta I11 I12 I13 I22 I23 I33")?;
            let i = p.id(l, 1)?;
            let z = Pose2::new(p.num(l, 2)?, p.num(l, 3)?, p.num(l, 4)?);
            RobotLine::Measurement(RobotMeasurement::PosePrior { i, z, information: p.info3(l, 5)? })
        }
        other => return Err(p.err(l.number, format!("unknown tag {other:?} in a robot file"))),
    })
}

/// A `# time ID SECONDS` comment (when pose `ID` was taken), parsed; `None` for any other line.
fn parse_time_line(p: &Parser<'_>, number: usize, raw: &str) -> Result<Option<(u64, f64)>> {
    let fields: Vec<&str> = raw.split_whitespace().collect();
    if fields.first() != Some(&"#") || fields.get(1) != Some(&"time") {
        return Ok(None);
    }
    let l = Line { number, fields: fields[1..].to_vec() };
    p.arity(&l, 2, "ID SECONDS: when pose ID was taken")?;
    Ok(Some((p.id(&l, 1)?, p.num(&l, 2)?)))
}

/// Parses one robot file.
///
/// # Errors
/// [`Slam2dError::Format`] naming the line for every kind of bad input; [`Slam2dError::Io`].
pub fn parse_robot_file(path: &Path, name: &str, text: &str) -> Result<RobotFile> {
    let p = Parser { path };
    let mut poses = BTreeMap::new();
    let mut landmarks = BTreeMap::new();
    let mut fix: Option<u64> = None;
    let mut measurements = Vec::new();
    // (pose id, line) references and (landmark id, line) references, checked after the pass.
    let mut pose_refs: Vec<(u64, usize)> = Vec::new();
    let mut landmark_refs: Vec<(u64, usize)> = Vec::new();
    for l in p.lines(text) {
        let parsed = parse_robot_line(&p, &l)?;
        pose_refs.extend(parsed.pose_refs().into_iter().map(|i| (i, l.number)));
        landmark_refs.extend(parsed.landmark_ref().map(|j| (j, l.number)));
        match parsed {
            RobotLine::Pose(id, pose) => {
                if poses.insert(id, pose).is_some() {
                    return Err(p.err(l.number, format!("duplicate VERTEX_SE2 {id}")));
                }
            }
            RobotLine::Landmark(id, point) => {
                if landmarks.insert(id, point).is_some() {
                    return Err(p.err(l.number, format!("duplicate VERTEX_XY {id}")));
                }
            }
            RobotLine::Fix(id) => {
                if fix.replace(id).is_some() {
                    return Err(p.err(l.number, "a second FIX line (one pose defines the local frame)"));
                }
            }
            RobotLine::Measurement(m) => measurements.push(m),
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
    let mut times = BTreeMap::new();
    for (i, raw) in text.lines().enumerate() {
        if let Some((id, t)) = parse_time_line(&p, i + 1, raw)? {
            if !poses.contains_key(&id) {
                return Err(p.err(i + 1, format!("time of pose {id}, which has no VERTEX_SE2")));
            }
            if times.insert(id, t).is_some() {
                return Err(p.err(i + 1, format!("a second time of pose {id}")));
            }
        }
    }
    let fix = fix.unwrap_or_else(|| *poses.keys().next().unwrap_or(&0));
    Ok(RobotFile { name: name.to_string(), poses, landmarks, fix, measurements, times })
}

/// A robot file read line by line as its lines arrive (a robot's driver writing FORMAT.md lines
/// to the robot process's standard input). Each line is checked when it arrives, against the
/// lines before it: a pose must be given (`VERTEX_SE2`) before a line refers to it, and its
/// frame is the `FIX` pose, or else the first pose given. A bad line is refused with its
/// number and leaves the file as it was.
#[derive(Debug, Clone)]
pub struct RobotStream {
    path: std::path::PathBuf,
    file: RobotFile,
    fixed: bool,
    lines: usize,
}

impl RobotStream {
    /// An empty stream of robot `name`; errors name `path` (e.g. `<stdin>`).
    pub fn new(path: &Path, name: &str) -> Self {
        let file = RobotFile {
            name: name.to_string(),
            poses: BTreeMap::new(),
            landmarks: BTreeMap::new(),
            fix: 0,
            measurements: Vec::new(),
            times: BTreeMap::new(),
        };
        RobotStream { path: path.to_path_buf(), file, fixed: false, lines: 0 }
    }

    /// Takes the next line (blank lines and `#` comments are skipped).
    ///
    /// # Errors
    /// [`Slam2dError::Format`] naming the line: malformed, a pose not yet given, a duplicate
    /// vertex, a second `FIX`, or an id that is both a pose and a landmark.
    pub fn push(&mut self, line: &str) -> Result<()> {
        self.lines += 1;
        let p = Parser { path: &self.path };
        if let Some((id, t)) = parse_time_line(&p, self.lines, line)? {
            if !self.file.poses.contains_key(&id) {
                return Err(p.err(self.lines, format!("time of pose {id}, which has no VERTEX_SE2 yet")));
            }
            if self.file.times.contains_key(&id) {
                return Err(p.err(self.lines, format!("a second time of pose {id}")));
            }
            self.file.times.insert(id, t);
            return Ok(());
        }
        let Some(mut l) = p.lines(line).into_iter().next() else { return Ok(()) };
        l.number = self.lines;
        let parsed = parse_robot_line(&p, &l)?;
        for i in parsed.pose_refs() {
            if !self.file.poses.contains_key(&i) {
                return Err(p.err(l.number, format!("pose {i} has no VERTEX_SE2 yet")));
            }
        }
        if let Some(j) = parsed.landmark_ref()
            && self.file.poses.contains_key(&j)
        {
            return Err(p.err(l.number, format!("id {j} is both a pose and a landmark")));
        }
        let f = &mut self.file;
        match parsed {
            RobotLine::Pose(id, pose) => {
                if f.landmarks.contains_key(&id) || f.measurements.iter().any(|m| m.landmark() == Some(id)) {
                    return Err(p.err(l.number, format!("id {id} is both a pose and a landmark")));
                }
                if f.poses.contains_key(&id) {
                    return Err(p.err(l.number, format!("duplicate VERTEX_SE2 {id}")));
                }
                f.poses.insert(id, pose);
                if f.poses.len() == 1 && !self.fixed {
                    f.fix = id;
                }
            }
            RobotLine::Landmark(id, point) => {
                if f.landmarks.contains_key(&id) {
                    return Err(p.err(l.number, format!("duplicate VERTEX_XY {id}")));
                }
                f.landmarks.insert(id, point);
            }
            RobotLine::Fix(id) => {
                if self.fixed {
                    return Err(p.err(l.number, "a second FIX line (one pose defines the local frame)"));
                }
                self.fixed = true;
                f.fix = id;
            }
            RobotLine::Measurement(m) => f.measurements.push(m),
        }
        Ok(())
    }

    /// The robot file so far.
    pub fn file(&self) -> &RobotFile {
        &self.file
    }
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

/// The lines of `r` as its driver would write them live, each with the time it is known at:
/// the landmarks' `VERTEX_XY` lines at the first pose's time, then per pose in time order (ties
/// by id) its `VERTEX_SE2`, `# time` and `FIX` lines, then the measurements it completes (whose
/// latest pose it is), in file order. Pushed into a [`RobotStream`] in this order, they make `r`
/// with its measurements grouped by pose.
///
/// # Errors
/// The id of a pose without a time.
pub fn timed_lines(r: &RobotFile) -> std::result::Result<Vec<(f64, String)>, u64> {
    let mut order: Vec<(f64, u64)> = Vec::with_capacity(r.poses.len());
    for id in r.poses.keys() {
        order.push((*r.times.get(id).ok_or(*id)?, *id));
    }
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let rank: BTreeMap<u64, usize> = order.iter().enumerate().map(|(k, (_, id))| (*id, k)).collect();
    let mut completes: Vec<Vec<&RobotMeasurement>> = vec![Vec::new(); order.len()];
    for m in &r.measurements {
        if let Some(k) = m.poses().filter_map(|i| rank.get(&i).copied()).max() {
            completes[k].push(m);
        }
    }
    let first = order.first().map_or(0.0, |o| o.0);
    let mut out: Vec<(f64, String)> =
        r.landmarks.iter().map(|(j, p)| (first, format!("VERTEX_XY {j} {} {}", p.x, p.y))).collect();
    for ((t, id), measurements) in order.iter().zip(completes) {
        let p = r.poses[id];
        out.push((*t, format!("VERTEX_SE2 {id} {} {} {}", p.x, p.y, p.theta)));
        out.push((*t, format!("# time {id} {t}")));
        if *id == r.fix {
            out.push((*t, format!("FIX {id}")));
        }
        for m in measurements {
            let mut line = String::new();
            format_robot_measurement(&mut line, m, |i| i);
            line.pop();
            out.push((*t, line));
        }
    }
    Ok(out)
}

/// A robot file's text.
pub fn format_robot_file(r: &RobotFile, header: &str) -> String {
    let mut s = String::new();
    for h in header.lines() {
        let _ = writeln!(s, "# {h}");
    }
    for (id, p) in &r.poses {
        let _ = writeln!(s, "VERTEX_SE2 {id} {} {} {}", p.x, p.y, p.theta);
        if let Some(t) = r.times.get(id) {
            let _ = writeln!(s, "# time {id} {t}");
        }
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
