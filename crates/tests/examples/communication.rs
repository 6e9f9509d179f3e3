//! Bytes sent over a whole asynchronous run (gossip of contributed maps, complete network)
//! against the naive approach (every raw measurement delivered once to every other robot), for
//! the three paper scenarios and `city` at a few sizes, with the paper's dense contributed maps
//! and with sparse ones (keyframes chosen automatically).
//! Run: `cargo run --release -p tests --example communication`.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use slam2d::agent::{AsyncOptions, run_scenario};
use slam2d::{ScenarioKind, SimParams, simulate};

fn main() {
    println!(
        "{:<22} {:>8} {:>14} {:>14} {:>8} {:>16} {:>8} {:>10}",
        "scenario", "robots", "gossip bytes", "naive bytes", "ratio", "sparse gossip", "ratio", "converged"
    );
    let cases = [
        ("box", ScenarioKind::Box, SimParams::for_kind(ScenarioKind::Box)),
        ("hallway", ScenarioKind::Hallway, SimParams::for_kind(ScenarioKind::Hallway)),
        ("tracking", ScenarioKind::Tracking, SimParams::for_kind(ScenarioKind::Tracking)),
        (
            "city 4x250, 100 lm",
            ScenarioKind::City,
            SimParams { robots: 4, steps: 250, landmarks: 100, ..SimParams::for_kind(ScenarioKind::City) },
        ),
        (
            "city 4x500, 200 lm",
            ScenarioKind::City,
            SimParams { robots: 4, steps: 500, landmarks: 200, ..SimParams::for_kind(ScenarioKind::City) },
        ),
    ];
    for (name, kind, params) in cases {
        let scenario = simulate(kind, &params, 1).expect("simulate");
        let run = run_scenario(&scenario, &AsyncOptions::default(), |_, _| {}).expect("run");
        let mut sparse_options = AsyncOptions::default();
        sparse_options.local.partition.keyframes = slam2d::distributed::Keyframes::Auto;
        let sparse = run_scenario(&scenario, &sparse_options, |_, _| {}).expect("run");
        println!(
            "{:<22} {:>8} {:>14} {:>14} {:>8.2} {:>16} {:>8.2} {:>10}",
            name,
            scenario.robots.len(),
            run.bytes_sent(),
            run.naive_bytes,
            run.bytes_sent() as f64 / run.naive_bytes as f64,
            sparse.bytes_sent(),
            sparse.bytes_sent() as f64 / run.naive_bytes as f64,
            run.outcome.converged && sparse.outcome.converged
        );
    }
}
