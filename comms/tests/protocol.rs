//! Properties of the gossip protocol over the simulated network, with a toy payload.
#![allow(clippy::unwrap_used, missing_docs)]

use comms::sim::{Faults, Partition, RunConfig, SimNetwork, run};
use comms::{Agent, CommsError, NodeId, Payload, ProtocolConfig, Slots, Version};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A payload that says who made it and when; `sum` models the information it carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Map {
    origin: NodeId,
    version: Version,
    data: Vec<u32>,
}

impl Payload for Map {
    type Delta = ();
    fn validate(&self, origin: NodeId) -> Result<(), CommsError> {
        if self.origin == origin {
            Ok(())
        } else {
            Err(CommsError::InvalidPayload {
                origin,
                reason: format!("map of {} sent as {origin}", self.origin),
            })
        }
    }
}

/// Publishes a new version every `every` ticks until `stop`; keeps its "global map": the sum of
/// the data of the newest map per origin (counted once per origin, never twice).
struct Toy {
    id: NodeId,
    every: u64,
    stop: u64,
    global: u64,
    updates: u64,
}

impl Agent for Toy {
    type Payload = Map;
    fn step(&mut self, t: u64) -> Option<(Version, Map)> {
        (t.is_multiple_of(self.every) && t < self.stop).then(|| {
            let v = t + 1;
            (v, Map { origin: self.id, version: v, data: vec![v as u32; 3] })
        })
    }
    fn on_slots(&mut self, _t: u64, slots: &Slots<Map>) {
        self.updates += 1;
        self.global = slots.payloads().map(|(_, _, p)| p.data.iter().map(|&x| x as u64).sum::<u64>()).sum();
    }
    fn finish(&mut self, slots: &Slots<Map>) {
        self.on_slots(0, slots);
    }
}

fn agents(n: usize, every: u64, stop: u64) -> Vec<Toy> {
    (0..n).map(|i| Toy { id: i as NodeId, every, stop, global: 0, updates: 0 }).collect()
}

/// The global value every node should end with: the newest version of each origin's data.
fn expected_global(agents: &[Toy], newest: &BTreeMap<NodeId, Version>) -> u64 {
    let _ = agents;
    newest.values().map(|v| 3 * *v).sum()
}

/// Chain topology (i meets only i-1 and i+1): every node ends with every node's map, and origin
/// 0's map reaches node k at tick 2 + p(k − 1), p the announce period (one announce to cross a
/// link, one tick each way): the first hop rides the announcement at first contact; each further
/// hop waits for the receiver's next periodic announcement.
#[test]
fn maps_propagate_through_intermediaries_in_predicted_rounds() {
    let n = 7;
    let p = 3;
    let mut net = SimNetwork::new(n, Box::new(|_, a, b| a.abs_diff(b) == 1), Faults::default());
    let config = RunConfig {
        steps: 1,
        max_settle_ticks: 200,
        protocol: ProtocolConfig { announce_period: p, ..Default::default() },
    };
    let mut ag = agents(n, 100, 1);
    let mut first_seen: BTreeMap<(NodeId, NodeId), u64> = BTreeMap::new();
    let out = run(&mut ag, &mut net, &config, |t, nodes| {
        for node in nodes {
            for (o, _) in node.slots().versions() {
                first_seen.entry((node.id(), o)).or_insert(t + 1);
            }
        }
    });
    assert!(out.converged);
    for s in &out.slots {
        assert_eq!(s.len(), n, "every node holds every map");
    }
    for k in 1..n as NodeId {
        // Received during tick t+1's processing, observed after it: first_seen counts ticks.
        assert_eq!(first_seen[&(k, 0)], 2 + p * (k as u64 - 1) + 1, "hop {k}");
    }
}

/// A node that fails mid-run stays in the others' slots with its last map.
#[test]
fn a_failed_robot_stays_in_the_global_map() {
    let n = 4;
    let mut net = SimNetwork::complete(n, Faults::default());
    net.fail(2, 12);
    let config = RunConfig { steps: 30, max_settle_ticks: 100, protocol: ProtocolConfig::default() };
    let mut ag = agents(n, 5, 30);
    let out = run(&mut ag, &mut net, &config, |_, _| {});
    assert!(out.converged);
    assert!(!out.nodes[2].1, "node 2 died");
    for (i, s) in out.slots.iter().enumerate() {
        if i == 2 {
            continue;
        }
        let v2 = s.iter().find(|(o, _)| *o == 2).map(|(_, v)| *v);
        assert_eq!(v2, Some(11), "node {i} keeps node 2's last map (published at tick 10)");
    }
}

/// Duplication and reordering never double-count or let a stale map overwrite a newer one, and
/// with 30% loss plus a partition that heals, survivors converge to the same global result as
/// over a perfect network.
#[test]
fn faults_do_not_change_the_result() {
    let n = 5;
    let config = RunConfig { steps: 40, max_settle_ticks: 400, protocol: ProtocolConfig::default() };
    let perfect = {
        let mut net = SimNetwork::complete(n, Faults::default());
        let mut ag = agents(n, 4, 40);
        let out = run(&mut ag, &mut net, &config, |_, _| {});
        assert!(out.converged);
        (ag.iter().map(|a| a.global).collect::<Vec<_>>(), out.slots)
    };
    let faults = Faults { loss: 0.3, duplicate: 0.3, min_delay: 1, max_delay: 6, seed: 42 };
    let mut net = SimNetwork::complete(n, faults);
    net.add_partition(Partition { from: 5, until: 30, groups: vec![[0, 1].into(), [2, 3, 4].into()] });
    let mut ag = agents(n, 4, 40);
    let mut monotone = true;
    let mut last: BTreeMap<(NodeId, NodeId), Version> = BTreeMap::new();
    let out = run(&mut ag, &mut net, &config, |_, nodes| {
        for node in nodes {
            for (o, v) in node.slots().versions() {
                let e = last.entry((node.id(), o)).or_insert(v);
                monotone &= v >= *e;
                *e = v;
            }
        }
    });
    assert!(out.converged, "settled in {} ticks", out.settle_ticks);
    assert!(monotone, "no slot ever moved back to an older version");
    assert!(out.network.duplicated > 0 && out.network.lost > 0);
    let stale: u64 = out.nodes.iter().map(|(s, _)| s.stale_payloads).sum();
    assert!(stale > 0, "duplicates arrived and were recognised as not newer");
    assert_eq!(out.slots, perfect.1);
    let globals: Vec<u64> = ag.iter().map(|a| a.global).collect();
    assert_eq!(globals, perfect.0);
    let newest: BTreeMap<NodeId, Version> = out.slots[0].iter().copied().collect();
    assert!(globals.iter().all(|g| *g == expected_global(&ag, &newest)));
}

/// Constant synchronisation: a node can use its slots at any tick without waiting: here a node
/// cut off from everyone still updates its own result from its own slot at once.
#[test]
fn a_node_computes_without_waiting() {
    let mut net = SimNetwork::new(3, Box::new(|_, a, b| a != 2 && b != 2), Faults::default());
    let config = RunConfig { steps: 10, max_settle_ticks: 5, protocol: ProtocolConfig::default() };
    let mut ag = agents(3, 3, 10);
    let mut seen_first = None;
    let out = run(&mut ag, &mut net, &config, |t, nodes| {
        if seen_first.is_none() && nodes[2].slots().len() == 1 {
            seen_first = Some(t);
        }
    });
    assert_eq!(seen_first, Some(0), "node 2 holds its own map immediately");
    assert!(!out.converged, "node 2 never meets the others, and the run says so");
    assert!(ag[2].updates >= 1 && ag[2].global > 0);
}

/// Agents that publish after the mission: once a node holds every origin's first map it
/// publishes a refined version (which depends on what it received), and it is not settled until
/// it has. The run goes on past the first agreement of the slots until every node holds every
/// refined version.
#[test]
fn versions_published_after_the_mission_reach_everyone() {
    struct Refiner {
        inner: Toy,
        n: usize,
        refined: bool,
    }
    impl Agent for Refiner {
        type Payload = Map;
        fn step(&mut self, t: u64) -> Option<(Version, Map)> {
            self.inner.step(t)
        }
        fn on_slots(&mut self, t: u64, slots: &Slots<Map>) {
            self.inner.on_slots(t, slots);
        }
        fn finish(&mut self, slots: &Slots<Map>) {
            self.inner.finish(slots);
        }
        fn idle(&mut self, _t: u64, slots: &Slots<Map>) -> Option<(Version, Map)> {
            if self.refined || slots.versions().len() < self.n {
                return None;
            }
            self.refined = true;
            let v = 1000;
            Some((v, Map { origin: self.inner.id, version: v, data: vec![self.inner.global as u32] }))
        }
        fn settled(&self) -> bool {
            self.refined
        }
    }
    let n = 5;
    let mut net = SimNetwork::new(n, Box::new(|_, a, b| a.abs_diff(b) == 1), Faults::default());
    let config = RunConfig { steps: 1, max_settle_ticks: 300, protocol: ProtocolConfig::default() };
    let mut ag: Vec<Refiner> =
        agents(n, 100, 1).into_iter().map(|inner| Refiner { inner, n, refined: false }).collect();
    let out = run(&mut ag, &mut net, &config, |_, _| {});
    assert!(out.converged, "settle ticks {}", out.settle_ticks);
    for slots in &out.slots {
        assert_eq!(slots.len(), n);
        assert!(slots.iter().all(|(_, v)| *v == 1000), "{slots:?}");
    }
    // Every refinement saw every first map (data [1, 1, 1] each: 3 n in all), so the final
    // global value, the sum of the refinements, is at least 3 n per node.
    for a in &ag {
        assert!(a.refined);
        assert!(a.inner.global >= (3 * n * n) as u64, "{}", a.inner.global);
    }
}
