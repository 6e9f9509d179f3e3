//! Properties of the gossip over random contact schedules with loss, duplication, reordering,
//! delays, partitions and failures (proptest): slots never go back, every payload a node ever
//! holds is exactly its origin's at that version (so no delta was applied against a base the
//! receiver lacked), each origin is held once, and survivors whose contacts over time connect
//! them end with identical slots.
#![allow(clippy::unwrap_used, missing_docs)]

use comms::sim::{Faults, Partition, RunConfig, SimNetwork, run};
use comms::{Agent, CommsError, NodeId, Payload, ProtocolConfig, Slots, Version};
use proptest::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// An append-only log: at version v, origin o's log is `item(o, 1..=v)`; its delta against an
/// older version is the new tail, with the base length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Log {
    origin: NodeId,
    items: Vec<u64>,
}

fn item(origin: NodeId, k: u64) -> u64 {
    (u64::from(origin) << 40) ^ k.wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// Origin `o`'s payload at version `v`.
fn expected(origin: NodeId, version: Version) -> Log {
    Log { origin, items: (1..=version).map(|k| item(origin, k)).collect() }
}

impl Payload for Log {
    type Delta = (usize, Vec<u64>);
    fn validate(&self, origin: NodeId) -> Result<(), CommsError> {
        (self.origin == origin)
            .then_some(())
            .ok_or_else(|| CommsError::InvalidPayload { origin, reason: "wrong origin".into() })
    }
    fn delta(&self, base: &Self) -> Option<(usize, Vec<u64>)> {
        self.items
            .starts_with(&base.items)
            .then(|| (base.items.len(), self.items[base.items.len()..].to_vec()))
    }
    fn apply_delta(base: &Self, (len, tail): &(usize, Vec<u64>)) -> Result<Self, CommsError> {
        if *len != base.items.len() {
            return Err(CommsError::DeltaMismatch(format!("base of {len} items, have {}", base.items.len())));
        }
        Ok(Log { origin: base.origin, items: [base.items.clone(), tail.clone()].concat() })
    }
}

/// Publishes version t + 1 every `every` ticks of the mission.
struct Publisher {
    id: NodeId,
    every: u64,
}

impl Agent for Publisher {
    type Payload = Log;
    fn step(&mut self, t: u64) -> Option<(Version, Log)> {
        t.is_multiple_of(self.every).then(|| (t + 1, expected(self.id, t + 1)))
    }
    fn on_slots(&mut self, _: u64, slots: &Slots<Log>) {
        // Each origin is held once, under its own id.
        let origins: Vec<NodeId> = slots.payloads().map(|(o, ..)| o).collect();
        assert!(origins.windows(2).all(|w| w[0] < w[1]));
        assert!(slots.payloads().all(|(o, _, p)| p.origin == o));
    }
    fn finish(&mut self, _: &Slots<Log>) {}
}

/// A random run: nodes, a contact schedule that repeats every `period` ticks (the edges up in
/// each tick of the period), faults, partitions and failures.
#[derive(Debug, Clone)]
struct Scenario {
    n: usize,
    steps: u64,
    period: Vec<BTreeSet<(NodeId, NodeId)>>,
    faults: Faults,
    partition: Option<(u64, u64, BTreeSet<NodeId>)>,
    failure: Option<(NodeId, u64)>,
    every: Vec<u64>,
    delta_history: usize,
}

fn scenario() -> impl Strategy<Value = Scenario> {
    (2usize..6, 5u64..30, 1usize..6).prop_flat_map(|(n, steps, period)| {
        let edge = (0..n as NodeId, 0..n as NodeId)
            .prop_filter_map("self-loop", |(a, b)| (a != b).then_some((a.min(b), a.max(b))));
        (
            prop::collection::vec(prop::collection::btree_set(edge, 0..n * 2), period),
            (0.0..0.5f64, 0.0..0.3f64, 1u64..4, any::<u64>()),
            prop::option::of((0u64..20, 1u64..30, prop::collection::btree_set(0..n as NodeId, 1..n))),
            prop::option::of((0..n as NodeId, 0u64..40)),
            prop::collection::vec(1u64..6, n),
            0usize..3,
        )
            .prop_map(
                move |(
                    period,
                    (loss, duplicate, max_delay, seed),
                    partition,
                    failure,
                    every,
                    delta_history,
                )| {
                    Scenario {
                        n,
                        steps,
                        period,
                        faults: Faults { loss, duplicate, min_delay: 1, max_delay, seed },
                        partition: partition.map(|(from, len, g)| (from, from + len, g)),
                        failure,
                        every,
                        delta_history,
                    }
                },
            )
    })
}

/// Whether the contacts over time connect the survivors. A contact counts when it lasts long
/// enough for an exchange (the link is checked when a message is sent: an announcement, then its
/// answer up to `max_delay` ticks later); edges to the node that fails are left out.
fn connects_survivors(s: &Scenario) -> bool {
    let dead = s.failure.map(|(n, _)| n);
    let alive: Vec<NodeId> = (0..s.n as NodeId).filter(|&i| Some(i) != dead).collect();
    let len = s.period.len();
    let lasting: BTreeSet<(NodeId, NodeId)> = s
        .period
        .iter()
        .flatten()
        .copied()
        .filter(|e| {
            (0..len).any(|t0| (0..=s.faults.max_delay as usize).all(|d| s.period[(t0 + d) % len].contains(e)))
        })
        .collect();
    let mut reach = BTreeSet::from([alive[0]]);
    loop {
        let before = reach.len();
        {
            for &(a, b) in &lasting {
                if Some(a) == dead || Some(b) == dead {
                    continue;
                }
                if reach.contains(&a) || reach.contains(&b) {
                    reach.extend([a, b]);
                }
            }
        }
        if reach.len() == before {
            return alive.iter().all(|a| reach.contains(a));
        }
    }
}

/// 1024 cases from a fixed seed, so that a clean checkout always runs the same ones; set
/// `PROPTEST_RNG_SEED` (and `PROPTEST_CASES`) to explore others. Failures found are kept in
/// `properties.proptest-regressions` and replayed first.
fn config() -> ProptestConfig {
    let from_env = ProptestConfig::default();
    let explore = std::env::var_os("PROPTEST_RNG_SEED").is_some();
    ProptestConfig {
        cases: if std::env::var_os("PROPTEST_CASES").is_some() { from_env.cases } else { 1024 },
        rng_seed: if explore { from_env.rng_seed } else { proptest::test_runner::RngSeed::Fixed(20_261_218) },
        ..from_env
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn gossip_keeps_its_promises(s in scenario()) {
        let period = s.period.clone();
        let link: comms::sim::LinkFn = Box::new(move |t, a, b| {
            period[(t as usize) % period.len()].contains(&(a.min(b), a.max(b)))
        });
        let mut net = SimNetwork::new(s.n, link, s.faults.clone());
        if let Some((from, until, g)) = &s.partition {
            net.add_partition(Partition { from: *from, until: *until, groups: vec![g.clone()] });
        }
        if let Some((node, at)) = s.failure {
            net.fail(node, at);
        }
        let mut agents: Vec<Publisher> =
            (0..s.n).map(|i| Publisher { id: i as NodeId, every: s.every[i] }).collect();
        let protocol = ProtocolConfig { delta_history: s.delta_history, ..ProtocolConfig::default() };
        let config = RunConfig { steps: s.steps, max_settle_ticks: 3000, protocol };
        let mut held: BTreeMap<(usize, NodeId), Version> = BTreeMap::new();
        let mut wrong: Vec<String> = Vec::new();
        let outcome = run(&mut agents, &mut net, &config, |t, nodes| {
            for (i, node) in nodes.iter().enumerate() {
                for (origin, version, p) in node.slots().payloads() {
                    // A slot's version never goes back.
                    if let Some(&before) = held.get(&(i, origin))
                        && version < before
                    {
                        wrong.push(format!("tick {t}: node {i}'s slot {origin} went from {before} to {version}"));
                    }
                    held.insert((i, origin), version);
                    // Every payload held is exactly its origin's at that version: no delta was
                    // applied against a base the receiver lacked.
                    if *p != expected(origin, version) {
                        wrong.push(format!("tick {t}: node {i} holds a wrong payload of {origin} v{version}"));
                    }
                }
            }
        });
        prop_assert!(wrong.is_empty(), "{:?}", &wrong[..wrong.len().min(3)]);
        for (stats, _) in &outcome.nodes {
            prop_assert_eq!(stats.rejected_inconsistent + stats.rejected_malformed, 0);
        }
        if connects_survivors(&s) {
            prop_assert!(outcome.converged, "survivors connected over time but ended apart: {:?}", outcome.slots);
        }
    }
}
