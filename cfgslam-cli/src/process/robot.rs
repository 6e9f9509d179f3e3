//! One robot as one process: its measurements replayed or live, its own zenoh session, the same
//! agent and protocol as the simulated run, its map and status written as it goes.

use super::state::{InputLog, RobotState};
use super::status::{Exit, RobotStatus};
use super::team_file::TeamFile;
use crate::team::{AsyncOptions, Feed, SlamAgent, reveal_times};
use comms::zenoh::{TlsFiles, ZenohConfig, ZenohTransport};
use comms::{Agent, Ed25519Seals, Node, NodeId, SecretKey, Transport, drive};
use slam2d::format::{
    RobotFile, RobotStream, SharedFile, timed_lines, write_atomic, write_map_with_covariances,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::{Duration, Instant, SystemTime};

/// Where a robot process's measurements come from.
pub enum Input {
    /// Its robot file, one mission step (pose) every `1 / rate` seconds.
    Replay {
        /// The robot file.
        robot: RobotFile,
        /// Mission steps per second.
        rate: f64,
    },
    /// Its robot file replayed by the data's own times (its `# time` lines, every pose's): each
    /// pose and the measurements it completes are revealed when the data clock reaches the
    /// pose's time ([`timed_lines`]). The data clock reads 0 at `start` and runs `speed` times
    /// as fast as the wall clock, so robots given one `start` stay in step, and a restarted
    /// robot catches up at once with what the data clock has passed.
    Timed {
        /// The robot file.
        robot: RobotFile,
        /// Data seconds per wall second.
        speed: f64,
        /// When the data clock reads 0.
        start: SystemTime,
    },
    /// FORMAT.md lines as they arrive (`None` when the input closed), e.g. from standard input.
    Lines(Receiver<Option<String>>),
}

/// A timed replay under way: the lines with their times, the next one due, and the clock.
struct TimedReplay {
    lines: Vec<(f64, String)>,
    next: usize,
    speed: f64,
    start: SystemTime,
    /// The input was closed (every line revealed).
    closed: bool,
}

impl TimedReplay {
    /// The lines the data clock has reached since the last call.
    fn due(&mut self) -> &[(f64, String)] {
        let now = match SystemTime::now().duration_since(self.start) {
            Ok(d) => d.as_secs_f64() * self.speed,
            Err(_) => f64::NEG_INFINITY,
        };
        let from = self.next;
        while self.next < self.lines.len() && self.lines[self.next].0 <= now {
            self.next += 1;
        }
        &self.lines[from..self.next]
    }

    fn over(&self) -> bool {
        self.next == self.lines.len()
    }
}

/// What a robot process needs.
pub struct RobotConfig {
    /// The roster.
    pub team: TeamFile,
    /// This robot's name in the roster.
    pub name: String,
    /// This robot's secret key (its public half is the roster's).
    pub key: SecretKey,
    /// Its measurements.
    pub input: Input,
    /// The team's `shared.g2o`, if any.
    pub shared: Option<SharedFile>,
    /// Endpoints to connect to (peers' listening endpoints).
    pub connect: Vec<String>,
    /// Mutual TLS files, or plain TCP.
    pub tls: Option<TlsFiles>,
    /// zenoh's lease: a silent link is dropped after this many milliseconds.
    pub lease_ms: u64,
    /// Reconnection attempts: after this many milliseconds at first, backing off to the second.
    pub retry_ms: (u64, u64),
    /// Output directory: `map_NAME.g2o`, `status_NAME.json`, and `epoch_NAME` (the restart count).
    pub out: PathBuf,
    /// Map and status are written this often (and on exit).
    pub write_every: Duration,
    /// Exit once the mission is over, nothing is left to publish, every roster robot's slot is
    /// held and every neighbour announced the same slots, for this long (`None`: run until
    /// stopped).
    pub linger: Option<Duration>,
    /// Exit after this long in any case.
    pub deadline: Option<Duration>,
    /// Tick period for live input (a replay ticks once per mission step).
    pub tick: Duration,
    /// A robot announces its slots to each neighbour about this often (in ticks of its clock,
    /// at least the pipeline's `protocol.announce_period`).
    pub announce_every: Duration,
    /// The pipeline.
    pub options: AsyncOptions,
}

/// Runs robot `config.name` until its mission is over and the team agrees (with
/// [`RobotConfig::linger`]), the deadline, or `stop` is set (SIGINT/SIGTERM). `log` gets each
/// line worth a human's attention (rejections, bad input lines, progress).
///
/// # Errors
/// Bad settings (the robot not in the roster, a key that is not the roster's, endpoints, a port
/// in use), or an output that cannot be written.
pub fn run_robot(
    config: RobotConfig,
    stop: &AtomicBool,
    mut log: impl FnMut(&str),
) -> Result<RobotStatus, String> {
    let started = Instant::now();
    let member = config.team.member(&config.name)?.clone();
    let id: NodeId = member.id;
    let names = config.team.names();
    config.options.validate().map_err(|e| e.to_string())?;
    let seals = Ed25519Seals::new(id, config.key.clone(), config.team.roster()).map_err(|e| e.to_string())?;
    let mut timed = None;
    let (replay, period, mut lines) = match config.input {
        Input::Replay { robot, rate } => {
            if !(rate.is_finite() && rate > 0.0) {
                return Err(format!("replay rate {rate}: steps per second must be > 0"));
            }
            (Some(robot), Duration::from_secs_f64(1.0 / rate), None)
        }
        Input::Timed { robot, speed, start } => {
            if !(speed.is_finite() && speed > 0.0) {
                return Err(format!("replay speed {speed}: data seconds per second must be > 0"));
            }
            let lines = timed_lines(&robot).map_err(|id| {
                format!("robot {}: pose {id} has no time (a `# time {id} SECONDS` line)", robot.name)
            })?;
            timed = Some(TimedReplay { lines, next: 0, speed, start, closed: false });
            (None, config.tick, None)
        }
        Input::Lines(rx) => (None, config.tick, Some(rx)),
    };
    std::fs::create_dir_all(&config.out).map_err(|e| format!("{}: {e}", config.out.display()))?;
    let mut zenoh = ZenohConfig::new(&config.team.team, id, member.endpoints.clone(), config.connect.clone());
    zenoh.lease_ms = config.lease_ms;
    (zenoh.retry_init_ms, zenoh.retry_max_ms) = config.retry_ms;
    zenoh.tls = config.tls.clone();
    zenoh.max_message_bytes = config.options.protocol.max_message_bytes;
    zenoh.validate().map_err(|e| e.to_string())?;
    let epoch = next_epoch(&config.out.join(format!("epoch_{}", config.name)))?;
    let mut transport = ZenohTransport::open(&zenoh).map_err(|e| e.to_string())?;

    let mut protocol = config.options.protocol.clone();
    let ticks = (config.announce_every.as_secs_f64() / period.as_secs_f64()).ceil() as u64;
    protocol.announce_period = protocol.announce_period.max(ticks);
    let mut node = Node::new(id, protocol).with_authenticator(Arc::new(seals));
    let feed = match &replay {
        Some(robot) => {
            let steps = (robot.poses.len() as u64).max(2);
            Feed::Replay { robot, times: reveal_times(robot, steps), steps }
        }
        None => Feed::Live {
            stream: RobotStream::new(
                Path::new(if timed.is_some() { "<replay>" } else { "<stdin>" }),
                &config.name,
            ),
            ended: false,
            done: false,
            poses_at_last: 0,
        },
    };
    let base = epoch << 32;
    let mut agent = SlamAgent::with_feed(id, feed, &names, &config.options, config.shared.as_ref(), base);
    // Resume: the slots kept by the last run (checked like received maps), its mission step, and
    // the live input it had read.
    let kept = RobotState::load(&config.out, &config.name)?;
    let mut tick: u64 = 0;
    if let Some(state) = kept {
        let restored =
            state.slots.into_iter().filter(|(o, v, p, s)| node.restore(*o, *v, p.clone(), s.clone())).count();
        // A replay resumes at the step it had reached, at the latest at its last one (so the
        // robot condenses again and can go on with feedback rounds).
        tick = match &replay {
            Some(robot) => state.tick.min((robot.poses.len() as u64).max(2) - 1),
            None => state.tick,
        };
        log(&format!("{}: resumed at tick {tick} with {restored} slots (epoch {epoch})", config.name));
    }
    let mission_start = tick;
    let mut input_log = match &lines {
        Some(_) => Some(InputLog::open(&config.out, &config.name, agent.live_input(), &mut log)?),
        None => None,
    };
    let mut status = RobotStatus::new(&config.name, id, epoch);
    let mut quiet_since: Option<Instant> = None;
    let mut last_write = Instant::now();
    let exit = loop {
        if stop.load(Ordering::Relaxed) {
            break Exit::Signal;
        }
        if config.deadline.is_some_and(|d| started.elapsed() >= d) {
            break Exit::Deadline;
        }
        if let Some(rx) = &mut lines {
            loop {
                match rx.try_recv() {
                    Ok(Some(line)) => {
                        if let Some(input) = &mut input_log {
                            input.push(&line)?;
                        }
                        if let Some(stream) = agent.live_input()
                            && let Err(e) = stream.push(&line)
                        {
                            status.input_errors += 1;
                            log(&format!("{}: line refused: {e}", config.name));
                        }
                    }
                    Ok(None) | Err(TryRecvError::Disconnected) => {
                        agent.end_input();
                        lines = None;
                        break;
                    }
                    Err(TryRecvError::Empty) => break,
                }
            }
        }
        if let Some(replay) = &mut timed {
            for (t, line) in replay.due() {
                status.data_seconds = Some(*t);
                if let Some(stream) = agent.live_input()
                    && let Err(e) = stream.push(line)
                {
                    status.input_errors += 1;
                    log(&format!("{}: line refused: {e}", config.name));
                }
            }
            if replay.over() && !replay.closed {
                replay.closed = true;
                agent.end_input();
            }
        }
        let mission = !agent.mission_over(tick);
        drive(&mut agent, &mut node, &mut transport, tick, mission);
        for (from, why) in node.take_rejections() {
            let who = names.get(from as usize).map_or_else(|| format!("node {from}"), Clone::clone);
            log(&format!("{}: rejected a message from {who}: {why}", config.name));
        }
        // Agreement starts with at least one neighbour in range (a robot alone knows nothing of
        // the others), and survives the neighbours leaving (they may have agreed and exited).
        // It waits for every robot's last version: a robot whose data ends first stays for the
        // others' (and the feedback rounds on them), or the team would end on different maps.
        let neighbours = transport.neighbours();
        let in_touch = names.len() == 1 || !neighbours.is_empty() || quiet_since.is_some();
        let agreed = !mission
            && agent.settled()
            && in_touch
            && (0..names.len() as NodeId).all(|o| node.slots().version(o).is_some())
            && node.slots().payloads().all(|(_, _, p)| p.complete)
            && neighbours.iter().all(|n| node.agrees_with(*n));
        quiet_since = if agreed { quiet_since.or(Some(Instant::now())) } else { None };
        if last_write.elapsed() >= config.write_every {
            agent.add_covariances(node.slots());
            status.update(&agent, &node, &transport, &names, tick, mission, started);
            write_outputs(&config.out, &config.name, &agent, &status)?;
            RobotState::save(&config.out, &config.name, tick, &node)?;
            if let Some(input) = &mut input_log {
                input.sync()?;
            }
            last_write = Instant::now();
        }
        if let (Some(linger), Some(since)) = (config.linger, quiet_since)
            && since.elapsed() >= linger
        {
            break Exit::Agreed;
        }
        tick += 1;
        let due = started + period.mul_f64((tick - mission_start) as f64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    };
    agent.finish(node.slots());
    let mission = !agent.mission_over(tick);
    status.update(&agent, &node, &transport, &names, tick, mission, started);
    status.exit = Some(exit);
    write_outputs(&config.out, &config.name, &agent, &status)?;
    RobotState::save(&config.out, &config.name, tick, &node)?;
    if let Some(input) = &mut input_log {
        input.sync()?;
    }
    transport.close();
    Ok(status)
}

/// The robot's epoch: one more than the last run's (0 the first time), persisted in `path`.
fn next_epoch(path: &Path) -> Result<u64, String> {
    let epoch = match std::fs::read_to_string(path) {
        Ok(text) => {
            let last: u64 = text.trim().parse().map_err(|_| {
                format!("{}: {:?} is not an epoch (a count of the robot's runs)", path.display(), text.trim())
            })?;
            last + 1
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    if epoch >= 1 << 31 {
        return Err(format!("{}: epoch {epoch} is out of range", path.display()));
    }
    write_atomic(path, format!("{epoch}\n")).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(epoch)
}

/// Writes the global map (if any) and the status, each atomically ([`write_atomic`]), so a
/// reader never sees half of one.
fn write_outputs(out: &Path, name: &str, agent: &SlamAgent<'_>, status: &RobotStatus) -> Result<(), String> {
    if let Some(m) = agent.global() {
        write_map_with_covariances(
            &out.join(format!("map_{name}.g2o")),
            &m.map,
            &m.covariances,
            &format!("cfgslam robot {name}: global map"),
        )
        .map_err(|e| e.to_string())?;
    }
    let json = serde_json::to_string_pretty(status).map_err(|e| e.to_string())?;
    let path = out.join(format!("status_{name}.json"));
    write_atomic(&path, &json).map_err(|e| format!("{}: {e}", path.display()))
}
