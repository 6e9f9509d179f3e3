//! Sparse contributed maps (keyframes): the same merged map as the paper's dense maps, in fewer
//! numbers on long trajectories.

use slam2d::distributed::{DistributedOptions, Keyframes, solve_distributed};
use slam2d::score::raw_difference;
use slam2d::{ScenarioKind, SimParams, simulate};

fn with_keyframes(k: Keyframes) -> DistributedOptions {
    let mut o = tests::tight_distributed();
    o.local.partition.keyframes = k;
    o
}

#[test]
fn sparse_maps_merge_to_the_same_map_as_dense_ones() {
    // Sequential faer (the workspace builds factorgraph with rayon for the CLI): with two threads
    // the round-off differs from run to run, and the hallway's shape difference reached 1.3e-9.
    factorgraph::set_threads(1).unwrap();
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::Tracking, ScenarioKind::City] {
        let params = match kind {
            ScenarioKind::City => {
                SimParams { robots: 3, steps: 400, landmarks: 120, ..SimParams::for_kind(kind) }
            }
            _ => SimParams::for_kind(kind),
        };
        let scenario = simulate(kind, &params, 4).unwrap();
        let dense = solve_distributed(&scenario, &with_keyframes(Keyframes::None)).unwrap();
        let raw: usize = dense.condensations.iter().map(|c| c.raw_floats).sum();
        let floats = |d: &slam2d::distributed::DistributedSolution| -> usize {
            d.condensations.iter().map(|c| c.map.floats()).sum()
        };
        for k in [Keyframes::Every(10), Keyframes::Auto] {
            let sparse = solve_distributed(&scenario, &with_keyframes(k)).unwrap();
            let (diff, _, _) = raw_difference(&sparse.merged.map.landmarks, &dense.merged.map.landmarks);
            let aligned =
                slam2d::score::aligned_error(&sparse.merged.map.landmarks, &dense.merged.map.landmarks)
                    .unwrap()
                    .max;
            eprintln!(
                "{kind:?} {k:?}: dense {} floats, sparse {} floats, raw {raw}; merged maps differ by {diff:.1e} m ({aligned:.1e} m aligned)",
                floats(&dense),
                floats(&sparse)
            );
            // Measured (sequential): shape 4e-15 to 1.3e-9 (hallway) after alignment, placement
            // up to 1.4e-8 (the weak rigid mode about the anchor, which the SQP's step tolerance
            // of 1e-13 leaves loosest). Bounds: 1e-8 on shape, 1e-7 on placement.
            assert!(aligned < 1e-8 && diff < 1e-7, "{kind:?} {k:?}: {aligned} aligned, {diff} raw");
            if k == Keyframes::Auto {
                assert!(floats(&sparse) <= floats(&dense));
            }
        }
    }
}
