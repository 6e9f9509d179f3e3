//! Who and when: node ids and payload versions.

/// A node (robot) of the network.
pub type NodeId = u32;

/// A payload version (a timestamp): larger is newer.
pub type Version = u64;
