//! Robots as processes on a real network: [`ZenohTransport`], the [`Transport`](crate::Transport)
//! over a zenoh peer session (the middleware under ROS 2's rmw_zenoh).
//!
//! The paper's section II-D on zenoh: a robot's liveliness token tells its neighbours it is in
//! range (N_r(t) is the set of tokens a session sees; with gossip scouting off a session sees
//! only the peers it has a link to, so relaying through intermediaries stays the protocol's
//! job), and puts carry the protocol's announcements and transfers. The same
//! [`Node`](crate::Node) runs over it as over the simulator.
//!
//! Settings in [`ZenohConfig`]: explicit endpoints (`tcp/host:port`, or `tls/host:port` with
//! [`TlsFiles`] for mutual TLS with a team CA: a peer without a certificate the CA signed cannot
//! connect), the lease after which a silent link is dropped, reconnection backoff, the message
//! limit and the frame size.

mod config;
mod frames;
mod outbox;
mod stats;
mod transport;

pub use config::{TlsFiles, ZenohConfig};
pub use stats::TransportStats;
pub use transport::ZenohTransport;
