//! One robot of the team as a gossip [`Agent`]: it reveals its measurements step by step,
//! condenses and publishes new versions, merges when its slots change, and feeds back after the
//! mission.

use super::options::AsyncOptions;
use super::sample::Sample;
use super::slot_map::{LinearisedAt, SlotMap};
use super::work::{Work, WorkKind};
use comms::{Agent, NodeId, Slots, Version};
use slam2d::distributed::{
    Condensation, ContributedMap, LocalOptions, MergeOptions, MergeResult, SharedVariable, condense_after,
    coverage, merge, merge_after, merge_covariances, merge_step, recondense_releasing,
};
use slam2d::format::{GlobalMap, RobotFile, RobotMeasurement, RobotStream, Scenario, SharedFile};
use slam2d::score::aligned_error;
use slam2d::{Point2, Pose2};
use std::collections::{BTreeMap, BTreeSet};

pub(crate) struct SlamAgent<'a> {
    id: NodeId,
    feed: Feed<'a>,
    names: &'a [String],
    options: &'a AsyncOptions,
    shared: Option<&'a SharedFile>,
    truth: Option<&'a BTreeMap<u64, Point2>>,
    /// Added to every version this robot publishes (a robot process's epoch, so a restarted
    /// robot's versions are newer than its last run's).
    version_base: u64,
    published: usize,
    last_merge: Option<u64>,
    pending: bool,
    pub(super) global: Option<MergeResult>,
    pub(super) timeline: Vec<Sample>,
    pub(super) condense_failures: usize,
    pub(super) retries: usize,
    pub(super) bytes: (u64, u64),
    /// The latest own condensation and the data it covers (kept for feedback).
    own: Option<(RobotFile, Condensation)>,
    /// The latest published version.
    version: u64,
    /// Whether the last version of the mission was published ([`SlotMap::complete`]).
    complete: bool,
    /// Feedback rounds done (since the last new measurements of another robot), and the global
    /// map the latest one was linearised at.
    feedback: (usize, Option<GlobalMap>),
    /// Per robot (this one included): the version of its latest map that was not re-condensed.
    fresh: BTreeMap<NodeId, Version>,
    /// Per other robot in the slots: the round of its map and the measurements it stands on
    /// ([`LinearisedAt::round`]; round 0 for a map not re-condensed).
    rounds: BTreeMap<NodeId, (u32, Vec<(NodeId, Version)>)>,
    /// Each condensation and merge.
    pub(super) work: Vec<Work>,
    /// With association rejection, [`SlamAgent::fresh`] when the last merge that tested the
    /// associations ran: a merge step keeps that merge's releases, so new measurements call for
    /// a merge that tests them again.
    tested_on: Option<BTreeMap<NodeId, Version>>,
}

/// Where a robot's measurements come from.
pub(crate) enum Feed<'a> {
    /// A whole robot file, each measurement revealed at its mission step (`times`) of a
    /// mission of `steps` steps.
    Replay { robot: &'a RobotFile, times: Vec<u64>, steps: u64 },
    /// Measurements as they arrive (a robot's driver on standard input): `ended` once the input
    /// closed, `done` once the version covering all of it was made; a version is due when
    /// `condense_every` poses arrived since the last.
    Live { stream: RobotStream, ended: bool, done: bool, poses_at_last: usize },
}

impl Feed<'_> {
    fn robot(&self) -> &RobotFile {
        match self {
            Feed::Replay { robot, .. } => robot,
            Feed::Live { stream, .. } => stream.file(),
        }
    }
}

impl<'a> SlamAgent<'a> {
    /// Robot `id` (its index in `scenario`, whose robot names are `names`) before its mission of
    /// `steps` steps.
    pub(super) fn new(
        id: NodeId,
        scenario: &'a Scenario,
        names: &'a [String],
        steps: u64,
        options: &'a AsyncOptions,
    ) -> Self {
        let robot = &scenario.robots[id as usize];
        let feed = Feed::Replay { robot, times: reveal_times(robot, steps), steps };
        let mut agent = SlamAgent::with_feed(id, feed, names, options, scenario.shared.as_ref(), 0);
        agent.truth = scenario.truth_landmarks.as_ref();
        agent
    }

    /// Robot `id` of a team whose robot names are `names` (in node order), fed by `feed`, its
    /// versions counted from `version_base`.
    pub(crate) fn with_feed(
        id: NodeId,
        feed: Feed<'a>,
        names: &'a [String],
        options: &'a AsyncOptions,
        shared: Option<&'a SharedFile>,
        version_base: u64,
    ) -> Self {
        SlamAgent {
            id,
            feed,
            names,
            options,
            shared,
            truth: None,
            version_base,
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
            complete: false,
            feedback: (0, None),
            fresh: BTreeMap::new(),
            rounds: BTreeMap::new(),
            work: Vec::new(),
            tested_on: None,
        }
    }

    /// The live feed, to add the lines that arrived (`None` for a replay).
    pub(crate) fn live_input(&mut self) -> Option<&mut RobotStream> {
        match &mut self.feed {
            Feed::Live { stream, .. } => Some(stream),
            Feed::Replay { .. } => None,
        }
    }

    /// The live input closed: the next step makes the version that covers all of it.
    pub(crate) fn end_input(&mut self) {
        if let Feed::Live { ended, .. } = &mut self.feed {
            *ended = true;
        }
    }

    /// Whether the mission is over at tick `t`: a replay's steps are done, or the live input
    /// closed and its last version was made.
    pub(crate) fn mission_over(&self, t: u64) -> bool {
        match &self.feed {
            Feed::Replay { steps, .. } => t >= *steps,
            Feed::Live { done, .. } => *done,
        }
    }

    /// The latest global map.
    pub(crate) fn global(&self) -> Option<&MergeResult> {
        self.global.as_ref()
    }

    /// The latest published version and the feedback rounds done.
    pub(crate) fn progress(&self) -> (u64, usize) {
        (self.version, self.feedback.0)
    }

    /// Condensations solved from both starts ([`Condensation::retried`]).
    pub(crate) fn retries(&self) -> usize {
        self.retries
    }
}

/// The part of `robot`'s data it knows at mission step `t` of a mission of `steps` steps: what
/// its condensation at that step (version `t + 1`) summarises.
pub fn revealed(robot: &RobotFile, steps: u64, t: u64) -> RobotFile {
    prefix(robot, &reveal_times(robot, steps), t)
}

/// When each measurement of a robot is revealed: the rank of its latest pose for a robot that
/// moves; for a stationary robot (one pose), its position in the file spread over the mission.
pub(crate) fn reveal_times(robot: &RobotFile, steps: u64) -> Vec<u64> {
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

/// The point the re-condensed maps in `slots` were linearised at, as a global map: each such
/// robot's base frame from its [`SlotMap::linearised_at`], each landmark its map estimates seen
/// through that base (from the robot of the lowest index that has it); what no re-condensed map
/// gives, from `current`. Only maps linearised at a global map in the frame of `current` count
/// (a robot that began its rounds before it heard of the others used its own). `None` when no
/// map in the slots was re-condensed.
fn linearisation_point(slots: &Slots<SlotMap>, current: &GlobalMap) -> Option<GlobalMap> {
    let frame = current.bases.keys().next()?;
    let mut from = current.clone();
    let mut placed = BTreeSet::new();
    let mut any = false;
    for (_, _, p) in slots.payloads() {
        let Some(LinearisedAt { frame: f, base: [x, y, theta], .. }) = &p.linearised_at else { continue };
        any = true;
        if f != frame {
            continue;
        }
        let base = Pose2::new(*x, *y, *theta);
        from.bases.insert(p.map.robot.clone(), base);
        for (v, e) in p.map.variables.iter().zip(&p.map.estimates) {
            if let SharedVariable::Landmark(j) = v
                && placed.insert(*j)
            {
                from.landmarks.insert(*j, base.transform_from(&Point2::new(e[0], e[1])));
            }
        }
    }
    any.then_some(from)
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
        let started = std::time::Instant::now();
        let maps: Vec<ContributedMap> = slots.payloads().map(|(_, _, p)| p.map.clone()).collect();
        let mut options = self.options.merge.clone();
        options.shared_frame = self.names.first().cloned();
        let shared = self.shared;
        // Once re-condensed maps arrive, a merge is one Gauss-Newton step (if the map it steps
        // from places every robot in the slots); otherwise a merge to convergence. The step starts
        // from the point the slots' maps were linearised at (`linearised_at`), which is the same
        // for every robot holding the same slots: their global maps agree, the next round's maps
        // share one linearisation point, and the rounds are Gauss-Newton steps of one problem.
        // With association rejection, maps on measurements the last full merge did not see are
        // merged in full again, so that their associations are tested: a step keeps the releases
        // it starts from, and robots that tested different data would step to different maps.
        let untested = options.reject_associations.is_some() && self.tested_on.as_ref() != Some(&self.fresh);
        let step_from = self.global.as_ref().filter(|_| !untested).and_then(|g| {
            let from = linearisation_point(slots, &g.map)?;
            maps.iter().all(|m| from.bases.contains_key(&m.robot)).then_some((g, from))
        });
        let tests = step_from.is_none() && options.reject_associations.is_some();
        // During the mission a merge starts from the last one ([`merge_after`]); after it,
        // merges start afresh, as the offline solve's, for the feedback rounds.
        let warm = !self.mission_over(tick);
        if warm {
            options.relative_tol = options.relative_tol.max(self.options.mission_merge_tol);
        }
        let merged = match (step_from, &self.global) {
            (Some((g, from)), _) => merge_step(&maps, shared, &options, &from, &g.released()).map(|mut m| {
                m.rejected = g.rejected.clone();
                m
            }),
            (None, Some(g)) if warm => merge_after(&maps, shared, &options, g),
            (None, _) => merge(&maps, shared, &options),
        };
        self.work.push(Work { tick, seconds: started.elapsed().as_secs_f64(), kind: WorkKind::Merge });
        if merged.is_ok() && tests {
            self.tested_on = Some(self.fresh.clone());
        }
        if let Ok(m) = merged {
            let rmse = self.truth.and_then(|t| aligned_error(&m.map.landmarks, t)).map(|s| s.rmse);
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
        // What is known at `t`, and whether it is the last of the mission.
        let (known, last) = match &mut self.feed {
            Feed::Replay { robot, times, steps } => {
                let last = t + 1 == *steps;
                if !((t + 1).is_multiple_of(self.options.condense_every.max(1)) || last) {
                    return None;
                }
                (prefix(robot, times, t), last)
            }
            Feed::Live { stream, ended, done, poses_at_last } => {
                let robot = stream.file();
                let grown = robot.poses.len() >= *poses_at_last + self.options.condense_every.max(1) as usize;
                if *done || !(grown || *ended) || robot.poses.is_empty() {
                    return None;
                }
                *poses_at_last = robot.poses.len();
                *done = *ended;
                let used: BTreeSet<u64> = std::iter::once(robot.fix)
                    .chain(robot.measurements.iter().flat_map(|m| m.poses()))
                    .collect();
                (robot.with_measurements(&used, robot.measurements.clone()), *ended)
            }
        };
        if (known.measurements.len() == self.published && !last) || known.landmark_ids().len() < 2 {
            return None;
        }
        let version = self.version_base + t + 1;
        let previous = self.own.as_ref().map(|(_, c)| c);
        // The last version covers everything, the open segment included. Windowed, it too solves
        // only what is new, and the feedback rounds after the mission solve the whole graph.
        // Otherwise, and under a robust kernel, it is solved from the robot's initial estimate
        // alone, as the offline solve is: a robust objective may have several minima, and a
        // start from an earlier version's optimum (or the retry from it) could end in another
        // one, depending on which versions the run's timing made.
        let windowed_end = self.options.local.window
            && self.options.feedback_rounds > 0
            && self.options.local.factors.kernel().is_none();
        let local = if last && windowed_end {
            &LocalOptions { held_segments: 0, ..self.options.local.clone() }
        } else if last {
            &LocalOptions { held_segments: 0, warm_start: false, retry: false, ..self.options.local.clone() }
        } else {
            &self.options.local
        };
        // Holding back segments, a version repeats the last one until a segment closes; that is
        // known from the data's structure alone, before any optimisation.
        if !last && coverage(&known, local, previous).is_ok_and(|n| n == self.published) {
            return None;
        }
        let started = std::time::Instant::now();
        let condensed = condense_after(&known, version, local, previous);
        self.work.push(Work {
            tick: t,
            seconds: started.elapsed().as_secs_f64(),
            kind: WorkKind::Condensation,
        });
        if let Ok(c) = &condensed {
            self.retries += usize::from(c.retried);
        }
        match condensed {
            Ok(c) if c.covered == self.published && !last => None,
            Ok(c) => {
                self.published = c.covered;
                self.version = version;
                self.complete = last;
                self.fresh.insert(self.id, version);
                let map = c.map.clone();
                self.own = Some((known, c));
                Some((version, SlotMap { origin: self.id, map, linearised_at: None, complete: last }))
            }
            Err(_) => {
                self.condense_failures += 1;
                None
            }
        }
    }

    fn on_slots(&mut self, t: u64, slots: &Slots<SlotMap>) {
        self.pending = true;
        // New measurements from another robot (a version not re-condensed at a global map, e.g.
        // from a robot that restarted, or that was out of range) give the rounds a new problem:
        // the cap on rounds counts from there.
        // What the maps stand on, also as they tell it (a robot may hear of another's newest
        // measurements only through a map re-condensed on them).
        for (origin, version, p) in slots.payloads() {
            if origin == self.id {
                continue;
            }
            let told = match &p.linearised_at {
                None => vec![(origin, version)],
                Some(l) => l.fresh.clone(),
            };
            for (o, v) in told {
                if o != self.id && self.fresh.get(&o).is_none_or(|&known| v > known) {
                    self.fresh.insert(o, v);
                    self.feedback.0 = 0;
                }
            }
            let round = p.linearised_at.as_ref().map_or((0, vec![]), |l| (l.round, l.fresh.clone()));
            self.rounds.insert(origin, round);
        }
        if self.last_merge.is_none_or(|l| t >= l.saturating_add(self.options.merge_every)) {
            self.merge_now(t, slots);
        }
    }

    fn finish(&mut self, slots: &Slots<SlotMap>) {
        if self.pending || self.global.is_none() {
            let tick = self.timeline.last().map_or(0, |s| s.tick) + 1;
            self.merge_now(tick, slots);
        }
        // The merges of a mission skip the marginals; the final map gets them once.
        self.add_covariances(slots);
    }

    fn idle(&mut self, t: u64, slots: &Slots<SlotMap>) -> Option<(Version, SlotMap)> {
        if self.pending && self.last_merge.is_none_or(|l| t >= l.saturating_add(self.options.merge_every)) {
            self.merge_now(t, slots);
        }
        if !self.wants_feedback() {
            return None;
        }
        let merged = self.global.as_ref()?;
        let global = &merged.map;
        // Copies of this robot's that the merge released stay where the robot has them.
        let name = &self.feed.robot().name;
        let released = merged.released_by(name);
        let base = global.bases.get(name).copied();
        let frame = global.bases.keys().next().cloned();
        let (known, previous) = self.own.as_mut()?;
        let version = self.version + 1;
        let started = std::time::Instant::now();
        let recondensed =
            recondense_releasing(known, previous, global, version, &self.options.local, &released);
        self.work.push(Work {
            tick: t,
            seconds: started.elapsed().as_secs_f64(),
            kind: WorkKind::Condensation,
        });
        match recondensed {
            Ok(c) => {
                self.version = version;
                self.feedback = (self.feedback.0 + 1, Some(global.clone()));
                let map = c.map.clone();
                *previous = c;
                let round = self.feedback.0 as u32;
                let fresh: Vec<(NodeId, Version)> = self.fresh_versions().collect();
                let at = base.zip(frame).map(|(b, frame)| LinearisedAt {
                    frame,
                    base: [b.x, b.y, b.theta],
                    round,
                    fresh,
                });
                Some((version, SlotMap { origin: self.id, map, linearised_at: at, complete: self.complete }))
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
        if !global.bases.contains_key(&self.feed.robot().name) {
            return false;
        }
        // In step: round k + 1 waits for every other robot's round k on the same measurements.
        let k = self.feedback.0 as u32;
        if k > 0 && !self.rounds.values().all(|(r, f)| *r >= k && f.iter().copied().eq(self.fresh_versions()))
        {
            return false;
        }
        match &self.feedback.1 {
            None => true,
            Some(at) => global.largest_change(at) > self.options.feedback_tol,
        }
    }
}

impl SlamAgent<'_> {
    /// Gives the latest global map its marginal covariances, if it has none yet (the merges of a
    /// mission skip them) and no merge is pending: at the end, and whenever a robot process
    /// writes its map.
    pub(crate) fn add_covariances(&mut self, slots: &Slots<SlotMap>) {
        // A pending merge would replace the map: its covariances wait for it.
        let Some(g) = self.global.as_mut().filter(|_| !self.pending) else { return };
        if !g.covariances.is_empty() {
            return;
        }
        let maps: Vec<ContributedMap> = slots.payloads().map(|(_, _, p)| p.map.clone()).collect();
        let mut options = self.options.merge.clone();
        options.shared_frame = self.names.first().cloned();
        options.covariance_limit = MergeOptions::default().covariance_limit;
        if let Ok(c) = merge_covariances(&maps, self.shared, &options, g) {
            g.covariances = c.landmarks;
            g.base_covariances = c.bases;
        }
    }

    /// Every robot's latest version not re-condensed, as far as this robot knows.
    fn fresh_versions(&self) -> impl Iterator<Item = (NodeId, Version)> + '_ {
        self.fresh.iter().map(|(o, v)| (*o, *v))
    }
}
