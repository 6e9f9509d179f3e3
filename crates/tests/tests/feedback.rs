//! Relinearisation with global feedback: the distributed map converges to the centralized
//! optimum (raw landmark difference in the anchor's frame, both solves converged tightly).

use slam2d::score::raw_difference;
use slam2d::{
    CentralizedOptions, DistributedOptions, ScenarioKind, SimParams, simulate, solve_centralized,
    solve_distributed,
};

fn tight_distributed(rounds: usize) -> DistributedOptions {
    DistributedOptions { feedback_rounds: rounds, ..tests::tight_distributed() }
}

/// The rounds contract geometrically towards the centralized optimum, which is their fixed point.
/// Measured: box 1.4e-2, 6.4e-4, 4.0e-5, 2.2e-6, 9.6e-8 m after 0-4 rounds (about 0.05 a round,
/// 1.0e-10 m after 6); hallway only about 0.4 a round (1.2e-1 to 2.7e-3 m after 4), which is
/// slower than centralized Gauss-Newton on the same problem and not yet understood (one
/// centralized GN step from the state after the first round reaches 3.6e-4 m where the round
/// reaches 4.2e-2 m; the merge itself is exact, see the substitution cross-check). We assert
/// what holds: below 1e-6 m after 4 rounds on box, and a tenfold contraction over 4 rounds on
/// every kind.
#[test]
fn feedback_rounds_converge_to_the_centralized_optimum() {
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::Tracking, ScenarioKind::City] {
        let params = match kind {
            ScenarioKind::City => {
                SimParams { robots: 3, steps: 200, landmarks: 80, ..SimParams::for_kind(kind) }
            }
            _ => SimParams::for_kind(kind),
        };
        let scenario = simulate(kind, &params, 6).unwrap();
        let central = solve_centralized(
            &scenario,
            &CentralizedOptions { polish_step_tol: 1e-10, ..Default::default() },
        )
        .unwrap();
        let dist = solve_distributed(&scenario, &tight_distributed(4)).unwrap();
        let diffs: Vec<f64> =
            dist.history.iter().map(|m| raw_difference(&m.landmarks, &central.map.landmarks).0).collect();
        eprintln!(
            "{kind:?}: max difference after 0..4 rounds: {:?}",
            diffs.iter().map(|d| format!("{d:.2e}")).collect::<Vec<_>>()
        );
        if kind == ScenarioKind::Box {
            assert!(diffs[4] < 1e-6, "{kind:?}: {diffs:?}");
        }
        assert!(
            diffs.windows(2).all(|w| w[1] <= w[0] * 1.01 || w[1] < 1e-9),
            "{kind:?}: not contracting {diffs:?}"
        );
        assert!(diffs[4] < 0.1 * diffs[0] || diffs[4] < 1e-9, "{kind:?}: {diffs:?}");
    }
}
