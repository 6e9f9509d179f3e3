//! The two linear back ends of Levenberg-Marquardt on the centralized graph of a simulated city:
//! sequential elimination with dense QR per variable (the path that takes hard rows, as direct
//! elimination of constraints needs) against the sparse Cholesky of the normal equations. Both
//! start from the same values with the same settings; prints each one's optimiser seconds
//! (median of 3, alternated), iterations and final error, and the ratio QR / Cholesky.
//! Run: `cargo run --release -p tests --example linear_solvers -- 8 1500 1200 3` (robots, steps,
//! landmarks, seed).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use factorgraph::LinearSolverKind;
use slam2d::{CentralizedOptions, ScenarioKind, SimParams, simulate, solve_centralized};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let num = |i: usize, default: usize| args.get(i).and_then(|a| a.parse().ok()).unwrap_or(default);
    let (robots, steps, landmarks, seed) = (num(1, 4), num(2, 500), num(3, 200), num(4, 1));
    let params = SimParams { robots, steps, landmarks, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, seed as u64).expect("simulate");
    let kinds = [
        ("sparse Cholesky", LinearSolverKind::SparseCholesky),
        ("QR elimination", LinearSolverKind::Elimination),
    ];
    let mut seconds = [Vec::new(), Vec::new()];
    let mut last = Vec::new();
    for _ in 0..3 {
        last.clear();
        for (i, (_, kind)) in kinds.iter().enumerate() {
            let mut options = CentralizedOptions::default();
            options.lm.linear_solver = *kind;
            let s = solve_centralized(&scenario, &options).expect("solve");
            seconds[i].push(s.optimize_seconds);
            last.push((s.report.iterations.len(), s.report.final_error));
        }
    }
    println!("city {robots} x {steps}, {landmarks} landmarks, seed {seed}");
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let medians: Vec<f64> = seconds.iter_mut().map(median).collect();
    for (i, (name, _)) in kinds.iter().enumerate() {
        println!(
            "{name:<16} {:>8.3} s  {:>3} iterations  final error {:.9}",
            medians[i], last[i].0, last[i].1
        );
    }
    println!("QR / Cholesky    {:>8.2}", medians[1] / medians[0]);
}
