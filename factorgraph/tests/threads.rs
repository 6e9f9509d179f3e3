//! The thread count changes no bit of a linearisation, an error or a solve.
#![allow(clippy::unwrap_used, missing_docs)]

use factorgraph::testing::fixtures::point_chain;
use factorgraph::{LevenbergMarquardt, LinearSolverKind, LmParams, set_threads, threads};
use std::collections::BTreeSet;

/// Every number of a linearisation, as bits.
fn bits(graph: &factorgraph::GaussianFactorGraph) -> Vec<u64> {
    graph
        .factors()
        .iter()
        .flat_map(|f| {
            let a = f.matrix();
            let entries: Vec<u64> =
                (0..a.ncols()).flat_map(|c| (0..a.nrows()).map(move |r| a[(r, c)].to_bits())).collect();
            entries.into_iter().chain(f.rhs().iter().map(|b| b.to_bits()))
        })
        .collect()
}

/// A chain of 5,000 points (many chunks of factors), one thread against two: the same
/// linearisation (with and without a fixed key, which drops a factor), the same error (also
/// from a linearisation that computes it), the same Levenberg-Marquardt iterates with either
/// linear back end.
#[test]
fn the_thread_count_changes_no_bit() {
    let (graph, values) = point_chain(5_000, 3);
    let fixed: BTreeSet<_> = [*graph.keys().first().unwrap()].into();
    let mut runs = Vec::new();
    for count in [1, 2, 1] {
        set_threads(count).unwrap();
        assert_eq!(threads(), count);
        let free = graph.linearize(&values, &BTreeSet::new()).unwrap();
        let held = graph.linearize(&values, &fixed).unwrap();
        let error = graph.error(&values).unwrap().to_bits();
        // Linearising with the error (as the optimisers linearise the point they try), into
        // storage of another shape: the bits of both passes it replaces, the factor on the fixed
        // key counted in the error alone.
        for (keys, alone) in [(BTreeSet::new(), &free), (fixed.clone(), &held)] {
            let mut linear = graph.linearize(&values, &fixed).unwrap();
            let with = graph.linearize_with_error_into(&values, &keys, &mut linear).unwrap();
            assert_eq!(with.to_bits(), error, "{count} threads");
            assert_eq!(bits(&linear), bits(alone), "{count} threads");
        }
        let solves: Vec<Vec<u64>> = [LinearSolverKind::SparseCholesky, LinearSolverKind::Elimination]
            .into_iter()
            .map(|kind| {
                let lm = LevenbergMarquardt::new(LmParams::default().with_linear_solver(kind));
                let report = lm.optimize_with_fixed(&graph, values.clone(), &fixed).unwrap();
                let moved = values.local(&report.values).unwrap();
                let mut out = vec![report.final_error().to_bits()];
                for k in graph.keys() {
                    out.extend(moved.get(k).unwrap().iter().map(|v| v.to_bits()));
                }
                out
            })
            .collect();
        runs.push((bits(&free), free.len(), bits(&held), held.len(), error, solves));
    }
    // Two threads set, but the work kept on the calling thread (as a job among side-by-side
    // jobs runs): the same bits again.
    set_threads(2).unwrap();
    let alone = factorgraph::on_this_thread(|| bits(&graph.linearize(&values, &fixed).unwrap()));
    set_threads(1).unwrap();
    assert_eq!(alone, runs[0].2, "on this thread against one thread");
    assert!(runs[0].1 > 1, "the graph spans several chunks");
    assert_eq!(runs[0].3, runs[0].1 - 1, "the factor on the fixed key alone is dropped");
    assert_eq!(runs[0], runs[1], "one thread against two");
    assert_eq!(runs[1], runs[2], "two threads against one again");
}
