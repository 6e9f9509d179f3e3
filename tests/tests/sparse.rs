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

/// The four scenario kinds (city at 3 x 400 steps, 120 landmarks), seed 4.
fn four_kinds() -> Vec<(ScenarioKind, slam2d::Scenario)> {
    [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::Tracking, ScenarioKind::City]
        .into_iter()
        .map(|kind| {
            let params = match kind {
                ScenarioKind::City => {
                    SimParams { robots: 3, steps: 400, landmarks: 120, ..SimParams::for_kind(kind) }
                }
                _ => SimParams::for_kind(kind),
            };
            (kind, simulate(kind, &params, 4).unwrap())
        })
        .collect()
}

#[test]
fn sparse_maps_merge_to_the_same_map_as_dense_ones() {
    // Sequential faer (the workspace builds factorgraph with rayon for the CLI): with two threads
    // the round-off differs from run to run, and the hallway's shape difference reached 1.3e-9.
    factorgraph::set_threads(1).unwrap();
    for (kind, scenario) in four_kinds() {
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
            let sighted: usize = sparse.condensations.iter().map(|c| c.map.sightings.len()).sum();
            if sighted == 0 {
                // Measured (sequential): shape 7e-15 to 3.5e-12 (city) after alignment,
                // placement up to 1.0e-11 (box; the weak rigid mode about the anchor). Before
                // SQP judged its last full steps by the objective, its line search stalled at
                // the merit's round-off and left up to 1.3e-9 and 1.4e-8. Bounds: 1e-9 on both.
                assert!(aligned < 1e-9 && diff < 1e-9, "{kind:?} {k:?}: {aligned} aligned, {diff} raw");
            } else {
                // Tracking's stationary robots see every target once, from their FIX pose:
                // Auto sends those sightings as measured, so the merge holds the measurements
                // themselves and is the centralized problem (measured 5.4e-13 m from it; the
                // dense maps' linearisation leaves 1.6e-2 m).
                assert_eq!(kind, ScenarioKind::Tracking);
                let central = slam2d::solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
                let (to_central, _, _) = raw_difference(&sparse.merged.map.landmarks, &central.map.landmarks);
                eprintln!(
                    "{kind:?} {k:?}: {sighted} sightings; merged map {to_central:.1e} m from centralized"
                );
                assert!(to_central < 1e-6, "{to_central:e}");
                // The merge by substitution takes sightings too, and shared.g2o's motion model.
                let maps: Vec<_> = sparse.condensations.iter().map(|c| c.map.clone()).collect();
                let options = slam2d::distributed::MergeOptions {
                    shared_frame: scenario.robots.first().map(|r| r.name.clone()),
                    ..Default::default()
                };
                let sub = slam2d::distributed::merge_by_substitution(
                    &maps,
                    scenario.shared.as_ref(),
                    &options,
                    1e-12,
                )
                .unwrap();
                let (to_sub, _, _) = raw_difference(&sub.map.landmarks, &central.map.landmarks);
                eprintln!("{kind:?} {k:?}: merged by substitution {to_sub:.1e} m from centralized");
                assert!(to_sub < 1e-6, "{to_sub:e}");
            }
            if k == Keyframes::Auto {
                // The target: never larger than dense, nor than the raw measurements.
                assert!(floats(&sparse) <= floats(&dense));
                assert!(floats(&sparse) <= raw, "{kind:?}: {} floats against {raw} raw", floats(&sparse));
            }
        }
    }
}

/// A map's sightings are checked: they need an origin pose, sane noise, and a landmark that is
/// not also a variable of the density.
#[test]
fn inconsistent_sightings_are_refused() {
    use slam2d::distributed::{DistributedOptions, Sighting, condense};
    let scenario = simulate(ScenarioKind::Tracking, &SimParams::for_kind(ScenarioKind::Tracking), 2).unwrap();
    let mut options = DistributedOptions::default().local;
    options.partition.keyframes = Keyframes::Auto;
    let map = condense(&scenario.robots[0], 1, &options).unwrap().map;
    assert!(!map.sightings.is_empty() && map.validate().is_ok());
    let mut m = map.clone();
    m.origin = None;
    assert!(m.validate().unwrap_err().to_string().contains("origin"));
    let mut m = map.clone();
    if let Sighting::BearingRange { range_sigma, .. } = &mut m.sightings[0] {
        *range_sigma = 0.0;
    }
    assert!(m.validate().unwrap_err().to_string().contains("sighting"));
    let mut m = map.clone();
    if let Some(j) = m.landmark_ids().into_iter().find(|j| m.sightings.iter().any(|s| s.landmark() == *j)) {
        m.variables.push(slam2d::distributed::SharedVariable::Landmark(j));
        m.estimates.push(vec![0.0, 0.0]);
    }
    assert!(m.validate().unwrap_err().to_string().contains("also a variable"));
}

/// With the merge solved by substitution and finished by Gauss-Newton to a step below 1e-12,
/// dense and sparse maps (keyframes every 10 poses) give the same merged map to 1e-9 m, raw, on
/// all four kinds. Measured 4e-15 (tracking) to 1.4e-13 m (hallway); the SQP merge's step
/// tolerance leaves the weak rigid mode looser (1.4e-8 m, see above).
#[test]
fn dense_and_sparse_maps_merge_to_the_same_map_to_a_nanometre() {
    use slam2d::distributed::{LocalOptions, MergeOptions, condense, merge_by_substitution};
    factorgraph::set_threads(1).unwrap();
    for (kind, scenario) in four_kinds() {
        let merged = |keyframes: Keyframes| {
            let local = LocalOptions {
                partition: slam2d::distributed::Partition { keyframes, ..Default::default() },
                ..LocalOptions::default()
            };
            let maps: Vec<_> = scenario.robots.iter().map(|r| condense(r, 1, &local).unwrap().map).collect();
            let options = MergeOptions {
                shared_frame: scenario.robots.first().map(|r| r.name.clone()),
                covariance_limit: 0,
                ..MergeOptions::default()
            };
            merge_by_substitution(&maps, scenario.shared.as_ref(), &options, 1e-12).unwrap()
        };
        let (dense, sparse) = (merged(Keyframes::None), merged(Keyframes::Every(10)));
        let (diff, _, _) = raw_difference(&dense.map.landmarks, &sparse.map.landmarks);
        eprintln!("{kind:?}: dense vs sparse (substitution) {diff:.1e} m");
        assert!(diff < 1e-9, "{kind:?}: {diff:e}");
    }
}

/// The cut that `Auto` picks from its model of the map's size is measured no larger than any
/// uniform spacing, nor than the dense map (city 2 x 500: 19,096 numbers against 23,773 dense and
/// 34,918 with every 50 poses).
#[test]
fn auto_keyframes_beat_every_uniform_spacing() {
    use slam2d::distributed::{LocalOptions, condense};
    let params =
        SimParams { robots: 2, steps: 500, landmarks: 125, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 1).unwrap();
    for robot in &scenario.robots {
        let floats = |keyframes: Keyframes| {
            let local = LocalOptions {
                partition: slam2d::distributed::Partition { keyframes, ..Default::default() },
                ..LocalOptions::default()
            };
            condense(robot, 1, &local).unwrap().map.floats()
        };
        let auto = floats(Keyframes::Auto);
        for k in [
            Keyframes::None,
            Keyframes::Every(10),
            Keyframes::Every(20),
            Keyframes::Every(50),
            Keyframes::Every(100),
        ] {
            let other = floats(k);
            assert!(auto <= other, "{}: auto {auto} against {k:?} {other}", robot.name);
        }
    }
}
