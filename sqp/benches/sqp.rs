//! One QP solve and a full SQP solve on Fig. 3c-shaped merges with 10, 100 and 1000 constraint
//! blocks, direct elimination against Clarabel. Run: `cargo bench -p sqp --bench sqp`.
#![allow(clippy::expect_used, missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use sqp::fixtures::merge_problem;
use sqp::{QpBackend, QpProblem, Sqp, SqpParams};
use std::hint::black_box;
use std::time::Duration;

fn first_qp(problem: &sqp::ConstrainedFactorGraph, values: &factorgraph::Values) -> QpProblem {
    let report = Sqp::new(SqpParams { max_iterations: 1, ..SqpParams::default() })
        .with_trace()
        .optimize(problem, values.clone())
        .expect("sqp");
    report.qp_trace.into_iter().next().expect("a QP").0
}

fn bench(c: &mut Criterion) {
    faer::set_global_parallelism(faer::Par::Seq);
    // (robots, landmarks, per robot): constraint blocks = robots x per robot.
    let sizes = [(2usize, 8usize, 5usize), (4, 40, 25), (20, 300, 50)];
    let mut qp_group = c.benchmark_group("qp_solve");
    for &(robots, landmarks, per) in &sizes {
        let (problem, values, _) = merge_problem(7, robots, landmarks, per);
        let qp = first_qp(&problem, &values);
        let blocks = robots * per;
        for backend in [QpBackend::DirectElimination, QpBackend::Clarabel] {
            qp_group.bench_with_input(BenchmarkId::new(format!("{backend:?}"), blocks), &blocks, |b, _| {
                b.iter(|| backend.solver().solve(black_box(&qp)).expect("qp"))
            });
        }
    }
    qp_group.finish();
    let mut sqp_group = c.benchmark_group("sqp_solve");
    for &(robots, landmarks, per) in &sizes {
        let (problem, values, _) = merge_problem(7, robots, landmarks, per);
        let blocks = robots * per;
        for backend in [QpBackend::DirectElimination, QpBackend::Clarabel] {
            let sqp = Sqp::new(SqpParams::default().with_backend(backend));
            sqp_group.bench_with_input(BenchmarkId::new(format!("{backend:?}"), blocks), &blocks, |b, _| {
                b.iter(|| sqp.optimize(&problem, black_box(values.clone())).expect("sqp"))
            });
        }
    }
    sqp_group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2)).without_plots();
    targets = bench
}
criterion_main!(benches);
