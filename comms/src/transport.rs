//! What a node can reach, sending and receiving: the one seam between the protocol and a network.

use crate::{Node, NodeId, Payload};
use std::collections::BTreeSet;

/// A transport: what a node can reach now, sending, and receiving. The deterministic simulator
/// implements it per node ([`sim::Endpoint`](crate::sim::Endpoint)); a middleware transport (e.g. zenoh liveliness for
/// neighbours, put/subscribe for messages) can implement the same three calls.
pub trait Transport {
    /// The nodes reachable now.
    fn neighbours(&self) -> BTreeSet<NodeId>;
    /// Sends bytes to `to` (delivery is not guaranteed).
    fn send(&mut self, to: NodeId, bytes: Vec<u8>);
    /// Everything that has arrived since the last call, with its sender.
    fn receive(&mut self) -> Vec<(NodeId, Vec<u8>)>;
}

/// Drives a [`Node`] over any [`Transport`] for one tick: receive and answer, then announce.
/// Returns whether the node's slots changed.
pub fn step_node<P: Payload, T: Transport>(node: &mut Node<P>, transport: &mut T, now: u64) -> bool {
    let mut changed = false;
    for (from, bytes) in transport.receive() {
        let (replies, c) = node.receive(from, &bytes);
        changed |= c;
        for (to, b) in replies {
            transport.send(to, b);
        }
    }
    let neighbours = transport.neighbours();
    for (to, b) in node.tick(now, &neighbours) {
        transport.send(to, b);
    }
    changed
}
