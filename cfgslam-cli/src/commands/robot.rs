//! `cfgslam robot`: one robot of a team as one process, over zenoh ([`cfgslam_cli::process`]).

use super::pipeline::PipelineArgs;
use super::{CliError, read_file, seconds};
use cfgslam_cli::process::{Input, RobotConfig, TeamFile, read_secret_key, run_robot};
use clap::Args;
use comms::zenoh::TlsFiles;
use slam2d::format::{parse_robot_file, parse_shared_file, timed_lines};
use std::io::BufRead as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Arguments of `cfgslam robot`.
#[derive(Args)]
pub struct RobotArgs {
    /// The team file (the roster: names, ids, endpoints, public keys).
    #[arg(long)]
    team: PathBuf,
    /// This robot's name in the team file.
    #[arg(long)]
    name: String,
    /// This robot's secret key file (`cfgslam keygen`).
    #[arg(long)]
    key: PathBuf,
    /// Replay this robot file (robot_NAME.g2o) at --rate steps per second.
    #[arg(long, conflicts_with = "stdin", required_unless_present = "stdin")]
    input: Option<PathBuf>,
    /// Read measurements live from standard input as FORMAT.md lines (a pose's VERTEX_SE2
    /// before any line that refers to it); the mission ends when the input closes.
    #[arg(long)]
    stdin: bool,
    /// Mission steps per second of a replay.
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
    /// Replay by the data's own times (the file's `# time` lines) at this many data seconds per
    /// second (1: real time), instead of --rate steps per second.
    #[arg(long, requires = "input", conflicts_with = "rate")]
    speed: Option<f64>,
    /// With --speed: the wall time (Unix seconds) at which the data clock reads 0 (default: when
    /// the robot starts). Robots given one value stay in step, and a restarted robot catches up.
    #[arg(long, requires = "speed", value_name = "UNIX_SECONDS")]
    clock_start: Option<f64>,
    /// The team's shared.g2o, if it has one.
    #[arg(long)]
    shared: Option<PathBuf>,
    /// A peer to connect to: a robot name of the team file (its endpoints) or an endpoint
    /// (repeatable; peers that connect to this robot need not be listed).
    #[arg(long = "connect", value_name = "NAME|ENDPOINT")]
    connect: Vec<String>,
    /// Output directory: map_NAME.g2o, status_NAME.json, epoch_NAME.
    #[arg(long)]
    out: PathBuf,
    /// Write the map and status every this many seconds (and on exit).
    #[arg(long, default_value_t = 1.0)]
    write_every: f64,
    /// Exit once the mission is over and every neighbour has announced the same slots (every
    /// robot's) for this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    linger: Option<f64>,
    /// Exit after this many seconds in any case.
    #[arg(long)]
    deadline: Option<f64>,
    /// The team CA's certificate (mutual TLS; endpoints are then tls/…).
    #[arg(long, requires_all = ["tls_cert", "tls_key"])]
    tls_ca: Option<PathBuf>,
    /// This robot's certificate, signed by the team CA.
    #[arg(long, requires = "tls_ca")]
    tls_cert: Option<PathBuf>,
    /// This robot's certificate's private key.
    #[arg(long, requires = "tls_ca")]
    tls_key: Option<PathBuf>,
    /// A link silent for this many milliseconds is dropped.
    #[arg(long, default_value_t = 3000)]
    lease_ms: u64,
    /// Announce this robot's slots to each neighbour about every this many milliseconds.
    #[arg(long, default_value_t = 200)]
    announce_ms: u64,
    /// Reconnection attempts after INIT milliseconds at first, backing off to MAX.
    #[arg(long, value_name = "INIT,MAX", default_value = "250,2000", value_parser = parse_retry)]
    retry_ms: (u64, u64),
    #[command(flatten)]
    pipeline: PipelineArgs,
}

/// `--retry-ms INIT,MAX`.
fn parse_retry(text: &str) -> Result<(u64, u64), String> {
    let parse =
        |t: &str| t.trim().parse::<u64>().map_err(|_| format!("{t:?} is not a count of milliseconds"));
    match text.split_once(',') {
        Some((a, b)) => Ok((parse(a)?, parse(b)?)),
        None => Err(format!("{text:?}: give INIT,MAX milliseconds, e.g. 250,2000")),
    }
}

/// Runs the robot until it is done or signalled.
pub fn exec(args: RobotArgs) -> Result<(), CliError> {
    let options = args.pipeline.options()?;
    let team = TeamFile::load(&args.team).map_err(CliError::Input)?;
    let key = read_secret_key(&args.key).map_err(CliError::Input)?;
    let mut connect = Vec::new();
    for c in &args.connect {
        match team.member(c) {
            Ok(m) => connect.extend(m.endpoints.iter().cloned()),
            Err(_) if c.contains('/') => connect.push(c.clone()),
            Err(e) => return Err(CliError::Input(format!("--connect {c}: {e}, and not an endpoint"))),
        }
    }
    let input = match &args.input {
        Some(path) => {
            let text = read_file(path)?;
            let robot = parse_robot_file(path, &args.name, &text)?;
            match args.speed {
                None => Input::Replay { robot, rate: args.rate },
                Some(speed) => {
                    if let Err(id) = timed_lines(&robot) {
                        return Err(CliError::Input(format!(
                            "{}: pose {id} has no `# time {id} SECONDS` line; --speed replays by the \
                             data's own times (cfgslam import mrclam writes them), --rate one pose per step",
                            path.display()
                        )));
                    }
                    let start = match args.clock_start {
                        None => SystemTime::now(),
                        Some(s) if s.is_finite() && s >= 0.0 => UNIX_EPOCH + Duration::from_secs_f64(s),
                        Some(s) => {
                            return Err(CliError::Input(format!(
                                "--clock-start {s}: a wall time in Unix seconds is >= 0"
                            )));
                        }
                    };
                    Input::Timed { robot, speed, start }
                }
            }
        }
        None => {
            let (tx, rx) = std::sync::mpsc::channel();
            std::thread::spawn(move || {
                for line in std::io::stdin().lock().lines() {
                    let Ok(line) = line else { break };
                    if tx.send(Some(line)).is_err() {
                        return;
                    }
                }
                let _ = tx.send(None);
            });
            Input::Lines(rx)
        }
    };
    let shared = match &args.shared {
        Some(path) => {
            let text = read_file(path)?;
            Some(parse_shared_file(path, &text)?)
        }
        None => None,
    };
    let tls = match (&args.tls_ca, &args.tls_cert, &args.tls_key) {
        (Some(ca), Some(certificate), Some(private_key)) => Some(TlsFiles {
            ca: ca.clone(),
            certificate: certificate.clone(),
            private_key: private_key.clone(),
        }),
        _ => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())
            .map_err(|e| CliError::Input(format!("cannot handle signal {signal}: {e}")))?;
    }
    let config = RobotConfig {
        team,
        name: args.name.clone(),
        key,
        input,
        shared,
        connect,
        tls,
        lease_ms: args.lease_ms,
        retry_ms: args.retry_ms,
        out: args.out.clone(),
        write_every: seconds("write-every", args.write_every)?,
        linger: args.linger.map(|s| seconds("linger", s)).transpose()?,
        deadline: args.deadline.map(|s| seconds("deadline", s)).transpose()?,
        tick: Duration::from_millis(20),
        announce_every: Duration::from_millis(args.announce_ms),
        options,
    };
    let status = run_robot(config, &stop, |line| eprintln!("{line}")).map_err(CliError::Input)?;
    eprintln!(
        "{}: {} after {:.1} s: {} slots, {} landmarks, sent {} B, received {} B, {} rejected",
        status.name,
        status.exit.map_or_else(|| "stopped".to_string(), |e| e.to_string()),
        status.seconds,
        status.slots.len(),
        status.landmarks,
        status.protocol.bytes_sent,
        status.protocol.bytes_received,
        status.rejected
    );
    Ok(())
}
