//! Delta transfers: a payload that grows by appending travels as its new tail when the receiver
//! holds an older version, is rebuilt exactly, and falls back to the whole payload when the
//! receiver lacks the base.
#![allow(clippy::unwrap_used, missing_docs)]

use comms::sim::{Faults, RunConfig, SimNetwork, run};
use comms::{
    Agent, Body, CommsError, Entry, Message, Node, NodeId, Payload, ProtocolConfig, Slots, Version, decode,
    encode,
};
use serde::{Deserialize, Serialize};

/// An append-only log; its delta against an older log is the new tail.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Log {
    origin: NodeId,
    items: Vec<u64>,
}

impl Payload for Log {
    type Delta = (usize, Vec<u64>);
    fn validate(&self, origin: NodeId) -> Result<(), CommsError> {
        if self.origin == origin {
            Ok(())
        } else {
            Err(CommsError::InvalidPayload { origin, reason: "wrong origin".into() })
        }
    }
    fn delta(&self, base: &Self) -> Option<(usize, Vec<u64>)> {
        self.items
            .starts_with(&base.items)
            .then(|| (base.items.len(), self.items[base.items.len()..].to_vec()))
    }
    fn apply_delta(base: &Self, delta: &(usize, Vec<u64>)) -> Result<Self, CommsError> {
        if delta.0 != base.items.len() {
            return Err(CommsError::DeltaMismatch(format!(
                "delta for a base of {} items, base has {}",
                delta.0,
                base.items.len()
            )));
        }
        let mut items = base.items.clone();
        items.extend(&delta.1);
        Ok(Log { origin: base.origin, items })
    }
}

/// Appends 50 numbers to its log every 5 ticks until tick 60.
struct Logger {
    id: NodeId,
    log: Vec<u64>,
    finals: Vec<Log>,
}

impl Agent for Logger {
    type Payload = Log;
    fn step(&mut self, t: u64) -> Option<(Version, Log)> {
        if !t.is_multiple_of(5) || t >= 60 {
            return None;
        }
        self.log.extend((0..50).map(|k| t * 1000 + k + u64::from(self.id) * 1_000_000));
        Some((t + 1, Log { origin: self.id, items: self.log.clone() }))
    }
    fn on_slots(&mut self, _t: u64, _slots: &Slots<Log>) {}
    fn finish(&mut self, slots: &Slots<Log>) {
        self.finals = slots.payloads().map(|(_, _, p)| p.clone()).collect();
    }
}

fn run_logs(delta_history: usize, faults: Faults) -> (Vec<Vec<Log>>, u64, u64, bool) {
    let n = 4;
    let mut net = SimNetwork::new(n, Box::new(|_, a, b| a.abs_diff(b) == 1), faults);
    let protocol = ProtocolConfig { delta_history, ..ProtocolConfig::default() };
    let config = RunConfig { steps: 60, max_settle_ticks: 300, protocol };
    let mut agents: Vec<Logger> =
        (0..n as NodeId).map(|id| Logger { id, log: vec![], finals: vec![] }).collect();
    let mut bytes = 0;
    let mut deltas = 0;
    let out = run(&mut agents, &mut net, &config, |_, nodes| {
        bytes = nodes.iter().map(|n| n.stats().bytes_sent).sum();
        deltas = nodes.iter().map(|n| n.stats().deltas_applied).sum();
    });
    (agents.into_iter().map(|a| a.finals).collect(), bytes, deltas, out.converged)
}

/// Over a chain, with and without faults: every node ends with every final log, exactly as when
/// logs travel whole, in fewer bytes (baseline: the same run with deltas off).
#[test]
fn deltas_rebuild_the_same_payloads_in_fewer_bytes() {
    for faults in
        [Faults::default(), Faults { loss: 0.3, duplicate: 0.3, min_delay: 1, max_delay: 4, seed: 8 }]
    {
        let (whole, whole_bytes, none, converged) = run_logs(0, faults.clone());
        assert!(converged && none == 0);
        let (delta, delta_bytes, applied, converged) = run_logs(2, faults);
        assert!(converged);
        assert_eq!(delta, whole, "the same final payloads");
        assert!(applied > 0);
        eprintln!(
            "logs over a chain: {delta_bytes} bytes with deltas, {whole_bytes} without ({applied} deltas)"
        );
        assert!(delta_bytes * 2 < whole_bytes, "{delta_bytes} vs {whole_bytes}");
    }
}

/// A delta against a version the receiver does not hold is answered with a request, and the
/// whole payload follows.
#[test]
fn a_receiver_without_the_base_asks_for_the_whole_payload() {
    let mut a: Node<Log> = Node::new(1, ProtocolConfig::default());
    let mut b: Node<Log> = Node::new(2, ProtocolConfig::default());
    b.publish(3, Log { origin: 2, items: vec![1, 2, 3] });
    let delta = encode(&Message::<Log>::Transfer {
        sender: 2,
        maps: vec![Entry {
            origin: 2,
            version: 3,
            body: Body::Delta { base: 2, delta: (2, vec![3]) },
            seal: vec![],
        }],
    })
    .unwrap();
    let (reply, changed) = a.receive(2, &delta);
    assert!(!changed);
    assert_eq!(a.stats().deltas_without_base, 1);
    let request: Message<Log> = decode(&reply[0].1, 1, 1 << 20).unwrap();
    assert_eq!(request, Message::Request { sender: 1, origins: vec![2] });
    let (whole, _) = b.receive(1, &reply[0].1);
    assert!(a.receive(2, &whole[0].1).1);
    assert_eq!(a.slots().payloads().next().unwrap().2.items, vec![1, 2, 3]);
    // A delta that does not fit its base is rejected and changes nothing.
    let bad = encode(&Message::<Log>::Transfer {
        sender: 2,
        maps: vec![Entry {
            origin: 2,
            version: 4,
            body: Body::Delta { base: 3, delta: (7, vec![4]) },
            seal: vec![],
        }],
    })
    .unwrap();
    assert!(!a.receive(2, &bad).1);
    assert_eq!(a.stats().rejected_inconsistent, 1);
    // Nor can a delta claim a base newer than itself.
    let backwards = encode(&Message::<Log>::Transfer {
        sender: 2,
        maps: vec![Entry {
            origin: 2,
            version: 3,
            body: Body::Delta { base: 3, delta: (3, vec![]) },
            seal: vec![],
        }],
    })
    .unwrap();
    assert!(!a.receive(2, &backwards).1);
    assert_eq!(a.slots().version(2), Some(3));
}
