//! Real-data hardships on simulations: heading drift that puts dead reckoning in a wrong basin,
//! and gross outliers.

use slam2d::centralized::{CentralizedOptions, solve_centralized};
use slam2d::graph::FactorOptions;
use slam2d::incremental::{IncrementalOptions, Initialisation};
use slam2d::score::aligned_error;
use slam2d::sim::{ScenarioKind, SimParams, simulate};

fn rmse(map: &slam2d::GlobalMap, scenario: &slam2d::Scenario) -> f64 {
    aligned_error(&map.landmarks, scenario.truth_landmarks.as_ref().unwrap()).unwrap().rmse
}

/// Odometry whose heading drifts by 0.1 rad a step (σ), a 120° field of view: on seed 2 the
/// batch solve from dead reckoning settles in a wrong minimum (the map 32 m off, error 952),
/// growing windows in time order find the better one (0.27 m, error 798). On every seed the
/// incremental start ends at an error no higher (to 1e-3) than the start from the file.
#[test]
fn incremental_initialisation_survives_heading_drift() {
    let kind = ScenarioKind::City;
    let params = SimParams {
        robots: 2,
        steps: 300,
        landmarks: 80,
        odometry_theta_sigma: 0.1,
        max_range: 15.0,
        fov_degrees: 120.0,
        ..SimParams::for_kind(kind)
    };
    for seed in 1..=3 {
        let scenario = simulate(kind, &params, seed).unwrap();
        let factors = FactorOptions { robust: Some(factorgraph::RobustKernel::Cauchy { k: 1.0 }), gnc: None };
        let from_file =
            solve_centralized(&scenario, &CentralizedOptions { factors, ..Default::default() }).unwrap();
        let incremental = solve_centralized(
            &scenario,
            &CentralizedOptions {
                factors,
                init: Initialisation::Incremental(IncrementalOptions::default()),
                ..Default::default()
            },
        )
        .unwrap();
        let (e_file, e_inc) = (from_file.report.final_error, incremental.report.final_error);
        let (r_file, r_inc) = (rmse(&from_file.map, &scenario), rmse(&incremental.map, &scenario));
        eprintln!(
            "seed {seed}: from file {r_file:.3} m (error {e_file:.1}), incremental {r_inc:.3} m ({e_inc:.1})"
        );
        // (Cauchy LM stops at relative decrease 1e-10 per step, not at the exact minimum.)
        assert!(e_inc <= e_file * (1.0 + 1e-3), "seed {seed}: {e_inc} > {e_file}");
        assert!(r_inc < 0.5, "seed {seed}: incremental RMSE {r_inc}");
        if seed == 2 {
            assert!(r_file > 5.0 && e_file > 1.1 * e_inc, "seed 2 from the file: {r_file} m, {e_file}");
        }
    }
}
