//! One robot's state at a merge, as a run's timeline records it.

use comms::Version;
use serde::Serialize;

/// One robot's state at a merge.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sample {
    /// Tick.
    pub tick: u64,
    /// Slots held: (robot, version).
    pub slots: Vec<(String, Version)>,
    /// Landmarks in its global map.
    pub landmarks: usize,
    /// Landmark RMSE against truth after alignment, if truth is known.
    pub rmse: Option<f64>,
    /// Bytes sent and received so far.
    pub bytes_sent: u64,
    /// Bytes received so far.
    pub bytes_received: u64,
}
