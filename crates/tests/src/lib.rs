//! Cross-crate tests live in `tests/main.rs`; this library holds their shared fixtures.

use std::path::PathBuf;

/// The shared reference scenarios' folder (`../shared/reference` beside the workspace).
pub fn reference_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/reference").join(name)
}

/// This crate's test data folder `name` (`crates/tests/data/`).
pub fn data_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data").join(name)
}

/// Distributed-solve options whose merge runs SQP to its tightest stop (steps below 1e-13,
/// stationarity 1e-13, feasibility 1e-12) and skips covariances: for comparing maps to 1e-9.
pub fn tight_distributed() -> slam2d::DistributedOptions {
    let mut o = slam2d::DistributedOptions::default();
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
