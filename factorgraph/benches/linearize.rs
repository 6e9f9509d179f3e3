//! The work over a graph's factors that every iteration repeats: the lookup of each factor's
//! variables in `Values`, linearising every factor (afresh, and into the last linearisation's
//! storage as an optimiser does, and with the error from the same evaluation) and evaluating the
//! error at a trial point; on 2D point chains
//! with loop closures of 10k and 100k variables. Run: `cargo bench -p factorgraph --bench
//! linearize`.
#![allow(clippy::expect_used, missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use factorgraph::testing::fixtures::point_chain;
use factorgraph::{Key, Values};
use nalgebra::Vector2;
use std::collections::BTreeSet;
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("factor_work");
    for n in [10_000usize, 100_000] {
        let (graph, values) = point_chain(n, 1);
        let fixed = BTreeSet::new();
        let keys: Vec<Key> = graph.factors().iter().flat_map(|f| f.keys().to_vec()).collect();
        group.bench_with_input(BenchmarkId::new("lookup", n), &n, |b, _| {
            b.iter(|| {
                let values: &Values = black_box(&values);
                keys.iter().map(|&k| values.get::<Vector2<f64>>(k).expect("point").x).sum::<f64>()
            })
        });
        group.bench_with_input(BenchmarkId::new("linearize", n), &n, |b, _| {
            b.iter(|| graph.linearize(black_box(&values), &fixed).expect("linearize"))
        });
        // As an optimiser relinearises: into the storage of the last linearisation.
        let mut linear = graph.linearize(&values, &fixed).expect("linearize");
        group.bench_with_input(BenchmarkId::new("relinearize", n), &n, |b, _| {
            b.iter(|| graph.linearize_into(black_box(&values), &fixed, &mut linear).expect("linearize"))
        });
        // As an optimiser linearises the point it tries: the error from the same evaluation.
        group.bench_with_input(BenchmarkId::new("relinearize_with_error", n), &n, |b, _| {
            b.iter(|| {
                graph.linearize_with_error_into(black_box(&values), &fixed, &mut linear).expect("linearize")
            })
        });
        group.bench_with_input(BenchmarkId::new("error", n), &n, |b, _| {
            b.iter(|| graph.error(black_box(&values)).expect("error"))
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
