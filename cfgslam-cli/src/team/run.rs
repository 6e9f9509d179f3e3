//! The whole team over the simulated network, all robots in one process.

use super::options::AsyncOptions;
use super::robot::SlamAgent;
use super::sample::Sample;
use super::work::{Work, WorkKind};
use comms::NodeId;
use comms::sim::{RunConfig, RunOutcome, SimNetwork, run};
use slam2d::distributed::MergeResult;
use slam2d::format::Scenario;
use slam2d::score::raw_difference;

/// The outcome of an asynchronous run.
#[derive(Debug, Clone)]
pub struct AsyncRun {
    /// Robot names, in node order.
    pub robots: Vec<String>,
    /// Mission steps (the longest robot's poses).
    pub steps: u64,
    /// Protocol and network outcome (convergence, counters, final slots).
    pub outcome: RunOutcome,
    /// Per robot: its samples over time.
    pub timelines: Vec<Vec<Sample>>,
    /// Per robot: its final global map.
    pub finals: Vec<Option<MergeResult>>,
    /// Per robot: each condensation and merge it did.
    pub work: Vec<Vec<Work>>,
    /// Largest landmark difference between any surviving robot's final map and the first
    /// survivor's (0 when they agree exactly).
    pub disagreement: f64,
    /// Bytes the naive approach would send on the same team: every robot's raw measurements
    /// delivered once to every other robot.
    pub naive_bytes: u64,
    /// Contributed maps that failed to condense (too few measurements yet).
    pub condense_failures: usize,
    /// Condensations whose first start reached an optimum the previous fit did not admit, so
    /// the other start was solved too ([`slam2d::distributed::Condensation::retried`]).
    pub retries: usize,
}

impl AsyncRun {
    /// Robot `i`'s seconds of work (condensations and merges) in mission steps `[from, to)`.
    pub fn work_between(&self, i: usize, from: u64, to: u64) -> f64 {
        self.work[i].iter().filter(|w| (from..to).contains(&w.tick)).map(|w| w.seconds).sum()
    }

    /// All robots' seconds of work of one kind in mission steps `[from, to)`.
    pub fn work_of(&self, kind: WorkKind, from: u64, to: u64) -> f64 {
        self.work
            .iter()
            .flatten()
            .filter(|w| w.kind == kind && (from..to).contains(&w.tick))
            .map(|w| w.seconds)
            .sum()
    }

    /// Bytes sent by all robots.
    pub fn bytes_sent(&self) -> u64 {
        self.outcome.nodes.iter().map(|(s, _)| s.bytes_sent).sum()
    }
}

/// Runs the whole team over the simulated network. `progress(tick, mission_steps)` is called
/// every tick.
///
/// # Errors
/// [`AsyncOptions::validate`]'s; [`slam2d::Slam2dError::UnknownRobot`] for a failure naming no
/// robot.
pub fn run_scenario(
    scenario: &Scenario,
    options: &AsyncOptions,
    mut progress: impl FnMut(u64, u64),
) -> slam2d::Result<AsyncRun> {
    options.validate()?;
    let names: Vec<String> = scenario.robots.iter().map(|r| r.name.clone()).collect();
    let steps = scenario.robots.iter().map(|r| r.poses.len() as u64).max().unwrap_or(1).max(2);
    let positions: Vec<Vec<slam2d::Point2>> = scenario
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
            let at = |p: &Vec<slam2d::Point2>| p[(t as usize).min(p.len() - 1)];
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
    let mut agents: Vec<SlamAgent<'_>> = (0..scenario.robots.len())
        .map(|i| SlamAgent::new(i as NodeId, scenario, &names, steps, options))
        .collect();
    let config =
        RunConfig { steps, max_settle_ticks: options.max_settle_ticks, protocol: options.protocol.clone() };
    // Per tick, every robot's bytes sent and received so far.
    let mut traffic: Vec<Vec<(u64, u64)>> = Vec::new();
    let outcome = {
        let traffic = &mut traffic;
        run(&mut agents, &mut net, &config, |t, nodes| {
            let now: Vec<(u64, u64)> =
                nodes.iter().map(|n| (n.stats().bytes_sent, n.stats().bytes_received)).collect();
            let t = t as usize;
            if traffic.len() <= t {
                let last = traffic.last().cloned().unwrap_or_else(|| vec![(0, 0); now.len()]);
                traffic.resize(t + 1, last);
            }
            traffic[t] = now;
            progress((t as u64).min(steps), steps);
        })
    };
    let total = traffic.last().cloned().unwrap_or_else(|| vec![(0, 0); names.len()]);
    for (i, a) in agents.iter_mut().enumerate() {
        a.bytes = total[i];
        // Each sample takes the bytes at the end of its tick (the final one, after the last
        // tick, the totals).
        for s in &mut a.timeline {
            let at = traffic.get(s.tick as usize).unwrap_or(&total);
            (s.bytes_sent, s.bytes_received) = at[i];
        }
    }
    let finals: Vec<Option<MergeResult>> = agents.iter().map(|a| a.global.clone()).collect();
    let timelines: Vec<Vec<Sample>> = agents.iter().map(|a| a.timeline.clone()).collect();
    let work: Vec<Vec<Work>> = agents.iter().map(|a| a.work.clone()).collect();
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
        steps,
        outcome,
        timelines,
        finals,
        work,
        disagreement,
        naive_bytes,
        condense_failures,
        retries,
    })
}
