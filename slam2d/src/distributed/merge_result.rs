//! What the global module returns.

use crate::format::GlobalMap;
use nalgebra::Matrix2;
use sqp::SqpReport;
use std::collections::BTreeMap;

/// A merged global map.
#[derive(Debug, Clone)]
pub struct MergeResult {
    /// Landmarks and base frames, in the anchor's frame.
    pub map: GlobalMap,
    /// Marginal covariance of each landmark (empty above [`MergeOptions::covariance_limit`](super::MergeOptions::covariance_limit)).
    pub covariances: BTreeMap<u64, Matrix2<f64>>,
    /// The maps merged: (robot, version).
    pub merged: Vec<(String, u64)>,
    /// Robots left out because they share fewer than two landmarks with the rest.
    pub excluded: Vec<String>,
    /// Whether `shared.g2o`'s factors were used.
    pub used_shared: bool,
    /// The SQP report.
    pub report: SqpReport,
    /// Seconds spent.
    pub seconds: f64,
    /// Robot copies released as wrong associations, in the order they were found, with their
    /// statistic when released (empty unless [`MergeOptions::reject_associations`](super::MergeOptions::reject_associations)).
    pub rejected: Vec<CopyTest>,
    /// Merges solved: 1 without rejection; with it, every trial, and a last one for the
    /// covariances.
    pub merges: usize,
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
    /// (about χ²(2) for a right association); 0 for a copy that was only tested.
    pub drop: f64,
}
