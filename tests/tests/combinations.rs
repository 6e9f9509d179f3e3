//! Every supported combination of the distributed solve's options runs, and they agree: the
//! keyframes, the merge method and QP back end, feedback rounds, association rejection and the
//! information's precision compose. Without feedback every combination gives the paper's merged map (the same density,
//! merged to each solver's stop); with feedback every one ends at the centralized optimum.

use slam2d::distributed::{Keyframes, MergeMethod, association_threshold};
use slam2d::score::raw_difference;
use slam2d::{DistributedOptions, ScenarioKind, SimParams, simulate, solve_centralized, solve_distributed};
use sqp::QpBackend;

#[test]
fn every_combination_of_options_runs_and_agrees() {
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 9).unwrap();
    let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let merges = [
        ("sqp direct", MergeMethod::Sqp, QpBackend::DirectElimination),
        ("sqp explicit", MergeMethod::Sqp, QpBackend::ExplicitSubstitution),
        ("sqp clarabel", MergeMethod::Sqp, QpBackend::Clarabel),
        ("substitution", MergeMethod::Substitution { polish_step_tol: 0.0 }, QpBackend::DirectElimination),
    ];
    let mut paper_maps = Vec::new();
    for keyframes in [Keyframes::None, Keyframes::Every(10), Keyframes::Auto] {
        for (name, method, backend) in merges {
            for feedback in [0, 3] {
                for (reject, single) in [(false, false), (false, true), (true, false), (true, true)] {
                    // Clarabel's interior point is the slow cross-check: once per keyframes.
                    if backend == QpBackend::Clarabel && (reject || feedback > 0 || single) {
                        continue;
                    }
                    let mut options = DistributedOptions::paper();
                    options.local.partition.keyframes = keyframes;
                    options.merge.method = method;
                    options.merge.sqp.backend = backend;
                    options.feedback_rounds = feedback;
                    options.merge.reject_associations = reject.then(|| association_threshold(1e-6));
                    options.local.single_precision = single;
                    let label = format!(
                        "keyframes {keyframes}, {name}, feedback {feedback}, reject {reject}, single {single}"
                    );
                    let d = solve_distributed(&scenario, &options).unwrap_or_else(|e| panic!("{label}: {e}"));
                    assert!(d.merged.rejected.is_empty(), "{label}: clean data, nothing to release");
                    let gap = raw_difference(&d.merged.map.landmarks, &central.map.landmarks).0;
                    if feedback > 0 {
                        assert!(gap < 1e-6, "{label}: {gap:e} m from the centralized optimum");
                    } else {
                        paper_maps.push((label, d.merged.map));
                    }
                }
            }
        }
    }
    // The paper's map, whichever keyframes, merge and precision: to each merge's default stop.
    // The SQP merge's step tolerance leaves 1e-9 to 1e-7 m on box; single precision moves it by
    // less. The merge by substitution stops once an iteration lowers the error by 1e-10 of it:
    // on box's error of about 500, a decrease of 5e-8 = ½ δᵀHδ, which leaves steps of a few
    // micrometres where a landmark's information is of the order of 1e4 m⁻² (1.0e-6 m with
    // keyframes every 10).
    let (first, reference) = &paper_maps[0];
    for (label, map) in &paper_maps[1..] {
        let d = raw_difference(&map.landmarks, &reference.landmarks).0;
        let tolerance = if label.contains("substitution") { 3e-6 } else { 1e-6 };
        assert!(d < tolerance, "{label} differs from {first} by {d:e} m");
    }
}

/// Pose factors measured by SE(2)'s logarithm (`--pose-error logmap`, GTSAM's objective) go
/// through the whole distributed pipeline: the defaults end at the centralized optimum of that
/// objective, much closer to it than to the optimum of the default objective.
#[test]
fn logmap_pose_errors_compose_with_the_distributed_defaults() {
    use slam2d::factors::PoseError;
    for kind in [ScenarioKind::Box, ScenarioKind::Hallway] {
        let scenario = simulate(kind, &SimParams::for_kind(kind), 2).unwrap();
        let mut central = tests::tight_centralized();
        central.factors.pose_error = PoseError::Logmap;
        let logmap = solve_centralized(&scenario, &central).unwrap();
        let coordinates = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
        let mut options = DistributedOptions::default();
        options.local.factors.pose_error = PoseError::Logmap;
        let d = solve_distributed(&scenario, &options).unwrap();
        let gap = raw_difference(&d.merged.map.landmarks, &logmap.map.landmarks).0;
        assert!(gap < 1e-6, "{kind:?}: {gap:e} m from the centralized optimum");
        let apart = raw_difference(&logmap.map.landmarks, &coordinates.map.landmarks).0;
        eprintln!("{kind:?}: {gap:e} m from the optimum, which is {apart:e} m from the default objective's");
        assert!(
            gap < 0.1 * apart,
            "{kind:?}: the two objectives' optima are {apart:e} m apart, the map {gap:e} m off"
        );
    }
}

/// Every supported combination of the asynchronous run's options runs on box and ends where it
/// should: keyframes, relinearisation with held segments (which need keyframes, and are refused
/// without them) and windowed versions (which need held segments), the merge, feedback rounds, kept information, association rejection and the
/// information's precision. With
/// feedback every combination ends at the centralized optimum (1e-6 m); without, at the paper's
/// accuracy (a few centimetres on box); the robots agree, and on clean data nothing is released.
#[test]
fn every_combination_of_run_options_runs() {
    use cfgslam_cli::team::{AsyncOptions, run_scenario};
    use slam2d::distributed::{KEEP_INFORMATION, Relinearise};
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 9).unwrap();
    let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let mut runs = 0;
    // Held segments with windowed versions (the defaults) or without; without held segments, no
    // window (refused: it starts after the segments the last version covered).
    for keyframes in [Keyframes::None, Keyframes::Auto] {
        for (thresholds, window) in [(false, false), (true, false), (true, true)] {
            for sqp in [false, true] {
                for feedback in [0, 20] {
                    for keep in [false, true] {
                        for (reject, single) in [(false, false), (false, true), (true, false), (true, true)] {
                            // The SQP merge is the slow cross-check: without rejection only.
                            if sqp && reject {
                                continue;
                            }
                            let mut o = AsyncOptions::default();
                            o.local.partition.keyframes = keyframes;
                            o.local.relinearise = thresholds.then(Relinearise::default);
                            o.local.held_segments = if thresholds { 2 } else { 0 };
                            o.local.window = window;
                            if sqp {
                                o.merge.method = MergeMethod::Sqp;
                            }
                            o.feedback_rounds = feedback;
                            o.local.keep_information = keep.then_some(KEEP_INFORMATION);
                            o.merge.reject_associations = reject.then(|| association_threshold(1e-6));
                            o.local.single_precision = single;
                            let label = format!(
                                "keyframes {keyframes}, thresholds {thresholds}, window {window}, sqp {sqp}, \
                                 feedback {feedback}, keep information {keep}, reject {reject}, single {single}"
                            );
                            if thresholds && keyframes == Keyframes::None {
                                assert!(o.validate().is_err(), "{label}: held segments need keyframes");
                                continue;
                            }
                            o.validate().unwrap_or_else(|e| panic!("{label}: {e}"));
                            let r = run_scenario(&scenario, &o, |_, _| {})
                                .unwrap_or_else(|e| panic!("{label}: {e}"));
                            runs += 1;
                            assert!(
                                r.outcome.converged && r.disagreement < 1e-9,
                                "{label}: {}",
                                r.disagreement
                            );
                            for f in &r.finals {
                                let m = f.as_ref().unwrap_or_else(|| panic!("{label}: a robot has no map"));
                                assert!(m.rejected.is_empty(), "{label}: clean data, nothing to release");
                                let gap = raw_difference(&m.map.landmarks, &central.map.landmarks).0;
                                let limit = if feedback > 0 { 1e-6 } else { 0.05 };
                                assert!(gap < limit, "{label}: {gap:e} m from the centralized optimum");
                            }
                        }
                    }
                }
            }
        }
    }
    assert_eq!(runs, 96);
    let mut o = AsyncOptions::default();
    o.local.window = true;
    o.local.held_segments = 0;
    assert!(o.validate().is_err(), "windowed versions need held segments");
    o.local.held_segments = 2;
    o.local.warm_start = false;
    assert!(o.validate().is_err(), "windowed versions need warm starts");
    for tol in [0.0, 1.0, f64::NAN] {
        let o = AsyncOptions { mission_merge_tol: tol, ..AsyncOptions::default() };
        let e = o.validate().unwrap_err().to_string();
        assert!(e.contains("mission's merge tolerance"), "{tol}: {e}");
    }
}
