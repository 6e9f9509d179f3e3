//! Asynchronous multi-robot runs: every robot moves through its scenario, receives its
//! measurements step by step, refreshes its contributed map periodically (a new version),
//! gossips its slots with whoever is in radio range ([`comms`]), and recomputes its global map
//! when its slots change. After the mission, gossip goes on until all survivors hold the same
//! slots and have nothing left to publish, or a bound on ticks is reached. With
//! [`AsyncOptions::feedback_rounds`], robots keep re-condensing at their global maps after the
//! mission (relinearisation with global feedback); with
//! [`crate::distributed::LocalOptions::relinearise`] and sparse maps, versions repeat and travel
//! as deltas ([`crate::delta::MapDelta`]); with
//! [`crate::distributed::LocalOptions::held_segments`], a robot publishes a version only when a
//! segment is complete (and its last version, at the end of its mission, covers everything).

use crate::delta::MapDelta;
use crate::distributed::{
    Condensation, ContributedMap, LocalOptions, MergeOptions, MergeResult, condense_after, coverage, merge,
    merge_step, recondense,
};
use crate::format::{GlobalMap, RobotFile, RobotMeasurement, Scenario};
use crate::score::{aligned_error, raw_difference};
use comms::sim::{Agent, Faults, RunConfig, RunOutcome, SimNetwork, run};
use comms::{NodeId, Payload, ProtocolConfig, Slots, Version};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// A slot's payload: a contributed map and the node it belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotMap {
    /// The node (robot index in the scenario).
    pub origin: NodeId,
    /// The map.
    pub map: ContributedMap,
    /// Re-condensed at a global map (feedback), rather than at the robot's own optimum.
    pub relinearised: bool,
}

/// A [`SlotMap`] described against an older one of the same node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotDelta {
    /// The map's delta.
    pub map: MapDelta,
    /// Whether the new map was re-condensed at a global map.
    pub relinearised: bool,
}

impl Payload for SlotMap {
    type Delta = SlotDelta;
    fn validate(&self, origin: NodeId) -> Result<(), String> {
        if self.origin != origin {
            return Err(format!("map of node {} carried as node {origin}", self.origin));
        }
        self.map.validate().map_err(|e| e.to_string())
    }

    fn delta(&self, base: &Self) -> Option<SlotDelta> {
        Some(SlotDelta { map: MapDelta::between(&self.map, &base.map)?, relinearised: self.relinearised })
    }

    fn apply_delta(base: &Self, delta: &SlotDelta) -> Result<Self, String> {
        let map = delta.map.apply(&base.map).map_err(|e| e.to_string())?;
        Ok(SlotMap { origin: base.origin, map, relinearised: delta.relinearised })
    }
}

/// Settings of an asynchronous run.
#[derive(Debug, Clone, PartialEq)]
pub struct AsyncOptions {
    /// Radio range on the robots' true positions (m); `None`: everyone always in range.
    pub radio_range: Option<f64>,
    /// Network faults (loss, duplication, delay).
    pub faults: Faults,
    /// Robots that fail: (name, mission step).
    pub failures: Vec<(String, u64)>,
    /// Partitions of the network (groups of node indices, in scenario order) that heal.
    pub partitions: Vec<comms::sim::Partition>,
    /// A robot publishes a new contributed map every this many steps (and at its last).
    pub condense_every: u64,
    /// A robot re-merges at most every this many ticks when its slots change (and at the end).
    pub merge_every: u64,
    /// Gossip at most this many ticks after the mission.
    pub max_settle_ticks: u64,
    /// Protocol settings.
    pub protocol: ProtocolConfig,
    /// The local module.
    pub local: LocalOptions,
    /// The global module.
    pub merge: MergeOptions,
    /// Relinearisation with global feedback after the mission: each robot re-condenses its
    /// measurements at its newest global map ([`recondense`]) and publishes the result, up to this
    /// many times (default 0: the paper's method). Merges of re-condensed maps are one
    /// Gauss-Newton step from the robot's previous global map ([`merge_step`]).
    pub feedback_rounds: usize,
    /// A robot re-condenses only while its global map has moved by more than this (m, largest
    /// change of a landmark or a base frame's origin) since the map its version was linearised at
    /// (default 1e-9).
    pub feedback_tol: f64,
}

impl Default for AsyncOptions {
    fn default() -> Self {
        AsyncOptions {
            radio_range: None,
            faults: Faults::default(),
            failures: vec![],
            partitions: vec![],
            condense_every: 10,
            merge_every: 5,
            max_settle_ticks: 500,
            protocol: ProtocolConfig::default(),
            local: LocalOptions::default(),
            merge: MergeOptions { covariance_limit: 0, ..MergeOptions::default() },
            feedback_rounds: 0,
            feedback_tol: 1e-9,
        }
    }
}

/// One robot's state at a merge.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sample {
    /// Tick.
    pub tick: u64,
    /// Slots held: (robot, version).
    pub slots: Vec<(String, Version)>,
    /// Landmarks in its global map.
    pub landmarks: usize,
    /// Landmark RMSE against truth after alignment, if truth is known.
    pub rmse: Option<f64>,
    /// Bytes sent and received so far.
    pub bytes_sent: u64,
    /// Bytes received so far.
    pub bytes_received: u64,
}

struct SlamAgent<'a> {
    id: NodeId,
    robot: &'a RobotFile,
    names: &'a [String],
    /// Mission step at which each measurement is revealed.
    times: Vec<u64>,
    steps: u64,
    options: &'a AsyncOptions,
    scenario: &'a Scenario,
    published: usize,
    last_merge: Option<u64>,
    pending: bool,
    global: Option<MergeResult>,
    timeline: Vec<Sample>,
    condense_failures: usize,
    retries: usize,
    bytes: (u64, u64),
    /// The latest own condensation and the data it covers (kept for feedback).
    own: Option<(RobotFile, Condensation)>,
    /// The latest published version.
    version: u64,
    /// Feedback rounds done, and the global map the latest one was linearised at.
    feedback: (usize, Option<GlobalMap>),
}

/// When each measurement of a robot is revealed: the rank of its latest pose for a robot that
/// moves; for a stationary robot (one pose), its position in the file spread over the mission.
fn reveal_times(robot: &RobotFile, steps: u64) -> Vec<u64> {
    let rank: BTreeMap<u64, u64> = robot.poses.keys().enumerate().map(|(i, id)| (*id, i as u64)).collect();
    let n = robot.measurements.len().max(1) as u64;
    robot
        .measurements
        .iter()
        .enumerate()
        .map(|(k, m)| {
            if robot.poses.len() == 1 {
                return k as u64 * steps / n;
            }
            match m {
                RobotMeasurement::Between { i, j, .. } => rank[i].max(rank[j]),
                RobotMeasurement::PointInPose { i, .. }
                | RobotMeasurement::BearingRange { i, .. }
                | RobotMeasurement::PosePrior { i, .. } => rank[i],
            }
        })
        .collect()
}

/// The part of a robot's file known by step `t`.
fn prefix(robot: &RobotFile, times: &[u64], t: u64) -> RobotFile {
    let measurements: Vec<RobotMeasurement> =
        robot.measurements.iter().zip(times).filter(|(_, tm)| **tm <= t).map(|(m, _)| m.clone()).collect();
    let used: BTreeSet<u64> =
        std::iter::once(robot.fix).chain(measurements.iter().flat_map(|m| m.poses())).collect();
    robot.with_measurements(&used, measurements)
}

impl SlamAgent<'_> {
    fn merge_now(&mut self, tick: u64, slots: &Slots<SlotMap>) {
        let maps: Vec<ContributedMap> = slots.payloads().map(|(_, _, p)| p.map.clone()).collect();
        let mut options = self.options.merge.clone();
        options.shared_frame = self.names.first().cloned();
        let shared = self.scenario.shared.as_ref();
        // Once re-condensed maps arrive, a merge is one Gauss-Newton step from the previous
        // global map (if it places every robot in the slots); otherwise SQP to convergence.
        let step_from = self.global.as_ref().filter(|g| {
            slots.payloads().any(|(_, _, p)| p.relinearised)
                && maps.iter().all(|m| g.map.bases.contains_key(&m.robot))
        });
        let merged = match step_from {
            Some(g) => {
                let released = g.rejected.iter().map(|c| (c.robot.clone(), c.landmark)).collect();
                merge_step(&maps, shared, &options, &g.map, &released).map(|mut m| {
                    m.rejected = g.rejected.clone();
                    m
                })
            }
            None => merge(&maps, shared, &options),
        };
        if let Ok(m) = merged {
            let rmse = self
                .scenario
                .truth_landmarks
                .as_ref()
                .and_then(|t| aligned_error(&m.map.landmarks, t))
                .map(|s| s.rmse);
            self.timeline.push(Sample {
                tick,
                slots: slots.versions().iter().map(|(o, v)| (self.names[*o as usize].clone(), *v)).collect(),
                landmarks: m.map.landmarks.len(),
                rmse,
                bytes_sent: self.bytes.0,
                bytes_received: self.bytes.1,
            });
            self.global = Some(m);
        }
        self.last_merge = Some(tick);
        self.pending = false;
    }
}

impl Agent for SlamAgent<'_> {
    type Payload = SlotMap;

    fn step(&mut self, t: u64) -> Option<(Version, SlotMap)> {
        let due = (t + 1).is_multiple_of(self.options.condense_every.max(1)) || t + 1 == self.steps;
        if !due {
            return None;
        }
        let known = prefix(self.robot, &self.times, t);
        if known.measurements.len() == self.published || known.landmark_ids().len() < 2 {
            return None;
        }
        let version = t + 1;
        let previous = self.own.as_ref().map(|(_, c)| c);
        // The last version covers everything, the open segment included.
        let last = t + 1 == self.steps;
        let local = if last && self.options.local.held_segments > 0 {
            &LocalOptions { held_segments: 0, ..self.options.local.clone() }
        } else {
            &self.options.local
        };
        // Holding back segments, a version repeats the last one until a segment closes; that is
        // known from the data's structure alone, before any optimisation.
        if coverage(&known, local, previous).is_ok_and(|n| n == self.published) {
            return None;
        }
        let condensed = condense_after(&known, version, local, previous);
        if let Ok(c) = &condensed {
            self.retries += usize::from(c.retried);
        }
        match condensed {
            Ok(c) if c.covered == self.published => None,
            Ok(c) => {
                self.published = c.covered;
                self.version = version;
                let map = c.map.clone();
                self.own = Some((known, c));
                Some((version, SlotMap { origin: self.id, map, relinearised: false }))
            }
            Err(_) => {
                self.condense_failures += 1;
                None
            }
        }
    }

    fn on_slots(&mut self, t: u64, slots: &Slots<SlotMap>) {
        self.pending = true;
        if self.last_merge.is_none_or(|l| t >= l.saturating_add(self.options.merge_every)) {
            self.merge_now(t, slots);
        }
    }

    fn finish(&mut self, slots: &Slots<SlotMap>) {
        if self.pending || self.global.is_none() {
            let tick = self.timeline.last().map_or(0, |s| s.tick) + 1;
            self.merge_now(tick, slots);
        }
    }

    fn idle(&mut self, t: u64, slots: &Slots<SlotMap>) -> Option<(Version, SlotMap)> {
        if self.pending && self.last_merge.is_none_or(|l| t >= l.saturating_add(self.options.merge_every)) {
            self.merge_now(t, slots);
        }
        if !self.wants_feedback() {
            return None;
        }
        let global = &self.global.as_ref()?.map;
        let (known, previous) = self.own.as_mut()?;
        let version = self.version + 1;
        match recondense(known, previous, global, version, &self.options.local) {
            Ok(c) => {
                self.version = version;
                self.feedback = (self.feedback.0 + 1, Some(global.clone()));
                let map = c.map.clone();
                *previous = c;
                Some((version, SlotMap { origin: self.id, map, relinearised: true }))
            }
            Err(_) => {
                // Nothing to gain from retrying at the same map: stop feeding back.
                self.feedback.0 = self.options.feedback_rounds;
                self.condense_failures += 1;
                None
            }
        }
    }

    fn settled(&self) -> bool {
        // A pending merge changes what this robot sends only while feedback rounds are left;
        // otherwise it can wait for the end of the run ([`Agent::finish`]).
        let merge_due = self.pending && self.feedback.0 < self.options.feedback_rounds;
        !merge_due && !self.wants_feedback()
    }
}

impl SlamAgent<'_> {
    /// Whether a feedback round is due: rounds are left, the merges are done, and the global map
    /// (which places this robot) moved beyond the tolerance since the last round's.
    fn wants_feedback(&self) -> bool {
        if self.feedback.0 >= self.options.feedback_rounds || self.pending || self.own.is_none() {
            return false;
        }
        let Some(global) = self.global.as_ref().map(|g| &g.map) else { return false };
        if !global.bases.contains_key(&self.robot.name) {
            return false;
        }
        match &self.feedback.1 {
            None => true,
            Some(at) => map_change(global, at) > self.options.feedback_tol,
        }
    }
}

/// The largest change between two global maps: of a landmark, or of a base frame's origin
/// (anything present in only one of them counts as infinite).
fn map_change(a: &GlobalMap, b: &GlobalMap) -> f64 {
    if a.landmarks.len() != b.landmarks.len() || a.bases.len() != b.bases.len() {
        return f64::INFINITY;
    }
    let mut change = 0.0f64;
    for (j, p) in &a.landmarks {
        change = change.max(b.landmarks.get(j).map_or(f64::INFINITY, |q| (p - q).norm()));
    }
    for (r, x) in &a.bases {
        change =
            change.max(b.bases.get(r).map_or(f64::INFINITY, |y| (x.translation() - y.translation()).norm()));
    }
    change
}

/// The outcome of an asynchronous run.
#[derive(Debug, Clone)]
pub struct AsyncRun {
    /// Robot names, in node order.
    pub robots: Vec<String>,
    /// Protocol and network outcome (convergence, counters, final slots).
    pub outcome: RunOutcome,
    /// Per robot: its samples over time.
    pub timelines: Vec<Vec<Sample>>,
    /// Per robot: its final global map.
    pub finals: Vec<Option<MergeResult>>,
    /// Largest landmark difference between any surviving robot's final map and the first
    /// survivor's (0 when they agree exactly).
    pub disagreement: f64,
    /// Bytes the naive approach would send on the same team: every robot's raw measurements
    /// delivered once to every other robot.
    pub naive_bytes: u64,
    /// Contributed maps that failed to condense (too few measurements yet).
    pub condense_failures: usize,
    /// Condensations whose first start reached an optimum the previous fit did not admit, so
    /// the other start was solved too ([`crate::distributed::Condensation::retried`]).
    pub retries: usize,
}

impl AsyncRun {
    /// Bytes sent by all robots.
    pub fn bytes_sent(&self) -> u64 {
        self.outcome.nodes.iter().map(|(s, _)| s.bytes_sent).sum()
    }
}

/// Runs the whole team over the simulated network. `progress(tick, mission_steps)` is called
/// every tick.
///
/// # Errors
/// [`crate::Slam2dError::UnknownRobot`] for a failure naming no robot.
pub fn run_scenario(
    scenario: &Scenario,
    options: &AsyncOptions,
    mut progress: impl FnMut(u64, u64),
) -> crate::Result<AsyncRun> {
    let names: Vec<String> = scenario.robots.iter().map(|r| r.name.clone()).collect();
    let steps = scenario.robots.iter().map(|r| r.poses.len() as u64).max().unwrap_or(1).max(2);
    let positions: Vec<Vec<crate::Point2>> = scenario
        .robots
        .iter()
        .map(|r| {
            scenario
                .truth_poses
                .get(&r.name)
                .map(|t| t.values().map(|p| p.translation()).collect())
                .unwrap_or_default()
        })
        .collect();
    let link: comms::sim::LinkFn = match options.radio_range {
        Some(range) if positions.iter().all(|p| !p.is_empty()) => Box::new(move |t, a, b| {
            let pa = &positions[a as usize];
            let pb = &positions[b as usize];
            let at = |p: &Vec<crate::Point2>| p[(t as usize).min(p.len() - 1)];
            (at(pa) - at(pb)).norm() <= range
        }),
        _ => Box::new(|_, _, _| true),
    };
    let mut net = SimNetwork::new(names.len(), link, options.faults.clone());
    for p in &options.partitions {
        net.add_partition(p.clone());
    }
    for (name, step) in &options.failures {
        net.fail(scenario.robot_index(name)? as NodeId, *step);
    }
    let mut agents: Vec<SlamAgent<'_>> = scenario
        .robots
        .iter()
        .enumerate()
        .map(|(i, r)| SlamAgent {
            id: i as NodeId,
            robot: r,
            names: &names,
            times: reveal_times(r, steps),
            steps,
            options,
            scenario,
            published: 0,
            last_merge: None,
            pending: false,
            global: None,
            timeline: vec![],
            condense_failures: 0,
            retries: 0,
            bytes: (0, 0),
            own: None,
            version: 0,
            feedback: (0, None),
        })
        .collect();
    let config =
        RunConfig { steps, max_settle_ticks: options.max_settle_ticks, protocol: options.protocol.clone() };
    let mut traffic: Vec<(u64, u64)> = vec![(0, 0); names.len()];
    let outcome = {
        let traffic = &mut traffic;
        run(&mut agents, &mut net, &config, |t, nodes| {
            for (i, n) in nodes.iter().enumerate() {
                traffic[i] = (n.stats().bytes_sent, n.stats().bytes_received);
            }
            progress(t.min(steps), steps);
        })
    };
    for (a, tr) in agents.iter_mut().zip(&traffic) {
        a.bytes = *tr;
        if let Some(last) = a.timeline.last_mut() {
            last.bytes_sent = tr.0;
            last.bytes_received = tr.1;
        }
    }
    let finals: Vec<Option<MergeResult>> = agents.iter().map(|a| a.global.clone()).collect();
    let timelines: Vec<Vec<Sample>> = agents.iter().map(|a| a.timeline.clone()).collect();
    let condense_failures = agents.iter().map(|a| a.condense_failures).sum();
    let retries = agents.iter().map(|a| a.retries).sum();
    drop(agents);
    let survivors: Vec<usize> = (0..names.len()).filter(|&i| outcome.nodes[i].1).collect();
    let mut disagreement = 0.0f64;
    if let Some(&first) = survivors.first()
        && let Some(base) = &finals[first]
    {
        for &i in &survivors[1..] {
            match &finals[i] {
                Some(m) => {
                    disagreement = disagreement.max(raw_difference(&m.map.landmarks, &base.map.landmarks).0)
                }
                None => disagreement = f64::INFINITY,
            }
        }
    }
    let raw: Vec<u64> = scenario.robots.iter().map(|r| 8 * r.raw_floats() as u64).collect();
    let naive_bytes = raw.iter().map(|b| b * (names.len() as u64 - 1)).sum();
    Ok(AsyncRun {
        robots: names,
        outcome,
        timelines,
        finals,
        disagreement,
        naive_bytes,
        condense_failures,
        retries,
    })
}
