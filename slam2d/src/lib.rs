//! Planar landmark SLAM on [`factorgraph`]: the models, the shared scenario format, the paper's
//! simulated scenarios, scoring, and the solvers (centralized and distributed).
#![warn(missing_docs)]

pub mod centralized;
pub mod delta;
pub mod distributed;
pub mod error;
pub mod factors;
pub mod format;
pub mod geometry;
pub mod graph;
pub mod incremental;
pub mod mrclam;
pub mod score;
pub mod sim;

pub use centralized::{CentralizedOptions, CentralizedSolution, solve_centralized};
pub use distributed::{
    ContributedMap, DistributedOptions, DistributedSolution, MergeOptions, condense, merge, solve_distributed,
};
pub use error::{ParseError, Result, Slam2dError};
pub use format::{GlobalMap, RobotFile, RobotMeasurement, Scenario, SharedFile, SharedMeasurement};
pub use geometry::{Point2, Pose2};
pub use sim::{ScenarioKind, SimParams, simulate};
