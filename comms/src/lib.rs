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
#![warn(missing_docs)]

mod agent;
mod error;
mod node;
mod payload;
#[cfg(feature = "sim")]
pub mod sim;
mod slots;
mod transport;
mod wire;

pub use agent::{Agent, drive};
pub use error::CommsError;
pub use node::{Node, ProtocolConfig, Stats};
pub use payload::{NodeId, Payload, Version};
pub use slots::Slots;
pub use transport::{Transport, step_node};
pub use wire::{Body, Entry, Message, PROTOCOL_VERSION, Rejection, decode, encode};
