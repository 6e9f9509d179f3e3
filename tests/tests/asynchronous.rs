//! Asynchronous runs of the whole system over the simulated network.

use cfgslam_cli::team::{AsyncOptions, WorkKind, revealed, run_scenario};
use comms::sim::Faults;
use slam2d::distributed::{condense, merge};
use slam2d::score::raw_difference;
use slam2d::{DistributedOptions, ScenarioKind, SimParams, simulate, solve_distributed};

/// With a perfect, complete network every robot ends with every robot's final map, all global
/// maps are identical, and equal to the offline distributed solve of the whole scenario.
#[test]
fn a_perfect_network_reproduces_the_offline_solution() {
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 3).unwrap();
    let run = run_scenario(&scenario, &AsyncOptions::paper(), |_, _| {}).unwrap();
    assert!(run.outcome.converged);
    assert_eq!(run.disagreement, 0.0);
    let offline = solve_distributed(&scenario, &DistributedOptions::paper()).unwrap();
    let ours = run.finals[0].as_ref().unwrap();
    let (max, _, _) = raw_difference(&ours.map.landmarks, &offline.merged.map.landmarks);
    assert!(max < 1e-9, "{max}");
    eprintln!("box over gossip: {} bytes sent vs naive {} bytes", run.bytes_sent(), run.naive_bytes);
}

/// Each timeline sample carries the robot's bytes at its tick: they grow over the run, the
/// mission's samples already count what was sent by then, and the last sample is the total.
#[test]
fn timeline_samples_carry_the_bytes_of_their_tick() {
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 3).unwrap();
    let run = run_scenario(&scenario, &AsyncOptions::default(), |_, _| {}).unwrap();
    for (i, timeline) in run.timelines.iter().enumerate() {
        let sent: Vec<u64> = timeline.iter().map(|s| s.bytes_sent).collect();
        assert!(sent.windows(2).all(|w| w[0] <= w[1]), "robot {i}: {sent:?}");
        assert_eq!(sent.last().copied(), Some(run.outcome.nodes[i].0.bytes_sent), "robot {i}");
        let during = timeline.iter().filter(|s| s.tick < run.steps).map(|s| s.bytes_sent).max();
        assert!(during.is_some_and(|b| b > 0), "robot {i}: nothing counted during the mission");
    }
}

/// Radio range, 30% loss, duplication, delays, and a robot that dies mid-run: the survivors
/// converge to identical global maps that still contain the dead robot's last map, and each
/// equals, bit for bit, the offline merge of the maps its final slots name (every robot's data
/// as known at that version's step, condensed offline).
#[test]
fn loss_delay_and_a_failure_still_converge() {
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 4).unwrap();
    let options = AsyncOptions {
        radio_range: Some(25.0),
        faults: Faults { loss: 0.3, duplicate: 0.2, min_delay: 1, max_delay: 4, seed: 9 },
        failures: vec![("r2".into(), 45)],
        ..AsyncOptions::paper()
    };
    let run = run_scenario(&scenario, &options, |_, _| {}).unwrap();
    assert!(run.outcome.converged, "settled in {}", run.outcome.settle_ticks);
    assert!(!run.outcome.nodes[2].1);
    assert_eq!(run.disagreement, 0.0);
    for (i, (_, alive)) in run.outcome.nodes.iter().enumerate() {
        if *alive {
            let m = run.finals[i].as_ref().unwrap();
            assert!(
                m.merged.iter().any(|(name, v)| name == "r2" && *v <= 45),
                "robot {i} keeps r2's last map"
            );
            let maps: Vec<_> = run.outcome.slots[i]
                .iter()
                .map(|&(origin, version)| {
                    let robot = revealed(&scenario.robots[origin as usize], run.steps, version - 1);
                    condense(&robot, version, &options.local).unwrap().map
                })
                .collect();
            let mut merge_options = options.merge.clone();
            merge_options.shared_frame = Some(scenario.robots[0].name.clone());
            let offline = merge(&maps, scenario.shared.as_ref(), &merge_options).unwrap();
            assert_eq!(m.map, offline.map, "robot {i}'s final map is the offline merge of its slots");
        }
    }
}

/// 30% loss, duplication, delays and a partition that heals: all robots converge to the same
/// global map as over a perfect network (the same newest slots, merged the same way).
#[test]
fn loss_and_a_healing_partition_give_the_perfect_network_map() {
    let scenario = simulate(ScenarioKind::Hallway, &SimParams::for_kind(ScenarioKind::Hallway), 5).unwrap();
    let perfect = run_scenario(&scenario, &AsyncOptions::paper(), |_, _| {}).unwrap();
    let faulty = AsyncOptions {
        faults: Faults { loss: 0.3, duplicate: 0.3, min_delay: 1, max_delay: 5, seed: 3 },
        partitions: vec![comms::sim::Partition { from: 10, until: 70, groups: vec![[0].into(), [1].into()] }],
        ..AsyncOptions::paper()
    };
    let run = run_scenario(&scenario, &faulty, |_, _| {}).unwrap();
    assert!(run.outcome.converged && perfect.outcome.converged);
    assert_eq!(run.outcome.slots, perfect.outcome.slots);
    for (a, b) in run.finals.iter().zip(&perfect.finals) {
        assert_eq!(a.as_ref().unwrap().map.landmarks, b.as_ref().unwrap().map.landmarks);
    }
    assert!(run.outcome.network.lost > 0 && run.outcome.network.unreachable > 0);
}

/// A city of 6 robots x 400 steps run asynchronously with the defaults (all robots in one
/// process): every survivor ends at the polished centralized optimum. Prints the run's time
/// against one centralized solve and the robots' work in the first and last quarter of the
/// mission (`cargo test --release -p tests -- --ignored a_city_of_six --nocapture`, half a
/// minute; the figures are in docs/RESULTS.md).
#[test]
#[ignore]
fn a_city_of_six_robots_runs_to_the_centralized_optimum() {
    use slam2d::solve_centralized;
    let params = SimParams { robots: 6, steps: 400, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 1).unwrap();
    let started = std::time::Instant::now();
    solve_centralized(&scenario, &slam2d::CentralizedOptions::default()).unwrap();
    let central_seconds = started.elapsed().as_secs_f64();
    let optimum = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let started = std::time::Instant::now();
    let run = run_scenario(&scenario, &AsyncOptions::default(), |_, _| {}).unwrap();
    let run_seconds = started.elapsed().as_secs_f64();
    assert!(run.outcome.converged, "settled in {}", run.outcome.settle_ticks);
    let mut worst = 0.0f64;
    for f in &run.finals {
        let d = raw_difference(&f.as_ref().unwrap().map.landmarks, &optimum.map.landmarks).0;
        worst = worst.max(d);
    }
    assert!(worst < 1e-6, "{worst:e} m from the centralized optimum");
    let quarter = run.steps / 4;
    let work = |from, to| {
        let (c, m) = (run.work_of(WorkKind::Condensation, from, to), run.work_of(WorkKind::Merge, from, to));
        format!("{:.2} s (condensations {c:.2}, merges {m:.2})", c + m)
    };
    eprintln!(
        "city 6 x 400: run {run_seconds:.2} s, one centralized solve {central_seconds:.2} s ({:.1} x); \
         {worst:.1e} m from the optimum; robots' work {} in the first quarter, {} in the last, \
         {} after; {} bytes against {} naive",
        run_seconds / central_seconds,
        work(0, quarter),
        work(run.steps - quarter, run.steps),
        work(run.steps, u64::MAX),
        run.bytes_sent(),
        run.naive_bytes,
    );
}

/// Association rejection in an asynchronous run (the defaults, wrong associations injected
/// into the last robot's map), on a perfect network and with loss: every survivor releases
/// exactly the wrong copies and ends at the offline solve with rejection. (Before the merges
/// tested new measurements again, a merge step kept the releases of whatever data a robot had
/// tested first, and the robots settled on maps metres apart.)
#[test]
fn association_rejection_in_an_asynchronous_run_ends_at_the_offline_map() {
    use slam2d::distributed::association_threshold;
    use slam2d::sim::inject_wrong_associations;
    let mut scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 2).unwrap();
    let last = scenario.robots.len() - 1;
    let wrong = inject_wrong_associations(&mut scenario, last, 0.3, 2).unwrap();
    let truth: std::collections::BTreeSet<(String, u64)> =
        wrong.iter().map(|w| (w.robot.clone(), w.written)).collect();
    let mut offline_options = DistributedOptions::default();
    offline_options.merge.reject_associations = Some(association_threshold(1e-6));
    let offline = solve_distributed(&scenario, &offline_options).unwrap();
    assert_eq!(offline.merged.released(), truth);
    for faults in
        [Faults::default(), Faults { loss: 0.3, duplicate: 0.2, min_delay: 1, max_delay: 3, seed: 2 }]
    {
        let mut options = AsyncOptions { faults, ..AsyncOptions::default() };
        options.merge.reject_associations = Some(association_threshold(1e-6));
        let run = run_scenario(&scenario, &options, |_, _| {}).unwrap();
        assert!(run.outcome.converged, "settled in {}", run.outcome.settle_ticks);
        assert!(run.disagreement < 1e-6, "survivors {:e} m apart", run.disagreement);
        for f in &run.finals {
            let m = f.as_ref().unwrap();
            assert_eq!(m.released(), truth, "loss {}", options.faults.loss);
            let d = raw_difference(&m.map.landmarks, &offline.merged.map.landmarks).0;
            assert!(d < 1e-6, "loss {}: {d:e} m from the offline map", options.faults.loss);
        }
    }
}

/// Feedback inside asynchronous runs: after the mission every robot re-condenses its
/// measurements at its newest global map and publishes that version, until its map moves less
/// than 1e-9 m. On a perfect network and on one with 30% loss, duplication and delays, every
/// robot ends at the centralized optimum (the paper's method ends 1.4e-2 m from it).
#[test]
fn the_default_team_ends_at_the_centralized_optimum() {
    // The defaults (sparse maps with thresholds, two segments held back, warm starts, the
    // merge by substitution, feedback rounds) against the polished centralized optimum, on a
    // perfect network and with loss, duplication and delays.
    use slam2d::solve_centralized;
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 6).unwrap();
    let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    for faults in
        [Faults::default(), Faults { loss: 0.3, duplicate: 0.2, min_delay: 1, max_delay: 4, seed: 5 }]
    {
        let options = AsyncOptions { faults, ..AsyncOptions::default() };
        let run = run_scenario(&scenario, &options, |_, _| {}).unwrap();
        assert!(run.outcome.converged, "settled in {}", run.outcome.settle_ticks);
        for f in &run.finals {
            let m = f.as_ref().unwrap();
            let d = raw_difference(&m.map.landmarks, &central.map.landmarks).0;
            assert!(d < 1e-6, "loss {}: {d:e} m from the centralized optimum", options.faults.loss);
        }
        assert!(run.disagreement < 1e-6, "{}", run.disagreement);
    }
}

#[test]
fn feedback_in_asynchronous_runs_reaches_the_centralized_optimum() {
    use slam2d::solve_centralized;
    let scenario = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 6).unwrap();
    let central = solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let tight = tests::tight_distributed().merge;
    for faults in
        [Faults::default(), Faults { loss: 0.3, duplicate: 0.2, min_delay: 1, max_delay: 4, seed: 5 }]
    {
        let options = AsyncOptions {
            feedback_rounds: 8,
            merge: tight.clone(),
            faults: faults.clone(),
            ..AsyncOptions::paper()
        };
        let run = run_scenario(&scenario, &options, |_, _| {}).unwrap();
        assert!(run.outcome.converged, "settled in {}", run.outcome.settle_ticks);
        let paper = run_scenario(
            &scenario,
            &AsyncOptions { merge: tight.clone(), faults, ..AsyncOptions::paper() },
            |_, _| {},
        )
        .unwrap();
        let before =
            raw_difference(&paper.finals[0].as_ref().unwrap().map.landmarks, &central.map.landmarks).0;
        let mut worst = 0.0f64;
        for f in &run.finals {
            let m = f.as_ref().unwrap();
            worst = worst.max(raw_difference(&m.map.landmarks, &central.map.landmarks).0);
        }
        let versions: Vec<u64> = run.outcome.slots[0].iter().map(|(_, v)| *v).collect();
        eprintln!(
            "box, loss {}: paper {before:.2e} m, feedback {worst:.2e} m from centralized; final versions {versions:?}; \
             {} settle ticks; {} bytes (paper {})",
            options.faults.loss,
            run.outcome.settle_ticks,
            run.bytes_sent(),
            paper.bytes_sent()
        );
        assert!(before > 1e-3);
        assert!(worst < 1e-6, "{worst:e}");
        assert!(run.disagreement < 1e-6, "{}", run.disagreement);
    }
}

/// The merge of a given set of slots is bit-identical whatever the order in which the maps
/// arrived (older versions, duplicates and stale copies interleaved): slots hold the newest map
/// per robot, in robot order, and the merge reads them in that order.
mod arrival_order {
    use cfgslam_cli::team::{SlotMap, revealed};
    use comms::{NodeId, Slots};
    use proptest::prelude::*;
    use slam2d::distributed::{ContributedMap, LocalOptions, MergeOptions, condense, merge};
    use slam2d::{ScenarioKind, SimParams, simulate};
    use std::sync::OnceLock;

    /// Box seed 6: every robot's maps at mission steps 40 and 80 (versions 41 and 81).
    fn versions() -> &'static Vec<(NodeId, u64, ContributedMap)> {
        static MAPS: OnceLock<Vec<(NodeId, u64, ContributedMap)>> = OnceLock::new();
        MAPS.get_or_init(|| {
            let s = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 6).unwrap();
            let mut out = Vec::new();
            for (i, r) in s.robots.iter().enumerate() {
                for t in [39, 79] {
                    let known = revealed(r, 80, t);
                    let c = condense(&known, t + 1, &LocalOptions::default()).unwrap();
                    out.push((i as NodeId, t + 1, c.map));
                }
            }
            out
        })
    }

    fn merged_bits(order: &[usize]) -> Vec<u64> {
        // The slots of an observer (node 9) that received the maps in `order`.
        let mut slots: Slots<SlotMap> = Slots::new(9);
        for &k in order {
            let (origin, version, map) = &versions()[k];
            slots.offer_received(
                *origin,
                *version,
                SlotMap { origin: *origin, map: map.clone(), linearised_at: None, complete: false },
            );
        }
        let maps: Vec<ContributedMap> = slots.payloads().map(|(_, _, p)| p.map.clone()).collect();
        let m =
            merge(&maps, None, &MergeOptions { shared_frame: Some("r0".into()), ..MergeOptions::default() })
                .unwrap();
        m.map.landmarks.values().flat_map(|p| [p.x.to_bits(), p.y.to_bits()]).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

        #[test]
        fn the_merge_does_not_depend_on_arrival_order(
            order in Just((0..8).chain(0..8).collect::<Vec<usize>>()).prop_shuffle()
        ) {
            let canonical: Vec<usize> = (0..8).collect();
            prop_assert_eq!(merged_bits(&order), merged_bits(&canonical));
        }
    }
}
