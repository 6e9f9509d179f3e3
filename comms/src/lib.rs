//! Slot gossip: how every robot comes to hold the latest contributed map of every robot, over a
//! network that is never complete, loses messages, and loses robots (the paper's section II-D).
//!
//! Each node keeps [`Slots`]: the newest payload of every origin it knows of (its own included;
//! its own slot is written only by its own local module). When two nodes are in range, each
//! sends the other an [`Message::Announce`] of its slot contents (origin and version per slot).
//! On receiving an announcement, a node answers with a [`Message::Transfer`] of every payload it
//! holds that is newer than what the other announced. So payloads propagate through
//! intermediaries (k carries i's map to j even if i and j never meet), duplicates and reordering
//! are harmless (a slot only moves forward in version), and a node can use its slots at any time
//! without waiting for anyone.
//!
//! The protocol is a sans-IO state machine ([`Node`]): it consumes received bytes and the current
//! neighbour set and produces bytes to send, so the same code drives the deterministic simulator
//! ([`sim::SimNetwork`]) and an asynchronous network transport (the [`Transport`] trait).
//!
//! **Deltas.** A payload may describe a newer version against an older one
//! ([`Payload::delta`], e.g. only the parts that changed). A node keeps the last few versions of
//! every slot ([`ProtocolConfig::delta_history`]); when a peer announced a version the node still
//! has, the transfer carries the delta against it instead of the whole payload, and the receiver
//! rebuilds the payload exactly ([`Payload::apply_delta`]). A receiver that lacks the base version
//! answers with a [`Message::Request`] and gets the whole payload.
//!
//! Generic over the payload: anything `Clone + Serialize + DeserializeOwned` implementing
//! [`Payload`]. Messages are encoded with postcard (compact, varint) inside a versioned envelope,
//! size-limited, and validated on receipt: a malformed, truncated, oversized or inconsistent
//! message is counted in [`Stats`] and never changes a slot.
//!
//! Modules: `payload` ([`Payload`], ids, versions), `wire` ([`Message`], [`encode`],
//! [`decode`]), `slots` ([`Slots`]), `node` ([`Node`], [`ProtocolConfig`], [`Stats`]),
//! `transport` ([`Transport`], [`step_node`]), `agent` ([`Agent`], [`drive`]: a participant
//! driven one tick at a time), `error` ([`CommsError`]); with the feature `sim`, `sim` (a
//! deterministic network with radio range, loss, delay, duplication, partitions and failures,
//! and a run loop).
//!
//! # Example
//! Three nodes in a chain `0 – 1 – 2`: node 2's payload reaches node 0 through node 1, although
//! 0 and 2 never meet.
//! ```
//! use comms::{Node, NodeId, Payload, ProtocolConfig};
//! use std::collections::BTreeSet;
//!
//! #[derive(Clone, serde::Serialize, serde::Deserialize)]
//! struct Note(String);
//! impl Payload for Note {
//!     type Delta = ();
//! }
//!
//! let mut nodes: Vec<Node<Note>> = (0..3).map(|i| Node::new(i, ProtocolConfig::default())).collect();
//! nodes[2].publish(7, Note("seen from r2".into()));
//! let neighbours = |i: NodeId| -> BTreeSet<NodeId> { [i.saturating_sub(1), (i + 1).min(2)].into() };
//! for now in 0..4 {
//!     // Every node announces to its neighbours; answers go back until nothing is left to say.
//!     let mut inbox: Vec<(NodeId, NodeId, Vec<u8>)> = Vec::new();
//!     for node in &mut nodes {
//!         let id = node.id();
//!         inbox.extend(node.tick(now, &neighbours(id)).into_iter().map(|(to, b)| (id, to, b)));
//!     }
//!     while let Some((from, to, bytes)) = inbox.pop() {
//!         let (replies, _) = nodes[to as usize].receive(from, &bytes);
//!         inbox.extend(replies.into_iter().map(|(next, b)| (to, next, b)));
//!     }
//! }
//! assert_eq!(nodes[0].slots().version(2), Some(7));
//! assert_eq!(nodes[0].stats().rejected_malformed, 0);
//! ```
#![warn(missing_docs)]

mod agent;
#[cfg(feature = "signing")]
mod ed25519;
mod error;
mod ids;
mod node;
mod payload;
mod seal;
#[cfg(feature = "sim")]
pub mod sim;
mod slots;
mod transport;
mod wire;
#[cfg(feature = "zenoh")]
pub mod zenoh;

pub use agent::{Agent, drive};
#[cfg(feature = "signing")]
pub use ed25519::{Ed25519Seals, PublicKey, SecretKey};
pub use error::CommsError;
pub use ids::{NodeId, Version};
pub use node::{Node, ProtocolConfig, Stats};
pub use payload::Payload;
pub use seal::Authenticator;
pub use slots::Slots;
pub use transport::{Transport, step_node};
pub use wire::{Body, Entry, Message, PROTOCOL_VERSION, Rejection, decode, encode};
