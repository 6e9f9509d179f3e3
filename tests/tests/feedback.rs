//! Relinearisation with global feedback: the distributed map converges to the centralized
//! optimum (raw landmark difference in the anchor's frame, both solves converged tightly).

use slam2d::score::raw_difference;
use slam2d::{
    DistributedOptions, Scenario, ScenarioKind, SimParams, simulate, solve_centralized, solve_distributed,
};

fn tight_distributed(rounds: usize) -> DistributedOptions {
    DistributedOptions { feedback_rounds: rounds, ..tests::tight_distributed() }
}

/// The max raw landmark difference from the tight centralized optimum after each round (0: the
/// paper's merge), printed with `label`.
fn differences_per_round(scenario: &Scenario, options: &DistributedOptions, label: &str) -> Vec<f64> {
    let central = solve_centralized(scenario, &tests::tight_centralized()).unwrap();
    let dist = solve_distributed(scenario, options).unwrap();
    let diffs: Vec<f64> =
        dist.history.iter().map(|m| raw_difference(&m.landmarks, &central.map.landmarks).0).collect();
    eprintln!(
        "{label}: max difference after 0..{} rounds: {:?}",
        diffs.len() - 1,
        diffs.iter().map(|d| format!("{d:.2e}")).collect::<Vec<_>>()
    );
    diffs
}

/// Each round is one Gauss-Newton step of the whole team's problem (every robot re-condensed at
/// the global map, then one full step of the merge from it, [`slam2d::distributed::merge_step`]),
/// so the rounds converge as centralized Gauss-Newton does. Measured (max raw landmark difference
/// after 0-4 rounds): box 1.4e-2, 2.7e-5, 1.5e-7, 2.6e-10, 2.9e-12 m; hallway 1.2e-1, 3.6e-4,
/// 4.4e-6, 3.8e-8, 4.1e-10; tracking 1.5e-2, 7.6e-5, 1.4e-6, 3.7e-8, 1.1e-9; city 3x200 5.3e-2,
/// 1.5e-4, 2.8e-6, 3.0e-8, 3.7e-10. The target is below 1e-6 m after 3 rounds; the worst is
/// 3.8e-8, so the bound has a margin of 25 for round-off and platform differences.
#[test]
fn feedback_rounds_converge_to_the_centralized_optimum() {
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::Tracking, ScenarioKind::City] {
        let params = tests::small_params(kind);
        let scenario = simulate(kind, &params, 6).unwrap();
        let diffs = differences_per_round(&scenario, &tight_distributed(4), &format!("{kind:?}"));
        assert!(diffs[3] < 1e-6, "{kind:?}: {diffs:?}");
        // Superlinear: each round gains at least a factor 20 until round-off (below 1e-8 m).
        assert!(
            diffs.windows(2).all(|w| w[1] <= 0.05 * w[0] || w[1] < 1e-8),
            "{kind:?}: not contracting fast enough {diffs:?}"
        );
    }
}

/// A feedback round is one Gauss-Newton step of the centralized problem: from the state the
/// round linearised at (the previous global map, each robot's poses re-solved with its landmarks
/// held, or as its Bayes net back-substitutes them without
/// [`slam2d::distributed::LocalOptions::resolve_poses`], placed by its base frame), one
/// Gauss-Newton step of the centralized graph gives the round's map. Measured: equal to 6.4e-14
/// (box) and 2.5e-11 m (hallway) with the poses re-solved, 1.8e-12 and 3.1e-12 m without, where
/// the rounds themselves move it by 1.4e-2 and 1.2e-1 m; asserted to 1e-10.
#[test]
fn a_feedback_round_is_one_centralized_gauss_newton_step() {
    use factorgraph::{GaussNewton, LmParams, NonlinearFactorGraph, Values};
    use slam2d::Pose2;
    use slam2d::graph::{FactorOptions, PriorFrame, landmark_key, pose_key, robot_factors, robot_label};
    use std::collections::{BTreeMap, BTreeSet};
    for (kind, resolve_poses) in [
        (ScenarioKind::Box, true),
        (ScenarioKind::Hallway, true),
        (ScenarioKind::Box, false),
        (ScenarioKind::Hallway, false),
    ] {
        let scenario = simulate(kind, &SimParams::for_kind(kind), 6).unwrap();
        let mut graph = NonlinearFactorGraph::new();
        for (r, robot) in scenario.robots.iter().enumerate() {
            let frame = if r == 0 { PriorFrame::Local } else { PriorFrame::RelativeToFix };
            for f in robot_factors(robot, robot_label(r).unwrap(), frame, &FactorOptions::default()).unwrap()
            {
                graph.add_boxed(f);
            }
        }
        let fixed: BTreeSet<_> = [pose_key(robot_label(0).unwrap(), scenario.robots[0].fix).unwrap()].into();
        let mut options = tight_distributed(1);
        options.local.resolve_poses = resolve_poses;
        let dist = solve_distributed(&scenario, &options).unwrap();
        let (before, after) = (&dist.history[0], &dist.history[1]);
        let mut state = Values::new();
        for (r, (robot, c)) in scenario.robots.iter().zip(&dist.condensations).enumerate() {
            let base = before.bases[&robot.name];
            for id in robot.poses.keys() {
                let x: &Pose2 = c.point.get(pose_key(0, *id).unwrap()).unwrap();
                state.insert(pose_key(robot_label(r).unwrap(), *id).unwrap(), base.compose(x));
            }
        }
        let used = graph.keys();
        for (j, p) in &before.landmarks {
            let k = landmark_key(*j).unwrap();
            if used.contains(&k) {
                state.insert(k, *p);
            }
        }
        let one = LmParams {
            max_iterations: 1,
            relative_error_tol: 0.0,
            absolute_error_tol: 0.0,
            step_tol: 0.0,
            ..LmParams::tight()
        };
        let stepped = GaussNewton::new(one).optimize_with_fixed(&graph, state, &fixed).unwrap().values;
        let gn: BTreeMap<u64, slam2d::Point2> =
            after.landmarks.keys().map(|j| (*j, *stepped.get(landmark_key(*j).unwrap()).unwrap())).collect();
        let moved = raw_difference(&after.landmarks, &before.landmarks).0;
        let d = raw_difference(&after.landmarks, &gn).0;
        eprintln!(
            "{kind:?} (poses re-solved: {resolve_poses}): round moved the map {moved:.2e} m; round vs Gauss-Newton step {d:.2e} m"
        );
        assert!(moved > 1e-3, "{kind:?}: {moved:e}");
        assert!(d < 1e-10, "{kind:?}: {d:e}");
    }
}

/// Feedback with sparse contributed maps (keyframes every 10 poses): the keyframes are
/// re-solved with the robot's landmarks held, and the merge steps from their linearisation
/// points, so the rounds are Gauss-Newton steps as with dense maps.
#[test]
fn feedback_rounds_converge_with_keyframes() {
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway] {
        let scenario = simulate(kind, &SimParams::for_kind(kind), 6).unwrap();
        let mut options = tight_distributed(3);
        options.local.partition.keyframes = slam2d::distributed::Keyframes::Every(10);
        let diffs = differences_per_round(&scenario, &options, &format!("{kind:?} with keyframes"));
        assert!(diffs[3] < 1e-6, "{kind:?}: {diffs:?}");
    }
}

/// Feedback rounds with the merge by substitution: from a map where every copy is `T^r ⊕ l_j`,
/// one Gauss-Newton step of the substituted problem is the SQP step with the constraints
/// linearised and eliminated, to first order: every round's map agrees with the SQP merge's up to
/// a small fraction of its distance from the optimum, dense maps and sparse alike, and three
/// rounds reach the centralized optimum.
#[test]
fn feedback_rounds_by_substitution_take_the_same_steps() {
    use slam2d::distributed::{Keyframes, MergeMethod};
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway] {
        let scenario = simulate(kind, &SimParams::for_kind(kind), 6).unwrap();
        for keyframes in [Keyframes::None, Keyframes::Auto] {
            let mut sqp = tight_distributed(3);
            sqp.local.partition.keyframes = keyframes;
            let mut substitution = sqp.clone();
            substitution.merge.method = MergeMethod::Substitution { polish_step_tol: 1e-12 };
            let label = format!("{kind:?}, keyframes {keyframes}, substitution");
            let diffs = differences_per_round(&scenario, &substitution, &label);
            assert!(diffs[3] < 1e-6, "{label}: {diffs:?}");
            let (a, b) = (
                solve_distributed(&scenario, &sqp).unwrap(),
                solve_distributed(&scenario, &substitution).unwrap(),
            );
            let gaps: Vec<f64> = a
                .history
                .iter()
                .zip(&b.history)
                .map(|(x, y)| raw_difference(&x.landmarks, &y.landmarks).0)
                .collect();
            eprintln!(
                "{label}: differences from SQP's rounds {:?}",
                gaps.iter().map(|d| format!("{d:.1e}")).collect::<Vec<_>>()
            );
            assert_eq!(a.history.len(), b.history.len());
            // The first merges solve the same problem to the solvers' tolerances: measured
            // 7.1e-15 m (box) and 1.2e-13 m (hallway). The rounds are Gauss-Newton steps to the
            // same fixed point; the substitution solves in a frame centred on the landmarks, a
            // chart of the base frames that changes a step at second order, so a round differs
            // from SQP's by a small fraction of its distance from the optimum (measured: at most
            // 0.05 of it), and the last rounds agree.
            assert!(gaps[0] < 1e-9, "{label}: the first merges differ by {:e} m", gaps[0]);
            let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
            for (round, (d, x)) in gaps.iter().zip(&a.history).enumerate().skip(1) {
                let distance = raw_difference(&x.landmarks, &central.map.landmarks).0;
                assert!(
                    *d < 0.2 * distance + 1e-10,
                    "{label}: round {round} differs from SQP's by {d:e} m ({distance:e} m from the optimum)"
                );
            }
        }
    }
}

/// Feedback rounds stop once a round moves the map by no more than the tolerance (the rule of
/// asynchronous runs): with a cap of 20, box takes a few rounds and its last one moves the map
/// by at most 1e-9 m; with a tolerance of 1 m, none after the first.
#[test]
fn feedback_rounds_stop_when_the_map_stops_moving() {
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 6).unwrap();
    let dist = solve_distributed(&scenario, &tight_distributed(20)).unwrap();
    let rounds = dist.history.len() - 1;
    let n = dist.history.len();
    let last = dist.history[n - 1].largest_change(&dist.history[n - 2]);
    eprintln!("box: {rounds} rounds, the last moved the map {last:.1e} m");
    assert!((2..20).contains(&rounds), "{rounds} rounds");
    assert!(last <= 1e-9, "{last:e}");
    let loose = DistributedOptions { feedback_tol: 1.0, ..tight_distributed(20) };
    assert_eq!(solve_distributed(&scenario, &loose).unwrap().history.len(), 2);
}

/// `first` and `second` solved on `scenario`: both solutions, how far apart their maps are, and
/// how far the first is from `central`'s (largest raw landmark differences).
fn both_ways(
    scenario: &Scenario,
    central: &slam2d::CentralizedSolution,
    first: &DistributedOptions,
    second: &DistributedOptions,
) -> (slam2d::DistributedSolution, slam2d::DistributedSolution, f64, f64) {
    let a = solve_distributed(scenario, first).unwrap();
    let b = solve_distributed(scenario, second).unwrap();
    let apart = raw_difference(&a.merged.map.landmarks, &b.merged.map.landmarks).0;
    let off = raw_difference(&a.merged.map.landmarks, &central.map.landmarks).0;
    (a, b, apart, off)
}

/// Rounds that refit the previous condensation near the fixed point (the defaults,
/// [`slam2d::distributed::LocalOptions::refit_below`]: quasi-Newton steps) end where rounds that
/// condense anew every time do (Gauss-Newton steps): at the centralized optimum. Sparse maps
/// (keyframes every 10 poses) and auto ones (dense on box), the merge by substitution.
#[test]
fn refitted_rounds_reach_the_same_optimum() {
    use slam2d::distributed::Keyframes;
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::City] {
        let params = tests::small_params(kind);
        let scenario = simulate(kind, &params, 6).unwrap();
        let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
        for keyframes in [Keyframes::Every(10), Keyframes::Auto] {
            let mut refitted = DistributedOptions::default();
            refitted.local.partition.keyframes = keyframes;
            let mut condensed = refitted.clone();
            condensed.local.refit_below = None;
            let (a, b, apart, off) = both_ways(&scenario, &central, &refitted, &condensed);
            let kept = a.condensations.iter().filter(|c| c.refitted).count();
            eprintln!(
                "{kind:?} {keyframes}: {} rounds refitting ({kept} robots refitted in the last round), {} condensing; {apart:.1e} m apart, {off:.1e} m from the optimum",
                a.history.len() - 1,
                b.history.len() - 1
            );
            assert!(kept > 0, "{kind:?} {keyframes}: no round refitted");
            assert!(apart < 1e-8, "{kind:?} {keyframes}: {apart:e} m apart");
            assert!(off < 1e-6, "{kind:?} {keyframes}: {off:e} m from the optimum");
        }
    }
}

/// Rounds that linearise at the poses the Bayes net back-substitutes (the defaults, without
/// [`slam2d::distributed::LocalOptions::resolve_poses`]) end where rounds that solve the poses
/// with the landmarks held end: at the centralized optimum. Every round condenses anew here
/// (no refits), with dense maps, keyframes every 10 poses and auto ones.
#[test]
fn rounds_without_the_local_solve_reach_the_same_optimum() {
    use slam2d::distributed::Keyframes;
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::City] {
        let params = tests::small_params(kind);
        let scenario = simulate(kind, &params, 6).unwrap();
        let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
        for keyframes in [Keyframes::None, Keyframes::Every(10), Keyframes::Auto] {
            let mut stepped = DistributedOptions::default();
            stepped.local.partition.keyframes = keyframes;
            stepped.local.refit_below = None;
            assert!(!stepped.local.resolve_poses, "the defaults linearise at the back-substituted poses");
            let solved = DistributedOptions {
                local: slam2d::distributed::LocalOptions { resolve_poses: true, ..stepped.local.clone() },
                ..stepped.clone()
            };
            let (a, b, apart, off) = both_ways(&scenario, &central, &stepped, &solved);
            eprintln!(
                "{kind:?} {keyframes}: {} rounds stepping the poses, {} solving them; {apart:.1e} m apart, {off:.1e} m from the optimum",
                a.history.len() - 1,
                b.history.len() - 1
            );
            assert!(a.history.len() > 2, "{kind:?} {keyframes}: no feedback round taken");
            assert!(apart < 1e-8, "{kind:?} {keyframes}: {apart:e} m apart");
            assert!(off < 1e-6, "{kind:?} {keyframes}: {off:e} m from the optimum");
        }
    }
}

/// The first merge by substitution and the rounds' steps share one structure: with one
/// workspace ([`slam2d::distributed::merge_in`], then
/// [`slam2d::distributed::merge_step_in`]), the symbolic factorisation is built once, and the
/// maps are the same bits as with a fresh workspace for each.
#[test]
fn the_first_merge_and_the_rounds_share_one_symbolic_factorisation() {
    use slam2d::distributed::{condense, merge, merge_in, merge_step, merge_step_in, recondense};
    let kind = ScenarioKind::Hallway;
    let scenario = simulate(kind, &SimParams::for_kind(kind), 6).unwrap();
    let options = DistributedOptions::default();
    let condensed: Vec<_> = scenario.robots.iter().map(|r| condense(r, 1, &options.local).unwrap()).collect();
    let maps: Vec<_> = condensed.iter().map(|c| c.map.clone()).collect();
    let merge_options = slam2d::distributed::MergeOptions {
        shared_frame: Some(scenario.robots[0].name.clone()),
        ..options.merge.clone()
    };
    let mut workspace = factorgraph::Workspace::new();
    let first = merge_in(&maps, None, &merge_options, &mut workspace).unwrap();
    assert_eq!(first.map, merge(&maps, None, &merge_options).unwrap().map);
    assert_eq!(workspace.symbolic_builds(), 1);
    let mut at = first.map.clone();
    for round in 0..3 {
        let version = 2 + round;
        let maps: Vec<_> = scenario
            .robots
            .iter()
            .zip(&condensed)
            .map(|(r, c)| recondense(r, c, &at, version, &options.local).unwrap().map)
            .collect();
        let none = std::collections::BTreeSet::new();
        let shared = merge_step_in(&maps, None, &merge_options, &at, &none, &mut workspace).unwrap();
        let fresh = merge_step(&maps, None, &merge_options, &at, &none).unwrap();
        assert_eq!(shared.map, fresh.map, "round {round}");
        at = shared.map;
    }
    assert_eq!(workspace.symbolic_builds(), 1, "one symbolic factorisation for the merge and three steps");
}
