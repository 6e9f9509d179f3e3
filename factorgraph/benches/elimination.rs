//! One linearise + solve of a 2D point chain with loop closures (1k, 10k, 100k variables), for
//! each linear back end, and the elimination with its plan made once (as LM keeps it); and the
//! sparse Cholesky's first load of a structure (its symbolic factorisation) against a reload,
//! on the chain and on a merge of contributed maps (dense factors over tens of landmarks); and
//! the partial elimination of a trajectory segment (its poses out, its two ends and its
//! landmarks left) with QR and with Cholesky fronts; and the covariance of the dense factor of a
//! merge (the joint marginal of its landmarks and base frames).
//! Run: `cargo bench -p factorgraph --bench elimination`.
#![allow(clippy::expect_used, missing_docs)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use factorgraph::sparse::SparseNormalEquations;
use factorgraph::testing::fixtures::point_chain;
use factorgraph::{
    EliminationPlan, FrontFactorization, GaussianFactorGraph, JacobianFactor, Key, Ordering,
    eliminate_sequential,
};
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

    let mut group = c.benchmark_group("sparse_symbolic");
    let (graph, values) = point_chain(10_000, 1);
    let chain = graph.linearize(&values, &BTreeSet::new()).expect("linearize");
    for (name, linear) in [
        ("chain_10k", chain),
        ("merge_16_maps", merge_like(16, 40, 2_000)),
        ("landmarks_20k", landmark_slam_like(20_000, 2_000, 10)),
    ] {
        group.bench_function(BenchmarkId::new("first_load", name), |b| {
            b.iter(|| SparseNormalEquations::new().load(black_box(&linear)).expect("load"))
        });
        let mut sparse = SparseNormalEquations::new();
        sparse.load(&linear).expect("load");
        group.bench_function(BenchmarkId::new("reload", name), |b| {
            b.iter(|| sparse.load(black_box(&linear)).expect("load"))
        });
    }
    group.finish();

    // A segment of a robot's sparse map: 150 poses seeing 40 landmarks, every pose but the two
    // ends eliminated (as `slam2d` condenses it), the plan made once.
    let mut group = c.benchmark_group("segment_condensation");
    let segment = landmark_slam_like(150, 40, 4);
    let inner: Vec<Key> = (1..149).map(|i| Key::symbol('x', i)).collect();
    for (name, factorization) in [("qr", FrontFactorization::Qr), ("cholesky", FrontFactorization::Cholesky)]
    {
        let mut plan =
            EliminationPlan::partial(&segment, &inner).expect("plan").with_factorization(factorization);
        group.bench_function(name, |b| {
            b.iter(|| plan.eliminate_partial(black_box(&segment)).expect("eliminate"))
        });
    }
    group.finish();
}

/// A fixed pseudo-random sequence (xorshift) in [-0.5, 0.5) from `seed`.
fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut state = seed;
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

/// The joint covariance of a merge's dense factor: 4 base frames and 300 landmarks, 612
/// columns.
fn covariance(c: &mut Criterion) {
    faer::set_global_parallelism(faer::Par::Seq);
    let graph = merge_like(4, 12, 300);
    let mut keys: Vec<Key> = graph.dims().expect("dims").into_keys().collect();
    keys.sort();
    let dense = graph.to_dense_factor(&keys).expect("dense");
    c.benchmark_group("dense_covariance")
        .bench_function("612_columns", |b| b.iter(|| black_box(&dense).covariance()));
}

/// The shape of a merge of sparse contributed maps: `robots` base frames (3 columns) and
/// `landmarks` points (2 columns); each robot contributes `factors` dense factors, each over its
/// base frame and 20 landmarks of a stretch of the map (43 columns, as many rows), the
/// stretches of neighbouring factors and robots overlapping. Entries are a fixed pseudo-random
/// sequence.
fn merge_like(robots: usize, factors: usize, landmarks: usize) -> GaussianFactorGraph {
    let mut next = uniform(0x2545_f491_4f6c_dd1d);
    let mut graph = GaussianFactorGraph::new();
    for r in 0..robots {
        for f in 0..factors {
            let first = (r * landmarks / robots + f * 15) % (landmarks - 20);
            let mut keys: Vec<(Key, usize)> = vec![(Key::symbol('t', r as u64), 3)];
            keys.extend((first..first + 20).map(|j| (Key::symbol('l', j as u64), 2)));
            let cols: usize = keys.iter().map(|k| k.1).sum();
            let a = faer::Mat::from_fn(cols, cols, |i, j| {
                if i <= j { next() + if i == j { 2.0 } else { 0.0 } } else { 0.0 }
            });
            let b = (0..cols).map(|_| next()).collect();
            graph.add(JacobianFactor::from_matrix(&keys, a, b, vec![false; cols]).expect("factor"));
        }
    }
    graph
}

/// The shape of one robot's landmark SLAM graph: a chain of `poses` (3 columns, odometry
/// between consecutive ones) that each see `seen` of `landmarks` points (2 columns) along a
/// corridor of the map, a factor of 2 rows per sighting. Entries are a fixed pseudo-random
/// sequence.
fn landmark_slam_like(poses: usize, landmarks: usize, seen: usize) -> GaussianFactorGraph {
    let mut next = uniform(0x9e37_79b9_7f4a_7c15);
    let mut factor = |keys: &[(Key, usize)], rows: usize| {
        let cols: usize = keys.iter().map(|k| k.1).sum();
        let a = faer::Mat::from_fn(rows, cols, |_, _| next());
        let b = (0..rows).map(|_| next()).collect();
        JacobianFactor::from_matrix(keys, a, b, vec![false; rows]).expect("factor")
    };
    let mut graph = GaussianFactorGraph::new();
    for i in 0..poses {
        let x = (Key::symbol('x', i as u64), 3);
        if i > 0 {
            graph.add(factor(&[(Key::symbol('x', i as u64 - 1), 3), x], 3));
        }
        // The corridor wraps around the map a few times, so that landmarks are seen again.
        let near = i * landmarks / (poses / 4).max(1) % landmarks;
        for s in 0..seen {
            let j = (near + s * 7) % landmarks;
            graph.add(factor(&[x, (Key::symbol('l', j as u64), 2)], 2));
        }
    }
    graph
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3)).without_plots();
    targets = bench, covariance
}
criterion_main!(benches);
