//! Import of the UTIAS MRCLAM multi-robot data sets (Leung et al., IJRR 2011) into a scenario.
//!
//! A MRCLAM folder holds `Barcodes.dat`, `Landmark_Groundtruth.dat` and, per robot `N`,
//! `RobotN_Odometry.dat`, `RobotN_Measurement.dat` and optionally `RobotN_Groundtruth.dat`, each
//! plain or gzipped (`.gz`, with the crate feature `gzip`). The conversion:
//!
//! - **Poses** at every distinct time that carries a kept landmark measurement (all landmarks
//!   in one camera image share its time), plus poses filling gaps longer than
//!   [`MrclamOptions::max_pose_gap`]; ids from [`MrclamOptions::first_pose_id`], in time order;
//!   the first is `FIX`ed at the origin.
//! - **Odometry**: the records are *commanded* velocities `(t, v, w)`, each held until the next
//!   record (a repeated timestamp keeps the later record; before the first record the robot is
//!   at rest). Between consecutive pose times the unicycle model is integrated exactly, piece
//!   by piece, giving `EDGE_SE2 a b x y θ` (pose b seen from pose a). The noise grows with the
//!   elapsed time `Δt`: `σ² = σ_floor² + σ_per² · Δt / T` for translation and heading,
//!   where `σ_per` is the error after `T` seconds ([`MrclamOptions`]).
//! - **Observations**: barcodes are mapped through `Barcodes.dat`; sightings of robots
//!   (subjects 1-5) and unknown barcodes (misreads) are dropped and counted, as are landmarks a
//!   robot saw fewer than [`MrclamOptions::min_sightings`] times. The landmark id is the subject
//!   number. `BR` lines with `σ_b` fixed and `σ_r = max(σ_r,min, k · r)`.
//! - **Truth**: `Landmark_Groundtruth.dat` (with optional label swaps, for data set 1's known
//!   swap of landmarks 11 and 17), and each robot's Vicon poses linearly interpolated at the
//!   pose times inside its ground-truth span (heading along the shorter arc).

use crate::error::ParseError;
use crate::error::{Result, Slam2dError};
use crate::format::{RobotFile, RobotMeasurement, Scenario};
use crate::geometry::{Point2, Pose2, wrap_angle};
use nalgebra::Matrix3;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Conversion settings (defaults from the data sets' README: 3 cm and 0.04 rad of odometry error
/// per 5 s of driving; bearing σ 0.02 rad; range σ 4% of the range, at least 0.1 m).
#[derive(Debug, Clone, PartialEq)]
pub struct MrclamOptions {
    /// Translation error of the odometry after [`MrclamOptions::odometry_period`] seconds (m).
    pub odometry_sigma_xy: f64,
    /// Heading error of the odometry after [`MrclamOptions::odometry_period`] seconds (rad).
    pub odometry_sigma_theta: f64,
    /// The period the two sigmas above refer to (s).
    pub odometry_period: f64,
    /// Translation sigma added to every odometry edge, however short (m).
    pub odometry_floor_xy: f64,
    /// Heading sigma added to every odometry edge (rad).
    pub odometry_floor_theta: f64,
    /// Bearing sigma (rad).
    pub bearing_sigma: f64,
    /// Range sigma as a fraction of the range.
    pub range_sigma_per_metre: f64,
    /// Smallest range sigma (m).
    pub range_sigma_min: f64,
    /// A landmark a robot saw fewer times than this is dropped from that robot's file.
    pub min_sightings: usize,
    /// Add poses so that no two consecutive poses are further apart in time than this (s).
    pub max_pose_gap: Option<f64>,
    /// Only data from the first this many seconds (from the earliest odometry record of all robots).
    pub duration: Option<f64>,
    /// Id of each robot's first pose (landmark subjects are 6-20, so ids start above them).
    pub first_pose_id: u64,
    /// Pairs of landmark subjects whose truth positions are exchanged.
    pub truth_swaps: Vec<(u64, u64)>,
}

/// Two landmark subjects whose truth positions are exchanged ([`MrclamOptions::truth_swaps`]),
/// read as `A,B`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TruthSwap(pub u64, pub u64);

impl std::str::FromStr for TruthSwap {
    type Err = ParseError;

    fn from_str(text: &str) -> std::result::Result<Self, ParseError> {
        let parsed =
            text.split_once(',').and_then(|(a, b)| Some((a.trim().parse().ok()?, b.trim().parse().ok()?)));
        parsed
            .map(|(a, b)| TruthSwap(a, b))
            .ok_or_else(|| ParseError(format!("a truth swap is A,B (two landmark ids), got {text:?}")))
    }
}

impl Default for MrclamOptions {
    fn default() -> Self {
        MrclamOptions {
            odometry_sigma_xy: 0.03,
            odometry_sigma_theta: 0.04,
            odometry_period: 5.0,
            odometry_floor_xy: 1e-3,
            odometry_floor_theta: 1e-3,
            bearing_sigma: 0.02,
            range_sigma_per_metre: 0.04,
            range_sigma_min: 0.1,
            min_sightings: 3,
            max_pose_gap: None,
            duration: None,
            first_pose_id: 1000,
            truth_swaps: Vec::new(),
        }
    }
}

impl MrclamOptions {
    fn validate(&self) -> Result<()> {
        let positive = [
            ("odometry sigma xy", self.odometry_sigma_xy),
            ("odometry sigma theta", self.odometry_sigma_theta),
            ("odometry period", self.odometry_period),
            ("odometry floor xy", self.odometry_floor_xy),
            ("odometry floor theta", self.odometry_floor_theta),
            ("bearing sigma", self.bearing_sigma),
            ("range sigma minimum", self.range_sigma_min),
        ];
        crate::error::require_positive(&positive)?;
        if !(self.range_sigma_per_metre.is_finite() && self.range_sigma_per_metre >= 0.0) {
            return Err(Slam2dError::InvalidParameter(format!(
                "range sigma per metre must be non-negative, got {}",
                self.range_sigma_per_metre
            )));
        }
        for (what, v) in [("max pose gap", self.max_pose_gap), ("duration", self.duration)] {
            if let Some(v) = v
                && !(v.is_finite() && v > 0.0)
            {
                return Err(Slam2dError::InvalidParameter(format!("{what} must be positive, got {v}")));
            }
        }
        Ok(())
    }

    /// The information matrix of an odometry edge spanning `dt` seconds.
    pub fn odometry_information(&self, dt: f64) -> Matrix3<f64> {
        let f = dt.max(0.0) / self.odometry_period;
        let var_xy = self.odometry_floor_xy.powi(2) + self.odometry_sigma_xy.powi(2) * f;
        let var_th = self.odometry_floor_theta.powi(2) + self.odometry_sigma_theta.powi(2) * f;
        Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0 / var_xy, 1.0 / var_xy, 1.0 / var_th))
    }

    /// The range sigma of a measured range.
    pub fn range_sigma(&self, range: f64) -> f64 {
        (self.range_sigma_per_metre * range).max(self.range_sigma_min)
    }
}

/// What the import kept and dropped for one robot.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RobotImportStats {
    /// The robot's name (`RobotN`).
    pub name: String,
    /// Odometry records read.
    pub odometry_records: usize,
    /// Odometry records dropped because the next record repeats their timestamp.
    pub repeated_odometry_times: usize,
    /// Measurement records read.
    pub measurement_records: usize,
    /// Landmark measurements kept as `BR` lines.
    pub landmark_measurements: usize,
    /// Sightings of other robots, dropped.
    pub robot_sightings: usize,
    /// Barcodes not in `Barcodes.dat` (misreads), dropped.
    pub unknown_barcodes: usize,
    /// Measurements of landmarks seen fewer than `min_sightings` times, dropped.
    pub sparse_landmark_measurements: usize,
    /// Measurements after the duration limit, dropped.
    pub beyond_duration: usize,
    /// Measurements before the first odometry record (the robot is taken to be at rest).
    pub before_odometry: usize,
    /// Poses written.
    pub poses: usize,
    /// Poses with interpolated ground truth.
    pub truth_poses: usize,
    /// Distinct landmarks kept.
    pub landmarks: usize,
}

/// The converted scenario and what happened on the way.
#[derive(Debug, Clone)]
pub struct MrclamImport {
    /// Robots `Robot1`, … in name order, with truth.
    pub scenario: Scenario,
    /// Per robot, in the scenario's order.
    pub stats: Vec<RobotImportStats>,
    /// Remarks for the user (e.g. a known truth error that was not corrected).
    pub notes: Vec<String>,
}

/// A whitespace-separated numeric table with its file, for errors that name file and line.
struct Table {
    path: PathBuf,
    rows: Vec<(usize, Vec<f64>)>,
}

fn read_table(dir: &Path, name: &str, columns: usize) -> Result<Option<Table>> {
    let Some((path, text)) = open_text(dir, name)? else { return Ok(None) };
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != columns {
            return Err(Slam2dError::Format {
                path: path.clone(),
                line: n + 1,
                message: format!("expected {columns} columns, found {}", fields.len()),
            });
        }
        let mut row = Vec::with_capacity(columns);
        for f in fields {
            match f.parse::<f64>() {
                Ok(v) if v.is_finite() => row.push(v),
                _ => {
                    return Err(Slam2dError::Format {
                        path: path.clone(),
                        line: n + 1,
                        message: format!("{f:?} is not a finite number"),
                    });
                }
            }
        }
        rows.push((n + 1, row));
    }
    Ok(Some(Table { path, rows }))
}

impl Table {
    fn error(&self, line: usize, message: impl Into<String>) -> Slam2dError {
        Slam2dError::Format { path: self.path.clone(), line, message: message.into() }
    }

    /// Checks that column 0 (time) never decreases.
    fn check_time_order(&self) -> Result<()> {
        for w in self.rows.windows(2) {
            if w[1].1[0] < w[0].1[0] {
                return Err(self.error(
                    w[1].0,
                    format!("time {} goes back from {} on line {}", w[1].1[0], w[0].1[0], w[0].0),
                ));
            }
        }
        Ok(())
    }

    fn integer(&self, line: usize, v: f64, what: &str) -> Result<u64> {
        if v >= 0.0 && v.fract() == 0.0 && v < 1e15 {
            Ok(v as u64)
        } else {
            Err(self.error(line, format!("{what} {v} is not a non-negative integer")))
        }
    }
}

/// Reads `dir/name`, or `dir/name.gz` decompressed; `None` if neither exists.
fn open_text(dir: &Path, name: &str) -> Result<Option<(PathBuf, String)>> {
    let plain = dir.join(name);
    if plain.exists() {
        let text = std::fs::read_to_string(&plain)
            .map_err(|source| Slam2dError::Io { path: plain.clone(), source })?;
        return Ok(Some((plain, text)));
    }
    let gz = dir.join(format!("{name}.gz"));
    if gz.exists() {
        return Ok(Some((gz.clone(), gunzip(&gz)?)));
    }
    Ok(None)
}

#[cfg(feature = "gzip")]
fn gunzip(path: &Path) -> Result<String> {
    use std::io::Read;
    let file =
        std::fs::File::open(path).map_err(|source| Slam2dError::Io { path: path.to_path_buf(), source })?;
    let mut text = String::new();
    flate2::read::MultiGzDecoder::new(std::io::BufReader::new(file))
        .read_to_string(&mut text)
        .map_err(|source| Slam2dError::Io { path: path.to_path_buf(), source })?;
    Ok(text)
}

#[cfg(not(feature = "gzip"))]
fn gunzip(path: &Path) -> Result<String> {
    Err(Slam2dError::Scenario {
        path: path.to_path_buf(),
        message:
            "gzipped input needs slam2d's `gzip` feature (the cfgslam command has it); or gunzip the file"
                .into(),
    })
}

fn required(dir: &Path, name: &str, columns: usize) -> Result<Table> {
    read_table(dir, name, columns)?.ok_or_else(|| Slam2dError::Scenario {
        path: dir.join(name),
        message: "missing (looked for the plain and the .gz file)".into(),
    })
}

/// A robot's held velocity commands, with the integration of the unicycle model between times.
struct Commands {
    /// `(t, v, w)`, strictly increasing in `t`.
    records: Vec<(f64, f64, f64)>,
}

impl Commands {
    /// The command in force at time `t` (at rest before the first record).
    fn at(&self, t: f64) -> (f64, f64) {
        match self.records.partition_point(|r| r.0 <= t) {
            0 => (0.0, 0.0),
            k => (self.records[k - 1].1, self.records[k - 1].2),
        }
    }

    /// Pose at `b` seen from the pose at `a` (`a ≤ b`), integrating each held command exactly.
    fn integrate(&self, a: f64, b: f64) -> Pose2 {
        let (mut x, mut y, mut th) = (0.0_f64, 0.0_f64, 0.0_f64);
        let mut t = a;
        let mut k = self.records.partition_point(|r| r.0 <= a);
        while t < b {
            let next = self.records.get(k).map_or(b, |r| r.0.min(b));
            let (v, w) = self.at(t);
            let h = next - t;
            if w.abs() > 1e-9 {
                x += v / w * ((th + w * h).sin() - th.sin());
                y += v / w * (th.cos() - (th + w * h).cos());
            } else {
                x += v * h * th.cos();
                y += v * h * th.sin();
            }
            th += w * h;
            t = next;
            k += 1;
        }
        Pose2::new(x, y, wrap_angle(th))
    }
}

/// Linear interpolation of Vicon poses `(t, x, y, θ)` at `t` (heading along the shorter arc);
/// `None` outside the span.
fn interpolate(truth: &[(f64, Pose2)], t: f64) -> Option<Pose2> {
    let k = truth.partition_point(|r| r.0 <= t);
    if k == 0 {
        return None;
    }
    let (t0, p0) = truth[k - 1];
    if t0 == t {
        return Some(p0);
    }
    let (t1, p1) = *truth.get(k)?;
    let s = (t - t0) / (t1 - t0);
    Some(Pose2::new(
        p0.x + s * (p1.x - p0.x),
        p0.y + s * (p1.y - p0.y),
        wrap_angle(p0.theta + s * wrap_angle(p1.theta - p0.theta)),
    ))
}

/// The robots of a MRCLAM folder: numbers `N` with a `RobotN_Odometry.dat(.gz)` file.
fn robot_numbers(dir: &Path) -> Result<Vec<u32>> {
    let entries =
        std::fs::read_dir(dir).map_err(|source| Slam2dError::Io { path: dir.to_path_buf(), source })?;
    let mut numbers = BTreeSet::new();
    for e in entries {
        let e = e.map_err(|source| Slam2dError::Io { path: dir.to_path_buf(), source })?;
        let file = e.file_name().to_string_lossy().to_string();
        let stem = file.strip_suffix(".gz").unwrap_or(&file);
        if let Some(n) = stem.strip_prefix("Robot").and_then(|s| s.strip_suffix("_Odometry.dat"))
            && let Ok(n) = n.parse::<u32>()
        {
            numbers.insert(n);
        }
    }
    if numbers.is_empty() {
        return Err(Slam2dError::Scenario {
            path: dir.to_path_buf(),
            message: "no RobotN_Odometry.dat(.gz) files: not a MRCLAM folder".into(),
        });
    }
    Ok(numbers.into_iter().collect())
}

/// Data set 1's barcode of landmark subject 6 (72; data sets 6 and 7 use 63).
const DATASET1_SUBJECT6_BARCODE: u64 = 72;

/// Converts the MRCLAM folder `dir`.
///
/// # Errors
/// [`Slam2dError::Scenario`] for a missing file or an inconsistent folder,
/// [`Slam2dError::Format`] (file and line) for a bad record, [`Slam2dError::InvalidParameter`]
/// for bad options.
pub fn import_mrclam(dir: &Path, options: &MrclamOptions) -> Result<MrclamImport> {
    options.validate()?;
    let numbers = robot_numbers(dir)?;
    let barcodes = required(dir, "Barcodes.dat", 2)?;
    let mut subject_of: BTreeMap<u64, u64> = BTreeMap::new();
    for (line, row) in &barcodes.rows {
        let subject = barcodes.integer(*line, row[0], "subject")?;
        let code = barcodes.integer(*line, row[1], "barcode")?;
        if subject_of.insert(code, subject).is_some() {
            return Err(barcodes.error(*line, format!("barcode {code} appears twice")));
        }
    }
    let landmark_table = required(dir, "Landmark_Groundtruth.dat", 5)?;
    let mut truth_landmarks: BTreeMap<u64, Point2> = BTreeMap::new();
    for (line, row) in &landmark_table.rows {
        let s = landmark_table.integer(*line, row[0], "subject")?;
        truth_landmarks.insert(s, Point2::new(row[1], row[2]));
    }
    let landmark_subjects: BTreeSet<u64> = truth_landmarks.keys().copied().collect();
    let is_landmark = |s: u64| landmark_subjects.contains(&s);
    let mut notes = Vec::new();
    for &(a, b) in &options.truth_swaps {
        match (truth_landmarks.get(&a).copied(), truth_landmarks.get(&b).copied()) {
            (Some(pa), Some(pb)) if a != b => {
                truth_landmarks.insert(a, pb);
                truth_landmarks.insert(b, pa);
            }
            _ => {
                return Err(Slam2dError::InvalidParameter(format!(
                    "truth swap {a},{b}: both must be distinct landmark subjects of {}",
                    landmark_table.path.display()
                )));
            }
        }
    }
    let dataset1 = subject_of.iter().any(|(code, s)| *s == 6 && *code == DATASET1_SUBJECT6_BARCODE);
    if dataset1 && !options.truth_swaps.contains(&(11, 17)) && !options.truth_swaps.contains(&(17, 11)) {
        notes.push(
            "this looks like MRCLAM data set 1 (landmark 6 has barcode 72): its landmark truth has the labels \
             of landmarks 11 and 17 swapped; pass --fix-truth-swap 11,17 to score against corrected truth"
                .into(),
        );
    }

    let mut odometry = Vec::new();
    for &n in &numbers {
        let t = required(dir, &format!("Robot{n}_Odometry.dat"), 3)?;
        t.check_time_order()?;
        odometry.push(t);
    }
    let start = odometry.iter().filter_map(|t| t.rows.first().map(|r| r.1[0])).fold(f64::INFINITY, f64::min);
    let end = options.duration.map_or(f64::INFINITY, |d| start + d);

    let mut scenario = Scenario { truth_landmarks: Some(truth_landmarks.clone()), ..Scenario::default() };
    let mut all_stats = Vec::new();
    for (&n, odo) in numbers.iter().zip(&odometry) {
        let name = format!("Robot{n}");
        let mut stats =
            RobotImportStats { name: name.clone(), odometry_records: odo.rows.len(), ..Default::default() };
        let mut records: Vec<(f64, f64, f64)> = Vec::with_capacity(odo.rows.len());
        for (_, r) in &odo.rows {
            if r[0] > end {
                break;
            }
            if let Some(last) = records.last_mut()
                && last.0 == r[0]
            {
                *last = (r[0], r[1], r[2]);
                stats.repeated_odometry_times += 1;
                continue;
            }
            records.push((r[0], r[1], r[2]));
        }
        let commands = Commands { records };

        let meas = required(dir, &format!("Robot{n}_Measurement.dat"), 4)?;
        meas.check_time_order()?;
        stats.measurement_records = meas.rows.len();
        let mut kept: Vec<(f64, u64, f64, f64)> = Vec::new();
        for (line, r) in &meas.rows {
            let code = meas.integer(*line, r[1], "barcode")?;
            if r[0] > end {
                stats.beyond_duration += 1;
                continue;
            }
            match subject_of.get(&code) {
                None => stats.unknown_barcodes += 1,
                Some(&s) if !is_landmark(s) => stats.robot_sightings += 1,
                Some(&s) => {
                    if r[2] <= 0.0 {
                        return Err(meas.error(*line, format!("range {} must be positive", r[2])));
                    }
                    kept.push((r[0], s, r[2], r[3]));
                }
            }
        }
        let mut sightings: BTreeMap<u64, usize> = BTreeMap::new();
        for m in &kept {
            *sightings.entry(m.1).or_default() += 1;
        }
        let before = kept.len();
        kept.retain(|m| sightings[&m.1] >= options.min_sightings);
        stats.sparse_landmark_measurements = before - kept.len();
        stats.landmark_measurements = kept.len();
        stats.landmarks = kept.iter().map(|m| m.1).collect::<BTreeSet<_>>().len();
        let first_command = commands.records.first().map_or(f64::INFINITY, |r| r.0);
        stats.before_odometry = kept.iter().filter(|m| m.0 < first_command).count();
        if kept.is_empty() {
            notes.push(format!("{name}: no landmark measurements kept; robot left out"));
            all_stats.push(stats);
            continue;
        }

        // Pose times: every measurement time, plus fill-ins in long gaps.
        let mut times: Vec<f64> = Vec::new();
        for m in &kept {
            if times.last() != Some(&m.0) {
                if let (Some(gap), Some(&prev)) = (options.max_pose_gap, times.last()) {
                    let pieces = ((m.0 - prev) / gap).ceil() as usize;
                    for k in 1..pieces {
                        times.push(prev + (m.0 - prev) * k as f64 / pieces as f64);
                    }
                }
                times.push(m.0);
            }
        }
        let id_of = |k: usize| options.first_pose_id + k as u64;
        let mut robot = RobotFile {
            name: name.clone(),
            poses: BTreeMap::new(),
            landmarks: BTreeMap::new(),
            fix: id_of(0),
            measurements: Vec::new(),
            // Seconds from the earliest odometry record of all robots, to the microsecond.
            times: times
                .iter()
                .enumerate()
                .map(|(i, t)| (id_of(i), ((t - start) * 1e6).round() / 1e6))
                .collect(),
        };
        let mut pose = Pose2::identity();
        robot.poses.insert(id_of(0), pose);
        let mut k = 0;
        for (i, w) in times.windows(2).enumerate() {
            let z = commands.integrate(w[0], w[1]);
            pose = pose.compose(&z);
            robot.poses.insert(id_of(i + 1), pose);
            robot.measurements.push(RobotMeasurement::Between {
                i: id_of(i),
                j: id_of(i + 1),
                z,
                information: options.odometry_information(w[1] - w[0]),
            });
        }
        for m in &kept {
            while times[k] < m.0 {
                k += 1;
            }
            robot.measurements.push(RobotMeasurement::BearingRange {
                i: id_of(k),
                l: m.1,
                bearing: m.3,
                range: m.2,
                bearing_sigma: options.bearing_sigma,
                range_sigma: options.range_sigma(m.2),
            });
        }
        // Odometry first, then observations grouped with their pose, in time order.
        let (mut odo_lines, obs_lines): (Vec<_>, Vec<_>) =
            robot.measurements.drain(..).partition(|m| matches!(m, RobotMeasurement::Between { .. }));
        odo_lines.extend(obs_lines);
        robot.measurements = odo_lines;
        stats.poses = robot.poses.len();

        if let Some(gt) = read_table(dir, &format!("Robot{n}_Groundtruth.dat"), 4)? {
            gt.check_time_order()?;
            let truth: Vec<(f64, Pose2)> =
                gt.rows.iter().map(|(_, r)| (r[0], Pose2::new(r[1], r[2], r[3]))).collect();
            let poses: BTreeMap<u64, Pose2> = times
                .iter()
                .enumerate()
                .filter_map(|(i, &t)| interpolate(&truth, t).map(|p| (id_of(i), p)))
                .collect();
            stats.truth_poses = poses.len();
            if !poses.is_empty() {
                scenario.truth_poses.insert(name.clone(), poses);
            }
        }
        scenario.robots.push(robot);
        all_stats.push(stats);
    }
    if scenario.robots.is_empty() {
        return Err(Slam2dError::Scenario {
            path: dir.to_path_buf(),
            message: "no robot has landmark measurements to keep".into(),
        });
    }
    scenario.robots.sort_by(|a, b| a.name.cmp(&b.name));
    all_stats.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(MrclamImport { scenario, stats: all_stats, notes })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unicycle_integration_is_exact_on_a_circle_and_a_line() {
        // v = 0.1, w = 0.2 held for 5 s: a circular arc of radius 0.5 through 1 rad.
        let c = Commands { records: vec![(0.0, 0.1, 0.2), (2.0, 0.1, 0.2), (10.0, 0.0, 0.0)] };
        let p = c.integrate(0.0, 5.0);
        let (r, a) = (0.5_f64, 1.0_f64);
        assert!((p.x - r * a.sin()).abs() < 1e-12);
        assert!((p.y - r * (1.0 - a.cos())).abs() < 1e-12);
        assert!((p.theta - a).abs() < 1e-12);
        // Composition over a split point equals one integration.
        let q = c.integrate(0.0, 1.3).compose(&c.integrate(1.3, 5.0));
        assert!((q.x - p.x).abs() < 1e-12 && (q.y - p.y).abs() < 1e-12 && (q.theta - p.theta).abs() < 1e-12);
        // Straight line, and at rest before the first record and after a stop command.
        let l = Commands { records: vec![(1.0, 0.05, 0.0), (3.0, 0.0, 0.0)] };
        let p = l.integrate(0.0, 10.0);
        assert!((p.x - 0.1).abs() < 1e-12 && p.y.abs() < 1e-12 && p.theta.abs() < 1e-12);
    }

    #[test]
    fn interpolation_takes_the_short_arc() {
        let truth = vec![(0.0, Pose2::new(0.0, 0.0, 3.0)), (1.0, Pose2::new(1.0, 2.0, -3.0))];
        let p = interpolate(&truth, 0.5).expect("inside the span");
        assert!((p.x - 0.5).abs() < 1e-12 && (p.y - 1.0).abs() < 1e-12);
        assert!((p.theta.abs() - std::f64::consts::PI).abs() < 1e-12);
        assert!(interpolate(&truth, -0.1).is_none() && interpolate(&truth, 1.1).is_none());
    }

    #[test]
    fn odometry_noise_grows_with_time() {
        let o = MrclamOptions::default();
        let short = o.odometry_information(0.01);
        let long = o.odometry_information(5.0);
        assert!(short[(0, 0)] > long[(0, 0)]);
        assert!((1.0 / long[(0, 0)] - (1e-6 + 0.03_f64.powi(2))).abs() < 1e-15);
        assert!((o.range_sigma(1.0) - 0.1).abs() < 1e-15 && (o.range_sigma(5.0) - 0.2).abs() < 1e-15);
    }
}
