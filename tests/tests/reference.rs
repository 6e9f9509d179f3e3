//! Our solvers against GTSAM's reference maps (`shared/reference`): same method, same files,
//! maps equal to about 1e-4 m without alignment (the reference README's bound; GTSAM reproduces
//! itself to 4e-8 m on box and 2.7e-5 m on city_small from different initialisations).

use slam2d::format::read_map;
use slam2d::score::raw_difference;
use slam2d::{CentralizedOptions, DistributedOptions, Scenario, solve_centralized, solve_distributed};
use tests::reference_dir;

const SCENARIOS: [&str; 4] = ["box_s1", "hallway_s1", "tracking_s1", "city_small"];

#[test]
fn centralized_reproduces_gtsam() {
    for name in SCENARIOS {
        let dir = reference_dir(name);
        let scenario = Scenario::load(&dir).unwrap();
        let ours = solve_centralized(&scenario, &CentralizedOptions::default()).unwrap();
        let reference = read_map(&dir.join("reference_centralized.g2o")).unwrap();
        let (max, _, n) = raw_difference(&ours.map.landmarks, &reference.landmarks);
        assert_eq!(n, reference.landmarks.len());
        eprintln!("{name} centralized: max landmark difference {max:.3e} m");
        assert!(max < 1e-4, "{name}: {max}");
    }
}

#[test]
fn distributed_reproduces_gtsam_condensed() {
    for name in SCENARIOS {
        let dir = reference_dir(name);
        let scenario = Scenario::load(&dir).unwrap();
        let ours = solve_distributed(&scenario, &DistributedOptions::paper()).unwrap();
        let reference = read_map(&dir.join("reference_condensed.g2o")).unwrap();
        let (max, _, n) = raw_difference(&ours.merged.map.landmarks, &reference.landmarks);
        assert_eq!(n, reference.landmarks.len());
        let floats: usize = ours.condensations.iter().map(|c| c.map.floats()).sum();
        let raw: usize = ours.condensations.iter().map(|c| c.raw_floats).sum();
        eprintln!(
            "{name} condensed: max landmark difference {max:.3e} m, status {:?}, {} SQP iterations, floats ratio {:.3}",
            ours.merged.report.status(),
            ours.merged.report.iterations(),
            floats as f64 / raw as f64
        );
        assert!(max < 1e-4, "{name}: {max}");
    }
}
