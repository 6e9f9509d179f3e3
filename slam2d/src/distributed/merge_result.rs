//! What the global module returns.

use crate::format::GlobalMap;
use factorgraph::{OptimizationReport, Values};
use nalgebra::{Matrix2, Matrix3};
use sqp::SqpReport;
use std::collections::{BTreeMap, BTreeSet};

/// How a merge's solve ended: the report of the method that solved it
/// ([`MergeMethod`](super::MergeMethod)).
#[derive(Debug, Clone)]
pub enum MergeReport {
    /// The constrained global graph solved by SQP.
    Sqp(SqpReport),
    /// The graph with the constraints substituted, solved by Levenberg-Marquardt (then
    /// Gauss-Newton to the polish tolerance).
    Substitution(OptimizationReport),
}

impl MergeReport {
    /// Whether the solve reached its stopping rule (a KKT point for SQP, a converged LM).
    pub fn converged(&self) -> bool {
        match self {
            MergeReport::Sqp(r) => r.status.converged(),
            MergeReport::Substitution(r) => r.status.converged(),
        }
    }

    /// How it ended, as the solver names it (`Converged`, `RelativeDecrease`, ...).
    pub fn status(&self) -> String {
        match self {
            MergeReport::Sqp(r) => format!("{:?}", r.status),
            MergeReport::Substitution(r) => format!("{:?}", r.status),
        }
    }

    /// Iterations taken.
    pub fn iterations(&self) -> usize {
        match self {
            MergeReport::Sqp(r) => r.iterations.len(),
            MergeReport::Substitution(r) => r.iterations.len(),
        }
    }

    /// The final objective `Σ‖W r‖²` (twice the graph error).
    pub fn objective(&self) -> f64 {
        match self {
            MergeReport::Sqp(r) => r.objective,
            MergeReport::Substitution(r) => 2.0 * r.final_error,
        }
    }

    /// The final `‖c‖_∞` of the frame constraints (0 by construction when substituted).
    pub fn constraint_violation(&self) -> f64 {
        match self {
            MergeReport::Sqp(r) => r.constraint_violation,
            MergeReport::Substitution(_) => 0.0,
        }
    }

    /// The final values of the solved graph.
    pub fn values(&self) -> &Values {
        match self {
            MergeReport::Sqp(r) => &r.values,
            MergeReport::Substitution(r) => &r.values,
        }
    }
}

/// A merged global map.
#[derive(Debug, Clone)]
pub struct MergeResult {
    /// Landmarks and base frames, in the anchor's frame.
    pub map: GlobalMap,
    /// Marginal covariance of each landmark (empty above [`MergeOptions::covariance_limit`](super::MergeOptions::covariance_limit)).
    pub covariances: BTreeMap<u64, Matrix2<f64>>,
    /// Marginal covariance of each base frame but the solve's anchor, in the base's own
    /// coordinates ([`SolutionCovariances::bases`](crate::graph::SolutionCovariances::bases));
    /// computed with [`MergeResult::covariances`].
    pub base_covariances: BTreeMap<String, Matrix3<f64>>,
    /// The maps merged: (robot, version).
    pub merged: Vec<(String, u64)>,
    /// Robots left out because they share fewer than two landmarks with the rest.
    pub excluded: Vec<String>,
    /// Whether `shared.g2o`'s factors were used.
    pub used_shared: bool,
    /// How the solve ended.
    pub report: MergeReport,
    /// Seconds spent.
    pub seconds: f64,
    /// Robot copies released as wrong associations, in the order they were found, with their
    /// statistic when released (empty unless [`MergeOptions::reject_associations`](super::MergeOptions::reject_associations)).
    pub rejected: Vec<CopyTest>,
    /// Merges solved: 1 without rejection; with it, every trial, and a last one for the
    /// covariances.
    pub merges: usize,
}

impl MergeResult {
    /// The copies released as wrong associations, as (robot, landmark): what a later merge
    /// step of the same maps keeps released.
    pub fn released(&self) -> BTreeSet<(String, u64)> {
        self.rejected.iter().map(|c| (c.robot.clone(), c.landmark)).collect()
    }

    /// The landmarks of `robot` whose copies were released: what its re-condensation leaves
    /// where the robot has them ([`recondense_releasing`](super::recondense_releasing)).
    pub fn released_by(&self, robot: &str) -> BTreeSet<u64> {
        self.rejected.iter().filter(|c| c.robot == robot).map(|c| c.landmark).collect()
    }
}

/// How well the merged map explains one robot's copy of a landmark.
#[derive(Debug, Clone, PartialEq)]
pub struct CopyTest {
    /// The robot.
    pub robot: String,
    /// The landmark.
    pub landmark: u64,
    /// `eᵀ Σ⁻¹ e`, with `e = T^r ⊕ l_j − l̂^r_j` the merged landmark seen in the robot's frame
    /// minus the robot's own estimate, and `Σ` the marginal covariance of that estimate in the
    /// robot's contributed map: about χ²(2) for a right association, large for a wrong one.
    /// The screen that picks which copies to try.
    pub d2: f64,
    /// For a released copy, how much the merge's objective `χ²` dropped when it was released
    /// (about χ²(2) for a right association): for a copy released by the consensus of the maps,
    /// the score test's rise of `χ²` were it alone tied back; 0 for a copy that was only tested.
    pub drop: f64,
}

/// Landmark marginals ([`landmark_marginals`]) of each contributed map, by (robot, version).
pub(super) type Marginals = BTreeMap<(String, u64), BTreeMap<u64, Matrix2<f64>>>;
