//! Bytes over a whole asynchronous run against the naive approach's, and accuracy, of held
//! segments with relinearisation at three rotation thresholds (1, 1.5 and 2 mrad of change of a
//! segment's shape; 5 cm of translation), on five seeds of `city` 4 robots x 500 steps
//! (200 landmarks), with the paper's method for the accuracy it reaches. Accuracy is robot 0's
//! final map's largest landmark difference from the centralized solution (raw, in the anchor's
//! frame). The robots merge once, at the end: without feedback rounds the merges do not change
//! what is sent.
//!
//! Run: `cargo run --release -p tests --example thresholds` (about 10 minutes).
//!
//! `-- --long`: looser thresholds on `city` 2 robots x 2000 steps (500 landmarks, seed 1), two
//! segments held back, warm starts, against the paper's distance (the offline distributed solve,
//! whose map the paper's asynchronous run ends with); about 3 minutes.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use slam2d::agent::{AsyncOptions, AsyncRun, run_scenario};
use slam2d::distributed::{DistributedOptions, Keyframes, Relinearise, solve_distributed};
use slam2d::score::raw_difference;
use slam2d::{ScenarioKind, SimParams, simulate, solve_centralized};

fn main() {
    if std::env::args().any(|a| a == "--long") {
        return long();
    }
    let rotations = [0.001, 0.0015, 0.002];
    print!("{:<6} {:>15}", "seed", "paper diff");
    for r in rotations {
        print!(" | {:>17} {:>17}", format!("held 1, {} mrad", r * 1e3), format!("held 2, {} mrad", r * 1e3));
    }
    println!();
    let params =
        SimParams { robots: 4, steps: 500, landmarks: 200, ..SimParams::for_kind(ScenarioKind::City) };
    for seed in 1..=5 {
        let scenario = simulate(ScenarioKind::City, &params, seed).expect("simulate");
        let central = solve_centralized(&scenario, &tests::tight_centralized()).expect("centralized");
        let run = |relinearise: Option<Relinearise>, held: usize| {
            let mut o = AsyncOptions { merge_every: u64::MAX, ..AsyncOptions::default() };
            if relinearise.is_some() {
                o.local.partition.keyframes = Keyframes::Auto;
            }
            o.local.relinearise = relinearise;
            o.local.held_segments = held;
            run_scenario(&scenario, &o, |_, _| {}).expect("run")
        };
        let diff = |r: &AsyncRun| {
            raw_difference(&r.finals[0].as_ref().expect("map").map.landmarks, &central.map.landmarks).0
        };
        print!("{seed:<6} {:>15.1e}", diff(&run(None, 0)));
        for rotation in rotations {
            print!(" |");
            for held in [1, 2] {
                let r = run(Some(Relinearise { rotation, ..Relinearise::default() }), held);
                assert!(r.outcome.converged && r.disagreement == 0.0);
                print!(" {:>8.3} ({:.1e})", r.bytes_sent() as f64 / r.naive_bytes as f64, diff(&r));
            }
        }
        println!();
    }
}

fn long() {
    let params =
        SimParams { robots: 2, steps: 2000, landmarks: 500, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 1).expect("simulate");
    let central = solve_centralized(&scenario, &tests::tight_centralized()).expect("centralized");
    let mut paper = DistributedOptions::default();
    paper.local.partition.keyframes = Keyframes::Auto;
    let paper = solve_distributed(&scenario, &paper).expect("distributed");
    let paper = raw_difference(&paper.merged.map.landmarks, &central.map.landmarks).0;
    println!("city 2x2000, held 2: the paper's map ends {paper:.1e} m from the centralized one");
    for (translation, rotation) in [(0.05, 0.0015), (0.05, 0.003), (0.05, 0.006), (0.1, 0.006), (0.2, 0.012)]
    {
        let mut o = AsyncOptions { merge_every: u64::MAX, ..AsyncOptions::default() };
        o.local.partition.keyframes = Keyframes::Auto;
        o.local.relinearise = Some(Relinearise { translation, rotation });
        o.local.held_segments = 2;
        o.local.warm_start = true;
        let r = run_scenario(&scenario, &o, |_, _| {}).expect("run");
        assert!(r.outcome.converged && r.disagreement == 0.0);
        let diff =
            raw_difference(&r.finals[0].as_ref().expect("map").map.landmarks, &central.map.landmarks).0;
        println!(
            "{:>4} cm, {:>4} mrad: {:.3} of the naive bytes, {diff:.1e} m ({:.1} times the paper's)",
            translation * 100.0,
            rotation * 1e3,
            r.bytes_sent() as f64 / r.naive_bytes as f64,
            diff / paper
        );
    }
}
