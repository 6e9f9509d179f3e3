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

pub mod sim;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// A node (robot) of the network.
pub type NodeId = u32;
/// A payload version (a timestamp): larger is newer.
pub type Version = u64;

/// The wire format's version; a message with another is rejected.
pub const PROTOCOL_VERSION: u16 = 2;

/// What slots hold.
pub trait Payload: Clone + Serialize + DeserializeOwned {
    /// What [`Payload::delta`] produces: `()` for a payload that always travels whole.
    type Delta: Clone + std::fmt::Debug + PartialEq + Serialize + DeserializeOwned;

    /// Checks a received payload's internal consistency (sizes, finiteness), and that it belongs
    /// to `origin`; an `Err` rejects it.
    ///
    /// # Errors
    /// A description of what is inconsistent.
    fn validate(&self, origin: NodeId) -> Result<(), String> {
        let _ = origin;
        Ok(())
    }

    /// `self` described against `base`, an older version of the same origin's payload, when that
    /// is worth sending instead of `self` whole (default: never).
    fn delta(&self, base: &Self) -> Option<Self::Delta> {
        let _ = base;
        None
    }

    /// Rebuilds the payload from `base` and a delta made against it; the result must equal the
    /// sender's payload exactly.
    ///
    /// # Errors
    /// A delta that does not fit `base`.
    fn apply_delta(base: &Self, delta: &Self::Delta) -> Result<Self, String> {
        let _ = (base, delta);
        Err("this payload has no deltas".into())
    }
}

/// A slot's content on the wire: whole, or as a delta against an older version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "")]
pub enum Body<P: Payload> {
    /// The payload itself.
    Full(P),
    /// What changed since version `base` ([`Payload::delta`]).
    Delta {
        /// The version the delta was made against.
        base: Version,
        /// The delta.
        delta: P::Delta,
    },
}

/// One slot's content on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "")]
pub struct Entry<P: Payload> {
    /// Whose payload.
    pub origin: NodeId,
    /// Its version.
    pub version: Version,
    /// The payload, whole or as a delta.
    pub body: Body<P>,
}

/// A protocol message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "")]
pub enum Message<P: Payload> {
    /// "My slots hold these versions."
    Announce {
        /// The sender.
        sender: NodeId,
        /// (origin, version) per slot.
        slots: Vec<(NodeId, Version)>,
    },
    /// "Here is everything I hold that is newer than what you announced."
    Transfer {
        /// The sender.
        sender: NodeId,
        /// The payloads.
        maps: Vec<Entry<P>>,
    },
    /// "Send me these origins' payloads whole": a delta arrived against a version the sender no
    /// longer holds.
    Request {
        /// The sender.
        sender: NodeId,
        /// The origins wanted.
        origins: Vec<NodeId>,
    },
}

#[derive(Serialize, Deserialize)]
#[serde(bound = "")]
struct Envelope<P: Payload> {
    protocol: u16,
    message: Message<P>,
}

/// Why a received message was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Rejection {
    /// Larger than the configured limit.
    #[error("message of {0} bytes exceeds the limit")]
    Oversized(usize),
    /// Not decodable (malformed or truncated).
    #[error("malformed message: {0}")]
    Malformed(String),
    /// Another protocol version.
    #[error("protocol version {0}, expected {PROTOCOL_VERSION}")]
    WrongProtocol(u16),
    /// Decodable but inconsistent (sender mismatch, duplicate origins, invalid payload, an
    /// attempt to overwrite the receiver's own slot).
    #[error("inconsistent message: {0}")]
    Inconsistent(String),
}

/// Encodes a message in its versioned envelope.
///
/// # Errors
/// If serialisation fails.
pub fn encode<P: Payload>(message: &Message<P>) -> Result<Vec<u8>, String> {
    postcard::to_allocvec(&Envelope { protocol: PROTOCOL_VERSION, message: message.clone() })
        .map_err(|e| e.to_string())
}

/// Decodes and validates a message received from `from`.
///
/// # Errors
/// The [`Rejection`].
pub fn decode<P: Payload>(bytes: &[u8], from: NodeId, max_bytes: usize) -> Result<Message<P>, Rejection> {
    if bytes.len() > max_bytes {
        return Err(Rejection::Oversized(bytes.len()));
    }
    let (env, rest): (Envelope<P>, &[u8]) =
        postcard::take_from_bytes(bytes).map_err(|e| Rejection::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(Rejection::Malformed(format!("{} trailing bytes", rest.len())));
    }
    if env.protocol != PROTOCOL_VERSION {
        return Err(Rejection::WrongProtocol(env.protocol));
    }
    let mut seen = BTreeSet::new();
    match &env.message {
        Message::Announce { sender, slots } => {
            if *sender != from {
                return Err(Rejection::Inconsistent(format!("announce from {from} claims sender {sender}")));
            }
            for (o, _) in slots {
                if !seen.insert(*o) {
                    return Err(Rejection::Inconsistent(format!("origin {o} announced twice")));
                }
            }
        }
        Message::Transfer { sender, maps } => {
            if *sender != from {
                return Err(Rejection::Inconsistent(format!("transfer from {from} claims sender {sender}")));
            }
            for e in maps {
                if !seen.insert(e.origin) {
                    return Err(Rejection::Inconsistent(format!("origin {} transferred twice", e.origin)));
                }
                match &e.body {
                    Body::Full(p) => p.validate(e.origin).map_err(Rejection::Inconsistent)?,
                    Body::Delta { base, .. } if *base >= e.version => {
                        return Err(Rejection::Inconsistent(format!(
                            "delta of origin {} to version {} against version {base}",
                            e.origin, e.version
                        )));
                    }
                    // Validated once rebuilt.
                    Body::Delta { .. } => {}
                }
            }
        }
        Message::Request { sender, origins } => {
            if *sender != from {
                return Err(Rejection::Inconsistent(format!("request from {from} claims sender {sender}")));
            }
            for o in origins {
                if !seen.insert(*o) {
                    return Err(Rejection::Inconsistent(format!("origin {o} requested twice")));
                }
            }
        }
    }
    Ok(env.message)
}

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

    /// The version held for `origin`.
    pub fn version(&self, origin: NodeId) -> Option<Version> {
        self.slots.get(&origin).map(|(v, _)| *v)
    }
}

/// Counters of one node.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Stats {
    /// Messages sent.
    pub messages_sent: u64,
    /// Bytes sent.
    pub bytes_sent: u64,
    /// Messages received (accepted or not).
    pub messages_received: u64,
    /// Bytes received.
    pub bytes_received: u64,
    /// Payloads that replaced a slot.
    pub slots_updated: u64,
    /// Payloads received that were not newer (duplicates, stale, reordered).
    pub stale_payloads: u64,
    /// Rejected: oversized.
    pub rejected_oversized: u64,
    /// Rejected: malformed or truncated.
    pub rejected_malformed: u64,
    /// Rejected: wrong protocol version.
    pub rejected_protocol: u64,
    /// Rejected: inconsistent.
    pub rejected_inconsistent: u64,
    /// Payloads sent as deltas.
    pub deltas_sent: u64,
    /// Deltas rebuilt into payloads.
    pub deltas_applied: u64,
    /// Deltas whose base this node no longer held (answered with a [`Message::Request`]).
    pub deltas_without_base: u64,
}

/// Protocol settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProtocolConfig {
    /// Announce to each neighbour every this many ticks while in contact (and at first contact).
    pub announce_period: u64,
    /// Largest message accepted, in bytes.
    pub max_message_bytes: usize,
    /// Older versions kept per slot, to send and rebuild deltas against (0: payloads always
    /// travel whole).
    pub delta_history: usize,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        ProtocolConfig { announce_period: 3, max_message_bytes: 64 << 20, delta_history: 2 }
    }
}

/// One node's protocol state machine (sans IO).
#[derive(Debug, Clone)]
pub struct Node<P> {
    id: NodeId,
    slots: Slots<P>,
    config: ProtocolConfig,
    /// Per neighbour in contact: the tick of our last announcement to it.
    last_announce: BTreeMap<NodeId, u64>,
    /// Per origin: the versions a slot held before its current one, newest last.
    history: BTreeMap<NodeId, Vec<(Version, P)>>,
    stats: Stats,
}

impl<P: Payload> Node<P> {
    /// A node with empty slots.
    pub fn new(id: NodeId, config: ProtocolConfig) -> Self {
        Node {
            id,
            slots: Slots::new(id),
            config,
            last_announce: BTreeMap::new(),
            history: BTreeMap::new(),
            stats: Stats::default(),
        }
    }

    /// This node's id.
    pub fn id(&self) -> NodeId {
        self.id
    }

    /// The slots.
    pub fn slots(&self) -> &Slots<P> {
        &self.slots
    }

    /// The counters.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// The local module publishes a new version of this node's own payload.
    pub fn publish(&mut self, version: Version, payload: P) -> bool {
        let old = self.current(self.id);
        let changed = self.slots.set_own(version, payload);
        self.remember(self.id, changed, old);
        changed
    }

    fn current(&self, origin: NodeId) -> Option<(Version, P)> {
        self.slots.slots.get(&origin).cloned()
    }

    /// After a slot changed, keeps the version it replaced.
    fn remember(&mut self, origin: NodeId, changed: bool, old: Option<(Version, P)>) {
        if !changed || self.config.delta_history == 0 {
            return;
        }
        if let Some(old) = old {
            let h = self.history.entry(origin).or_default();
            h.push(old);
            let excess = h.len().saturating_sub(self.config.delta_history);
            h.drain(..excess);
        }
    }

    /// The payload of `origin` at `version`, if this node still holds it.
    fn held(&self, origin: NodeId, version: Version) -> Option<&P> {
        match self.slots.slots.get(&origin) {
            Some((v, p)) if *v == version => Some(p),
            _ => self.history.get(&origin)?.iter().find(|(v, _)| *v == version).map(|(_, p)| p),
        }
    }

    /// A slot received whole or rebuilt: offered to the slots.
    fn accept(&mut self, origin: NodeId, version: Version, payload: P) -> bool {
        let old = self.current(origin);
        let changed = self.slots.offer_received(origin, version, payload);
        self.remember(origin, changed, old);
        if changed {
            self.stats.slots_updated += 1;
        } else {
            self.stats.stale_payloads += 1;
        }
        changed
    }

    fn out(&mut self, to: NodeId, m: &Message<P>, out: &mut Vec<(NodeId, Vec<u8>)>) {
        if let Ok(bytes) = encode(m) {
            self.stats.messages_sent += 1;
            self.stats.bytes_sent += bytes.len() as u64;
            out.push((to, bytes));
        }
    }

    /// Time passes: announces to neighbours met for the first time or due again. Returns the
    /// messages to send.
    pub fn tick(&mut self, now: u64, neighbours: &BTreeSet<NodeId>) -> Vec<(NodeId, Vec<u8>)> {
        self.last_announce.retain(|n, _| neighbours.contains(n));
        let mut out = Vec::new();
        for &n in neighbours {
            if n == self.id {
                continue;
            }
            let due = match self.last_announce.get(&n) {
                None => true,
                Some(&t) => now >= t + self.config.announce_period,
            };
            if due {
                self.last_announce.insert(n, now);
                let m = Message::Announce { sender: self.id, slots: self.slots.versions() };
                self.out(n, &m, &mut out);
            }
        }
        out
    }

    /// Handles bytes received from `from`. Returns the messages to send in reply and whether any
    /// slot changed.
    pub fn receive(&mut self, from: NodeId, bytes: &[u8]) -> (Vec<(NodeId, Vec<u8>)>, bool) {
        self.stats.messages_received += 1;
        self.stats.bytes_received += bytes.len() as u64;
        let mut out = Vec::new();
        let message = match decode::<P>(bytes, from, self.config.max_message_bytes) {
            Ok(m) => m,
            Err(r) => {
                match r {
                    Rejection::Oversized(_) => self.stats.rejected_oversized += 1,
                    Rejection::Malformed(_) => self.stats.rejected_malformed += 1,
                    Rejection::WrongProtocol(_) => self.stats.rejected_protocol += 1,
                    Rejection::Inconsistent(_) => self.stats.rejected_inconsistent += 1,
                }
                return (out, false);
            }
        };
        match message {
            Message::Announce { slots, .. } => {
                let theirs: BTreeMap<NodeId, Version> = slots.into_iter().collect();
                let mut maps = Vec::new();
                for (origin, version, p) in self.slots.payloads() {
                    let Some(their) = theirs.get(&origin).copied() else {
                        maps.push(Entry { origin, version, body: Body::Full(p.clone()) });
                        continue;
                    };
                    if version <= their {
                        continue;
                    }
                    let body = match self.held(origin, their).and_then(|base| p.delta(base)) {
                        Some(delta) => {
                            self.stats.deltas_sent += 1;
                            Body::Delta { base: their, delta }
                        }
                        None => Body::Full(p.clone()),
                    };
                    maps.push(Entry { origin, version, body });
                }
                if !maps.is_empty() {
                    let m = Message::Transfer { sender: self.id, maps };
                    self.out(from, &m, &mut out);
                }
                (out, false)
            }
            Message::Transfer { maps, .. } => {
                let mut changed = false;
                let mut missing = Vec::new();
                for e in maps {
                    if e.origin == self.id {
                        self.stats.rejected_inconsistent += 1;
                        continue;
                    }
                    let payload = match e.body {
                        Body::Full(p) => p,
                        Body::Delta { base, delta } => {
                            if self.slots.version(e.origin).is_some_and(|v| v >= e.version) {
                                self.stats.stale_payloads += 1;
                                continue;
                            }
                            let Some(base_payload) = self.held(e.origin, base) else {
                                self.stats.deltas_without_base += 1;
                                missing.push(e.origin);
                                continue;
                            };
                            match P::apply_delta(base_payload, &delta)
                                .and_then(|p| p.validate(e.origin).map(|()| p))
                            {
                                Ok(p) => {
                                    self.stats.deltas_applied += 1;
                                    p
                                }
                                Err(_) => {
                                    self.stats.rejected_inconsistent += 1;
                                    continue;
                                }
                            }
                        }
                    };
                    changed |= self.accept(e.origin, e.version, payload);
                }
                if !missing.is_empty() {
                    let m = Message::Request { sender: self.id, origins: missing };
                    self.out(from, &m, &mut out);
                }
                (out, changed)
            }
            Message::Request { origins, .. } => {
                let maps: Vec<Entry<P>> = origins
                    .iter()
                    .filter_map(|o| {
                        let (version, p) = self.slots.slots.get(o)?;
                        Some(Entry { origin: *o, version: *version, body: Body::Full(p.clone()) })
                    })
                    .collect();
                if !maps.is_empty() {
                    let m = Message::Transfer { sender: self.id, maps };
                    self.out(from, &m, &mut out);
                }
                (out, false)
            }
        }
    }
}

/// A transport: what a node can reach now, sending, and receiving. The deterministic simulator
/// implements it per node ([`sim::Endpoint`]); a middleware transport (e.g. zenoh liveliness for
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

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Blob(Vec<u8>);
    impl Payload for Blob {
        type Delta = ();
        fn validate(&self, _origin: NodeId) -> Result<(), String> {
            if self.0.len() > 1000 { Err("too long".into()) } else { Ok(()) }
        }
    }

    #[test]
    fn slots_only_move_forward_and_own_slot_is_private() {
        let mut s = Slots::new(1);
        assert!(s.set_own(1, Blob(vec![1])));
        assert!(!s.offer_received(1, 9, Blob(vec![9])), "own slot is written only by the owner");
        assert!(s.offer_received(2, 3, Blob(vec![3])));
        assert!(!s.offer_received(2, 2, Blob(vec![2])), "stale");
        assert!(!s.offer_received(2, 3, Blob(vec![3])), "duplicate");
        assert!(s.offer_received(2, 4, Blob(vec![4])));
        assert_eq!(s.versions(), vec![(1, 1), (2, 4)]);
    }

    #[test]
    fn bad_messages_are_rejected_and_counted() {
        let mut node: Node<Blob> =
            Node::new(1, ProtocolConfig { max_message_bytes: 200, ..Default::default() });
        node.publish(1, Blob(vec![0]));
        let good = encode(&Message::Transfer {
            sender: 2,
            maps: vec![Entry { origin: 2, version: 1, body: Body::Full(Blob(vec![7])) }],
        })
        .unwrap();
        // Truncated.
        assert!(!node.receive(2, &good[..good.len() - 1]).1);
        // Sender mismatch.
        assert!(!node.receive(3, &good).1);
        // Oversized.
        assert!(!node.receive(2, &vec![0u8; 300]).1);
        // Garbage.
        assert!(!node.receive(2, &[0xff, 0xff, 0xff]).1);
        // Wrong protocol version.
        let mut bad = good.clone();
        bad[0] = 9;
        assert!(!node.receive(2, &bad).1);
        // An attempt to overwrite the receiver's own slot.
        let own = encode(&Message::Transfer {
            sender: 2,
            maps: vec![Entry { origin: 1, version: 99, body: Body::Full(Blob(vec![])) }],
        })
        .unwrap();
        assert!(!node.receive(2, &own).1);
        // Duplicate origins.
        let dup = encode(&Message::Announce::<Blob> { sender: 2, slots: vec![(5, 1), (5, 2)] }).unwrap();
        assert!(!node.receive(2, &dup).1);
        let st = node.stats();
        assert_eq!((st.rejected_malformed, st.rejected_oversized, st.rejected_protocol), (2, 1, 1));
        assert_eq!(st.rejected_inconsistent, 3);
        assert_eq!(node.slots().versions(), vec![(1, 1)], "no slot changed");
        // The good one is accepted.
        assert!(node.receive(2, &good).1);
        assert_eq!(node.slots().version(2), Some(1));
    }

    #[test]
    fn announce_is_answered_with_exactly_what_is_newer() {
        let mut a: Node<Blob> = Node::new(1, ProtocolConfig::default());
        a.publish(5, Blob(vec![1]));
        let mut b: Node<Blob> = Node::new(2, ProtocolConfig::default());
        b.publish(1, Blob(vec![2]));
        let ann = b.tick(0, &[1].into());
        assert_eq!(ann.len(), 1);
        let (reply, changed) = a.receive(2, &ann[0].1);
        assert!(!changed);
        let m: Message<Blob> = decode(&reply[0].1, 1, 1 << 20).unwrap();
        assert!(matches!(m, Message::Transfer { ref maps, .. } if maps.len() == 1 && maps[0].origin == 1));
        assert!(b.receive(1, &reply[0].1).1);
        // Now b announces what a has: a has nothing newer to send.
        let ann = b.tick(10, &[1].into());
        let (reply, _) = a.receive(2, &ann[0].1);
        assert!(reply.is_empty());
    }
}
