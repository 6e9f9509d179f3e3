//! Every supported combination of the distributed solve's options runs, and they agree: the
//! keyframes, the merge method and QP back end, feedback rounds and association rejection
//! compose. Without feedback every combination gives the paper's merged map (the same density,
//! merged to each solver's stop); with feedback every one ends at the centralized optimum.

use slam2d::distributed::{Keyframes, MergeMethod, association_threshold};
use slam2d::score::raw_difference;
use slam2d::{DistributedOptions, ScenarioKind, SimParams, simulate, solve_centralized, solve_distributed};
use sqp::QpBackend;

#[test]
fn every_combination_of_options_runs_and_agrees() {
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 9).unwrap();
    let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let merges = [
        ("sqp direct", MergeMethod::Sqp, QpBackend::DirectElimination),
        ("sqp explicit", MergeMethod::Sqp, QpBackend::ExplicitSubstitution),
        ("sqp clarabel", MergeMethod::Sqp, QpBackend::Clarabel),
        ("substitution", MergeMethod::Substitution { polish_step_tol: 0.0 }, QpBackend::DirectElimination),
    ];
    let mut paper_maps = Vec::new();
    for keyframes in [Keyframes::None, Keyframes::Every(10), Keyframes::Auto] {
        for (name, method, backend) in merges {
            for feedback in [0, 3] {
                for reject in [false, true] {
                    // Clarabel's interior point is the slow cross-check: once per keyframes.
                    if backend == QpBackend::Clarabel && (reject || feedback > 0) {
                        continue;
                    }
                    let mut options = DistributedOptions::paper();
                    options.local.partition.keyframes = keyframes;
                    options.merge.method = method;
                    options.merge.sqp.backend = backend;
                    options.feedback_rounds = feedback;
                    options.merge.reject_associations = reject.then(|| association_threshold(1e-6));
                    let label =
                        format!("keyframes {keyframes}, {name}, feedback {feedback}, reject {reject}");
                    let d = solve_distributed(&scenario, &options).unwrap_or_else(|e| panic!("{label}: {e}"));
                    assert!(d.merged.rejected.is_empty(), "{label}: clean data, nothing to release");
                    let gap = raw_difference(&d.merged.map.landmarks, &central.map.landmarks).0;
                    if feedback > 0 {
                        assert!(gap < 1e-6, "{label}: {gap:e} m from the centralized optimum");
                    } else {
                        paper_maps.push((label, d.merged.map));
                    }
                }
            }
        }
    }
    // The paper's map, whichever keyframes and merge: to the SQP merge's default stop (its step
    // tolerance leaves 1e-9 to 1e-7 m on box).
    let (first, reference) = &paper_maps[0];
    for (label, map) in &paper_maps[1..] {
        let d = raw_difference(&map.landmarks, &reference.landmarks).0;
        assert!(d < 1e-6, "{label} differs from {first} by {d:e} m");
    }
}
