//! A deterministic in-process network: discrete time, links from a topology function (radio
//! range, an explicit schedule, anything), per-message loss, delay, duplication and the
//! reordering random delays cause, partitions that heal, nodes that fail; byte and message
//! accounting per node and per link. And [`run`], which drives agents over it.

use crate::{Agent, Node, NodeId, Payload, ProtocolConfig, Stats, Transport, Version, drive};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeMap, BTreeSet};

/// Whether the link between two nodes is up at a tick.
pub type LinkFn = Box<dyn Fn(u64, NodeId, NodeId) -> bool>;

/// Fault model of the network.
#[derive(Debug, Clone, PartialEq)]
pub struct Faults {
    /// Probability that a message is lost.
    pub loss: f64,
    /// Probability that a message is delivered twice.
    pub duplicate: f64,
    /// Delivery delay in ticks, uniform in `[min_delay, max_delay]` (at least 1); different
    /// delays reorder messages.
    pub min_delay: u64,
    /// See `min_delay`.
    pub max_delay: u64,
    /// Seed of the fault draws.
    pub seed: u64,
}

impl Default for Faults {
    fn default() -> Self {
        Faults { loss: 0.0, duplicate: 0.0, min_delay: 1, max_delay: 1, seed: 0 }
    }
}

/// A partition: during `[from, until)` no link crosses between the groups.
#[derive(Debug, Clone, PartialEq)]
pub struct Partition {
    /// First tick.
    pub from: u64,
    /// First tick after it heals.
    pub until: u64,
    /// The groups (nodes in no group form one more group).
    pub groups: Vec<BTreeSet<NodeId>>,
}

impl Partition {
    fn separates(&self, t: u64, a: NodeId, b: NodeId) -> bool {
        if t < self.from || t >= self.until {
            return false;
        }
        let g = |n: NodeId| self.groups.iter().position(|g| g.contains(&n));
        g(a) != g(b)
    }
}

/// Network-level counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NetworkStats {
    /// Messages handed to the network.
    pub sent: u64,
    /// Messages delivered (duplicates included).
    pub delivered: u64,
    /// Lost to the loss probability.
    pub lost: u64,
    /// Dropped because the link was down or a node dead.
    pub unreachable: u64,
    /// Extra copies delivered.
    pub duplicated: u64,
    /// Bytes per directed link (from, to).
    pub link_bytes: BTreeMap<(NodeId, NodeId), u64>,
}

struct InFlight {
    at: u64,
    seq: u64,
    from: NodeId,
    to: NodeId,
    bytes: Vec<u8>,
}

/// The simulated network.
pub struct SimNetwork {
    nodes: Vec<NodeId>,
    link: LinkFn,
    faults: Faults,
    partitions: Vec<Partition>,
    failures: BTreeMap<NodeId, u64>,
    in_flight: Vec<InFlight>,
    inboxes: BTreeMap<NodeId, Vec<(NodeId, Vec<u8>)>>,
    now: u64,
    seq: u64,
    rng: ChaCha8Rng,
    stats: NetworkStats,
}

impl SimNetwork {
    /// Nodes `0..n` with the given topology and faults.
    pub fn new(n: usize, link: LinkFn, faults: Faults) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(faults.seed);
        SimNetwork {
            nodes: (0..n as NodeId).collect(),
            link,
            faults,
            partitions: vec![],
            failures: BTreeMap::new(),
            in_flight: vec![],
            inboxes: BTreeMap::new(),
            now: 0,
            seq: 0,
            rng,
            stats: NetworkStats::default(),
        }
    }

    /// Every pair connected at every tick.
    pub fn complete(n: usize, faults: Faults) -> Self {
        Self::new(n, Box::new(|_, _, _| true), faults)
    }

    /// Adds a partition.
    pub fn add_partition(&mut self, p: Partition) {
        self.partitions.push(p);
    }

    /// Node `n` fails (stops sending and receiving for good) at tick `t`.
    pub fn fail(&mut self, n: NodeId, t: u64) {
        self.failures.insert(n, t);
    }

    /// Whether node `n` is alive at tick `t`.
    pub fn alive(&self, n: NodeId, t: u64) -> bool {
        self.failures.get(&n).is_none_or(|&f| t < f)
    }

    /// The current tick.
    pub fn now(&self) -> u64 {
        self.now
    }

    /// The nodes.
    pub fn nodes(&self) -> &[NodeId] {
        &self.nodes
    }

    /// Whether `a` reaches `b` now.
    pub fn connected(&self, a: NodeId, b: NodeId) -> bool {
        let t = self.now;
        a != b
            && self.alive(a, t)
            && self.alive(b, t)
            && (self.link)(t, a, b)
            && !self.partitions.iter().any(|p| p.separates(t, a, b))
    }

    /// Network counters.
    pub fn stats(&self) -> &NetworkStats {
        &self.stats
    }

    /// Messages still in flight.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    fn send_from(&mut self, from: NodeId, to: NodeId, bytes: Vec<u8>) {
        self.stats.sent += 1;
        if !self.connected(from, to) {
            self.stats.unreachable += 1;
            return;
        }
        *self.stats.link_bytes.entry((from, to)).or_insert(0) += bytes.len() as u64;
        if self.faults.loss > 0.0 && self.rng.random::<f64>() < self.faults.loss {
            self.stats.lost += 1;
            return;
        }
        let copies = if self.faults.duplicate > 0.0 && self.rng.random::<f64>() < self.faults.duplicate {
            2
        } else {
            1
        };
        for c in 0..copies {
            let (lo, hi) =
                (self.faults.min_delay.max(1), self.faults.max_delay.max(self.faults.min_delay.max(1)));
            let delay = if hi > lo { self.rng.random_range(lo..=hi) } else { lo };
            self.seq += 1;
            if c == 1 {
                self.stats.duplicated += 1;
            }
            self.in_flight.push(InFlight {
                at: self.now + delay,
                seq: self.seq,
                from,
                to,
                bytes: bytes.clone(),
            });
        }
    }

    /// Advances time by one tick and delivers what is due (to living nodes).
    pub fn advance(&mut self) {
        self.now += 1;
        let now = self.now;
        let mut due: Vec<InFlight> = Vec::new();
        let mut keep = Vec::with_capacity(self.in_flight.len());
        for m in self.in_flight.drain(..) {
            if m.at <= now { due.push(m) } else { keep.push(m) }
        }
        self.in_flight = keep;
        due.sort_by_key(|m| (m.at, m.seq));
        for m in due {
            if self.alive(m.to, now) {
                self.stats.delivered += 1;
                self.inboxes.entry(m.to).or_default().push((m.from, m.bytes));
            }
        }
    }

    /// The transport seen by node `id`.
    pub fn endpoint(&mut self, id: NodeId) -> Endpoint<'_> {
        Endpoint { net: self, id }
    }
}

/// One node's view of the simulated network.
pub struct Endpoint<'a> {
    net: &'a mut SimNetwork,
    id: NodeId,
}

impl Transport for Endpoint<'_> {
    fn neighbours(&self) -> BTreeSet<NodeId> {
        self.net.nodes.iter().copied().filter(|&n| self.net.connected(self.id, n)).collect()
    }
    fn send(&mut self, to: NodeId, bytes: Vec<u8>) {
        self.net.send_from(self.id, to, bytes);
    }
    fn receive(&mut self) -> Vec<(NodeId, Vec<u8>)> {
        self.net.inboxes.remove(&self.id).unwrap_or_default()
    }
}

/// Run settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunConfig {
    /// Mission ticks (agents step during these).
    pub steps: u64,
    /// After the mission, keep gossiping at most this many ticks for the slots to agree.
    pub max_settle_ticks: u64,
    /// Protocol settings.
    pub protocol: ProtocolConfig,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// All surviving nodes hold the same slots: the newest version of every origin that reached
    /// any survivor.
    pub converged: bool,
    /// Ticks gossiped after the mission.
    pub settle_ticks: u64,
    /// Per node: its counters and whether it survived.
    pub nodes: Vec<(Stats, bool)>,
    /// Network counters.
    pub network: NetworkStats,
    /// Per node, the final (origin, version) of its slots.
    pub slots: Vec<Vec<(NodeId, Version)>>,
}

/// Whether every surviving node holds, for every origin, the newest version any survivor holds.
pub fn slots_agree<P: Payload>(nodes: &[Node<P>], alive: &[bool]) -> bool {
    let mut newest: BTreeMap<NodeId, Version> = BTreeMap::new();
    for (n, a) in nodes.iter().zip(alive) {
        if *a {
            for (o, v) in n.slots().versions() {
                let e = newest.entry(o).or_insert(v);
                *e = (*e).max(v);
            }
        }
    }
    let target: Vec<(NodeId, Version)> = newest.into_iter().collect();
    nodes.iter().zip(alive).filter(|(_, a)| **a).all(|(n, _)| n.slots().versions() == target)
}

/// Runs `agents` (agent `i` is node `i`) over `net`: during the mission each living agent steps
/// and publishes, every node gossips; afterwards agents idle (and may still publish) and gossip
/// goes on until the survivors' slots agree and every survivor is [`Agent::settled`], or
/// `max_settle_ticks` pass. `observe(t, nodes)` is called after every tick.
pub fn run<A: Agent>(
    agents: &mut [A],
    net: &mut SimNetwork,
    config: &RunConfig,
    mut observe: impl FnMut(u64, &[Node<A::Payload>]),
) -> RunOutcome {
    let mut nodes: Vec<Node<A::Payload>> =
        (0..agents.len()).map(|i| Node::new(i as NodeId, config.protocol.clone())).collect();
    let mut settle = 0;
    let mut converged = false;
    let mut t = 0;
    loop {
        let mission = t < config.steps;
        for (i, (agent, node)) in agents.iter_mut().zip(nodes.iter_mut()).enumerate() {
            let id = i as NodeId;
            if !net.alive(id, t) {
                continue;
            }
            drive(agent, node, &mut net.endpoint(id), t, mission);
        }
        observe(t, &nodes);
        net.advance();
        t += 1;
        if !mission {
            settle += 1;
            let alive: Vec<bool> = (0..nodes.len()).map(|i| net.alive(i as NodeId, t)).collect();
            let settled = agents.iter().zip(&alive).all(|(a, live)| !live || a.settled());
            if settled && slots_agree(&nodes, &alive) {
                converged = true;
                break;
            }
            if settle >= config.max_settle_ticks {
                break;
            }
        }
    }
    for (agent, node) in agents.iter_mut().zip(&nodes) {
        agent.finish(node.slots());
    }
    RunOutcome {
        converged,
        settle_ticks: settle,
        nodes: nodes
            .iter()
            .enumerate()
            .map(|(i, n)| (n.stats().clone(), net.alive(i as NodeId, t)))
            .collect(),
        network: net.stats().clone(),
        slots: nodes.iter().map(|n| n.slots().versions()).collect(),
    }
}
