//! The shared scenario and map format (`docs/FORMAT.md`): g2o's 2D text format, extended.
//!
//! [`Scenario::load`] reads a directory (`robot_<NAME>.g2o`, optional `shared.g2o`,
//! `truth_landmarks.g2o`, `truth_<NAME>.g2o`); [`Scenario::write`] writes one. Every error names
//! the file, the line and what is wrong, and nothing half-loaded is returned.

//!
//! Files: `lines` (the tokenizer that names file and line), `robot` ([`RobotFile`]), `shared`
//! ([`SharedFile`]), `map` ([`GlobalMap`], [`read_map`], [`write_map`]), `scenario`
//! ([`Scenario`]).

mod atomic;
mod lines;
mod map;
mod robot;
mod scenario;
mod shared;

pub use atomic::write_atomic;
pub use lines::format_poses;
pub use map::{
    GlobalMap, format_map, format_map_with_covariances, parse_map, parse_map_covariances, read_map,
    write_map, write_map_with_covariances,
};
pub use robot::{
    RobotFile, RobotMeasurement, RobotStream, format_robot_file, format_robot_measurement, parse_robot_file,
    timed_lines, valid_robot_name,
};
pub use scenario::Scenario;
pub use shared::{
    SharedFile, SharedMeasurement, format_shared_file, format_shared_measurement, parse_shared_file,
    reachable_points,
};
