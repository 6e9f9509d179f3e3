//! Real-data hardships on simulations: heading drift that puts dead reckoning in a wrong basin,
//! and gross outliers.

use slam2d::centralized::{CentralizedOptions, solve_centralized};
use slam2d::graph::FactorOptions;
use slam2d::incremental::{IncrementalOptions, Initialisation};
use slam2d::score::aligned_error;
use slam2d::sim::{ScenarioKind, SimParams, simulate};

fn rmse(map: &slam2d::GlobalMap, scenario: &slam2d::Scenario) -> f64 {
    aligned_error(&map.landmarks, scenario.truth_landmarks.as_ref().unwrap()).unwrap().rmse
}

/// Odometry whose heading drifts by 0.1 rad a step (σ), a 120° field of view: on seed 2 the
/// batch solve from dead reckoning settles in a wrong minimum (the map 32 m off, error 952),
/// growing windows in time order find the better one (0.27 m, error 798). On every seed the
/// incremental start ends at an error no higher (to 1e-3) than the start from the file, and at
/// the same error (to 1e-6) whether its windows keep every observation from held poses or the
/// latest 20 per landmark.
#[test]
fn incremental_initialisation_survives_heading_drift() {
    let kind = ScenarioKind::City;
    let params = SimParams {
        robots: 2,
        steps: 300,
        landmarks: 80,
        odometry_theta_sigma: 0.1,
        max_range: 15.0,
        fov_degrees: 120.0,
        ..SimParams::for_kind(kind)
    };
    for seed in 1..=3 {
        let scenario = simulate(kind, &params, seed).unwrap();
        let factors = FactorOptions {
            robust: Some(factorgraph::RobustKernel::Cauchy { k: 1.0 }),
            gnc: None,
            ..FactorOptions::default()
        };
        let from_file =
            solve_centralized(&scenario, &CentralizedOptions { factors, ..Default::default() }).unwrap();
        let incremental = solve_centralized(
            &scenario,
            &CentralizedOptions {
                factors,
                init: Initialisation::Incremental(IncrementalOptions::default()),
                ..Default::default()
            },
        )
        .unwrap();
        // Every observation from held poses in every window, against the default's latest 20 per
        // landmark: the same optimum.
        let every = solve_centralized(
            &scenario,
            &CentralizedOptions {
                factors,
                init: Initialisation::Incremental(IncrementalOptions {
                    held_observations: usize::MAX,
                    ..IncrementalOptions::default()
                }),
                ..Default::default()
            },
        )
        .unwrap();
        let e_every = every.report.final_error;
        let (e_file, e_inc) = (from_file.report.final_error, incremental.report.final_error);
        assert!(
            (e_every - e_inc).abs() <= 1e-6 * e_inc,
            "seed {seed}: {e_every} with every observation, {e_inc}"
        );
        let (r_file, r_inc) = (rmse(&from_file.map, &scenario), rmse(&incremental.map, &scenario));
        eprintln!(
            "seed {seed}: from file {r_file:.3} m (error {e_file:.1}), incremental {r_inc:.3} m ({e_inc:.1})"
        );
        // (Cauchy LM stops at relative decrease 1e-10 per step, not at the exact minimum.)
        assert!(e_inc <= e_file * (1.0 + 1e-3), "seed {seed}: {e_inc} > {e_file}");
        assert!(r_inc < 0.5, "seed {seed}: incremental RMSE {r_inc}");
        if seed == 2 {
            assert!(r_file > 5.0 && e_file > 1.1 * e_inc, "seed 2 from the file: {r_file} m, {e_file}");
        }
    }
}

/// Wrong inter-robot associations on the box scenario, seed `seed`: in the last robot's
/// observations, pairs of shared landmarks (each picked with probability 0.3) have their labels
/// swapped. The merge with rejection must release exactly those copies (precision and recall 1)
/// and match the clean data's map; without rejection the map bends by metres; on clean data
/// nothing is released.
fn check_wrong_associations(kind: ScenarioKind, seed: u64) {
    // The defaults: sparse maps, the merge by substitution and its score test.
    check_wrong_associations_with(
        kind,
        seed,
        slam2d::distributed::Keyframes::Auto,
        slam2d::distributed::MergeMethod::Substitution { polish_step_tol: 0.0 },
    );
}

/// [`check_wrong_associations`] with contributed maps of these keyframes, merged this way.
fn check_wrong_associations_with(
    kind: ScenarioKind,
    seed: u64,
    keyframes: slam2d::distributed::Keyframes,
    method: slam2d::distributed::MergeMethod,
) {
    use slam2d::distributed::{DistributedOptions, association_threshold, solve_distributed};
    use slam2d::sim::inject_wrong_associations;
    let clean = simulate(kind, &SimParams::for_kind(kind), seed).unwrap();
    let mut scenario = clean.clone();
    let last = scenario.robots.len() - 1;
    let wrong = inject_wrong_associations(&mut scenario, last, 0.3, seed).unwrap();
    assert!(wrong.len() >= 2, "seed {seed}: {} wrong", wrong.len());
    let mut plain_options = DistributedOptions::paper();
    plain_options.local.partition.keyframes = keyframes;
    plain_options.merge.method = method;
    let plain = solve_distributed(&scenario, &plain_options).unwrap();
    let mut options = plain_options.clone();
    options.merge.reject_associations = Some(association_threshold(1e-6));
    let robust = solve_distributed(&scenario, &options).unwrap();
    let reference = solve_distributed(&clean, &plain_options).unwrap();

    let truth: std::collections::BTreeSet<(String, u64)> =
        wrong.iter().map(|w| (w.robot.clone(), w.written)).collect();
    let found: std::collections::BTreeSet<(String, u64)> =
        robust.merged.rejected.iter().map(|t| (t.robot.clone(), t.landmark)).collect();
    let hits = found.intersection(&truth).count();
    let (precision, recall) = (hits as f64 / found.len().max(1) as f64, hits as f64 / truth.len() as f64);
    let (r_plain, r_robust, r_clean) = (
        rmse(&plain.merged.map, &scenario),
        rmse(&robust.merged.map, &scenario),
        rmse(&reference.merged.map, &clean),
    );
    eprintln!(
        "{kind:?} seed {seed}, keyframes {keyframes:?}, {method:?}: {} wrong, {} released, precision {precision:.2}, recall {recall:.2}; landmark RMSE \
         {:.1} mm without rejection, {:.1} mm with, {:.1} mm on the clean data; {} merges, {:.3} s against {:.3} s \
         for the plain merge of the same maps and {:.3} s on the clean data",
        truth.len(),
        found.len(),
        r_plain * 1e3,
        r_robust * 1e3,
        r_clean * 1e3,
        robust.merged.merges,
        robust.merged.seconds,
        plain.merged.seconds,
        reference.merged.seconds,
    );
    assert_eq!((precision, recall), (1.0, 1.0), "seed {seed}: released {found:?}, wrong {truth:?}");
    assert!(r_plain > 3.0 * r_clean, "seed {seed}: the wrong associations should bend the plain merge");
    assert!(r_robust < 1.2 * r_clean, "seed {seed}: {r_robust} vs clean {r_clean}");
    for t in &robust.merged.rejected {
        assert!(t.drop > association_threshold(1e-6));
    }
    // On clean data the test releases nothing.
    let mut clean_options = plain_options;
    clean_options.merge.reject_associations = Some(association_threshold(1e-6));
    assert!(solve_distributed(&clean, &clean_options).unwrap().merged.rejected.is_empty());
}

#[test]
fn wrong_associations_are_found_and_released_in_the_merge() {
    check_wrong_associations(ScenarioKind::Box, 2);
}

/// City seed 4: the last robot's 14 wrong copies are nearly half of its shared ones, so a
/// merge with every association tied bends towards them and a greedy release from it blamed
/// right copies (21 released, 7 of them wrong); the consensus of the maps releases exactly the
/// wrong ones before the first merge.
#[test]
fn wrong_associations_nearly_half_of_a_robots_are_found_in_a_city() {
    check_wrong_associations(ScenarioKind::City, 4);
}

/// Association rejection with sparse contributed maps (issue: `--reject-associations
/// --keyframes 10` stopped with "r0's contributed map has a singular information", as each free
/// segment's information was inverted on its own): the same copies are released as with dense
/// maps, and the map is as good.
#[test]
fn wrong_associations_are_released_from_sparse_maps() {
    use slam2d::distributed::{Keyframes, MergeMethod};
    let substitution = MergeMethod::Substitution { polish_step_tol: 0.0 };
    for keyframes in [Keyframes::None, Keyframes::Every(10)] {
        check_wrong_associations_with(ScenarioKind::Box, 2, keyframes, substitution);
    }
    // The SQP merge (the paper's) with its trial merges releases the same copies.
    check_wrong_associations_with(ScenarioKind::Box, 2, Keyframes::Auto, MergeMethod::Sqp);
}

/// Five seeds of box and of a city (half a minute): `cargo test --release -p tests -- --ignored
/// wrong_associations --nocapture` prints the table of docs/RESULTS.md.
#[test]
#[ignore]
fn wrong_associations_on_five_seeds() {
    for kind in [ScenarioKind::Box, ScenarioKind::City] {
        for seed in 1..=5 {
            check_wrong_associations(kind, seed);
        }
    }
}
