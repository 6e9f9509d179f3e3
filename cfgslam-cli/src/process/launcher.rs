//! `cfgslam team`'s engine: every robot of a scenario as its own `cfgslam robot` process on
//! loopback, with its own key (and certificate), linked in a chosen topology.

use super::keys::{make_tls, new_secret_key, write_secret_key};
use super::status::RobotStatus;
use super::team_file::{TeamFile, TeamMember};
use slam2d::Scenario;
use slam2d::format::{GlobalMap, read_map, timed_lines};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Which robots link to which.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Topology {
    /// Every pair.
    Full,
    /// Robot i with robot i + 1, in name order.
    Chain,
    /// These pairs of robot names.
    Edges(Vec<(String, String)>),
}

impl std::str::FromStr for Topology {
    type Err = String;
    /// `full`, `chain`, or edges `r0-r1,r1-r2`.
    fn from_str(text: &str) -> Result<Self, String> {
        match text.trim() {
            "full" => Ok(Topology::Full),
            "chain" => Ok(Topology::Chain),
            edges => edges
                .split(',')
                .map(|e| match e.trim().split_once('-') {
                    Some((a, b)) if !a.is_empty() && !b.is_empty() && a != b => {
                        Ok((a.to_string(), b.to_string()))
                    }
                    _ => {
                        Err(format!("{e:?}: an edge is NAME-NAME (topologies: full, chain, or r0-r1,r1-r2)"))
                    }
                })
                .collect::<Result<_, _>>()
                .map(Topology::Edges),
        }
    }
}

/// How the robots of a launched team replay their files.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// This many mission steps (poses) per second.
    Steps(f64),
    /// By the data's own times (the files' `# time` lines), this many data seconds per second,
    /// on one data clock for the whole team.
    Time(f64),
}

/// How to launch a team.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// The `cfgslam` binary to start robots with.
    pub exe: PathBuf,
    /// The links.
    pub topology: Topology,
    /// Mutual TLS with a team CA made for the run.
    pub tls: bool,
    /// How each robot replays its file.
    pub pace: Pace,
    /// A robot exits once the team agreed for this long.
    pub linger: Duration,
    /// Every robot is stopped after this long.
    pub deadline: Duration,
    /// Robot i listens on this port + i (`None`: free ports chosen at launch).
    pub base_port: Option<u16>,
    /// Extra `cfgslam robot` flags (the pipeline's: `--paper`, `--keyframes`, …).
    pub robot_args: Vec<String>,
}

/// One robot of a launched team, after it exited.
#[derive(Debug, Clone)]
pub struct LaunchedRobot {
    /// The robot.
    pub name: String,
    /// Its exit code (`None`: killed at the deadline).
    pub exit_code: Option<i32>,
    /// Its last status.
    pub status: Option<RobotStatus>,
    /// Its last global map.
    pub map: Option<GlobalMap>,
}

/// Free ports on 127.0.0.1, one per robot.
fn free_ports(n: usize) -> Result<Vec<u16>, String> {
    // Hold every listener until all are chosen, so no two robots get the same port.
    let listeners: Vec<std::net::TcpListener> = (0..n)
        .map(|_| std::net::TcpListener::bind("127.0.0.1:0").map_err(|e| format!("no free port: {e}")))
        .collect::<Result<_, _>>()?;
    listeners.iter().map(|l| l.local_addr().map(|a| a.port()).map_err(|e| e.to_string())).collect()
}

/// The pairs (i, j), i connecting to j, that `topology` links among `names`.
fn links(topology: &Topology, names: &[String]) -> Result<Vec<(usize, usize)>, String> {
    let n = names.len();
    Ok(match topology {
        Topology::Full => (0..n).flat_map(|i| (0..i).map(move |j| (i, j))).collect(),
        Topology::Chain => (1..n).map(|i| (i, i - 1)).collect(),
        Topology::Edges(edges) => {
            let index = |name: &String| {
                names
                    .iter()
                    .position(|m| m == name)
                    .ok_or_else(|| format!("edge names robot {name:?}, not in the scenario"))
            };
            edges.iter().map(|(a, b)| Ok((index(b)?, index(a)?))).collect::<Result<_, String>>()?
        }
    })
}

/// Writes the team's files in `out` (the team file, keys, TLS material), starts one robot
/// process per robot of the scenario in `dir`, waits for all of them (killing any still running
/// at the deadline), and returns each robot's exit, status and map. `progress` gets a line per
/// event.
///
/// # Errors
/// A scenario that does not load, a topology naming unknown robots, files that cannot be
/// written, a robot that cannot be started.
pub fn launch_team(
    dir: &Path,
    out: &Path,
    options: &LaunchOptions,
    mut progress: impl FnMut(&str),
) -> Result<Vec<LaunchedRobot>, String> {
    let scenario = Scenario::load(dir).map_err(|e| e.to_string())?;
    let names: Vec<String> = scenario.robots.iter().map(|r| r.name.clone()).collect();
    let links = links(&options.topology, &names)?;
    if let Pace::Time(_) = options.pace {
        for r in &scenario.robots {
            if let Err(id) = timed_lines(r) {
                return Err(format!(
                    "{}: pose {id} has no `# time {id} SECONDS` line; a replay by time needs every pose's",
                    dir.join(format!("robot_{}.g2o", r.name)).display()
                ));
            }
        }
    }
    // A new team: no robot resumes a state an earlier launch in `out` left.
    for name in &names {
        for stale in [format!("state_{name}.bin"), format!("input_{name}.g2o")] {
            match std::fs::remove_file(out.join(&stale)) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(format!("{}: {e}", out.join(stale).display()));
                }
                _ => {}
            }
        }
    }
    let keys_dir = out.join("keys");
    std::fs::create_dir_all(&keys_dir).map_err(|e| format!("{}: {e}", keys_dir.display()))?;
    let ports = match options.base_port {
        Some(p) => (0..names.len())
            .map(|i| p.checked_add(i as u16).ok_or_else(|| format!("base port {p} + {i} is past 65535")))
            .collect::<Result<Vec<u16>, String>>()?,
        None => free_ports(names.len())?,
    };
    let scheme = if options.tls { "tls" } else { "tcp" };
    let mut robots = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let key = new_secret_key()?;
        write_secret_key(&keys_dir.join(format!("{name}.key")), &key)?;
        robots.push(TeamMember {
            name: name.clone(),
            id: i as u32,
            endpoints: vec![format!("{scheme}/127.0.0.1:{}", ports[i])],
            public_key: key.public().to_hex(),
        });
    }
    let team_name: String = dir.file_name().map_or("team".into(), |f| {
        f.to_string_lossy().chars().filter(|c| c.is_ascii_alphanumeric()).collect()
    });
    let team = TeamFile { team: if team_name.is_empty() { "team".into() } else { team_name }, robots };
    let team_path = out.join("team.toml");
    team.write(&team_path)?;
    let tls = if options.tls {
        let hosts = ["localhost".to_string(), "127.0.0.1".to_string()];
        Some(make_tls(&out.join("tls"), &team.team, &names, &hosts)?)
    } else {
        None
    };
    let shared = dir.join("shared.g2o");
    let started = Instant::now();
    // The data clock of a replay by time reads 0 a second from now, when every robot is up.
    let clock_start = (SystemTime::now() + Duration::from_secs(1))
        .duration_since(UNIX_EPOCH)
        .map_err(|e| format!("the system clock is before 1970: {e}"))?
        .as_secs_f64();
    let mut children: Vec<(String, Child)> = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let mut c = Command::new(&options.exe);
        c.arg("robot")
            .arg("--team")
            .arg(&team_path)
            .args(["--name", name])
            .arg("--key")
            .arg(keys_dir.join(format!("{name}.key")))
            .arg("--input")
            .arg(dir.join(format!("robot_{name}.g2o")))
            .arg("--out")
            .arg(out)
            .args(["--linger", &options.linger.as_secs_f64().to_string()])
            .args(["--deadline", &options.deadline.as_secs_f64().to_string()]);
        match options.pace {
            Pace::Steps(rate) => c.args(["--rate", &rate.to_string()]),
            Pace::Time(speed) => {
                c.args(["--speed", &speed.to_string(), "--clock-start", &clock_start.to_string()])
            }
        };
        if shared.is_file() {
            c.arg("--shared").arg(&shared);
        }
        for &(_, j) in links.iter().filter(|(a, _)| *a == i) {
            c.args(["--connect", &names[j]]);
        }
        if let Some(t) = tls.as_ref().and_then(|t| t.robots.get(name)) {
            c.arg("--tls-ca")
                .arg(&t.ca)
                .arg("--tls-cert")
                .arg(&t.certificate)
                .arg("--tls-key")
                .arg(&t.private_key);
        }
        c.args(&options.robot_args).stdin(Stdio::null()).stdout(Stdio::null());
        let child = c.spawn().map_err(|e| format!("cannot start {}: {e}", options.exe.display()))?;
        progress(&format!("started {name} (pid {}) on {}", child.id(), team.robots[i].endpoints[0]));
        children.push((name.clone(), child));
    }
    let mut codes: Vec<Option<Option<i32>>> = vec![None; children.len()];
    // The robots' own deadline ends them; this one is the launcher's backstop.
    let backstop = options.deadline + Duration::from_secs(10);
    while codes.iter().any(Option::is_none) {
        for (k, (name, child)) in children.iter_mut().enumerate() {
            if codes[k].is_some() {
                continue;
            }
            if let Ok(Some(s)) = child.try_wait() {
                codes[k] = Some(s.code());
                progress(&format!("{name} exited ({}) after {:.1} s", s, started.elapsed().as_secs_f64()));
            } else if started.elapsed() > backstop {
                // Killing a child that already exited fails harmlessly.
                let _ = child.kill();
                let _ = child.wait();
                codes[k] = Some(None);
                progress(&format!("{name} killed at the deadline"));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(names
        .iter()
        .zip(codes)
        .map(|(name, code)| {
            let status = std::fs::read_to_string(out.join(format!("status_{name}.json")))
                .ok()
                .and_then(|t| serde_json::from_str::<RobotStatus>(&t).ok());
            let map = read_map(&out.join(format!("map_{name}.g2o"))).ok();
            LaunchedRobot { name: name.clone(), exit_code: code.flatten(), status, map }
        })
        .collect())
}
