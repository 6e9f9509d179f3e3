//! One linearise + solve of a 2D point chain with loop closures (1k, 10k, 100k variables), for
//! each linear back end, and the elimination with its plan made once (as LM keeps it).
//! Run: `cargo bench -p factorgraph --bench elimination`.
#![allow(clippy::expect_used, missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use factorgraph::sparse::SparseNormalEquations;
use factorgraph::testing::fixtures::point_chain;
use factorgraph::{EliminationPlan, Ordering, eliminate_sequential};
use std::collections::BTreeSet;
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    faer::set_global_parallelism(faer::Par::Seq);
    let mut group = c.benchmark_group("linearize_solve");
    for n in [1_000usize, 10_000, 100_000] {
        let (graph, values) = point_chain(n, 1);
        let fixed = BTreeSet::new();
        let linear = graph.linearize(&values, &fixed).expect("linearize");
        let ordering = Ordering::amd(&linear).expect("ordering");
        group.bench_with_input(BenchmarkId::new("elimination", n), &n, |b, _| {
            b.iter(|| {
                let lin = graph.linearize(black_box(&values), &fixed).expect("linearize");
                eliminate_sequential(&lin, &ordering).expect("eliminate").back_substitute().expect("solve")
            })
        });
        let mut plan = EliminationPlan::new(&linear, &ordering).expect("plan");
        group.bench_with_input(BenchmarkId::new("elimination_planned", n), &n, |b, _| {
            b.iter(|| {
                let lin = graph.linearize(black_box(&values), &fixed).expect("linearize");
                plan.eliminate(&lin, 0.0).expect("eliminate").back_substitute().expect("solve")
            })
        });
        let mut sparse = SparseNormalEquations::new();
        sparse.load(&linear).expect("load");
        group.bench_with_input(BenchmarkId::new("sparse_cholesky", n), &n, |b, _| {
            b.iter(|| {
                let lin = graph.linearize(black_box(&values), &fixed).expect("linearize");
                sparse.load(&lin).expect("load");
                sparse.solve(0.0).expect("solve")
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3)).without_plots();
    targets = bench
}
criterion_main!(benches);
