//! Probe: solve the shared reference scenarios centrally and compare with GTSAM.
use slam2d::*;
fn main() {
    for name in ["box_s1", "hallway_s1", "tracking_s1", "city_small"] {
        let dir = std::path::PathBuf::from(format!("../shared/reference/{name}"));
        let sc = Scenario::load(&dir).unwrap();
        let t = std::time::Instant::now();
        let sol = solve_centralized(&sc, &CentralizedOptions::default()).unwrap();
        let el = t.elapsed();
        let reference = format::read_map(&dir.join("reference_centralized.g2o")).unwrap();
        let (max, rms, n) = score::raw_difference(&sol.map.landmarks, &reference.landmarks);
        let rm = score::aligned_error(&sol.map.landmarks, sc.truth_landmarks.as_ref().unwrap()).unwrap();
        println!(
            "{name}: factors {} init {:.2} final {:.4} iters {} status {:?} grad {:.2e} | vs ref max {:.3e} rms {:.3e} n {} | rmse {:.4} | {:?}",
            sol.factor_count,
            sol.report.initial_error,
            sol.report.final_error,
            sol.report.iterations.len(),
            sol.report.status,
            sol.gradient_norm,
            max,
            rms,
            n,
            rm.rmse,
            el
        );
    }
}
