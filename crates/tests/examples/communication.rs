//! Bytes sent over a whole asynchronous run (gossip of contributed maps, complete network)
//! against the naive approach (every raw measurement delivered once to every other robot), for
//! the three paper scenarios and `city` at a few sizes:
//! * the paper's dense contributed maps, each version sent whole;
//! * sparse maps (keyframes chosen automatically), sent as deltas where smaller;
//! * sparse maps with relinearisation, sent as deltas: `Auto` keyframes (kept from version to
//!   version) at 1 cm / 1 mrad, and keyframes every 20 poses at 5 cm / 5 mrad, each with the
//!   largest landmark difference of robot 0's final map from the paper's.
//!
//! Run: `cargo run --release -p tests --example communication`.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use slam2d::agent::{AsyncOptions, AsyncRun, run_scenario};
use slam2d::distributed::{Keyframes, Relinearise};
use slam2d::score::raw_difference;
use slam2d::{ScenarioKind, SimParams, simulate};

fn main() {
    println!(
        "{:<20} {:>10} {:>10} {:>6} {:>10} {:>6} {:>10} {:>6} {:>8} {:>10} {:>6} {:>8} {:>5}",
        "scenario",
        "naive B",
        "paper B",
        "ratio",
        "auto B",
        "ratio",
        "auto 1cm B",
        "ratio",
        "diff",
        "20/5cm B",
        "ratio",
        "diff",
        "conv"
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
        let mut paper = AsyncOptions::default();
        paper.protocol.delta_history = 0;
        let paper = run_scenario(&scenario, &paper, |_, _| {}).expect("run");
        let mut auto = AsyncOptions::default();
        auto.local.partition.keyframes = Keyframes::Auto;
        let auto = run_scenario(&scenario, &auto, |_, _| {}).expect("run");
        let relinearised = |keyframes: Keyframes, translation: f64, rotation: f64| {
            let mut o = AsyncOptions::default();
            o.local.partition.keyframes = keyframes;
            o.local.relinearise = Some(Relinearise { translation, rotation });
            let run = run_scenario(&scenario, &o, |_, _| {}).expect("run");
            let diff = raw_difference(
                &run.finals[0].as_ref().expect("map").map.landmarks,
                &paper.finals[0].as_ref().expect("map").map.landmarks,
            )
            .0;
            (run, diff)
        };
        let (fine, fine_diff) = relinearised(Keyframes::Auto, 0.01, 0.001);
        let (coarse, coarse_diff) = relinearised(Keyframes::Every(20), 0.05, 0.005);
        let ratio = |r: &AsyncRun| r.bytes_sent() as f64 / paper.naive_bytes as f64;
        println!(
            "{:<20} {:>10} {:>10} {:>6.2} {:>10} {:>6.2} {:>10} {:>6.2} {:>8.1e} {:>10} {:>6.2} {:>8.1e} {:>5}",
            name,
            paper.naive_bytes,
            paper.bytes_sent(),
            ratio(&paper),
            auto.bytes_sent(),
            ratio(&auto),
            fine.bytes_sent(),
            ratio(&fine),
            fine_diff,
            coarse.bytes_sent(),
            ratio(&coarse),
            coarse_diff,
            [&paper, &auto, &fine, &coarse].iter().all(|r| r.outcome.converged)
        );
    }
}
