//! Real data on a real team: MRCLAM data set 6 (`tests/data/mrclam6`, 5 robots, about 887 s) as
//! five `cfgslam robot` processes over zenoh on loopback, each replaying its robot's data by the
//! data's own timestamps, with a Cauchy kernel on the sightings; every robot ends with the
//! offline solve's map of the same options.
//!
//! The robust objective has more than one minimum on this data: a robot's last version is
//! solved from its initial estimate, as the offline solve is, because a start from an earlier
//! version's optimum ends elsewhere (2.9 cm from the offline map) on some runs and not others.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use cfgslam_cli::process::{Exit, LaunchOptions, Pace, Topology, launch_team};
use cfgslam_cli::team::AsyncOptions;
use factorgraph::RobustKernel;
use slam2d::score::raw_difference;
use slam2d::{Scenario, solve_distributed};
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cfgslam-mrclam-team-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Imports the repository's copy of set 6 into `dir` with `cfgslam import mrclam`.
fn import(dir: &Path) -> Scenario {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/mrclam6");
    common::scenario_from(&[OsStr::new("import"), OsStr::new("mrclam"), data.as_os_str()], dir)
}

/// Runs the team at `speed` data seconds per second and checks every robot against the offline
/// solve: agreed, nothing rejected, its mission as long as the data's, its map within 1e-6 m.
fn team_at(speed: f64) {
    let dir = tmp(&format!("x{speed}"));
    let scenario = import(&dir.join("scenario"));
    let last = scenario.robots.iter().flat_map(|r| r.times.values()).fold(0.0_f64, |a, &t| a.max(t));
    assert!((880.0..900.0).contains(&last), "set 6 lasts about 887 s, the data's last pose is at {last} s");
    let options = LaunchOptions {
        exe: PathBuf::from(env!("CARGO_BIN_EXE_cfgslam")),
        topology: Topology::Full,
        tls: false,
        pace: Pace::Time(speed),
        linger: Duration::from_secs(2),
        deadline: Duration::from_secs_f64(last / speed + 300.0),
        base_port: None,
        robot_args: vec!["--robust".into(), "cauchy".into()],
    };
    let started = Instant::now();
    let robots = launch_team(&dir.join("scenario"), &dir.join("out"), &options, |_| {}).unwrap();
    let wall = started.elapsed().as_secs_f64();

    let mut pipeline = AsyncOptions::default();
    pipeline.local.factors.robust = Some(RobustKernel::Cauchy { k: 1.0 });
    let offline = solve_distributed(&scenario, &pipeline.offline()).unwrap().merged.map;
    // Robot1's data ends about 148 data seconds before the others': it must stay for their last
    // versions (at 10x and slower that is longer than the linger time).
    let missions_over = robots
        .iter()
        .filter_map(|r| r.status.as_ref().and_then(|s| s.mission_seconds))
        .fold(0.0_f64, f64::max);
    let mut worst = 0.0_f64;
    for r in &robots {
        let st = r.status.as_ref().unwrap_or_else(|| panic!("{}: no status", r.name));
        assert_eq!(
            (r.exit_code, st.exit, st.rejected, st.input_errors),
            (Some(0), Some(Exit::Agreed), 0, 0),
            "{st:?}"
        );
        assert_eq!(st.slots.len(), 5, "{}", r.name);
        // The replay kept the data's pace: the robot's last pose came at its own time.
        let own_last = scenario.robot(&r.name).unwrap().times.values().fold(0.0_f64, |a, &t| a.max(t));
        assert_eq!(st.data_seconds, Some(own_last), "{}", r.name);
        let ended = st.mission_seconds.unwrap();
        assert!(ended >= own_last / speed, "{}'s mission ended after {ended:.1} s, before its data", r.name);
        assert!(
            st.seconds >= missions_over,
            "{} left after {:.1} s, before the last mission ended ({missions_over:.1} s)",
            r.name,
            st.seconds
        );
        let map = r.map.as_ref().unwrap();
        let d = raw_difference(&map.landmarks, &offline.landmarks).0;
        assert_eq!(map.landmarks.len(), 15, "{}", r.name);
        worst = worst.max(d);
    }
    eprintln!(
        "MRCLAM set 6 at {speed}x: {wall:.1} s wall, largest difference from the offline solve {worst:.2e} m"
    );
    assert!(worst < 1e-6, "a robot's map is {worst:.2e} m from the offline solve");
}

#[test]
fn mrclam_set_6_at_100x_as_five_processes_ends_at_the_offline_map() {
    team_at(100.0);
}

/// About two minutes: `cargo test --release -p cfgslam-cli --test mrclam_team -- --ignored`.
#[test]
#[ignore = "about two minutes; run with --ignored"]
fn mrclam_set_6_at_10x_as_five_processes_ends_at_the_offline_map() {
    team_at(10.0);
}
