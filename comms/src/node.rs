//! One node's protocol state machine (sans IO): announce, transfer, request.

use crate::seal::Sealer;
use crate::wire::{Body, Entry, Message, Rejection, decode, encode};
use crate::{Authenticator, NodeId, Payload, Slots, Version};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::Arc;

/// Rejections kept for [`Node::take_rejections`] before the oldest are dropped.
const REJECTIONS_KEPT: usize = 64;

/// Counters of one node.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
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
    /// Rejected: the payload's seal did not pass ([`Node::with_authenticator`]).
    pub rejected_seal: u64,
    /// Payloads of this node's own slot offered back to it (a restarted node hears of its
    /// previous run's versions); never applied: its own slot is written only by itself.
    pub own_echoes: u64,
}

impl Stats {
    /// Every rejected message or payload, whatever the reason.
    pub fn rejected(&self) -> u64 {
        self.rejected_oversized
            + self.rejected_malformed
            + self.rejected_protocol
            + self.rejected_inconsistent
            + self.rejected_seal
    }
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
    /// Per origin: the versions a slot held before its current one, newest last, with seals.
    history: BTreeMap<NodeId, Vec<(Version, P, Vec<u8>)>>,
    /// Per origin: the seal of the version its slot holds.
    seals: BTreeMap<NodeId, Vec<u8>>,
    /// Per neighbour: the slot versions of its last announcement.
    heard: BTreeMap<NodeId, Vec<(NodeId, Version)>>,
    sealer: Option<Sealer>,
    rejections: VecDeque<(NodeId, String)>,
    /// Per (peer, origin): the version last sent to the peer, and the tick it was sent at.
    sent: BTreeMap<(NodeId, NodeId), (Version, u64)>,
    /// Per (peer, origin in the peer's range): the newer version the peer lacks, and the tick it
    /// was first seen lacking it (the origin gets a head start to deliver it itself).
    lacking: BTreeMap<(NodeId, NodeId), (Version, u64)>,
    /// The tick of the latest [`Node::tick`].
    now: u64,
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
            seals: BTreeMap::new(),
            heard: BTreeMap::new(),
            sealer: None,
            rejections: VecDeque::new(),
            sent: BTreeMap::new(),
            lacking: BTreeMap::new(),
            now: 0,
            stats: Stats::default(),
        }
    }

    /// The node seals its own payloads with `authenticator` and accepts only payloads whose
    /// seals pass it (whole, rebuilt from a delta, or relayed); others are rejected, counted in
    /// [`Stats::rejected_seal`] and never change a slot.
    #[must_use]
    pub fn with_authenticator(mut self, authenticator: Arc<dyn Authenticator>) -> Self {
        self.sealer = Some(Sealer(authenticator));
        self
    }

    /// Every slot with its version and seal, to keep on disk ([`Node::restore`] takes them back).
    pub fn sealed_slots(&self) -> Vec<(NodeId, Version, P, Vec<u8>)> {
        self.slots.payloads().map(|(o, v, p)| (o, v, p.clone(), self.seal_of(o))).collect()
    }

    /// Takes back a slot kept by [`Node::sealed_slots`] (a restarted node resuming): checked
    /// like a received payload (its seal, with an authenticator), this node's own slot included.
    /// Returns whether the slot changed.
    pub fn restore(&mut self, origin: NodeId, version: Version, payload: P, seal: Vec<u8>) -> bool {
        if origin != self.id {
            return self.accept(self.id, origin, version, payload, seal);
        }
        if !self.seal_passes(self.id, origin, version, &payload, &seal) {
            return false;
        }
        let old = self.current(origin);
        let changed = self.slots.set_own(version, payload);
        self.remember(origin, changed, old, seal);
        changed
    }

    /// Whether `peer`'s last announcement listed exactly the versions this node holds.
    pub fn agrees_with(&self, peer: NodeId) -> bool {
        self.heard.get(&peer).is_some_and(|v| *v == self.slots.versions())
    }

    /// The rejections since the last call (at most the latest 64): the sender and why.
    pub fn take_rejections(&mut self) -> Vec<(NodeId, String)> {
        self.rejections.drain(..).collect()
    }

    fn reject(&mut self, from: NodeId, why: String) {
        if self.rejections.len() == REJECTIONS_KEPT {
            self.rejections.pop_front();
        }
        self.rejections.push_back((from, why));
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
        let seal = match &self.sealer {
            Some(s) => postcard::to_allocvec(&payload)
                .map_or_else(|_| Vec::new(), |b| s.0.seal(self.id, version, &b)),
            None => Vec::new(),
        };
        let old = self.current(self.id);
        let changed = self.slots.set_own(version, payload);
        self.remember(self.id, changed, old, seal);
        changed
    }

    fn current(&self, origin: NodeId) -> Option<(Version, P, Vec<u8>)> {
        let (v, p) = self.slots.entry(origin)?.clone();
        Some((v, p, self.seals.get(&origin).cloned().unwrap_or_default()))
    }

    /// After a slot changed to a version sealed with `seal`, keeps the version it replaced.
    fn remember(&mut self, origin: NodeId, changed: bool, old: Option<(Version, P, Vec<u8>)>, seal: Vec<u8>) {
        if !changed {
            return;
        }
        self.seals.insert(origin, seal);
        if self.config.delta_history == 0 {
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
        match self.slots.entry(origin) {
            Some((v, p)) if *v == version => Some(p),
            _ => self.history.get(&origin)?.iter().find(|(v, ..)| *v == version).map(|(_, p, _)| p),
        }
    }

    /// The seal of the version `origin`'s slot holds.
    fn seal_of(&self, origin: NodeId) -> Vec<u8> {
        self.seals.get(&origin).cloned().unwrap_or_default()
    }

    /// Whether `origin`'s `payload` at `version` carries a seal that passes (always, without an
    /// authenticator); a failure, from `from`, is counted and logged.
    fn seal_passes(
        &mut self,
        from: NodeId,
        origin: NodeId,
        version: Version,
        payload: &P,
        seal: &[u8],
    ) -> bool {
        let Some(s) = &self.sealer else { return true };
        let checked = postcard::to_allocvec(payload)
            .map_err(|e| e.to_string())
            .and_then(|b| s.0.verify(origin, version, &b, seal));
        match checked {
            Ok(()) => true,
            Err(why) => {
                self.stats.rejected_seal += 1;
                self.reject(from, format!("map of node {origin} version {version}: {why}"));
                false
            }
        }
    }

    /// A slot received whole or rebuilt, newer than the one held: its seal checked, then
    /// offered to the slots.
    fn accept(&mut self, from: NodeId, origin: NodeId, version: Version, payload: P, seal: Vec<u8>) -> bool {
        if !self.seal_passes(from, origin, version, &payload, &seal) {
            return false;
        }
        let old = self.current(origin);
        let changed = self.slots.offer_received(origin, version, payload);
        self.remember(origin, changed, old, seal);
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
        self.now = now;
        self.last_announce.retain(|n, _| neighbours.contains(n));
        self.heard.retain(|n, _| neighbours.contains(n));
        // A transfer to a peer that went out of contact may not have arrived: once the peer is
        // back, its announcements are answered at once. (Held, the dedupe below could miss every
        // contact of a link that comes and goes in step with the announce period.)
        self.sent.retain(|(n, _), _| neighbours.contains(n));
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
                let m = Message::Announce {
                    sender: self.id,
                    slots: self.slots.versions(),
                    neighbours: neighbours.iter().copied().filter(|&m| m != self.id).collect(),
                };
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
                self.reject(from, r.to_string());
                return (out, false);
            }
        };
        match message {
            Message::Announce { slots, neighbours, .. } => {
                self.heard.insert(from, slots.clone());
                let theirs: BTreeMap<NodeId, Version> = slots.into_iter().collect();
                let direct: BTreeSet<NodeId> = neighbours.into_iter().collect();
                let mut maps = Vec::new();
                let grace = 2 * self.config.announce_period;
                for (origin, version, p) in self.slots.payloads() {
                    // Direct first: an origin in range of the asker gets a head start to answer
                    // it itself; if the asker still lacks the version after that (a contact too
                    // short for a transfer, a lost message), it is relayed.
                    let their = theirs.get(&origin).copied();
                    if origin != self.id && direct.contains(&origin) && their.is_none_or(|v| v < version) {
                        let (v, since) = *self.lacking.entry((from, origin)).or_insert((version, self.now));
                        if v != version {
                            self.lacking.insert((from, origin), (version, self.now));
                            continue;
                        }
                        if self.now < since.saturating_add(grace) {
                            continue;
                        }
                    }
                    // Sent to this peer within the last announce period: its announcement
                    // crossed the transfer (a busy peer answers a backlog of announcements).
                    if self.sent.get(&(from, origin)).is_some_and(|&(v, at)| {
                        v == version && self.now < at.saturating_add(self.config.announce_period)
                    }) {
                        continue;
                    }
                    let seal = self.seal_of(origin);
                    let Some(their) = their else {
                        maps.push(Entry { origin, version, body: Body::Full(p.clone()), seal });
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
                    maps.push(Entry { origin, version, body, seal });
                }
                for e in &maps {
                    self.sent.insert((from, e.origin), (e.version, self.now));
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
                        self.stats.own_echoes += 1;
                        continue;
                    }
                    if self.slots.version(e.origin).is_some_and(|v| v >= e.version) {
                        self.stats.stale_payloads += 1;
                        continue;
                    }
                    let payload = match e.body {
                        Body::Full(p) => p,
                        Body::Delta { base, delta } => {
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
                                Err(why) => {
                                    self.stats.rejected_inconsistent += 1;
                                    self.reject(from, format!("delta of node {}: {why}", e.origin));
                                    continue;
                                }
                            }
                        }
                    };
                    changed |= self.accept(from, e.origin, e.version, payload, e.seal);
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
                        let (version, p) = self.slots.entry(*o)?;
                        let body = Body::Full(p.clone());
                        Some(Entry { origin: *o, version: *version, body, seal: self.seal_of(*o) })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Body, CommsError, Entry, Message, NodeId, Payload, Slots, decode, encode};
    use serde::{Deserialize, Serialize};

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Blob(Vec<u8>);
    impl Payload for Blob {
        type Delta = ();
        fn validate(&self, origin: NodeId) -> Result<(), CommsError> {
            if self.0.len() > 1000 {
                Err(CommsError::InvalidPayload { origin, reason: "too long".into() })
            } else {
                Ok(())
            }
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
            maps: vec![Entry { origin: 2, version: 1, body: Body::Full(Blob(vec![7])), seal: vec![] }],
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
            maps: vec![Entry { origin: 1, version: 99, body: Body::Full(Blob(vec![])), seal: vec![] }],
        })
        .unwrap();
        assert!(!node.receive(2, &own).1);
        // Duplicate origins.
        let dup =
            encode(&Message::Announce::<Blob> { sender: 2, slots: vec![(5, 1), (5, 2)], neighbours: vec![] })
                .unwrap();
        assert!(!node.receive(2, &dup).1);
        let st = node.stats();
        assert_eq!((st.rejected_malformed, st.rejected_oversized, st.rejected_protocol), (2, 1, 1));
        assert_eq!((st.rejected_inconsistent, st.own_echoes), (2, 1));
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

    /// Node 1 holding its map v5 in contact with node 2 at tick 0, and node 2's announcement.
    fn holder_and_announcement() -> (Node<Blob>, Vec<u8>) {
        let mut a: Node<Blob> = Node::new(1, ProtocolConfig::default());
        a.publish(5, Blob(vec![1]));
        let mut b: Node<Blob> = Node::new(2, ProtocolConfig::default());
        let ann = b.tick(0, &[1].into()).remove(0).1;
        a.tick(0, &[2].into());
        (a, ann)
    }

    #[test]
    fn a_backlog_of_announcements_is_answered_once_per_announce_period() {
        let (mut a, ann) = holder_and_announcement();
        // Two announcements arrive before the first answer did: one transfer.
        assert_eq!(a.receive(2, &ann).0.len(), 1);
        assert!(a.receive(2, &ann).0.is_empty());
        // An announce period later, b still lacks it (the transfer was lost): sent again.
        a.tick(ProtocolConfig::default().announce_period, &[2].into());
        assert_eq!(a.receive(2, &ann).0.len(), 1);
    }

    /// A transfer answered as the link went down may be lost: once the peer is back in contact,
    /// its next announcement is answered whatever the announce period (a link that comes and
    /// goes in step with the period would otherwise never carry the map; found by
    /// `comms/tests/properties.rs`).
    #[test]
    fn a_peer_back_in_contact_is_answered_at_once() {
        let (mut a, ann) = holder_and_announcement();
        assert_eq!(a.receive(2, &ann).0.len(), 1);
        a.tick(1, &BTreeSet::new());
        a.tick(2, &[2].into());
        assert_eq!(a.receive(2, &ann).0.len(), 1);
    }
}
