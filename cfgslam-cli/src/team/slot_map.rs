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
    /// Re-condensed at a global map (feedback), rather than at the robot's own optimum.
    pub relinearised: bool,
}

/// A [`SlotMap`] described against an older one of the same node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotDelta {
    /// The map's delta.
    pub map: MapDelta,
    /// Whether the new map was re-condensed at a global map.
    pub relinearised: bool,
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
        Some(SlotDelta { map: MapDelta::between(&self.map, &base.map)?, relinearised: self.relinearised })
    }

    fn apply_delta(base: &Self, delta: &SlotDelta) -> Result<Self, CommsError> {
        let map = delta.map.apply(&base.map).map_err(|e| CommsError::DeltaMismatch(e.to_string()))?;
        Ok(SlotMap { origin: base.origin, map, relinearised: delta.relinearised })
    }
}
