//! A real team: each robot its own process, gossiping over zenoh ([`comms::zenoh`]),
//! authenticated (mutual TLS with a team CA; every contributed map sealed by the robot that made
//! it), fed its measurements by replay or live on standard input.
//!
//! `team_file` ([`TeamFile`]: the roster every process shares), `keys` (ed25519 keys, a team
//! CA and robot certificates), `robot` ([`run_robot`]: one robot's loop, the same
//! [`comms::Node`] and agent as the simulated run over a [`comms::zenoh::ZenohTransport`]),
//! `state` (what a robot keeps to resume after a crash), `status` ([`RobotStatus`]: what a robot
//! reports), `launcher` ([`launch_team`]: every robot of
//! a scenario as its own process on loopback).

mod keys;
mod launcher;
mod robot;
mod state;
mod status;
mod team_file;

pub use keys::{TlsMaterial, make_tls, new_secret_key, read_secret_key, write_secret_key};
pub use launcher::{LaunchOptions, LaunchedRobot, Pace, Topology, launch_team};
pub use robot::{Input, RobotConfig, run_robot};
pub use status::{Exit, RobotStatus};
pub use team_file::{TeamFile, TeamMember};
