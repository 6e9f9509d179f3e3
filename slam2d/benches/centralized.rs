//! Centralized solves on simulated `city` at two sizes (and LM's two linear back ends on the
//! larger), and the distributed method's costs:
//! condensation against trajectory length (fixed landmarks), a new version's condensation
//! started cold or from the previous version's optimum, one merge against robots, and a late
//! merge of a mission by substitution, cold or started from the merge before.
//! Run: `cargo bench -p slam2d --bench centralized`.
#![allow(clippy::expect_used, missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use factorgraph::LinearSolverKind;
use slam2d::distributed::{
    Keyframes, LocalOptions, MergeMethod, MergeOptions, condense, condense_after, merge, merge_after,
};
use slam2d::{CentralizedOptions, ScenarioKind, SimParams, simulate, solve_centralized};
use std::time::Duration;

fn city(robots: usize, steps: usize, landmarks: usize) -> slam2d::Scenario {
    let p = SimParams { robots, steps, landmarks, ..SimParams::for_kind(ScenarioKind::City) };
    simulate(ScenarioKind::City, &p, 1).expect("simulate")
}

fn bench(c: &mut Criterion) {
    faer::set_global_parallelism(faer::Par::Seq);
    let mut g = c.benchmark_group("centralized_city");
    for (robots, steps, landmarks) in [(2usize, 250usize, 100usize), (4, 500, 200)] {
        let scenario = city(robots, steps, landmarks);
        g.bench_with_input(BenchmarkId::from_parameter(format!("{robots}x{steps}")), &(), |b, _| {
            b.iter(|| solve_centralized(&scenario, &CentralizedOptions::default()).expect("solve"))
        });
    }
    g.finish();
    // The QR elimination path (the one that takes hard rows) against the sparse Cholesky.
    let mut g = c.benchmark_group("lm_linear_solver_city_4x500");
    let scenario = city(4, 500, 200);
    for (name, kind) in [
        ("sparse_cholesky", LinearSolverKind::SparseCholesky),
        ("qr_elimination", LinearSolverKind::Elimination),
    ] {
        let mut options = CentralizedOptions::default();
        options.lm.linear_solver = kind;
        g.bench_function(name, |b| b.iter(|| solve_centralized(&scenario, &options).expect("solve")));
    }
    g.finish();
    let mut g = c.benchmark_group("condense_vs_poses");
    for steps in [125usize, 250, 500, 1000] {
        let scenario = city(1, steps, 60);
        g.bench_with_input(BenchmarkId::from_parameter(steps), &(), |b, _| {
            b.iter(|| condense(&scenario.robots[0], 1, &LocalOptions::default()).expect("condense"))
        });
    }
    g.finish();
    // A new version 10 poses after the last, as an asynchronous run makes them.
    let mut g = c.benchmark_group("new_version_cold_vs_warm");
    for steps in [500usize, 2000] {
        let scenario = city(1, steps, 200);
        let robot = &scenario.robots[0];
        let cold = LocalOptions {
            partition: slam2d::distributed::Partition { keyframes: Keyframes::Auto, ..Default::default() },
            ..LocalOptions::default()
        };
        let previous = condense(&robot.first_poses(steps - 10), 1, &cold).expect("condense");
        let warm = LocalOptions { warm_start: true, ..cold.clone() };
        for (name, options) in [("cold", &cold), ("warm", &warm)] {
            g.bench_with_input(BenchmarkId::new(name, steps), &(), |b, _| {
                b.iter(|| condense_after(robot, 2, options, Some(&previous)).expect("condense"))
            });
        }
    }
    g.finish();
    let mut g = c.benchmark_group("merge_vs_robots");
    for robots in [2usize, 4, 8] {
        let scenario = city(robots, 150, 60);
        let maps: Vec<_> = scenario
            .robots
            .iter()
            .map(|r| condense(r, 1, &LocalOptions::default()).expect("condense").map)
            .collect();
        let options = MergeOptions { covariance_limit: 0, ..MergeOptions::default() };
        g.bench_with_input(BenchmarkId::from_parameter(robots), &(), |b, _| {
            b.iter(|| merge(&maps, None, &options).expect("merge"))
        });
    }
    g.finish();
    // Sparse maps of a city 4 x 1000 at step 900, then one robot's next version at step 1000
    // with the others' unchanged: what a robot merges late in a mission.
    let mut g = c.benchmark_group("mission_merge_city_4x1000");
    let scenario = city(4, 1000, 300);
    let local = LocalOptions {
        partition: slam2d::distributed::Partition { keyframes: Keyframes::Auto, ..Default::default() },
        ..LocalOptions::default()
    };
    let at = |robot: &slam2d::RobotFile, steps| {
        condense(&robot.first_poses(steps), 1, &local).expect("condense").map
    };
    let before: Vec<_> = scenario.robots.iter().map(|r| at(r, 900)).collect();
    let mut after = before.clone();
    after[0] = at(&scenario.robots[0], 1000);
    let options = MergeOptions {
        method: MergeMethod::Substitution { polish_step_tol: 0.0 },
        covariance_limit: 0,
        ..MergeOptions::default()
    };
    let previous = merge(&before, None, &options).expect("merge");
    g.bench_function("cold", |b| b.iter(|| merge(&after, None, &options).expect("merge")));
    g.bench_function("after_the_last", |b| {
        b.iter(|| merge_after(&after, None, &options, &previous).expect("merge"))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2)).without_plots();
    targets = bench
}
criterion_main!(benches);
