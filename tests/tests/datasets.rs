//! The single-vehicle importers (Victoria Park, DLR) on committed excerpts: counts, the cut
//! into robots, and the team's merge against the centralized optimum of the cut scenario.

use slam2d::centralized::centralized_error;
use slam2d::graph::FactorOptions;
use slam2d::import::{
    DlrOptions, VictoriaParkOptions, parse_dlr, parse_dlr_reference, parse_victoria_park, with_reference,
};
use slam2d::{DistributedOptions, RobotMeasurement, Scenario, solve_distributed};
use tests::{data_dir, tight_centralized};

fn victoria_park_excerpt(options: VictoriaParkOptions) -> slam2d::import::Chain {
    let path = data_dir("victoria_park_excerpt").join("victoria_park.txt");
    parse_victoria_park(&path, &std::fs::read_to_string(&path).unwrap(), options).unwrap()
}

fn dlr_excerpt() -> slam2d::import::Chain {
    let dir = data_dir("dlr_excerpt");
    let (map, truth) = (dir.join("map.circles.txt"), dir.join("truth.txt"));
    let chain = parse_dlr(&map, &std::fs::read_to_string(&map).unwrap(), &DlrOptions::default()).unwrap();
    let reference = parse_dlr_reference(&truth, &std::fs::read_to_string(&truth).unwrap()).unwrap();
    with_reference(chain, &truth, reference).unwrap()
}

/// The distributed defaults on `scenario` against the centralized optimum: the largest
/// landmark difference, and the centralized objective at the team's solution over the
/// centralized solve's own.
fn team_against_centralized(scenario: &Scenario, options: &DistributedOptions) -> (f64, f64) {
    let central = slam2d::solve_centralized(scenario, &tight_centralized()).unwrap();
    let team = solve_distributed(scenario, options).unwrap();
    assert!(team.merged.excluded.is_empty());
    let at_team = centralized_error(
        scenario,
        &FactorOptions::default(),
        &team.trajectories(),
        &team.merged.map.landmarks,
    )
    .unwrap();
    let worst = central
        .map
        .landmarks
        .iter()
        .map(|(j, p)| (team.merged.map.landmarks[j] - p).norm())
        .fold(0.0, f64::max);
    (worst, at_team / central.report.final_error)
}

#[test]
fn victoria_park_excerpt_reads_every_record() {
    // 928 ODOMETRY and 572 LANDMARK lines of 52 landmarks (awk over the excerpt).
    let chain = victoria_park_excerpt(VictoriaParkOptions::default());
    assert_eq!((chain.steps.len(), chain.sightings.len(), chain.landmarks().len()), (928, 572, 52));
    assert!(chain.sightings.iter().all(|(_, m)| matches!(m, RobotMeasurement::BearingRange { .. })));
    let one = chain.split(1, "seg").unwrap();
    assert_eq!(one.robots[0].poses.len(), 929);
    assert_eq!(one.robots[0].measurements.len(), 928 + 572);
}

#[test]
fn victoria_park_excerpt_in_two_robots_merges_to_the_centralized_optimum() {
    let scenario =
        victoria_park_excerpt(VictoriaParkOptions::default()).split(2, "seg").unwrap().into_scenario();
    // The feedback rounds converge only linearly here (each shrinks the step by about half):
    // 10 rounds leave the maps 1e-4 m apart (the objective, quadratic near its optimum, agrees
    // to 1e-9 relative); the default cap of 50 is enough for 1e-6 m.
    let ten = DistributedOptions { feedback_rounds: 10, ..DistributedOptions::default() };
    let (worst, ratio) = team_against_centralized(&scenario, &ten);
    assert!(worst < 1e-4, "after 10 rounds, landmarks differ by {worst:e} m");
    assert!((ratio - 1.0).abs() < 1e-9, "objective at the team's solution / centralized = {ratio}");
    let (worst, _) = team_against_centralized(&scenario, &DistributedOptions::default());
    assert!(worst < 1e-6, "landmarks differ by {worst:e} m");
}

#[test]
fn dlr_excerpt_in_three_robots_merges_to_the_centralized_optimum() {
    let chain = dlr_excerpt();
    // 292 STEP and 1208 LANDMARK_C lines of 76 landmarks; the reference has one pose per pose.
    assert_eq!((chain.steps.len(), chain.sightings.len(), chain.landmarks().len()), (292, 1208, 76));
    let split = chain.split(3, "seg").unwrap();
    assert_eq!(split.reference.values().map(|t| t.len()).sum::<usize>(), 293);
    let scenario = split.into_scenario();
    let (worst, ratio) = team_against_centralized(&scenario, &DistributedOptions::default());
    assert!(worst < 1e-6, "landmarks differ by {worst:e} m");
    assert!((ratio - 1.0).abs() < 1e-12, "objective at the team's solution / centralized = {ratio}");
}

#[test]
fn a_cut_that_leaves_a_robot_without_two_shared_landmarks_is_refused_by_name() {
    // Six robots of about 49 poses each: a short segment of DLR sees few landmarks of the others.
    let chain = dlr_excerpt();
    let e = (2..=60).find_map(|k| chain.split(k, "seg").err()).expect("some cut is refused").to_string();
    assert!(e.contains("robot seg") && e.contains("at least two are needed to place its map"), "{e}");
}
