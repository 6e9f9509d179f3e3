//! The marginal covariances a solve reports, solver against solver: at the centralized optimum
//! the defaults' merge (condensed maps relinearised there) holds the same information as the
//! centralized graph, so its landmark and base-frame marginals are the centralized ones.

use slam2d::{DistributedOptions, ScenarioKind, SimParams, simulate, solve_centralized, solve_distributed};

fn relative(a: &nalgebra::DMatrix<f64>, b: &nalgebra::DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm()
}

#[test]
fn the_defaults_marginals_are_the_centralized_ones() {
    for (kind, seed) in [(ScenarioKind::Box, 3), (ScenarioKind::Hallway, 4)] {
        let scenario = simulate(kind, &SimParams::for_kind(kind), seed).unwrap();
        let options = slam2d::CentralizedOptions { covariance_limit: 600, ..tests::tight_centralized() };
        let central = solve_centralized(&scenario, &options).unwrap();
        let team = solve_distributed(&scenario, &DistributedOptions::default()).unwrap();
        assert_eq!(team.merged.covariances.len(), central.covariances.len(), "{kind:?}");
        assert_eq!(central.base_covariances.len(), scenario.robots.len() - 1, "{kind:?}");
        let mut worst = 0.0f64;
        for (j, c) in &central.covariances {
            let d = nalgebra::DMatrix::from_column_slice(2, 2, team.merged.covariances[j].as_slice());
            worst = worst.max(relative(&d, &nalgebra::DMatrix::from_column_slice(2, 2, c.as_slice())));
        }
        for (r, c) in &central.base_covariances {
            let d = nalgebra::DMatrix::from_column_slice(3, 3, team.merged.base_covariances[r].as_slice());
            worst = worst.max(relative(&d, &nalgebra::DMatrix::from_column_slice(3, 3, c.as_slice())));
        }
        // The two linearisation points agree to the feedback rounds' stop (1e-9 m); the
        // marginals, smooth in the point, to about as much relative to the map's size.
        assert!(worst < 1e-6, "{kind:?}: marginals differ by {worst:e} relative");
    }
}
