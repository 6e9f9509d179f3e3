//! A slot's payload: a robot's contributed map as it travels, whole or as a delta.

use comms::{CommsError, NodeId, Payload};
use serde::{Deserialize, Serialize};
use slam2d::delta::MapDelta;
use slam2d::distributed::ContributedMap;

/// A slot's payload: a contributed map and the node it belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotMap {
    /// The node (robot index in the scenario).
    pub origin: NodeId,
    /// The map.
    pub map: ContributedMap,
    /// For a version re-condensed at a global map (feedback), where: `None` for one linearised
    /// at the robot's own optimum. With the map's landmark estimates it gives the point the
    /// version was linearised at.
    pub linearised_at: Option<LinearisedAt>,
    /// The robot's mission is over: this version stands on all its measurements (its last
    /// condensation, and the feedback rounds after it). A robot process waits for every robot's
    /// to end agreeing ([`crate::process`]).
    #[serde(default)]
    pub complete: bool,
}

/// The global map a re-condensed version was linearised at, as far as its own map does not say.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearisedAt {
    /// The robot whose frame that global map is in (the first it places, by name).
    pub frame: String,
    /// The robot's base frame in it, as (x, y, θ).
    pub base: [f64; 3],
    /// Which feedback round of the robot this version is (1, 2, …, counted since the
    /// measurements it stands on last changed): a robot starts round k + 1 once every other
    /// robot's map is of round k or later on the same measurements, so the team's rounds stay in
    /// step as Gauss-Newton steps of one problem.
    pub round: u32,
    /// The measurements the round stands on: every robot's latest version not re-condensed, as
    /// (node, version), as far as the robot knew.
    pub fresh: Vec<(comms::NodeId, comms::Version)>,
}

impl SlotMap {
    /// Whether the version was re-condensed at a global map (feedback).
    pub fn relinearised(&self) -> bool {
        self.linearised_at.is_some()
    }
}

/// A [`SlotMap`] described against an older one of the same node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotDelta {
    /// The map's delta.
    pub map: MapDelta,
    /// The new map's [`SlotMap::linearised_at`].
    pub linearised_at: Option<LinearisedAt>,
    /// The new map's [`SlotMap::complete`].
    #[serde(default)]
    pub complete: bool,
}

impl Payload for SlotMap {
    type Delta = SlotDelta;
    fn validate(&self, origin: NodeId) -> Result<(), CommsError> {
        if self.origin != origin {
            return Err(CommsError::InvalidPayload {
                origin,
                reason: format!("map of node {} carried as node {origin}", self.origin),
            });
        }
        self.map.validate().map_err(|e| CommsError::InvalidPayload { origin, reason: e.to_string() })
    }

    fn delta(&self, base: &Self) -> Option<SlotDelta> {
        Some(SlotDelta {
            map: MapDelta::between(&self.map, &base.map)?,
            linearised_at: self.linearised_at.clone(),
            complete: self.complete,
        })
    }

    fn apply_delta(base: &Self, delta: &SlotDelta) -> Result<Self, CommsError> {
        let map = delta.map.apply(&base.map).map_err(|e| CommsError::DeltaMismatch(e.to_string()))?;
        Ok(SlotMap {
            origin: base.origin,
            map,
            linearised_at: delta.linearised_at.clone(),
            complete: delta.complete,
        })
    }
}
