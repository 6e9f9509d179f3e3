//! The composition of the cfgslam crates that none of them may do alone: SLAM ([`slam2d`]) over
//! gossip ([`comms`]). [`team`] runs a team of robots, each condensing its own measurements and
//! merging the maps its slots hold, over a simulated network with faults; [`process`] runs each
//! robot as its own process over zenoh, authenticated; the `cfgslam` binary is built on both.
#![warn(missing_docs)]

pub mod process;
pub mod team;
