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
//! `-- --long`: looser thresholds on `city` 2 robots x 2000 steps (500 landmarks, seed 1), two and
//! three segments held back, warm starts, up to never relinearising a segment once sent, with the
//! paper's map (the offline distributed solve, which the paper's asynchronous run ends with) for
//! reference; about 10 minutes. Each final map is compared with the centralized one raw, and
//! after the best rigid motion between them is taken out (its largest difference, "shape", and
//! that motion's rotation, "turn"), and with the truth (RMSE after alignment). The raw difference
//! is almost all turn: a rotation of the whole map about the anchor's first pose, the direction
//! the data determine least (the centralized map itself is turned by 3 mrad from the truth).
//!
//! "Retries" counts the condensations whose first start reached an optimum the previous fit did
//! not admit (`Condensation::retried`), so that the other start was solved too.
//!
//! `-- --run ROBOTS STEPS LANDMARKS HELD [never]`: one such run of `city` (seed 1) at the default
//! thresholds, or never relinearising, with the paper's map; e.g. `-- --run 2 8000 2000 8 never`
//! (about 20 minutes).
//! The centralized optimum is the better of the solves from dead reckoning and from the
//! incremental estimate (`tests::reference_centralized`).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cfgslam_cli::team::{AsyncOptions, AsyncRun, run_scenario};
use slam2d::distributed::{DistributedOptions, Keyframes, Relinearise, solve_distributed};
use slam2d::score::{aligned_error, raw_difference};
use slam2d::{Point2, ScenarioKind, SimParams, simulate, solve_centralized};
use std::collections::BTreeMap;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--long") {
        return long();
    }
    if args.iter().any(|a| a == "--run") {
        return single(&args);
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
            let mut o = AsyncOptions { merge_every: u64::MAX, ..AsyncOptions::paper() };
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

/// How a final map compares with the centralized one, and with the truth.
struct Comparison {
    /// Largest landmark difference from centralized, raw (in the anchor's frame).
    raw: f64,
    /// Largest difference once the best rigid motion between the two maps is taken out.
    shape: f64,
    /// The rotation of that motion (rad): how differently the map sits about the anchor.
    turn: f64,
    /// RMSE to the truth after alignment.
    accuracy: f64,
}

fn compare(
    map: &BTreeMap<u64, Point2>,
    central: &BTreeMap<u64, Point2>,
    truth: &BTreeMap<u64, Point2>,
) -> Comparison {
    let aligned = aligned_error(map, central).expect("common landmarks");
    Comparison {
        raw: raw_difference(map, central).0,
        shape: aligned.max,
        turn: aligned.alignment.theta,
        accuracy: aligned_error(map, truth).expect("common landmarks").rmse,
    }
}

fn long() {
    let thresholds = [
        Relinearise::default(),
        Relinearise { translation: 0.1, rotation: 0.006 },
        Relinearise { translation: 0.2, rotation: 0.012 },
        Relinearise::never(),
    ];
    sweep((2, 2000, 500), &[2, 3], &thresholds, true);
}

/// `-- --run ROBOTS STEPS LANDMARKS HELD [never]`.
fn single(args: &[String]) {
    let numbers: Vec<usize> = args
        .iter()
        .filter(|a| !a.starts_with("--") && *a != "never")
        .map(|a| a.parse().expect("a number"))
        .collect();
    let [robots, steps, landmarks, held] = numbers[..] else {
        eprintln!("--run expects ROBOTS STEPS LANDMARKS HELD [never], e.g. --run 2 8000 2000 8 never");
        std::process::exit(2);
    };
    let r = if args.iter().any(|a| a == "never") { Relinearise::never() } else { Relinearise::default() };
    sweep((robots, steps, landmarks), &[held], &[r], true);
}

/// Asynchronous runs of `city` (seed 1, warm starts, merges at the end) for every number of held
/// segments and thresholds, each final map compared with the centralized optimum and the truth;
/// with `paper`, the paper's offline map too.
fn sweep(
    (robots, steps, landmarks): (usize, usize, usize),
    helds: &[usize],
    thresholds: &[Relinearise],
    paper: bool,
) {
    let params = SimParams { robots, steps, landmarks, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 1).expect("simulate");
    let central = tests::reference_centralized(&scenario).expect("centralized");
    let truth = scenario.truth_landmarks.clone().expect("simulated");
    // The truth in the anchor's frame: how well the centralized map itself sits about the anchor.
    let anchor = &scenario.robots[0];
    let fix = scenario.truth_poses[&anchor.name][&anchor.fix].inverse();
    let local_truth: BTreeMap<u64, Point2> = truth.iter().map(|(j, p)| (*j, fix.transform_from(p))).collect();
    let sits = aligned_error(&central.map.landmarks, &local_truth).expect("common landmarks");
    println!(
        "city {robots}x{steps}: the centralized map is {:.4} m RMSE from the truth after alignment; in the \
         anchor's frame it is {:.2} m from it at most, turned by {:.2} mrad",
        sits.rmse,
        raw_difference(&central.map.landmarks, &local_truth).0,
        sits.alignment.theta * 1e3
    );
    println!(
        "{:<22} {:>11} {:>7} {:>9} {:>9} {:>10} {:>9}",
        "", "naive bytes", "retries", "raw (m)", "shape (m)", "turn (mrad)", "RMSE (m)"
    );
    let row = |name: &str, bytes: String, retries: String, c: Comparison| {
        println!(
            "{name:<22} {bytes:>11} {retries:>7} {:>9.1e} {:>9.1e} {:>10.2} {:>9.4}",
            c.raw,
            c.shape,
            c.turn * 1e3,
            c.accuracy
        );
    };
    if paper {
        let mut o = DistributedOptions::paper();
        o.local.partition.keyframes = Keyframes::Auto;
        let paper = solve_distributed(&scenario, &o).expect("distributed");
        row(
            "paper (offline)",
            String::new(),
            String::new(),
            compare(&paper.merged.map.landmarks, &central.map.landmarks, &truth),
        );
    }
    for &held in helds {
        for &relinearise in thresholds {
            let mut o = AsyncOptions { merge_every: u64::MAX, ..AsyncOptions::paper() };
            o.local.partition.keyframes = Keyframes::Auto;
            o.local.relinearise = Some(relinearise);
            o.local.held_segments = held;
            o.local.warm_start = true;
            let r = run_scenario(&scenario, &o, |_, _| {}).expect("run");
            assert!(r.outcome.converged && r.disagreement == 0.0);
            let map = &r.finals[0].as_ref().expect("map").map.landmarks;
            let Relinearise { translation, rotation } = relinearise;
            let name = if translation.is_finite() {
                format!("held {held}, {} cm {} mrad", translation * 100.0, rotation * 1e3)
            } else {
                format!("held {held}, never again")
            };
            let bytes = format!("{:.3}", r.bytes_sent() as f64 / r.naive_bytes as f64);
            row(&name, bytes, r.retries.to_string(), compare(map, &central.map.landmarks, &truth));
        }
    }
}
