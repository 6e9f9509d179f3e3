//! A scenario directory: every robot's file, `shared.g2o` and the truth.

use super::lines::{format_poses, parse_points, parse_poses, read_text, write_text};
use super::map::{GlobalMap, format_map};
use super::robot::{RobotFile, format_robot_file, parse_robot_file, valid_robot_name};
use super::shared::{SharedFile, format_shared_file, parse_shared_file, reachable_points};
use crate::error::{Result, Slam2dError};
use crate::geometry::{Point2, Pose2};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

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
            let robot = parse_robot_file(path, name, &read_text(path)?)?;
            // The same robot's data under two names would count its information twice.
            if let Some(twin) = scenario
                .robots
                .iter()
                .find(|r| !robot.measurements.is_empty() && r.measurements == robot.measurements)
            {
                return Err(Slam2dError::Scenario {
                    path: path.clone(),
                    message: format!(
                        "the same measurements as robot_{}.g2o: one robot's data under two names would \
                         count its information twice",
                        twin.name
                    ),
                });
            }
            scenario.robots.push(robot);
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
            let text = format_poses(poses, &format!("{header}\ntruth of robot {name}, world frame"));
            write_text(&dir.join(format!("truth_{name}.g2o")), &text)?;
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
