//! Cross-crate tests live in `tests/main.rs`; this library holds their shared fixtures.

use std::path::PathBuf;

/// A reference scenario with GTSAM's solutions (`tests/data/reference/NAME`; its README says how
/// they were made).
pub fn reference_dir(name: &str) -> PathBuf {
    data_dir("reference").join(name)
}

/// The simulation parameters of `kind` that the feedback and merge tests share: the kind's own,
/// but a city of 3 robots x 200 steps and 80 landmarks (small enough for many solves).
pub fn small_params(kind: slam2d::ScenarioKind) -> slam2d::SimParams {
    match kind {
        slam2d::ScenarioKind::City => {
            slam2d::SimParams { robots: 3, steps: 200, landmarks: 80, ..slam2d::SimParams::for_kind(kind) }
        }
        _ => slam2d::SimParams::for_kind(kind),
    }
}

/// This crate's test data folder `name` (`tests/data/`).
pub fn data_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data").join(name)
}

/// Distributed-solve options whose merge runs SQP to its tightest stop (steps below 1e-13,
/// stationarity 1e-13, feasibility 1e-12) and skips covariances: for comparing maps to 1e-9.
pub fn tight_distributed() -> slam2d::DistributedOptions {
    let mut o = slam2d::DistributedOptions::paper();
    o.merge.sqp.step_tol = 1e-13;
    o.merge.sqp.stationarity_tol = 1e-13;
    o.merge.sqp.feasibility_tol = 1e-12;
    o.merge.covariance_limit = 0;
    o
}

/// Centralized-solve options that finish LM with Gauss-Newton steps until the step is below
/// 1e-10 (LM's usual stop leaves weak directions loose by about 1e-5 m): the optimum to compare
/// distributed maps against.
pub fn tight_centralized() -> slam2d::CentralizedOptions {
    slam2d::CentralizedOptions { polish_step_tol: 1e-10, ..Default::default() }
}

/// The centralized optimum to compare long runs against: [`tight_centralized`] started from the
/// files' dead reckoning and from the incremental estimate
/// ([`slam2d::incremental::Initialisation::Incremental`]), whichever ends with the lower error.
/// On long trajectories dead reckoning can start LM in the wrong basin: on city 2x8000 it stops at
/// an error of 1.51e6 (0.55 m RMSE from the truth), against 1.48e5 (0.055 m) from the incremental
/// estimate, the same optimum as from the truth.
///
/// # Errors
/// Either solve's.
pub fn reference_centralized(scenario: &slam2d::Scenario) -> slam2d::Result<slam2d::CentralizedSolution> {
    let from_files = slam2d::solve_centralized(scenario, &tight_centralized())?;
    let incremental = slam2d::CentralizedOptions {
        init: slam2d::incremental::Initialisation::Incremental(Default::default()),
        ..tight_centralized()
    };
    let from_incremental = slam2d::solve_centralized(scenario, &incremental)?;
    Ok(if from_incremental.report.final_error < from_files.report.final_error {
        from_incremental
    } else {
        from_files
    })
}

/// The README's library example, compiled and run as a doctest.
#[doc = include_str!("../../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;
pub mod fuzzing;
