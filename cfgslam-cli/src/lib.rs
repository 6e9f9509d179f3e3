//! The composition of the cfgslam crates that none of them may do alone: SLAM ([`slam2d`]) over
//! gossip ([`comms`]). [`team`] runs a team of robots, each condensing its own measurements and
//! merging the maps its slots hold, over a simulated network with faults; the `cfgslam` binary
//! is built on it.
#![warn(missing_docs)]

pub mod team;
