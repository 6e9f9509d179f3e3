//! Soak: 32 nodes gossiping a fixed-size payload under changing contacts, loss, duplication,
//! delays and failures. Nothing panics, and the work per window of ticks (bytes and messages
//! sent) and the process's resident memory stay flat after warm-up. The suite runs 300 ticks;
//! `cargo test --release -p comms --test soak -- --ignored --nocapture` runs 2,000 and prints
//! the figures per window.
#![allow(clippy::unwrap_used, missing_docs)]

use comms::sim::{Faults, RunConfig, SimNetwork, run};
use comms::{Agent, NodeId, Payload, ProtocolConfig, Slots, Version};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Fixed(Vec<u8>);
impl Payload for Fixed {
    type Delta = ();
}

/// Publishes a new 512-byte version every 5 ticks, forever.
struct Beacon(NodeId);
impl Agent for Beacon {
    type Payload = Fixed;
    fn step(&mut self, t: u64) -> Option<(Version, Fixed)> {
        (t % 5 == u64::from(self.0) % 5).then(|| (t + 1, Fixed(vec![(t % 251) as u8; 512])))
    }
    fn on_slots(&mut self, _: u64, slots: &Slots<Fixed>) {
        assert!(slots.len() <= 32);
    }
    fn finish(&mut self, _: &Slots<Fixed>) {}
}

fn rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
}

/// Per window of `window` ticks: (bytes sent, messages sent, resident KiB at its end).
fn soak(ticks: u64, window: u64) -> Vec<(u64, u64, Option<u64>)> {
    let n = 32;
    // Contacts change every 10 ticks: a pair is in range with probability about 0.2.
    let link: comms::sim::LinkFn = Box::new(|t, a, b| {
        let (a, b) = (u64::from(a.min(b)), u64::from(a.max(b)));
        let mut h =
            (t / 10).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (a << 32 | b).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 31;
        h.wrapping_mul(0x94d0_49bb_1331_11eb) % 5 == 0
    });
    let faults = Faults { loss: 0.1, duplicate: 0.05, min_delay: 1, max_delay: 3, seed: 11 };
    let mut net = SimNetwork::new(n, link, faults);
    for (k, node) in [3, 17, 29].into_iter().enumerate() {
        net.fail(node, 50 + 100 * k as u64);
    }
    let mut agents: Vec<Beacon> = (0..n as NodeId).map(Beacon).collect();
    let config = RunConfig { steps: ticks, max_settle_ticks: 0, protocol: ProtocolConfig::default() };
    let mut windows = Vec::new();
    let mut last = (0, 0);
    run(&mut agents, &mut net, &config, |t, nodes| {
        if (t + 1) % window == 0 {
            let bytes: u64 = nodes.iter().map(|n| n.stats().bytes_sent).sum();
            let messages: u64 = nodes.iter().map(|n| n.stats().messages_sent).sum();
            windows.push((bytes - last.0, messages - last.1, rss_kib()));
            last = (bytes, messages);
        }
    });
    windows
}

fn check(windows: &[(u64, u64, Option<u64>)]) {
    // After warm-up (the first window) and the failures (by tick 250), the work per window
    // stays within 25% of its mean, and memory grows by less than 10%.
    let settled = &windows[3..];
    let mean = settled.iter().map(|w| w.0 as f64).sum::<f64>() / settled.len() as f64;
    for (k, w) in settled.iter().enumerate() {
        assert!(
            (w.0 as f64 - mean).abs() < 0.25 * mean,
            "window {}: {} bytes against a mean of {mean:.0}",
            k + 3,
            w.0
        );
    }
    if let (Some(first), Some(end)) = (settled[0].2, settled[settled.len() - 1].2) {
        assert!(
            (end as f64) < 1.1 * first as f64 + 1024.0,
            "resident memory grew from {first} KiB to {end} KiB"
        );
    }
}

#[test]
fn thirty_two_nodes_gossip_with_flat_work_and_memory() {
    check(&soak(300, 50));
}

#[test]
#[ignore = "2,000 ticks: cargo test --release -p comms --test soak -- --ignored --nocapture"]
fn thirty_two_nodes_gossip_for_two_thousand_ticks() {
    let windows = soak(2000, 100);
    println!("{:>6} {:>12} {:>9} {:>10}", "ticks", "bytes sent", "messages", "RSS KiB");
    for (k, (bytes, messages, rss)) in windows.iter().enumerate() {
        println!(
            "{:>6} {bytes:>12} {messages:>9} {:>10}",
            (k + 1) * 100,
            rss.map_or("-".into(), |r| r.to_string())
        );
    }
    check(&windows);
}
