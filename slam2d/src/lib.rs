//! Planar multi-robot landmark SLAM on [`factorgraph`] and [`sqp`]: the models, the shared
//! scenario format, simulated scenarios, scoring, and two solvers of the same problem.
//!
//! Robot `r` has poses `x^r_i ∈ SE(2)` in its own frame, landmarks `l_j ∈ R²` with global ids,
//! and measurements `z_k` (odometry `x_i⁻¹ x_{i+1}`, bearing-range or point observations of a
//! landmark from a pose) with Gaussian noise `Σ_k`. The centralized solution
//! ([`solve_centralized`]) minimises `Σ_k ‖h_k(X) − z_k‖²_Σk` over every robot's poses and
//! landmarks in one frame. The distributed solution ([`solve_distributed`], the paper's method)
//! has each robot minimise its own terms in its own frame and eliminate its poses, leaving the
//! density `‖R_r (l^r − l^r*) − d_r‖²` on its copies `l^r` of the landmarks (its contributed map),
//! then solves
//!
//! `min Σ_r ‖R_r (l^r − l^r*) − d_r‖²  subject to  T^r ⊕ l_j = l^r_j`
//!
//! over base frames `T^r` (the anchor's held at the identity), global landmarks `l_j` and the
//! copies, by SQP with the constraints eliminated directly.
//!
//! Modules: [`geometry`] (`Pose2`, frame transforms, alignment), [`factors`] (the six planar
//! factors), [`format`](mod@format) (scenario and map files, `docs/FORMAT.md`), [`graph`] (keys and factors
//! from files, the fit of a solve), [`sim`] (the paper's scenarios, wrong associations),
//! [`score`] (RMSE, base frames, association scores), [`incremental`] (windowed
//! initialisation), [`import`] (MRCLAM, Victoria Park, DLR), [`centralized`], [`distributed`] (the
//! local and global modules), [`delta`] (a map as what changed since an older version).
//!
//! # Example
//! The hallway scenario solved both ways: the paper's method lands within centimetres of the
//! centralized map, and the defaults (rounds of feedback after the merge) at its optimum.
//! ```
//! use slam2d::score::raw_difference;
//! use slam2d::{CentralizedOptions, DistributedOptions, ScenarioKind, SimParams};
//!
//! let kind = ScenarioKind::Hallway;
//! let scenario = slam2d::simulate(kind, &SimParams::for_kind(kind), 1)?;
//! // The centralized optimum, polished with Gauss-Newton until the step is below 1e-10.
//! let central = slam2d::solve_centralized(&scenario, &CentralizedOptions { polish_step_tol: 1e-10, ..Default::default() })?;
//! let paper = slam2d::solve_distributed(&scenario, &DistributedOptions::paper())?;
//! let feedback = slam2d::solve_distributed(&scenario, &DistributedOptions::default())?;
//! let gap = |m: &slam2d::GlobalMap| raw_difference(&m.landmarks, &central.map.landmarks).0;
//! assert!(gap(&paper.merged.map) > 1e-4 && gap(&paper.merged.map) < 0.1);
//! assert!(gap(&feedback.merged.map) < 1e-6, "{}", gap(&feedback.merged.map));
//! # Ok::<(), slam2d::Slam2dError>(())
//! ```
#![warn(missing_docs)]

pub mod centralized;
pub mod delta;
pub mod distributed;
pub mod error;
pub mod factors;
pub mod format;
pub mod geometry;
pub mod graph;
pub mod import;
pub mod incremental;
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
