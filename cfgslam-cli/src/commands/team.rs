//! `cfgslam team`: every robot of a scenario as its own `cfgslam robot` process on loopback
//! ([`cfgslam_cli::process::launch_team`]), then one table of how they ended.

use super::pipeline::PipelineArgs;
use super::{CliError, seconds};
use cfgslam_cli::process::{LaunchOptions, Pace, Topology, launch_team};
use clap::{Args, Parser};
use slam2d::score::raw_difference;
use slam2d::{Scenario, solve_distributed};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `cfgslam team`.
#[derive(Args)]
pub struct TeamArgs {
    /// Scenario directory.
    dir: PathBuf,
    /// Output directory (created): team.toml, keys/, tls/, and each robot's map and status.
    #[arg(long)]
    out: PathBuf,
    /// Links: full, chain (in name order), or edges r0-r1,r1-r2.
    #[arg(long, default_value = "full", value_parser = |s: &str| s.parse::<Topology>())]
    topology: Topology,
    /// Mutual TLS with a team CA made for the run (certificates in OUT/tls).
    #[arg(long)]
    tls: bool,
    /// Mission steps per second of each robot's replay.
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
    /// Replay by the data's own times (the robot files' `# time` lines) at this many data
    /// seconds per second (1: real time), on one clock for the team, instead of --rate.
    #[arg(long, conflicts_with = "rate")]
    speed: Option<f64>,
    /// A robot exits once the team agreed for this many seconds.
    #[arg(long, default_value_t = 2.0)]
    linger: f64,
    /// Every robot is stopped after this many seconds.
    #[arg(long, default_value_t = 600.0)]
    deadline: f64,
    /// Robot i listens on 127.0.0.1:BASE+i (default: free ports chosen at launch).
    #[arg(long, value_name = "BASE")]
    base_port: Option<u16>,
    /// Skip the offline solve the table compares the robots' maps with.
    #[arg(long)]
    no_compare: bool,
    /// Flags passed on to every `cfgslam robot` (the pipeline's), after `--`.
    #[arg(last = true)]
    robot_args: Vec<String>,
}

/// The robots' flags after `--`, read as the pipeline's.
#[derive(Parser)]
#[command(no_binary_name = true)]
struct RobotPipeline {
    #[command(flatten)]
    pipeline: PipelineArgs,
}

/// Launches the team and prints the table.
pub fn exec(args: TeamArgs) -> Result<(), CliError> {
    let exe =
        std::env::current_exe().map_err(|e| CliError::Input(format!("cannot find this binary: {e}")))?;
    let options = LaunchOptions {
        exe,
        topology: args.topology.clone(),
        tls: args.tls,
        pace: match args.speed {
            Some(speed) if speed.is_finite() && speed > 0.0 => Pace::Time(speed),
            Some(speed) => {
                return Err(CliError::Input(format!("--speed {speed}: data seconds per second must be > 0")));
            }
            None => Pace::Steps(args.rate),
        },
        linger: seconds("linger", args.linger)?,
        deadline: seconds("deadline", args.deadline)?,
        base_port: args.base_port,
        robot_args: args.robot_args.clone(),
    };
    // The offline solve of the robots' pipeline (their flags after `--`), to compare with.
    let pipeline = if args.no_compare {
        None
    } else {
        match RobotPipeline::try_parse_from(&args.robot_args) {
            Ok(p) => Some(super::on_threads(p.pipeline.options()?.offline())),
            Err(_) => {
                eprintln!(
                    "note: the flags after -- are not all the pipeline's: no offline solve to compare with"
                );
                None
            }
        }
    };
    let started = Instant::now();
    let robots =
        launch_team(&args.dir, &args.out, &options, |line| eprintln!("{line}")).map_err(CliError::Input)?;
    let wall = started.elapsed().as_secs_f64();
    let offline = match &pipeline {
        None => None,
        Some(options) => {
            let scenario = Scenario::load(&args.dir)?;
            Some(solve_distributed(&scenario, options)?.merged.map)
        }
    };
    say!(
        "{:<8} {:>6} {:>6} {:>9} {:>12} {:>12} {:>12} {:>9} {:>8} {:>12}",
        "robot",
        "exit",
        "slots",
        "landmarks",
        "sent B",
        "received B",
        "on wire B",
        "rejected",
        "peak MiB",
        "vs offline m"
    );
    let mut worst = 0.0f64;
    let mut agreed = true;
    for r in &robots {
        let exit = r.status.as_ref().and_then(|s| s.exit).map_or("-".to_string(), |e| e.to_string());
        agreed &= r.status.as_ref().and_then(|s| s.exit) == Some(cfgslam_cli::process::Exit::Agreed);
        let diff = match (&r.map, &offline) {
            (Some(m), Some(o)) => {
                let d = raw_difference(&m.landmarks, &o.landmarks).0;
                worst = worst.max(d);
                format!("{d:.1e}")
            }
            _ => "-".into(),
        };
        let s = r.status.as_ref();
        say!(
            "{:<8} {:>6} {:>6} {:>9} {:>12} {:>12} {:>12} {:>9} {:>8} {:>12}",
            r.name,
            exit,
            s.map_or(0, |s| s.slots.len()),
            s.map_or(0, |s| s.landmarks),
            s.map_or(0, |s| s.protocol.bytes_sent),
            s.map_or(0, |s| s.protocol.bytes_received),
            s.map_or(0, |s| s.transport.bytes_sent),
            s.map_or(0, |s| s.rejected),
            s.and_then(|s| s.peak_rss_kib).map_or("-".into(), |k| format!("{:.0}", k as f64 / 1024.0)),
            diff
        );
    }
    say!(
        "{} robots {} in {wall:.1} s; {}",
        robots.len(),
        if agreed { "agreed" } else { "did NOT all agree" },
        if offline.is_some() {
            format!("largest difference from the offline solve: {worst:.2e} m")
        } else {
            "no offline comparison".into()
        }
    );
    if agreed {
        Ok(())
    } else {
        Err(CliError::Solver("not every robot ended agreeing with its neighbours".into()))
    }
}
