//! Whole asynchronous runs with the defaults on a complete network, against the same with the
//! information in double precision (`--information double`): bytes sent against the naive
//! approach, feedback settle ticks, and every robot's final map against the centralized optimum
//! polished to a step below 1e-10.
//!
//! ```sh
//! cargo run --release -p tests --example async_runs               # city 4 x 500 and 8 x 1000, seed 1
//! cargo run --release -p tests --example async_runs -- 3 4        # other seeds
//! ```
//! About two minutes a seed.
#![allow(clippy::expect_used, missing_docs)]

use cfgslam_cli::team::{AsyncOptions, run_scenario};
use slam2d::score::raw_difference;
use slam2d::{ScenarioKind, SimParams, simulate, solve_centralized};

fn main() {
    let seeds: Vec<u64> = std::env::args().skip(1).map(|a| a.parse().expect("a seed")).collect();
    let seeds = if seeds.is_empty() { vec![1] } else { seeds };
    println!(
        "| city | seed | information | bytes sent | naive bytes | x naive | settle ticks | from the optimum | run |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (robots, steps, landmarks) in [(4, 500, 200), (8, 1000, 1000)] {
        for &seed in &seeds {
            let params = SimParams { robots, steps, landmarks, ..SimParams::for_kind(ScenarioKind::City) };
            let scenario = simulate(ScenarioKind::City, &params, seed).expect("simulated city");
            let optimum =
                solve_centralized(&scenario, &tests::tight_centralized()).expect("centralized solve");
            for single in [true, false] {
                let mut options = AsyncOptions::default();
                options.local.single_precision = single;
                let started = std::time::Instant::now();
                let run = run_scenario(&scenario, &options, |_, _| {}).expect("asynchronous run");
                let seconds = started.elapsed().as_secs_f64();
                let worst = run
                    .finals
                    .iter()
                    .map(|f| {
                        raw_difference(
                            &f.as_ref().expect("a final map").map.landmarks,
                            &optimum.map.landmarks,
                        )
                        .0
                    })
                    .fold(0.0, f64::max);
                println!(
                    "| {robots} x {steps}, {landmarks} | {seed} | {} | {} | {} | {:.3} | {}{} | {worst:.1e} m | {seconds:.1} s |",
                    if single { "single (default)" } else { "double" },
                    run.bytes_sent(),
                    run.naive_bytes,
                    run.bytes_sent() as f64 / run.naive_bytes as f64,
                    run.outcome.settle_ticks,
                    if run.outcome.converged { "" } else { " (not settled)" },
                );
            }
        }
    }
}
