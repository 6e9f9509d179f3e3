//! Asynchronous multi-robot runs: every robot moves through its scenario, receives its
//! measurements step by step, refreshes its contributed map periodically (a new version),
//! gossips its slots with whoever is in radio range ([`comms`]), and recomputes its global map
//! when its slots change. After the mission, gossip goes on until all survivors hold the same
//! slots and have nothing left to publish, or a bound on ticks is reached. With
//! [`AsyncOptions::feedback_rounds`], robots keep re-condensing at their global maps after the
//! mission (relinearisation with global feedback); with
//! [`slam2d::distributed::LocalOptions::relinearise`] and sparse maps, versions repeat and travel
//! as deltas ([`slam2d::delta::MapDelta`]); with
//! [`slam2d::distributed::LocalOptions::held_segments`], a robot publishes a version only when a
//! segment is complete (and its last version, at the end of its mission, covers everything).
//!
//! Each robot is a [`comms::Agent`] (`robot`); the simulated run (`run`) drives every robot
//! through [`comms::drive`] over its own [`comms::sim::Endpoint`], one tick of the simulator's
//! clock at a time, so a robot process on a real transport can drive the same agent.

mod options;
mod robot;
mod run;
mod sample;
mod slot_map;
mod work;

pub use options::{AsyncOptions, MISSION_MERGE, RobotFailure};
pub use robot::revealed;
pub(crate) use robot::{Feed, SlamAgent, reveal_times};
pub use run::{AsyncRun, run_scenario};
pub use sample::Sample;
pub use slot_map::{LinearisedAt, SlotDelta, SlotMap};
pub use work::{Work, WorkKind};
