//! The distributed map merge against the centralized solution, across SQP back ends, with
//! information counted once and partial slots.

use slam2d::distributed::{ContributedMap, LocalOptions, MergeOptions, condense, merge};
use slam2d::score::{aligned_error, raw_difference};
use slam2d::sim::ObservationModel;
use slam2d::{
    CentralizedOptions, DistributedOptions, ScenarioKind, SimParams, simulate, solve_centralized,
    solve_distributed,
};
use sqp::QpBackend;

/// Exactness on a linear problem: the tracking scenario with `EDGE_SE2_XY` observations. Each
/// robot has one (fixed) pose and sees points linearly, so its condensed factor is exactly its
/// measurement term, and `T^r ⊕ l = l^r` reproduces the centralized measurement model
/// `x_r⁻¹ ⊕ l` exactly (a single pose at the local origin is the base frame). Both problems are
/// then the same least-squares problem: the maps agree to round-off once both are converged
/// tightly.
#[test]
fn distributed_equals_centralized_on_a_linear_problem() {
    let params = SimParams {
        observation: ObservationModel::PointInPose,
        ..SimParams::for_kind(ScenarioKind::Tracking)
    };
    let scenario = simulate(ScenarioKind::Tracking, &params, 4).unwrap();
    let central =
        solve_centralized(&scenario, &CentralizedOptions { polish_step_tol: 1e-12, ..Default::default() })
            .unwrap();
    let mut options = DistributedOptions::paper();
    options.merge.sqp.step_tol = 1e-13;
    options.merge.sqp.stationarity_tol = 1e-12;
    let dist = solve_distributed(&scenario, &options).unwrap();
    assert!(dist.merged.report.converged());
    let (max, _, n) = raw_difference(&dist.merged.map.landmarks, &central.map.landmarks);
    assert_eq!(n, 200);
    eprintln!("linear tracking: distributed vs centralized max {max:.2e} m");
    assert!(max < 1e-9, "{max}");
}

/// On box, hallway and tracking, the paper's method agrees with the centralized solution. The
/// bound: the difference comes only from each robot linearising at its own optimum, so the
/// *shape* of the map (difference after a rigid alignment of one map onto the other) must be
/// small next to the estimation error itself: aligned max difference < 0.5 × the centralized
/// landmark RMSE (the reference measured 0.5/1.9/28 mm against 24/55/103 mm). As they stand
/// (raw), the maps also differ by the placement of the whole map in the anchor's frame, which a
/// small rotation about the anchor's start magnifies over a long hallway; we bound it by
/// 5 × RMSE, and the distributed map's own RMSE by 1.5 × the centralized one.
#[test]
fn distributed_agrees_with_centralized_on_the_paper_scenarios() {
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::Tracking] {
        let scenario = simulate(kind, &SimParams::for_kind(kind), 2).unwrap();
        let truth = scenario.truth_landmarks.clone().unwrap();
        let central = solve_centralized(&scenario, &CentralizedOptions::default()).unwrap();
        let dist = solve_distributed(&scenario, &DistributedOptions::paper()).unwrap();
        assert!(dist.merged.report.converged(), "{kind:?}");
        let (max, rms, _) = raw_difference(&dist.merged.map.landmarks, &central.map.landmarks);
        let shape = aligned_error(&dist.merged.map.landmarks, &central.map.landmarks).unwrap();
        let rc = aligned_error(&central.map.landmarks, &truth).unwrap().rmse;
        let rd = aligned_error(&dist.merged.map.landmarks, &truth).unwrap().rmse;
        eprintln!(
            "{kind:?}: raw max/rms {:.1}/{:.1} mm, aligned max/rms {:.1}/{:.1} mm; RMSE centralized {:.1} mm, distributed {:.1} mm; contributed {} B vs raw {} B",
            max * 1e3,
            rms * 1e3,
            shape.max * 1e3,
            shape.rmse * 1e3,
            rc * 1e3,
            rd * 1e3,
            dist.contributed_bytes(),
            dist.raw_bytes()
        );
        assert!(shape.max < 0.5 * rc, "{kind:?}: aligned {} vs rmse {rc}", shape.max);
        assert!(max < 5.0 * rc, "{kind:?}: raw {max} vs rmse {rc}");
        assert!(rd < 1.5 * rc);
        // Covariances exist and are positive definite.
        for c in dist.merged.covariances.values() {
            assert!(c[(0, 0)] > 0.0 && c.determinant() > 0.0);
        }
    }
}

fn box_maps(seed: u64) -> (slam2d::Scenario, Vec<ContributedMap>) {
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), seed).unwrap();
    let maps =
        scenario.robots.iter().map(|r| condense(r, 1, &LocalOptions::default()).unwrap().map).collect();
    (scenario, maps)
}

/// Direct elimination and Clarabel give the same global map.
#[test]
fn both_sqp_back_ends_give_the_same_map() {
    let (_, maps) = box_maps(3);
    let direct = merge(&maps, None, &MergeOptions::default()).unwrap();
    let clarabel = merge(&maps, None, &MergeOptions::default().with_backend(QpBackend::Clarabel)).unwrap();
    let (max, _, _) = raw_difference(&direct.map.landmarks, &clarabel.map.landmarks);
    eprintln!("direct vs Clarabel: {max:.2e} m");
    assert!(max < 1e-7, "{max}");
}

/// An old and a new version of one robot's map: only the newer counts, and the information on
/// the landmarks is the sum over distinct robots.
#[test]
fn information_is_counted_once() {
    let (scenario, maps) = box_maps(4);
    let mut old = condense(&scenario.robots[1], 0, &LocalOptions::default()).unwrap().map;
    // Make the old version different, so that using it would show.
    for e in &mut old.estimates {
        e[0] += 0.5;
    }
    let mut with_old = maps.clone();
    with_old.push(old);
    let a = merge(&maps, None, &MergeOptions::default()).unwrap();
    let b = merge(&with_old, None, &MergeOptions::default()).unwrap();
    assert_eq!(a.merged, b.merged);
    assert_eq!(a.map.landmarks, b.map.landmarks);
    // Duplicates of the same version are counted once too.
    let mut twice = maps.clone();
    twice.push(maps[2].clone());
    let c = merge(&twice, None, &MergeOptions::default()).unwrap();
    assert_eq!(c.map.landmarks, a.map.landmarks);
    // The landmark covariance shrinks when a robot's map is added (information adds up).
    let fewer = merge(&maps[..3], None, &MergeOptions::default()).unwrap();
    let shared_landmark = fewer.covariances.keys().find(|j| maps[3].landmark_ids().contains(j)).copied();
    if let Some(j) = shared_landmark {
        assert!(a.covariances[&j].determinant() < fewer.covariances[&j].determinant());
    }
}

/// Global maps from subsets of slots are valid maps of the robots they contain: they hold those
/// robots' landmarks and agree in shape with the centralized solution of those robots alone
/// (the bound of the test above).
#[test]
fn partial_slots_give_valid_maps() {
    let (scenario, maps) = box_maps(5);
    for subset in [vec![0usize], vec![0, 1], vec![1, 3], vec![0, 2, 3]] {
        let chosen: Vec<ContributedMap> = subset.iter().map(|&i| maps[i].clone()).collect();
        let m = merge(&chosen, None, &MergeOptions::default()).unwrap();
        let expected: std::collections::BTreeSet<u64> =
            chosen.iter().flat_map(|c| c.landmark_ids()).collect();
        let got: std::collections::BTreeSet<u64> = m.map.landmarks.keys().copied().collect();
        if m.excluded.is_empty() {
            assert_eq!(got, expected, "{subset:?}");
        }
        assert_eq!(m.map.bases.len() + m.excluded.len(), subset.len());
        let mut sub = scenario.clone();
        sub.robots = subset.iter().map(|&i| scenario.robots[i].clone()).collect();
        let central = solve_centralized(&sub, &CentralizedOptions::default()).unwrap();
        let truth = scenario.truth_landmarks.clone().unwrap();
        let rc = aligned_error(&central.map.landmarks, &truth).unwrap().rmse;
        let shape = aligned_error(&m.map.landmarks, &central.map.landmarks).unwrap();
        assert!(shape.max < 0.5 * rc, "{subset:?}: {} vs {rc}", shape.max);
    }
}

/// A robot that shares fewer than two landmarks is left out and named, not allowed to make the
/// problem singular.
#[test]
fn isolated_robots_are_excluded() {
    let (_, maps) = box_maps(6);
    let mut lonely = maps[1].clone();
    lonely.robot = "zz_lonely".into();
    // Keep one landmark only, renamed to an id nobody else has.
    lonely.variables.truncate(1);
    lonely.estimates.truncate(1);
    lonely.variables[0] = slam2d::distributed::SharedVariable::Landmark(9_999);
    let f = &maps[1].factors[0];
    let cols = f.variables.len() * 2;
    lonely.factors = vec![slam2d::distributed::MapFactor {
        variables: vec![0],
        r: vec![f.r[0], f.r[1], 0.0, f.r[cols + 1]],
        d: vec![f.d[0], f.d[1]],
        free: false,
        point: None,
        regauged: false,
    }];
    let mut all = maps.clone();
    all.push(lonely);
    let m = merge(&all, None, &MergeOptions::default()).unwrap();
    assert_eq!(m.excluded, vec!["zz_lonely".to_string()]);
    assert!(!m.map.landmarks.contains_key(&9_999));
}

/// The frame constraint's Jacobians against central differences (the shared helper), including
/// base-frame headings near ±π.
#[test]
fn frame_constraint_jacobians_match_numerical_differentiation() {
    use factorgraph::testing::assert_jacobians_match;
    use factorgraph::{Key, Values};
    use slam2d::distributed::FrameConstraint;
    use slam2d::{Point2, Pose2};
    use sqp::ConstraintAsFactor;
    let (t, l, lr) = (Key::labeled('t', 1, 0), Key::symbol('l', 3), Key::labeled('l', 1, 3));
    for theta in [0.3, 3.1414, -3.1414, -1.2] {
        let mut v = Values::new();
        v.insert(t, Pose2::new(1.5, -2.0, theta));
        v.insert(l, Point2::new(7.0, 4.0));
        v.insert(lr, Point2::new(-3.0, 0.5));
        let c = FrameConstraint::new(t, l, lr);
        assert_jacobians_match(&ConstraintAsFactor::new(&c).unwrap(), &v, 1e-6, 1e-7);
    }
}

/// Sharing the latest pose too (cooperative localisation): the contributed map carries it, the
/// merge accepts it as a private variable of that robot, and the landmarks are unchanged (the
/// pose adds no information on them).
#[test]
fn sharing_the_latest_pose_keeps_the_landmark_map() {
    use slam2d::distributed::{Partition, SharedVariable};
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 8).unwrap();
    let with_pose = LocalOptions {
        partition: Partition { latest_pose: true, ..Partition::default() },
        ..LocalOptions::default()
    };
    let maps: Vec<ContributedMap> =
        scenario.robots.iter().map(|r| condense(r, 1, &with_pose).unwrap().map).collect();
    assert!(maps.iter().all(|m| matches!(m.variables.last(), Some(SharedVariable::Pose(_)))));
    let plain: Vec<ContributedMap> =
        scenario.robots.iter().map(|r| condense(r, 1, &LocalOptions::default()).unwrap().map).collect();
    let a = merge(&maps, None, &MergeOptions::default()).unwrap();
    let b = merge(&plain, None, &MergeOptions::default()).unwrap();
    let (max, _, _) = raw_difference(&a.map.landmarks, &b.map.landmarks);
    assert!(max < 1e-6, "{max}");
}

/// The SQP merge (constraints eliminated directly inside each QP) against the reference
/// formulation (constraints substituted, unconstrained LM + Gauss-Newton): the same optimum, on
/// dense maps and on sparse ones (keyframes every 10 poses).
#[test]
fn sqp_merge_equals_merge_by_substitution() {
    use slam2d::distributed::{Keyframes, merge_by_substitution};
    for keyframes in [Keyframes::None, Keyframes::Every(10)] {
        for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::City] {
            let params = tests::small_params(kind);
            let scenario = simulate(kind, &params, 7).unwrap();
            let mut local = LocalOptions::default();
            local.partition.keyframes = keyframes;
            let maps: Vec<ContributedMap> =
                scenario.robots.iter().map(|r| condense(r, 1, &local).unwrap().map).collect();
            let mut options = MergeOptions::default();
            options.sqp.step_tol = 1e-13;
            let sqp = merge(&maps, None, &options).unwrap();
            let sub = merge_by_substitution(&maps, None, &options, 1e-12).unwrap();
            let (max, _, _) = raw_difference(&sqp.map.landmarks, &sub.map.landmarks);
            // The same density on the global landmarks, linearised at the same optimum: the same
            // marginal covariances, to round-off of two eliminations (relative 1e-6).
            assert_eq!(sqp.covariances.len(), sub.covariances.len());
            assert!(!sub.covariances.is_empty());
            let cov = sqp
                .covariances
                .iter()
                .map(|(j, c)| (c - sub.covariances[j]).amax() / c.amax())
                .fold(0.0, f64::max);
            eprintln!(
                "{kind:?} {keyframes:?}: SQP vs substitution {max:.2e} m, covariances {cov:.1e} relative"
            );
            assert!(cov < 1e-6, "{kind:?} {keyframes:?}: covariances differ by {cov:e} relative");
            // Measured (dense) 3.6e-11 (box) and 2.1e-9 m (hallway): SQP converges only
            // linearly along the constraint curvature and stops on a 1e-13 step, which a long
            // hallway's lever arm makes nanometres. 1e-7 m leaves a margin of 50.
            assert!(max < 1e-7, "{kind:?} {keyframes:?}: {max}");
        }
    }
}

/// Gross outliers in landmark sightings (5% of one robot's ranges off by 3 m): a Cauchy kernel
/// on the observations keeps both the centralized and the distributed maps near the truth,
/// where plain least squares is pulled away.
#[test]
fn a_cauchy_kernel_rejects_gross_range_outliers() {
    use slam2d::RobotMeasurement;
    use slam2d::graph::FactorOptions;
    let mut scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 11).unwrap();
    for (k, m) in scenario.robots[1].measurements.iter_mut().enumerate() {
        if let RobotMeasurement::BearingRange { range, .. } = m
            && k % 20 == 0
        {
            *range += 3.0;
        }
    }
    let truth = scenario.truth_landmarks.clone().unwrap();
    let robust = FactorOptions {
        robust: Some(factorgraph::RobustKernel::Cauchy { k: 1.0 }),
        gnc: None,
        ..FactorOptions::default()
    };
    let plain_c = solve_centralized(&scenario, &CentralizedOptions::default()).unwrap();
    let robust_c =
        solve_centralized(&scenario, &CentralizedOptions { factors: robust, ..Default::default() }).unwrap();
    let mut d = DistributedOptions::paper();
    d.local.factors = robust;
    let robust_d = solve_distributed(&scenario, &d).unwrap();
    let rmse = |m: &std::collections::BTreeMap<u64, slam2d::Point2>| aligned_error(m, &truth).unwrap().rmse;
    let (p, rc, rd) =
        (rmse(&plain_c.map.landmarks), rmse(&robust_c.map.landmarks), rmse(&robust_d.merged.map.landmarks));
    eprintln!(
        "outliers: plain {:.1} mm, Cauchy centralized {:.1} mm, Cauchy distributed {:.1} mm",
        p * 1e3,
        rc * 1e3,
        rd * 1e3
    );
    assert!(rc < 0.7 * p && rd < 0.7 * p, "{p} {rc} {rd}");
    assert!(rc < 0.04 && rd < 0.04);
}

/// Robots condensed side by side give the same solution, bit for bit, whatever the thread count:
/// every condensation runs on one thread, and the results come back in robot order (with sparse
/// maps and a feedback round, so recondensation runs side by side too).
#[test]
fn the_thread_count_does_not_change_the_solution() {
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 5).unwrap();
    let solve = |threads: usize| {
        let mut options = DistributedOptions { threads, feedback_rounds: 1, ..Default::default() };
        options.local.partition.keyframes = slam2d::distributed::Keyframes::Auto;
        solve_distributed(&scenario, &options).unwrap()
    };
    let one = solve(1);
    for threads in [2, 3] {
        let many = solve(threads);
        assert_eq!(one.merged.map, many.merged.map, "{threads} threads");
        for (a, b) in one.condensations.iter().zip(&many.condensations) {
            assert_eq!(a.map, b.map, "{threads} threads: {}'s map", a.map.robot);
        }
    }
}

/// The defaults (sparse maps, the merge by substitution, feedback rounds until the map moves by
/// at most 1e-9 m) end at the centralized optimum (polished to a step below 1e-10) to 1e-6 m on
/// the four scenario kinds, from contributed maps no larger than the paper's dense ones.
#[test]
fn the_defaults_reach_the_centralized_optimum() {
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway, ScenarioKind::Tracking, ScenarioKind::City] {
        let params = match kind {
            ScenarioKind::City => {
                SimParams { robots: 3, steps: 300, landmarks: 100, ..SimParams::for_kind(kind) }
            }
            _ => SimParams::for_kind(kind),
        };
        let scenario = simulate(kind, &params, 8).unwrap();
        let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
        let defaults = solve_distributed(&scenario, &DistributedOptions::default()).unwrap();
        let paper = solve_distributed(&scenario, &DistributedOptions::paper()).unwrap();
        let gap = |m: &slam2d::GlobalMap| raw_difference(&m.landmarks, &central.map.landmarks).0;
        let floats =
            |d: &slam2d::DistributedSolution| d.condensations.iter().map(|c| c.map.floats()).sum::<usize>();
        eprintln!(
            "{kind:?}: defaults {:.1e} m from the centralized optimum after {} rounds ({} numbers), the paper's {:.1e} m ({} numbers)",
            gap(&defaults.merged.map),
            defaults.history.len() - 1,
            floats(&defaults),
            gap(&paper.merged.map),
            floats(&paper)
        );
        assert!(gap(&defaults.merged.map) < 1e-6, "{kind:?}");
        assert!(floats(&defaults) <= floats(&paper), "{kind:?}");
    }
}

/// Far from the origin (every robot's frame 1e6 m out, as GPS-referenced frames are): the defaults
/// still end at the centralized optimum. The merge by substitution solves in a frame centred on
/// the landmarks; without that its Gauss-Newton steps lost their precision to the lever arm of
/// the base frames' rotations (3.4e-5 m after one round, diverging after more).
#[test]
fn the_defaults_reach_the_centralized_optimum_far_from_the_origin() {
    let scenario = moved(slam2d::Pose2::new(1e6, -2e6, 0.0));
    let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let defaults = solve_distributed(&scenario, &DistributedOptions::default()).unwrap();
    let gap = raw_difference(&defaults.merged.map.landmarks, &central.map.landmarks).0;
    eprintln!(
        "1e6 m out: defaults {gap:.1e} m from the centralized optimum after {} rounds",
        defaults.history.len() - 1
    );
    assert!(gap < 1e-6, "{gap:e}");
}

/// Box seed 1 with every robot's frame moved by `out` (poses and landmark estimates).
fn moved(out: slam2d::Pose2) -> slam2d::Scenario {
    let mut scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 1).unwrap();
    for robot in &mut scenario.robots {
        for pose in robot.poses.values_mut() {
            *pose = out.compose(pose);
        }
        for point in robot.landmarks.values_mut() {
            *point = out.transform_from(point);
        }
    }
    scenario
}

/// Headings at and about ±π (every frame turned by π, just under it, and just over -π, so poses
/// straddle the wrap-around): the defaults and the paper's method end where the centralized
/// solve does.
#[test]
fn headings_about_plus_minus_pi_change_nothing() {
    use std::f64::consts::PI;
    for turn in [PI, PI - 1e-9, -PI + 1e-9] {
        let scenario = moved(slam2d::Pose2::new(3.0, -1.0, turn));
        let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
        let defaults = solve_distributed(&scenario, &DistributedOptions::default()).unwrap();
        let paper = solve_distributed(&scenario, &DistributedOptions::paper()).unwrap();
        let gap = |m: &slam2d::GlobalMap| raw_difference(&m.landmarks, &central.map.landmarks).0;
        assert!(gap(&defaults.merged.map) < 1e-6, "turned {turn}: {:e}", gap(&defaults.merged.map));
        assert!(gap(&paper.merged.map) < 0.05, "turned {turn}: {:e}", gap(&paper.merged.map));
    }
}

/// The same robot file given twice under two names is refused, naming both robots: merged, its
/// measurements would count twice.
#[test]
fn a_robot_given_twice_is_refused() {
    let mut s = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 1).unwrap();
    let mut twin = s.robots[1].clone();
    twin.name = "r9".into();
    s.robots.push(twin);
    for options in [slam2d::DistributedOptions::default(), slam2d::DistributedOptions::paper()] {
        let e = slam2d::solve_distributed(&s, &options).unwrap_err();
        assert!(
            matches!(&e, slam2d::Slam2dError::DoubleCounted { first, second, .. } if first == "r1" && second == "r9"),
            "{e}"
        );
        assert!(e.to_string().contains("the same measurements under two names"), "{e}");
    }
    // Let through for measurement only, it counts r1's data twice: no landmark's variance grows,
    // and those r1 sees shrink (box: by 0.6% on average; the anchor's frame, placed by the
    // others' data too, holds most of a landmark's variance there).
    let mut options = slam2d::DistributedOptions::default();
    options.merge.allow_double_counting = true;
    let twice = slam2d::solve_distributed(&s, &options).unwrap();
    s.robots.pop();
    let once = slam2d::solve_distributed(&s, &slam2d::DistributedOptions::default()).unwrap();
    let ratios: Vec<f64> = s.robots[1]
        .landmark_ids()
        .iter()
        .map(|j| twice.merged.covariances[j].trace() / once.merged.covariances[j].trace())
        .collect();
    assert!(ratios.iter().all(|r| *r < 1.0 + 1e-9), "{ratios:?}");
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    assert!(mean < 0.999, "r1's landmarks: mean variance ratio {mean}");
}

/// A robot whose own graph, started from its dead reckoning, stops in a wrong basin (χ² per
/// degree of freedom above [`slam2d::graph::Fit::WRONG_BASIN_PER_DOF`]) is solved again from the
/// incremental start, and the better optimum kept: on city 16 x 2000 seed 3 one such robot sent
/// the defaults' map 1.2 m from the centralized optimum, where the feedback rounds diverged after
/// three. About 20 s (`cargo test --release -p tests -- --ignored a_wrong_basin --nocapture`).
#[test]
#[ignore = "a minute: a city of 16 robots x 2,000 steps"]
fn a_wrong_basin_of_dead_reckoning_is_left_for_the_incremental_start() {
    let params = slam2d::SimParams {
        robots: 16,
        steps: 2000,
        landmarks: 2000,
        ..slam2d::SimParams::for_kind(slam2d::ScenarioKind::City)
    };
    let scenario = slam2d::simulate(slam2d::ScenarioKind::City, &params, 3).unwrap();
    let central = slam2d::solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let team = slam2d::solve_distributed(&scenario, &slam2d::DistributedOptions::default()).unwrap();
    let off = slam2d::score::raw_difference(&team.merged.map.landmarks, &central.map.landmarks).0;
    let rounds = team.history.len() - 1;
    eprintln!("city 16 x 2000 seed 3: {rounds} rounds, {off:.1e} m from the centralized optimum");
    assert!(off < 1e-6, "{off:e} m from the centralized optimum");
}
