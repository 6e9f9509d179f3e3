//! Shared landmarks at the edges of what places a robot's map: collinear (enough in the plane),
//! coincident (no better than one), and landmarks seen once.

use slam2d::score::raw_difference;
use slam2d::{
    DistributedOptions, RobotMeasurement, Scenario, ScenarioKind, SimParams, simulate, solve_centralized,
    solve_distributed,
};
use std::collections::BTreeSet;

fn last(sc: &Scenario) -> &slam2d::RobotFile {
    &sc.robots[sc.robots.len() - 1]
}

/// Box seed 1, in which the last robot shares only the landmarks `keep` picks with the others.
fn sharing(keep: impl Fn(&Scenario, &BTreeSet<u64>) -> Vec<u64>) -> (Scenario, Vec<u64>) {
    let mut sc = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 1).unwrap();
    let last = sc.robots.len() - 1;
    let others: BTreeSet<u64> = sc.robots[..last].iter().flat_map(|r| r.landmark_ids()).collect();
    let shared = keep(&sc, &others);
    let r2 = &mut sc.robots[last];
    r2.measurements.retain(|m: &RobotMeasurement| {
        m.landmark().is_none_or(|j| !others.contains(&j) || shared.contains(&j))
    });
    r2.landmarks.retain(|j, _| !others.contains(j) || shared.contains(j));
    (sc, shared)
}

/// The largest landmark difference between the defaults and the centralized optimum, over the
/// landmarks of the robots both placed.
fn gap_to_centralized(sc: &Scenario) -> (f64, Vec<String>, Vec<String>) {
    let central = solve_centralized(sc, &tests::tight_centralized()).unwrap();
    let team = solve_distributed(sc, &DistributedOptions::default()).unwrap();
    let gap = raw_difference(&team.merged.map.landmarks, &central.map.landmarks).0;
    (gap, team.merged.excluded, central.unplaced)
}

/// In the plane two distinct shared landmarks fix a robot's base frame, and they are always
/// collinear: a robot sharing exactly two is placed, at the centralized optimum.
#[test]
fn two_shared_landmarks_on_a_line_place_a_robot() {
    let (sc, shared) =
        sharing(|sc, others| last(sc).landmark_ids().intersection(others).copied().take(2).collect());
    assert_eq!(shared.len(), 2);
    let (gap, excluded, unplaced) = gap_to_centralized(&sc);
    assert!(excluded.is_empty() && unplaced.is_empty(), "{excluded:?} {unplaced:?}");
    assert!(gap < 1e-6, "{gap:e} m from the centralized optimum");
}

/// Two shared landmarks that coincide (a second id seen exactly as the first is, by every robot)
/// are one point: the robot's rotation against the others is unobservable, so both solves leave
/// it out (the CLI says why, `cli.rs`) and map the rest, alike.
#[test]
fn coincident_shared_landmarks_leave_the_robot_out() {
    let (mut sc, shared) =
        sharing(|sc, others| last(sc).landmark_ids().intersection(others).copied().take(1).collect());
    let (a, twin) = (shared[0], 9_000);
    for r in &mut sc.robots {
        let copies: Vec<RobotMeasurement> = r
            .measurements
            .iter()
            .filter(|m| m.landmark() == Some(a))
            .filter_map(|m| match m.clone() {
                RobotMeasurement::BearingRange { i, bearing, range, bearing_sigma, range_sigma, .. } => {
                    Some(RobotMeasurement::BearingRange {
                        i,
                        l: twin,
                        bearing,
                        range,
                        bearing_sigma,
                        range_sigma,
                    })
                }
                _ => None,
            })
            .collect();
        r.measurements.extend(copies);
    }
    let name = last(&sc).name.clone();
    let (gap, excluded, unplaced) = gap_to_centralized(&sc);
    assert_eq!((excluded, unplaced), (vec![name.clone()], vec![name]));
    assert!(gap < 1e-6, "{gap:e} m from the centralized optimum");
}

/// Landmarks seen once (two numbers for two unknowns, nothing to spare) are mapped where the
/// centralized solve maps them: in a small city, every landmark only one robot sees keeps only its
/// first sighting.
#[test]
fn landmarks_seen_once_are_mapped() {
    let params =
        SimParams { robots: 3, steps: 200, landmarks: 100, ..SimParams::for_kind(ScenarioKind::City) };
    let mut sc = simulate(ScenarioKind::City, &params, 1).unwrap();
    let mut seers: std::collections::BTreeMap<u64, usize> = Default::default();
    for r in &sc.robots {
        for j in r.landmark_ids() {
            *seers.entry(j).or_default() += 1;
        }
    }
    let mut once = BTreeSet::new();
    for r in &mut sc.robots {
        let mut seen = BTreeSet::new();
        r.measurements.retain(|m| match m.landmark() {
            Some(j) if seers[&j] == 1 => {
                once.insert(j);
                seen.insert(j)
            }
            _ => true,
        });
    }
    assert!(once.len() >= 5, "only {} landmarks seen once", once.len());
    let central = solve_centralized(&sc, &tests::tight_centralized()).unwrap();
    let team = solve_distributed(&sc, &DistributedOptions::default()).unwrap();
    assert!(once.iter().all(|j| team.merged.map.landmarks.contains_key(j)));
    let gap = raw_difference(&team.merged.map.landmarks, &central.map.landmarks).0;
    assert!(gap < 1e-6, "{gap:e} m from the centralized optimum");
}
