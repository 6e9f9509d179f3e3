//! The newest payload per origin, as one node holds them.

use crate::{NodeId, Version};
use std::collections::BTreeMap;

/// The newest payload per origin.
#[derive(Debug, Clone)]
pub struct Slots<P> {
    owner: NodeId,
    slots: BTreeMap<NodeId, (Version, P)>,
}

impl<P: Clone> Slots<P> {
    /// Empty slots of node `owner`.
    pub fn new(owner: NodeId) -> Self {
        Slots { owner, slots: BTreeMap::new() }
    }

    /// Writes the owner's own slot (only the owner's local module calls this). Returns whether
    /// it changed (the version must be newer).
    pub fn set_own(&mut self, version: Version, payload: P) -> bool {
        self.offer(self.owner, version, payload, true)
    }

    /// Offers a received payload: it replaces the slot only when newer, and never the owner's
    /// own slot. Returns whether the slot changed.
    pub fn offer_received(&mut self, origin: NodeId, version: Version, payload: P) -> bool {
        self.offer(origin, version, payload, false)
    }

    fn offer(&mut self, origin: NodeId, version: Version, payload: P, own: bool) -> bool {
        if (origin == self.owner) != own {
            return false;
        }
        match self.slots.get(&origin) {
            Some((v, _)) if *v >= version => false,
            _ => {
                self.slots.insert(origin, (version, payload));
                true
            }
        }
    }

    /// (origin, version) of every slot.
    pub fn versions(&self) -> Vec<(NodeId, Version)> {
        self.slots.iter().map(|(o, (v, _))| (*o, *v)).collect()
    }

    /// The payloads, by origin.
    pub fn payloads(&self) -> impl Iterator<Item = (NodeId, Version, &P)> {
        self.slots.iter().map(|(o, (v, p))| (*o, *v, p))
    }

    /// Number of slots held.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether no slot is held.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// The version and payload held for `origin`.
    pub(crate) fn entry(&self, origin: NodeId) -> Option<&(Version, P)> {
        self.slots.get(&origin)
    }

    /// The version held for `origin`.
    pub fn version(&self, origin: NodeId) -> Option<Version> {
        self.slots.get(&origin).map(|(v, _)| *v)
    }
}
