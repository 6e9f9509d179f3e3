//! Sealed payloads: a map altered, re-stamped or claimed by another node on its way through a
//! relay is rejected and counted wherever it arrives, whole or as a delta, and changes no slot.
#![cfg(feature = "signing")]
#![allow(clippy::unwrap_used, missing_docs)]

use comms::{
    Body, Ed25519Seals, Entry, Message, Node, NodeId, Payload, ProtocolConfig, SecretKey, decode, encode,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::sync::Arc;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Log(Vec<u64>);

impl Payload for Log {
    type Delta = Vec<u64>;
    fn delta(&self, base: &Self) -> Option<Vec<u64>> {
        self.0.starts_with(&base.0).then(|| self.0[base.0.len()..].to_vec())
    }
    fn apply_delta(base: &Self, tail: &Vec<u64>) -> Result<Self, comms::CommsError> {
        Ok(Log([base.0.clone(), tail.clone()].concat()))
    }
}

fn team(n: u32) -> Vec<Node<Log>> {
    let key = |i: u32| SecretKey::from_seed([i as u8 + 1; 32]);
    let roster: std::collections::BTreeMap<NodeId, _> = (0..n).map(|i| (i, key(i).public())).collect();
    (0..n)
        .map(|i| {
            let seals = Ed25519Seals::new(i, key(i), roster.clone()).unwrap();
            Node::new(i, ProtocolConfig::default()).with_authenticator(Arc::new(seals))
        })
        .collect()
}

/// What `from` sends `to` when `to` announces its slots.
fn transfer(from: &mut Node<Log>, to: &mut Node<Log>, now: u64) -> Vec<u8> {
    let announce = to.tick(now, &BTreeSet::from([from.id()]));
    let (reply, _) = from.receive(to.id(), &announce[0].1);
    reply.into_iter().next().unwrap().1
}

/// The transfer with its first entry changed by `f`, re-encoded as `sender`'s.
fn tampered(bytes: &[u8], sender: NodeId, f: impl FnOnce(&mut Entry<Log>)) -> Vec<u8> {
    let Message::Transfer { mut maps, .. } = decode::<Log>(bytes, sender, 1 << 20).unwrap() else { panic!() };
    f(&mut maps[0]);
    encode(&Message::Transfer { sender, maps }).unwrap()
}

#[test]
fn a_relay_cannot_alter_restamp_or_reassign_a_map() {
    let mut nodes = team(3);
    let (a, rest) = nodes.split_at_mut(1);
    let (relay, c) = rest.split_at_mut(1);
    let (a, relay, c) = (&mut a[0], &mut relay[0], &mut c[0]);
    a.publish(1, Log(vec![1, 2, 3]));
    // The relay gets node 0's map honestly, then offers node 2 forgeries of it.
    let honest = transfer(a, relay, 0);
    assert!(relay.receive(0, &honest).1);
    let genuine = transfer(relay, c, 1);
    let forgeries = [
        tampered(&genuine, 1, |e| e.body = Body::Full(Log(vec![1, 2, 4]))),
        tampered(&genuine, 1, |e| e.version = 9),
        tampered(&genuine, 1, |e| e.seal[5] ^= 1),
        tampered(&genuine, 1, |e| e.seal.clear()),
    ];
    for (k, f) in forgeries.iter().enumerate() {
        assert!(!c.receive(1, f).1, "forgery {k} accepted");
    }
    assert_eq!(c.stats().rejected_seal, 4);
    assert_eq!(c.take_rejections().len(), 4);
    assert_eq!(c.slots().version(0), None, "no forgery changed a slot");
    // The genuine relayed map passes.
    assert!(c.receive(1, &genuine).1);
    assert_eq!(c.slots().version(0), Some(1));
    assert_eq!(c.stats().rejected_seal, 4);
}

#[test]
fn a_delta_is_checked_against_the_payload_it_rebuilds() {
    let mut nodes = team(2);
    let (a, b) = nodes.split_at_mut(1);
    let (a, b) = (&mut a[0], &mut b[0]);
    a.publish(1, Log(vec![1]));
    let first = transfer(a, b, 0);
    assert!(b.receive(0, &first).1);
    a.publish(2, Log(vec![1, 2]));
    let delta = transfer(a, b, 10);
    let Message::Transfer { maps, .. } = decode::<Log>(&delta, 0, 1 << 20).unwrap() else { panic!() };
    assert!(matches!(maps[0].body, Body::Delta { .. }));
    // A delta whose tail was changed rebuilds a payload the seal does not cover.
    let forged = tampered(&delta, 0, |e| e.body = Body::Delta { base: 1, delta: vec![3] });
    assert!(!b.receive(0, &forged).1);
    assert_eq!(b.stats().rejected_seal, 1);
    assert!(b.receive(0, &delta).1);
    // Both deltas were rebuilt; only the genuine one passed its seal.
    assert_eq!(b.stats().deltas_applied, 2);
    assert_eq!(b.slots().version(0), Some(2));
}

#[test]
fn unsealed_nodes_relay_seals_untouched() {
    // Node 1 checks nothing but still carries node 0's seal to node 2, which checks it.
    let mut sealed = team(3);
    let mut plain: Node<Log> = Node::new(1, ProtocolConfig::default());
    sealed[0].publish(4, Log(vec![7]));
    let honest = transfer(&mut sealed[0], &mut plain, 0);
    assert!(plain.receive(0, &honest).1);
    let relayed = transfer(&mut plain, &mut sealed[2], 1);
    assert!(sealed[2].receive(1, &relayed).1);
    assert_eq!(sealed[2].stats().rejected_seal, 0);
}
