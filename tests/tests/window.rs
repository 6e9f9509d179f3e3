//! Windowed versions ([`LocalOptions::window`]) and merges started from the last one
//! ([`merge_after`]): what a mission's later versions and merges redo is only what is new.

use slam2d::Point2;
use slam2d::distributed::{
    Condensation, ContributedMap, Keyframes, LocalOptions, MergeMethod, MergeOptions, Relinearise,
    SharedVariable, condense_after, coverage, merge, merge_after,
};
use slam2d::score::{aligned_error, raw_difference};
use slam2d::{RobotFile, ScenarioKind, SimParams, simulate};
use std::collections::BTreeMap;

/// One city robot of 1,500 steps (300 landmarks, seed 4) with the asynchronous defaults' local
/// module: automatic keyframes, thresholds, two segments held back, warm starts.
fn city_robot(window: bool) -> (RobotFile, BTreeMap<u64, Point2>, LocalOptions) {
    let params =
        SimParams { robots: 1, steps: 1500, landmarks: 300, ..SimParams::for_kind(ScenarioKind::City) };
    let mut scenario = simulate(ScenarioKind::City, &params, 4).unwrap();
    let truth = scenario.truth_landmarks.take().unwrap();
    let robot = scenario.robots.remove(0);
    let mut options = LocalOptions {
        relinearise: Some(Relinearise::default()),
        held_segments: 2,
        warm_start: true,
        window,
        ..LocalOptions::default()
    };
    options.partition.keyframes = Keyframes::Auto;
    (robot, truth, options)
}

/// The versions of `robot` as a mission makes them: one whenever the data (every 20 poses)
/// closes a segment that is not held back, and the last, which covers everything.
fn mission(robot: &RobotFile, options: &LocalOptions) -> Vec<Condensation> {
    let mut out: Vec<Condensation> = Vec::new();
    let n = robot.poses.len();
    for n in (20..n).step_by(20) {
        let known = robot.first_poses(n);
        let previous = out.last();
        if previous.is_some_and(|p| coverage(&known, options, Some(p)).unwrap() == p.covered) {
            continue;
        }
        out.push(condense_after(&known, n as u64, options, previous).unwrap());
    }
    let last = LocalOptions { held_segments: 0, ..options.clone() };
    out.push(condense_after(robot, n as u64, &last, out.last()).unwrap());
    out
}

/// A factor as a function: its variables in column order, information, right-hand side and
/// linearisation point.
type Function = (Vec<SharedVariable>, Vec<f64>, Vec<f64>, Vec<f64>);

/// The factors of `map` as functions.
fn functions(map: &ContributedMap) -> Vec<Function> {
    map.factors
        .iter()
        .map(|f| {
            let vars = f.variables.iter().map(|&i| map.variables[i]).collect();
            (vars, f.r.clone(), f.d.clone(), f.linearised_at(map))
        })
        .collect()
}

/// A windowed version keeps every factor of the one before as it was (the same function, bit
/// for bit) and adds the factors of the segments it closed; it covers what the whole solve's
/// version covers, on the same variables. Its map is not the whole solve's (the poses before the
/// window stay where the last version put them: up to 8 cm apart in this mission, where the
/// landmarks' error is 7 to 21 cm), but it is as close to the truth, within 5%. The merge after
/// the mission and the feedback rounds take the maps to the optimum.
#[test]
fn a_windowed_version_adds_to_the_last_one() {
    let (robot, truth, windowed) = city_robot(true);
    let (_, _, whole) = city_robot(false);
    let a = mission(&robot, &windowed);
    let b = mission(&robot, &whole);
    assert_eq!(a.len(), b.len());
    let mut windows = 0;
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(x.covered, y.covered, "version {k}");
        let vars =
            |c: &Condensation| c.map.variables.iter().copied().collect::<std::collections::BTreeSet<_>>();
        assert_eq!(vars(x), vars(y), "version {k}");
        assert!(!y.windowed);
        if !x.windowed {
            continue;
        }
        windows += 1;
        let before = functions(&a[k - 1].map);
        let now = functions(&x.map);
        assert!(now.len() > before.len(), "version {k} adds segments");
        for f in &before {
            assert!(now.contains(f), "version {k} keeps every factor of the last");
        }
        let lx = merge(std::slice::from_ref(&x.map), None, &MergeOptions::default()).unwrap().map.landmarks;
        let ly = merge(std::slice::from_ref(&y.map), None, &MergeOptions::default()).unwrap().map.landmarks;
        let (gap, _, _) = raw_difference(&lx, &ly);
        let rmse = |l| aligned_error(l, &truth).unwrap().rmse;
        let (rx, ry) = (rmse(&lx), rmse(&ly));
        eprintln!(
            "version {k}: {} measurements, {gap:.1e} m from the whole solve's, RMSE {rx:.4} m against {ry:.4}",
            x.covered
        );
        assert!(rx <= 1.05 * ry + 1e-3, "version {k}: RMSE {rx} m against the whole solve's {ry}");
    }
    assert!(windows >= 5 && a.last().unwrap().windowed, "{windows} windowed versions");
}

/// A merge started from the last one ends where a merge from the maps' own start does, on a
/// team's maps 50 steps apart, in no more iterations: the same objective to the merge's relative
/// tolerance (1e-10), and landmarks within 1e-5 m (the objective is that flat about its minimum:
/// both stops, and a Gauss-Newton polish of either, leave it a few micrometres from the other).
#[test]
fn a_merge_after_the_last_one_ends_at_the_same_map() {
    let params = SimParams { robots: 3, steps: 300, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 2).unwrap();
    let options = LocalOptions {
        partition: slam2d::distributed::Partition { keyframes: Keyframes::Auto, ..Default::default() },
        ..Default::default()
    };
    let maps_at = |n: usize| -> Vec<ContributedMap> {
        scenario
            .robots
            .iter()
            .map(|r| condense_after(&r.first_poses(n), n as u64, &options, None).unwrap().map)
            .collect()
    };
    let merge_options = MergeOptions {
        method: MergeMethod::Substitution { polish_step_tol: 0.0 },
        ..MergeOptions::default()
    };
    let earlier = merge(&maps_at(250), None, &merge_options).unwrap();
    let maps = maps_at(300);
    let cold = merge(&maps, None, &merge_options).unwrap();
    let warm = merge_after(&maps, None, &merge_options, &earlier).unwrap();
    let (gap, _, _) = raw_difference(&warm.map.landmarks, &cold.map.landmarks);
    eprintln!(
        "iterations: {} cold, {} warm; {gap:.1e} m apart",
        cold.report.iterations(),
        warm.report.iterations()
    );
    let (a, b) = (warm.report.objective(), cold.report.objective());
    eprintln!("objectives {a} and {b}");
    assert!((a - b).abs() <= 1e-10 * b, "objectives {a} and {b}");
    assert!(gap < 1e-5, "{gap:e} m apart");
    assert!(warm.report.iterations() <= cold.report.iterations());
}

/// A loop closure from a new pose back to one the older factors eliminated ties the new segments
/// to it: the version condenses the whole graph instead of a window, and covers what the whole
/// solve covers.
#[test]
fn a_loop_closure_into_the_past_condenses_the_whole_graph() {
    let (mut robot, _, windowed) = city_robot(true);
    let ids: Vec<u64> = robot.poses.keys().copied().collect();
    let a = mission(&robot, &windowed);
    // A windowed version of the mission (not its last), made from the one before.
    let k = (1..a.len() - 1).rev().find(|&k| a[k].windowed).unwrap();
    let n = a[k].map.version as usize;
    let before = &a[k - 1];
    assert!(condense_after(&robot.first_poses(n), n as u64, &windowed, Some(before)).unwrap().windowed);
    // The closure states the poses' dead-reckoned offset: its value does not matter here.
    let (i, j) = (ids[5], ids[n - 1]);
    let z = robot.poses[&i].inverse().compose(&robot.poses[&j]);
    let information = nalgebra::Matrix3::identity() * 100.0;
    robot.measurements.push(slam2d::RobotMeasurement::Between { i, j, z, information });
    let known = robot.first_poses(n);
    let next = condense_after(&known, n as u64, &windowed, Some(before)).unwrap();
    let whole_options = LocalOptions { window: false, ..windowed.clone() };
    let whole = condense_after(&known, n as u64, &whole_options, Some(before)).unwrap();
    assert!(!next.windowed);
    assert_eq!(next.covered, whole.covered);
}
