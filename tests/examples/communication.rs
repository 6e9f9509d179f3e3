//! Bytes sent over a whole asynchronous run (gossip of contributed maps, complete network)
//! against the naive approach (every raw measurement delivered once to every other robot), for
//! the three paper scenarios and `city` at a few sizes, with the largest landmark difference of
//! robot 0's final map from the centralized solution (raw, in the anchor's frame):
//! * the paper's dense contributed maps, each version sent whole;
//! * sparse maps (keyframes chosen automatically), sent as deltas where smaller;
//! * sparse maps with relinearisation at the default thresholds (5 cm / 1.5 mrad of change of a
//!   segment's shape), sent as deltas;
//! * the same, holding back the open segment (`held 1`), and the last complete one too
//!   (`held 2`).
//!
//! Then, per variant, how many versions of each robot's map the others received on average
//! (the paper's: one every 10 steps).
//!
//! Run: `cargo run --release -p tests --example communication` (about 10 minutes).
//!
//! `-- --long` runs longer `city` runs instead, 4 robots x 1000 steps and 2 robots x 2000 steps
//! (about 30 minutes), with the columns paper, deltas, held 1, held 2, held 3 and held 8. There
//! the robots merge only once, at the end (without feedback rounds the merges do not change what
//! is sent), and condense from their previous optimum (`LocalOptions::warm_start`). `-- --8000`
//! runs city 2 robots x 8000 steps (2000 landmarks) the same way, held 2, 3 and 8 only (about
//! 30 minutes): the paper's dense maps and the maps not held back would take hours there; the
//! distance the paper's method reaches is that of the offline distributed solve, the map its
//! run would end with. `-- --team` runs the large team the same way, city 16 robots x
//! 2000 steps (2000 landmarks), held 3 and 8 (about an hour; the robots' final merges use
//! `QpBackend::ExplicitSubstitution`, which gives the same map to the SQP's tolerance in a
//! quarter of the time).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cfgslam_cli::team::{AsyncOptions, AsyncRun, run_scenario};
use slam2d::distributed::{DistributedOptions, Keyframes, Relinearise, solve_distributed};
use slam2d::score::raw_difference;
use slam2d::{ScenarioKind, SimParams, simulate, solve_centralized};

fn main() {
    let long = std::env::args().any(|a| a == "--long");
    let eight = std::env::args().any(|a| a == "--8000");
    let team = std::env::args().any(|a| a == "--team");
    let head: &[&str] = if team {
        &["held 3", "held 8"]
    } else if eight {
        &["held 2", "held 3", "held 8"]
    } else if long {
        &["paper", "deltas", "held 1", "held 2", "held 3", "held 8"]
    } else {
        &["paper", "auto", "deltas", "held 1", "held 2"]
    };
    print!("{:<20} {:>10}", "scenario", "naive B");
    for h in head {
        print!(" {:>7} {:>7}", h, "diff");
    }
    println!(" {:>5}", "conv");
    let city = |robots, steps, landmarks| SimParams {
        robots,
        steps,
        landmarks,
        ..SimParams::for_kind(ScenarioKind::City)
    };
    let cases = if team {
        vec![("city 16x2000, 2000 lm", ScenarioKind::City, city(16, 2000, 2000))]
    } else if eight {
        vec![("city 2x8000, 2000 lm", ScenarioKind::City, city(2, 8000, 2000))]
    } else if long {
        vec![
            ("city 4x1000, 400 lm", ScenarioKind::City, city(4, 1000, 400)),
            ("city 2x2000, 500 lm", ScenarioKind::City, city(2, 2000, 500)),
        ]
    } else {
        vec![
            ("box", ScenarioKind::Box, SimParams::for_kind(ScenarioKind::Box)),
            ("hallway", ScenarioKind::Hallway, SimParams::for_kind(ScenarioKind::Hallway)),
            ("tracking", ScenarioKind::Tracking, SimParams::for_kind(ScenarioKind::Tracking)),
            ("city 4x250, 100 lm", ScenarioKind::City, city(4, 250, 100)),
            ("city 4x500, 200 lm", ScenarioKind::City, city(4, 500, 200)),
        ]
    };
    for (name, kind, params) in cases {
        let scenario = simulate(kind, &params, 1).expect("simulate");
        // Long runs: dead reckoning can start the centralized solve in the wrong basin.
        let central = if long || eight || team {
            tests::reference_centralized(&scenario).expect("centralized")
        } else {
            solve_centralized(&scenario, &tests::tight_centralized()).expect("centralized")
        };
        if eight || team {
            // The map the paper's run would end with: its maps condensed at the robots' optima.
            let mut paper = DistributedOptions::paper();
            paper.local.partition.keyframes = Keyframes::Auto;
            let paper = solve_distributed(&scenario, &paper).expect("distributed");
            let diff = raw_difference(&paper.merged.map.landmarks, &central.map.landmarks).0;
            println!(
                "{name}: the paper's map (the offline distributed solve) ends {diff:.1e} m from centralized"
            );
        }
        let variant = |keyframes: Keyframes, relinearise: bool, held: usize, deltas: bool| {
            let mut o = AsyncOptions::paper();
            if long || eight || team {
                o.merge_every = u64::MAX;
                o.local.warm_start = true;
            }
            if team {
                o.merge.sqp.backend = sqp::QpBackend::ExplicitSubstitution;
            }
            o.local.partition.keyframes = keyframes;
            o.local.relinearise = relinearise.then(Relinearise::default);
            o.local.held_segments = held;
            if !deltas {
                o.protocol.delta_history = 0;
            }
            run_scenario(&scenario, &o, |_, _| {}).expect("run")
        };
        // (keyframes, relinearise, held segments, deltas) of each column.
        let paper = (Keyframes::None, false, 0, false);
        let held = |h| (Keyframes::Auto, true, h, true);
        let columns = if team {
            vec![held(3), held(8)]
        } else if eight {
            vec![held(2), held(3), held(8)]
        } else if long {
            vec![paper, (Keyframes::Auto, true, 0, true), held(1), held(2), held(3), held(8)]
        } else {
            vec![paper, (Keyframes::Auto, false, 0, true), (Keyframes::Auto, true, 0, true), held(1), held(2)]
        };
        let runs: Vec<AsyncRun> = columns.into_iter().map(|(k, r, h, d)| variant(k, r, h, d)).collect();
        print!("{:<20} {:>10}", name, runs[0].naive_bytes);
        let diff = |r: &AsyncRun| {
            raw_difference(&r.finals[0].as_ref().expect("map").map.landmarks, &central.map.landmarks).0
        };
        for r in &runs {
            print!(" {:>7.3} {:>7.1e}", r.bytes_sent() as f64 / r.naive_bytes as f64, diff(r));
        }
        print!(" {:>5}", runs.iter().all(|r| r.outcome.converged && r.disagreement == 0.0));
        let n = runs[0].robots.len() as f64;
        let versions = |r: &AsyncRun| {
            r.outcome.nodes.iter().map(|(s, _)| s.slots_updated).sum::<u64>() as f64 / (n * (n - 1.0))
        };
        println!(
            "  versions {}",
            runs.iter().map(|r| format!("{:.1}", versions(r))).collect::<Vec<_>>().join(" / ")
        );
    }
}
