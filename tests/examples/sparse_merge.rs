//! The merge over sparse contributed maps against the centralized solve of the same data:
//! city R x K with M landmarks, keyframes every N poses. Prints the slowest condensation, the
//! merge by SQP (direct elimination, with `--sqp`) and by substitution (LM on base frames,
//! landmarks and keyframes), the centralized solve, and how far the maps are apart.
//! Run: `cargo run --release -p tests --example sparse_merge -- 16 2000 2000 50 [--sqp]`.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use slam2d::distributed::{Keyframes, LocalOptions, MergeOptions, condense, merge, merge_by_substitution};
use slam2d::score::raw_difference;
use slam2d::{CentralizedOptions, ScenarioKind, SimParams, simulate, solve_centralized};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let num = |i: usize, default: usize| args.get(i).and_then(|a| a.parse().ok()).unwrap_or(default);
    let (robots, steps, landmarks, every) = (num(1, 8), num(2, 1000), num(3, 1000), num(4, 50));
    let with_sqp = args.iter().any(|a| a == "--sqp");
    let params = SimParams { robots, steps, landmarks, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 1).expect("simulate");
    let mut local = LocalOptions::default();
    local.partition.keyframes = Keyframes::Every(every);
    let mut slowest = 0.0f64;
    let mut maps = Vec::new();
    for r in &scenario.robots {
        let t = Instant::now();
        maps.push(condense(r, 1, &local).expect("condense").map);
        slowest = slowest.max(t.elapsed().as_secs_f64());
    }
    let floats: usize = maps.iter().map(|m| m.floats()).sum();
    println!(
        "city {robots}x{steps}, {landmarks} landmarks, keyframes every {every}: maps {floats} floats, raw {}; slowest condensation {slowest:.1} s",
        scenario.raw_floats()
    );
    let options = MergeOptions { covariance_limit: 0, ..MergeOptions::default() };
    let t = Instant::now();
    let sub = merge_by_substitution(&maps, scenario.shared.as_ref(), &options, 0.0).expect("substitution");
    let sub_s = t.elapsed().as_secs_f64();
    println!("merge by substitution: {sub_s:.1} s (with the slowest condensation {:.1} s)", sub_s + slowest);
    let timed_sqp = |label: &str, options: &MergeOptions| {
        let t = Instant::now();
        let m = merge(&maps, scenario.shared.as_ref(), options).expect("merge");
        println!(
            "merge by {label}: {:.1} s, {} iterations; differs from substitution by {:.1e} m",
            t.elapsed().as_secs_f64(),
            m.report.iterations(),
            raw_difference(&m.map.landmarks, &sub.map.landmarks).0
        );
    };
    if with_sqp {
        timed_sqp("SQP", &options);
    }
    let mut explicit = options.clone();
    explicit.sqp.backend = sqp::QpBackend::ExplicitSubstitution;
    timed_sqp("SQP with explicit substitution", &explicit);
    let t = Instant::now();
    let central = solve_centralized(&scenario, &CentralizedOptions::default()).expect("centralized");
    let central_s = t.elapsed().as_secs_f64();
    println!(
        "centralized: {central_s:.1} s ({} LM iterations); distributed (substitution) / centralized time {:.2}; maps differ by {:.1e} m",
        central.report.iterations.len(),
        (sub_s + slowest) / central_s,
        raw_difference(&sub.map.landmarks, &central.map.landmarks).0
    );
}
