//! What a robot process reports in `status_NAME.json`: its slots, versions, traffic and
//! rejections, and how it ended.

use crate::team::SlamAgent;
use comms::zenoh::{TransportStats, ZenohTransport};
use comms::{Node, NodeId, Stats, Transport, Version};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Why a robot process stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Exit {
    /// Every robot's mission was over (it held every robot's last version) and the team agreed
    /// for the linger time.
    Agreed,
    /// Its deadline passed.
    Deadline,
    /// SIGINT or SIGTERM.
    Signal,
}

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Exit::Agreed => "agreed",
            Exit::Deadline => "deadline",
            Exit::Signal => "signal",
        })
    }
}

/// A robot process's status.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RobotStatus {
    /// The robot.
    pub name: String,
    /// Its node id.
    pub id: NodeId,
    /// How many times it ran before this run (its versions are counted from `epoch << 32`).
    pub epoch: u64,
    /// Ticks so far.
    pub tick: u64,
    /// Seconds since the process started.
    pub seconds: f64,
    /// Whether its mission is still going.
    pub mission: bool,
    /// When its mission ended (seconds since the process started; `None` while it goes on).
    #[serde(default)]
    pub mission_seconds: Option<f64>,
    /// A replay by the data's own times: the time of the latest pose revealed (data seconds).
    #[serde(default)]
    pub data_seconds: Option<f64>,
    /// The latest version it published, and its feedback rounds.
    pub version: Version,
    /// Feedback rounds done.
    pub feedback_rounds: usize,
    /// The slots it holds: (robot, version).
    pub slots: Vec<(String, Version)>,
    /// The robots in range now.
    pub neighbours: Vec<String>,
    /// Landmarks in its global map.
    pub landmarks: usize,
    /// Messages and payloads rejected (malformed, inconsistent, bad seal…), in all.
    pub rejected: u64,
    /// Of those: payloads whose seal did not pass.
    pub rejected_seal: u64,
    /// Input lines refused (live input).
    pub input_errors: u64,
    /// Condensations solved from the other start too (warm and cold), because the first one's
    /// optimum did not fit the data (a wrong basin suspected); the lower error was kept.
    #[serde(default)]
    pub retries: usize,
    /// The protocol's counters (its bytes are the messages' own).
    pub protocol: Stats,
    /// The transport's counters (frame bytes handed to and received from zenoh).
    pub transport: TransportStats,
    /// Its peak resident memory in KiB (Linux's `VmHWM`; `None` elsewhere).
    pub peak_rss_kib: Option<u64>,
    /// How it ended (`None` while it runs).
    pub exit: Option<Exit>,
}

/// This process's peak resident memory in KiB, from `/proc/self/status`.
fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

impl RobotStatus {
    pub(crate) fn new(name: &str, id: NodeId, epoch: u64) -> Self {
        RobotStatus {
            name: name.to_string(),
            id,
            epoch,
            tick: 0,
            seconds: 0.0,
            mission: true,
            mission_seconds: None,
            data_seconds: None,
            version: 0,
            feedback_rounds: 0,
            slots: vec![],
            neighbours: vec![],
            landmarks: 0,
            rejected: 0,
            rejected_seal: 0,
            input_errors: 0,
            retries: 0,
            protocol: Stats::default(),
            transport: TransportStats::default(),
            peak_rss_kib: None,
            exit: None,
        }
    }

    pub(crate) fn update(
        &mut self,
        agent: &SlamAgent<'_>,
        node: &Node<crate::team::SlotMap>,
        transport: &ZenohTransport,
        names: &[String],
        tick: u64,
        mission: bool,
        started: Instant,
    ) {
        let name = |o: NodeId| names.get(o as usize).cloned().unwrap_or_else(|| format!("node {o}"));
        self.tick = tick;
        self.seconds = started.elapsed().as_secs_f64();
        self.mission = mission;
        if !mission && self.mission_seconds.is_none() {
            self.mission_seconds = Some(self.seconds);
        }
        (self.version, self.feedback_rounds) = agent.progress();
        self.retries = agent.retries();
        self.slots = node.slots().versions().into_iter().map(|(o, v)| (name(o), v)).collect();
        self.neighbours = transport.neighbours().into_iter().map(name).collect();
        self.landmarks = agent.global().map_or(0, |g| g.map.landmarks.len());
        self.rejected = node.stats().rejected();
        self.rejected_seal = node.stats().rejected_seal;
        self.protocol = node.stats().clone();
        self.transport = transport.stats();
        self.peak_rss_kib = peak_rss_kib();
    }
}
