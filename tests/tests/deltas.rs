//! Contributed maps on the wire: packed factors, deltas that rebuild the new map exactly, and
//! relinearisation with thresholds that makes versions repeat.

use cfgslam_cli::team::{AsyncOptions, SlotMap, run_scenario};
use comms::{Body, Entry, Message, decode, encode};
use slam2d::delta::{FactorItem, MapDelta};
use slam2d::distributed::{Condensation, Keyframes, LocalOptions, Relinearise, condense_after, coverage};
use slam2d::graph::pose_key;
use slam2d::{Pose2, RobotFile, ScenarioKind, SimParams, simulate};

/// One city robot condensed every 20 poses with keyframes every 20 and relinearisation at
/// 5 cm / 5 mrad: the versions.
fn versions(relinearise: Option<Relinearise>) -> Vec<Condensation> {
    versions_keeping(relinearise, None)
}

/// [`versions`], with [`LocalOptions::keep_information`] at `keep_information`.
fn versions_keeping(
    relinearise: Option<Relinearise>,
    keep_information: Option<Relinearise>,
) -> Vec<Condensation> {
    let params =
        SimParams { robots: 1, steps: 200, landmarks: 80, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 2).unwrap();
    let options = LocalOptions {
        relinearise,
        keep_information,
        partition: slam2d::distributed::Partition { keyframes: Keyframes::Every(20), ..Default::default() },
        ..LocalOptions::default()
    };
    let mut out: Vec<Condensation> = Vec::new();
    for (k, n) in (40..=200).step_by(20).enumerate() {
        let known = scenario.robots[0].first_poses(n);
        out.push(condense_after(&known, k as u64 + 1, &options, out.last()).unwrap());
    }
    out
}

#[test]
fn maps_travel_packed_and_arrive_equal() {
    for c in versions(None) {
        let payload = SlotMap { origin: 0, map: c.map.clone(), linearised_at: None, complete: false };
        let message = Message::Transfer {
            sender: 0,
            maps: vec![Entry { origin: 0, version: 1, body: Body::Full(payload.clone()), seal: vec![] }],
        };
        let bytes = encode(&message).unwrap();
        let back: Message<SlotMap> = decode(&bytes, 0, 1 << 30).unwrap();
        assert_eq!(back, message);
        // 8 bytes a number, varint indices: at most 8 bytes a counted number, plus the header.
        let floats = c.map.floats();
        assert!(bytes.len() <= 8 * floats + 64, "{} bytes for {floats} numbers", bytes.len());
        assert!(bytes.len() * 2 > 8 * floats, "{} bytes for {floats} numbers", bytes.len());
    }
}

/// Every delta rebuilds its map exactly; with relinearisation, later versions repeat factors of
/// the earlier ones and their deltas are smaller than the maps.
#[test]
fn deltas_rebuild_maps_exactly_and_relinearisation_makes_them_small() {
    for relinearise in [None, Some(Relinearise { translation: 0.05, rotation: 0.005 })] {
        let vs = versions(relinearise);
        let (mut reused, mut total, mut delta_floats, mut map_floats) = (0, 0, 0, 0);
        for w in vs.windows(2) {
            let (old, new) = (&w[0].map, &w[1].map);
            map_floats += new.floats();
            let Some(delta) = MapDelta::between(new, old) else {
                delta_floats += new.floats();
                continue;
            };
            assert_eq!(&delta.apply(old).unwrap(), new, "rebuilt exactly");
            reused += delta.factors.iter().filter(|f| matches!(f, FactorItem::Base(_))).count();
            total += delta.factors.len();
            delta_floats += delta.floats();
        }
        eprintln!(
            "relinearise {relinearise:?}: {reused} of {total} factors reused; {delta_floats} numbers sent against {map_floats}"
        );
        if relinearise.is_some() {
            assert!(reused * 4 > total, "{reused} of {total}");
            assert!(delta_floats * 10 < map_floats * 8, "{delta_floats} vs {map_floats}");
        }
    }
}

/// Versions whose relinearised segments keep their information send those as right-hand sides
/// ([`FactorItem::Information`]), in fewer numbers, and rebuild exactly; the density of each such
/// factor, used at the map's estimates, has the gradient of the segment's new linearisation.
#[test]
fn kept_information_travels_as_right_hand_sides_and_rebuilds_exactly() {
    let relinearise = Some(Relinearise { translation: 0.05, rotation: 0.005 });
    let plain = versions(relinearise);
    let kept = versions_keeping(relinearise, Some(slam2d::distributed::KEEP_INFORMATION));
    let (mut items, mut kept_floats, mut plain_floats) = (0, 0, 0);
    for (w, p) in kept.windows(2).zip(plain.windows(2)) {
        let (old, new) = (&w[0].map, &w[1].map);
        let delta = MapDelta::between(new, old).unwrap();
        assert_eq!(&delta.apply(old).unwrap(), new, "rebuilt exactly");
        items += delta.factors.iter().filter(|f| matches!(f, FactorItem::Information { .. })).count();
        kept_floats += delta.floats();
        plain_floats += MapDelta::between(&p[1].map, &p[0].map).map_or(p[1].map.floats(), |d| d.floats());
        // Same variables, same gradient: `Rᵀd` of the fresh factor and of the kept one at the
        // estimates agree.
        let at = new.at_estimates().unwrap();
        for (f, g) in at.factors.iter().zip(&new.factors) {
            if !g.regauged {
                continue;
            }
            let fresh = p[1].map.factors.iter().find(|h| h.variables == f.variables && h.point.is_none());
            let Some(fresh) = fresh else { continue };
            let gradient = |r: &[f64], d: &[f64], cols: usize| -> Vec<f64> {
                (0..cols).map(|j| d.iter().enumerate().map(|(i, di)| r[i * cols + j] * di).sum()).collect()
            };
            let (a, b) = (gradient(&f.r, &f.d, f.cols()), gradient(&fresh.r, &fresh.d, fresh.cols()));
            let scale = b.iter().map(|x| x.abs()).fold(1e-9, f64::max);
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-9 * scale, "gradient {x} against {y}");
            }
        }
    }
    eprintln!("{items} factors sent as right-hand sides; {kept_floats} numbers against {plain_floats}");
    assert!(items > 0);
    assert!(kept_floats < plain_floats);
}

#[test]
fn a_delta_that_does_not_fit_its_base_is_refused() {
    let vs = versions(Some(Relinearise::default()));
    let (old, new) = (&vs[vs.len() - 2].map, &vs[vs.len() - 1].map);
    let delta = MapDelta::between(new, old).unwrap();
    let mut bad = delta.clone();
    bad.factors.push(FactorItem::Base(10_000));
    assert!(bad.apply(old).is_err());
    let mut bad = delta.clone();
    bad.removed.push(10_000);
    assert!(bad.apply(old).is_err());
    let mut bad = delta;
    bad.version = old.version;
    assert!(bad.apply(old).is_err());
}

/// An asynchronous city run with sparse maps and relinearisation: the maps travel as deltas and
/// every robot ends with the same global map as when every map travels whole, bit for bit.
#[test]
fn deltas_over_gossip_give_the_same_maps_in_fewer_bytes() {
    let params =
        SimParams { robots: 3, steps: 150, landmarks: 60, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 3).unwrap();
    let mut options = AsyncOptions::paper();
    options.local.partition.keyframes = Keyframes::Every(20);
    options.local.relinearise = Some(Relinearise { translation: 0.05, rotation: 0.005 });
    let with = run_scenario(&scenario, &options, |_, _| {}).unwrap();
    options.protocol.delta_history = 0;
    let without = run_scenario(&scenario, &options, |_, _| {}).unwrap();
    assert!(with.outcome.converged && without.outcome.converged);
    for (a, b) in with.finals.iter().zip(&without.finals) {
        assert_eq!(a.as_ref().unwrap().map, b.as_ref().unwrap().map);
    }
    let applied: u64 = with.outcome.nodes.iter().map(|(s, _)| s.deltas_applied).sum();
    eprintln!(
        "city 3x150: {} bytes with deltas ({applied} applied), {} without",
        with.bytes_sent(),
        without.bytes_sent()
    );
    assert!(applied > 0);
    assert!(with.bytes_sent() < without.bytes_sent());
}

/// Any single corrupted byte of a transfer (whole map or delta) is rejected or decodes to a
/// payload that validates; nothing panics, whatever the sizes the bytes now claim.
#[test]
fn corrupted_transfers_never_panic() {
    let vs = versions(Some(Relinearise { translation: 0.05, rotation: 0.005 }));
    let (old, new) = (&vs[0].map, &vs[1].map);
    let delta = MapDelta::between(new, old).map(|map| cfgslam_cli::team::SlotDelta {
        map,
        linearised_at: None,
        complete: false,
    });
    let base = SlotMap { origin: 0, map: old.clone(), linearised_at: None, complete: false };
    let mut bodies =
        vec![Body::Full(SlotMap { origin: 0, map: new.clone(), linearised_at: None, complete: false })];
    bodies.push(Body::Delta {
        base: old.version,
        delta: delta.expect("the second version is a delta of the first"),
    });
    for body in bodies {
        let bytes = encode(&Message::Transfer {
            sender: 0,
            maps: vec![Entry { origin: 0, version: 9, body, seal: vec![] }],
        })
        .unwrap();
        let mut rejected = 0;
        for i in 0..bytes.len() {
            for flip in [0x01u8, 0x80, 0xff] {
                let mut b = bytes.clone();
                b[i] ^= flip;
                match decode::<SlotMap>(&b, 0, 1 << 24) {
                    Err(_) => rejected += 1,
                    Ok(Message::Transfer { maps, .. }) => {
                        // A delta is checked once rebuilt: that must fail cleanly too.
                        for e in maps {
                            if let Body::Delta { delta, .. } = e.body {
                                let _ = <SlotMap as comms::Payload>::apply_delta(&base, &delta);
                            }
                        }
                    }
                    Ok(_) => {}
                }
            }
        }
        assert!(rejected > 0);
    }
}

/// One city robot's versions every 20 poses with automatic keyframes, `held` segments held back
/// and relinearisation, the last covering everything, as an asynchronous run makes them: the data
/// known at each version and the condensations (a version that covers nothing new is skipped).
fn held_versions(relinearise: Option<Relinearise>, held: usize) -> Vec<(RobotFile, Condensation)> {
    let params =
        SimParams { robots: 1, steps: 300, landmarks: 100, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 2).unwrap();
    let robot = &scenario.robots[0];
    let mut out: Vec<(RobotFile, Condensation)> = Vec::new();
    for n in (20..=300).step_by(20) {
        let options = LocalOptions {
            relinearise,
            held_segments: if n == 300 { 0 } else { held },
            partition: slam2d::distributed::Partition { keyframes: Keyframes::Auto, ..Default::default() },
            ..LocalOptions::default()
        };
        let known = robot.first_poses(n);
        let c = condense_after(&known, n as u64, &options, out.last().map(|(_, c)| c)).unwrap();
        assert_eq!(coverage(&known, &options, out.last().map(|(_, c)| c)).unwrap(), c.covered);
        if c.covered > out.last().map_or(0, |(_, p)| p.covered) {
            out.push((known, c));
        }
    }
    out
}

fn keyframes(c: &Condensation) -> Vec<u64> {
    c.map
        .variables
        .iter()
        .filter_map(|v| if let slam2d::distributed::SharedVariable::Pose(id) = v { Some(*id) } else { None })
        .collect()
}

/// With held segments a version covers exactly the measurements up to a keyframe (the last
/// but `held - 1`), its keyframes stay in every later version, and the last covers everything;
/// a dense version (before segments pay) covers everything known.
#[test]
fn held_segments_send_complete_segments_only() {
    for held in [1, 2] {
        let vs = held_versions(Some(Relinearise::default()), held);
        assert!(vs.len() >= 3, "{} versions", vs.len());
        for (i, (known, c)) in vs.iter().enumerate() {
            let last = i + 1 == vs.len();
            let ks = keyframes(c);
            let Some(&end) = ks.iter().max() else {
                // Before segments pay, the automatic choice keeps the map dense: such a version
                // covers everything known, and comes before any version with segments.
                assert_eq!(c.covered, known.measurements.len(), "dense version {i}");
                assert!(vs[..i].iter().all(|(_, p)| keyframes(p).is_empty()), "version {i}");
                continue;
            };
            let covered = known.measurements.iter().filter(|m| m.poses().all(|p| p <= end)).count();
            if last {
                assert_eq!(c.covered, known.measurements.len());
                assert!(!c.held_back);
            } else {
                assert_eq!(c.covered, covered, "version {i}: covers up to keyframe {end}");
                assert!(c.held_back && c.covered < known.measurements.len());
                assert!(ks.iter().all(|k| keyframes(&vs[i + 1].1).contains(k)), "keyframes stay");
            }
        }
    }
}

/// A condensation never covers less than the version before it, and keeps its keyframes.
/// (Before, a new cut of the segments held back could end earlier: on this robot the version at
/// 200 poses covered 612 measurements after 1118 at 170.) What it covers is known beforehand,
/// without optimising ([`coverage`], which the asynchronous runs use to skip condensations that
/// would repeat the last version).
#[test]
fn held_segments_never_cover_less_than_the_version_before() {
    let params =
        SimParams { robots: 4, steps: 500, landmarks: 200, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 3).unwrap();
    let robot = &scenario.robots[0];
    let options = LocalOptions {
        relinearise: Some(Relinearise::default()),
        held_segments: 2,
        partition: slam2d::distributed::Partition { keyframes: Keyframes::Auto, ..Default::default() },
        ..LocalOptions::default()
    };
    let mut published: Option<Condensation> = None;
    let mut versions = 0;
    for n in (10..=220).step_by(10) {
        let known = robot.first_poses(n);
        let c = condense_after(&known, n as u64, &options, published.as_ref()).unwrap();
        assert_eq!(coverage(&known, &options, published.as_ref()).unwrap(), c.covered, "{n} poses");
        let before = published.as_ref().map_or(0, |p| p.covered);
        assert!(c.covered >= before, "{n} poses: covers {} after {before}", c.covered);
        let kept = published.as_ref().map(keyframes).unwrap_or_default();
        assert!(kept.iter().all(|k| keyframes(&c).contains(k)), "{n} poses: keyframes stay");
        if c.covered > before {
            versions += 1;
            published = Some(c);
        }
    }
    assert!(versions >= 2, "{versions} versions");
}

/// Kept factors ([`slam2d::distributed::MapFactor::point`]), carried to the map's estimates,
/// give the map of a fresh condensation of the same data to within the thresholds' effect;
/// with thresholds of zero nothing is kept and the maps agree to round-off. At the default
/// thresholds this robot keeps 57 of its 58 factors, and its map moves by 5.3e-3 m raw (mostly a
/// turn about its first pose) and 1.0e-3 m aligned: the order of the paper's own linearisation
/// error on city (4-15 mm from the centralized map), and a tenth of the landmark error against
/// the truth (38 mm). The bounds are twice that.
#[test]
fn kept_factors_are_carried_close_to_a_fresh_condensation() {
    let merge_alone = |c: &Condensation| {
        slam2d::distributed::merge(std::slice::from_ref(&c.map), None, &Default::default())
            .unwrap()
            .map
            .landmarks
    };
    let fresh = {
        let (known, _) = held_versions(None, 1).pop().unwrap();
        let options = LocalOptions {
            partition: slam2d::distributed::Partition { keyframes: Keyframes::Auto, ..Default::default() },
            ..LocalOptions::default()
        };
        merge_alone(&condense_after(&known, 1, &options, None).unwrap())
    };
    for (relinearise, raw, aligned) in [
        (Relinearise { translation: 1e-12, rotation: 1e-12 }, 1e-9, 1e-9),
        (Relinearise::default(), 1e-2, 2e-3),
    ] {
        let (_, c) = held_versions(Some(relinearise), 1).pop().unwrap();
        let kept = c.map.factors.iter().filter(|f| f.point.is_some()).count();
        let map = merge_alone(&c);
        let d = slam2d::score::raw_difference(&map, &fresh);
        let a = slam2d::score::aligned_error(&map, &fresh).unwrap();
        eprintln!(
            "{relinearise:?}: {kept} of {} factors kept; raw {:.2e} / {:.2e} m, aligned {:.2e} / {:.2e} m",
            c.map.factors.len(),
            d.0,
            d.1,
            a.max,
            a.rmse
        );
        assert!(d.0 < raw && a.max < aligned);
        if relinearise.translation > 1e-6 {
            assert!(kept * 3 > c.map.factors.len(), "{kept} kept");
        } else {
            assert_eq!(kept, 0);
        }
    }
}

/// The target on `city` (4 robots x 250 steps): with sparse maps, relinearisation at
/// the default thresholds and two segments held back, a whole asynchronous run sends less than
/// half the naive approach's bytes, every robot ends with the same map, and that map is about as
/// close to the centralized solution as the one of the same maps relinearised at every version
/// and sent as they grow.
#[test]
fn held_segments_send_less_than_half_the_naive_bytes_on_city() {
    let params =
        SimParams { robots: 4, steps: 250, landmarks: 100, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 1).unwrap();
    let central = slam2d::solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let diff = |run: &cfgslam_cli::team::AsyncRun| {
        slam2d::score::raw_difference(&run.finals[0].as_ref().unwrap().map.landmarks, &central.map.landmarks)
    };
    let mut options = AsyncOptions::paper();
    options.local.partition.keyframes = Keyframes::Auto;
    let exact = run_scenario(&scenario, &options, |_, _| {}).unwrap();
    options.local.relinearise = Some(Relinearise::default());
    options.local.held_segments = 2;
    let run = run_scenario(&scenario, &options, |_, _| {}).unwrap();
    let ratio = |r: &cfgslam_cli::team::AsyncRun| r.bytes_sent() as f64 / r.naive_bytes as f64;
    let (d, e) = (diff(&run), diff(&exact));
    eprintln!(
        "city 4x250: {:.3} of the naive bytes ({:.3} relinearised at every version); from centralized: \
         max {:.2e} / rms {:.2e} m ({:.2e} / {:.2e})",
        ratio(&run),
        ratio(&exact),
        d.0,
        d.1,
        e.0,
        e.1
    );
    assert!(run.outcome.converged && run.disagreement == 0.0);
    assert!(ratio(&run) < 0.5);
    assert!(d.0 < 1.25 * e.0 && d.1 < 1.25 * e.1);
}

/// A segment linearised anew in the defaults keeps its information while its shape holds
/// ([`KEEP_INFORMATION`](slam2d::distributed::KEEP_INFORMATION)), in the mission and in the
/// feedback rounds, and travels as its right-hand side: the run sends fewer bytes than one in
/// which every such segment takes its new information (feedback rounds condensing anew, not
/// refitting), and ends as close to the centralized
/// optimum (within 1e-6 m of it, and of that run); so does one that also keeps the factors of
/// segments that barely moved ([`FEEDBACK_KEEP`](slam2d::distributed::FEEDBACK_KEEP)).
#[test]
fn segments_keep_their_information() {
    let params =
        SimParams { robots: 3, steps: 200, landmarks: 80, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 2).unwrap();
    let central = slam2d::solve_centralized(&scenario, &tests::tight_centralized()).unwrap();
    let kept = run_scenario(&scenario, &AsyncOptions::default(), |_, _| {}).unwrap();
    let mut every = AsyncOptions::default();
    every.local.keep_information = None;
    // Refitted feedback rounds keep the information too.
    every.local.refit_below = None;
    let every = run_scenario(&scenario, &every, |_, _| {}).unwrap();
    let mut both = AsyncOptions::default();
    both.local.feedback_keep = Some(slam2d::distributed::FEEDBACK_KEEP);
    let both = run_scenario(&scenario, &both, |_, _| {}).unwrap();
    let landmarks = |r: &cfgslam_cli::team::AsyncRun| r.finals[0].as_ref().unwrap().map.landmarks.clone();
    let d = |a, b| slam2d::score::raw_difference(a, b).0;
    let (dk, de, db, between) = (
        d(&landmarks(&kept), &central.map.landmarks),
        d(&landmarks(&every), &central.map.landmarks),
        d(&landmarks(&both), &central.map.landmarks),
        d(&landmarks(&kept), &landmarks(&every)),
    );
    eprintln!(
        "city 3x200: {} bytes keeping information, {} taking it anew, {} keeping factors too; \
         from centralized {dk:.2e} / {de:.2e} / {db:.2e} m",
        kept.bytes_sent(),
        every.bytes_sent(),
        both.bytes_sent()
    );
    assert!(2 * kept.bytes_sent() < every.bytes_sent());
    assert!(kept.outcome.converged && both.outcome.converged);
    assert!(dk < 1e-6 && de < 1e-6 && db < 1e-6 && between < 1e-6, "{dk:e} {de:e} {db:e} {between:e}");
}

/// One `city` robot of 400 steps (100 landmarks, seed 2), and automatic keyframes.
fn city_robot_400() -> (RobotFile, LocalOptions) {
    let params =
        SimParams { robots: 1, steps: 400, landmarks: 100, ..SimParams::for_kind(ScenarioKind::City) };
    let robot = simulate(ScenarioKind::City, &params, 2).unwrap().robots.remove(0);
    let options = LocalOptions {
        partition: slam2d::distributed::Partition { keyframes: Keyframes::Auto, ..Default::default() },
        ..LocalOptions::default()
    };
    (robot, options)
}

/// Half a turn about `pivot`'s position: a wrong basin for everything after it.
fn half_turn_about(pivot: Pose2) -> Pose2 {
    pivot.compose(&Pose2::new(0.0, 0.0, std::f64::consts::PI)).compose(&pivot.inverse())
}

/// `LocalOptions::warm_start`: a condensation started from the previous version's optimum
/// reaches the same optimum in fewer iterations, and gives the same map. "The same" is to the
/// optimiser's stop: LM's relative tolerance of 1e-10 leaves weak directions loose by about
/// 1e-7 here, whichever the start.
#[test]
fn a_warm_start_reaches_the_same_optimum_in_fewer_iterations() {
    let (robot, options) = city_robot_400();
    let robot = &robot;
    let before = condense_after(&robot.first_poses(380), 1, &options, None).unwrap();
    let cold = condense_after(robot, 2, &options, Some(&before)).unwrap();
    let warm_options = LocalOptions { warm_start: true, ..options.clone() };
    let warm = condense_after(robot, 2, &warm_options, Some(&before)).unwrap();
    let moved = cold.optimum.local(&warm.optimum).unwrap().norm_inf();
    let merged = |c: &Condensation| {
        slam2d::distributed::merge(std::slice::from_ref(&c.map), None, &Default::default())
            .unwrap()
            .map
            .landmarks
    };
    let (max, _, _) = slam2d::score::raw_difference(&merged(&warm), &merged(&cold));
    eprintln!(
        "LM iterations: {} cold, {} warm; optimum moved {moved:.1e}, merged map {max:.1e} m",
        cold.iterations, warm.iterations
    );
    assert!(warm.iterations < cold.iterations);
    assert!(moved < 1e-6 && max < 1e-6);
    assert!(!cold.retried && !warm.retried, "no start ends in a wrong basin here");
}

/// [`Condensation::retried`]: a warm start from an optimum in a wrong basin (the second half of
/// the trajectory turned half a circle about its first pose) ends with an error the previous
/// fit does not admit, so the condensation solves the cold start too and ends with its optimum;
/// a cold start from a file turned the same way falls back on the warm start; and, as a first
/// condensation, on the incremental start, once its solve crawls where its fit says it is in a
/// wrong basin.
#[test]
fn a_start_in_a_wrong_basin_is_caught_and_the_other_start_kept() {
    let (robot, options) = city_robot_400();
    let robot = &robot;
    let known = robot.first_poses(380);
    let mut before = condense_after(&known, 1, &options, None).unwrap();
    let ids: Vec<u64> = known.poses.keys().copied().collect();
    let turn = half_turn_about(*before.optimum.get::<Pose2>(pose_key(0, ids[200]).unwrap()).unwrap());
    for &id in &ids[201..] {
        let k = pose_key(0, id).unwrap();
        let x = *before.optimum.get::<Pose2>(k).unwrap();
        before.optimum.insert(k, turn.compose(&x));
    }
    let cold = condense_after(robot, 2, &options, Some(&before)).unwrap();
    let warm_options = LocalOptions { warm_start: true, ..options.clone() };
    let warm = condense_after(robot, 2, &warm_options, Some(&before)).unwrap();
    // The same start without the previous fit's test: where the warm start alone ends.
    let mut unchecked = before.clone();
    unchecked.fit.error = f64::INFINITY;
    let alone = condense_after(robot, 2, &warm_options, Some(&unchecked)).unwrap();
    eprintln!(
        "2E/dof: before {:.3}; warm start alone {:.3}, checked {:.3} (retried {}); cold {:.3}",
        before.fit.normalised(),
        alone.fit.normalised(),
        warm.fit.normalised(),
        warm.retried,
        cold.fit.normalised()
    );
    assert!(alone.fit.error > 2.0 * cold.fit.error, "the turned start ends in a wrong basin");
    assert!(!before.fit.admits(&alone.fit));
    assert!(warm.retried && !cold.retried);
    assert_eq!(warm.fit, cold.fit);
    assert!(cold.optimum.local(&warm.optimum).unwrap().norm_inf() == 0.0);

    // The other way round: the file's own estimate turned the same way, a good previous optimum,
    // and no warm start asked for. The cold start ends in the wrong basin; the warm one is kept.
    let good = condense_after(&known, 1, &options, None).unwrap();
    let mut turned = robot.clone();
    let file_turn = half_turn_about(turned.poses[&ids[200]]);
    for id in turned.poses.keys().copied().filter(|id| *id > ids[200]).collect::<Vec<_>>() {
        let x = turned.poses[&id];
        turned.poses.insert(id, file_turn.compose(&x));
    }
    let alone_options = LocalOptions { retry: false, ..options.clone() };
    let offline = condense_after(&turned, 2, &alone_options, None).unwrap();
    let kept = condense_after(&turned, 2, &options, Some(&good)).unwrap();
    let warmed = condense_after(&turned, 2, &warm_options, Some(&good)).unwrap();
    // Without a previous condensation, the fit of the cold start alone says it is in a wrong
    // basin: the incremental start is solved too.
    let first = condense_after(&turned, 2, &options, None).unwrap();
    eprintln!(
        "turned file: cold alone {:.3} ({} iterations); checked {:.3} (retried {}); warm {:.3}; first condensation {:.3} (retried {}, {} iterations)",
        offline.fit.normalised(),
        offline.iterations,
        kept.fit.normalised(),
        kept.retried,
        warmed.fit.normalised(),
        first.fit.normalised(),
        first.retried,
        first.iterations
    );
    assert!(offline.fit.error > 2.0 * warmed.fit.error, "the turned file ends in a wrong basin");
    assert!(offline.fit.likely_wrong_basin());
    assert!(kept.retried && !warmed.retried);
    assert_eq!(kept.fit, warmed.fit);
    assert!(first.retried);
    // Dead reckoning's solve crawls in its wrong basin: it gives up there (a stall), and the
    // incremental start's solve added to it takes fewer iterations than the crawl to its end.
    assert!(first.iterations < offline.iterations, "{} against {}", first.iterations, offline.iterations);
    assert!(
        (first.fit.error - warmed.fit.error).abs() < 1e-6 * warmed.fit.error,
        "{:?} {:?}",
        first.fit,
        warmed.fit
    );
}

/// [`slam2d::graph::Fit::admits`]: a rise of the error by about half the degrees of
/// freedom added passes; one far beyond passes only for a fit whose noise model is too tight
/// by as much.
#[test]
fn a_fit_admits_the_rise_the_added_data_explain() {
    use slam2d::graph::Fit;
    let before = Fit { error: 5000.0, dof: 10_000 };
    let next = |rise: f64, added: usize| Fit { error: before.error + rise, dof: before.dof + added };
    assert!(before.admits(&next(50.0, 100)));
    assert!(before.admits(&next(-10.0, 100)));
    assert!(before.admits(&next(0.5 * (100.0 + 8.0 * 200f64.sqrt() + 16.0) - 1.0, 100)));
    assert!(!before.admits(&next(0.5 * (100.0 + 8.0 * 200f64.sqrt() + 16.0) + 1.0, 100)));
    assert!(!before.admits(&next(3e5, 100)));
    // Ten times too tight a noise model: ten times the error, and ten times the rise.
    let tight = Fit { error: 50_000.0, dof: 10_000 };
    assert!(tight.admits(&Fit { error: 50_000.0 + 500.0, dof: 10_100 }));
    assert!(!tight.admits(&Fit { error: 50_000.0 + 3e5, dof: 10_100 }));
}

/// [`coverage`] agrees with the condensation for uniform keyframes too, and refuses what the
/// condensation refuses (held segments without keyframes, or with the latest pose shared).
#[test]
fn coverage_agrees_with_the_condensation_and_refuses_what_it_refuses() {
    let params =
        SimParams { robots: 1, steps: 120, landmarks: 60, ..SimParams::for_kind(ScenarioKind::City) };
    let robot = &simulate(ScenarioKind::City, &params, 4).unwrap().robots[0];
    let held_with = |latest_pose, keyframes| LocalOptions {
        held_segments: 2,
        partition: slam2d::distributed::Partition { latest_pose, keyframes },
        ..LocalOptions::default()
    };
    let options = held_with(false, Keyframes::Every(25));
    let mut previous: Option<Condensation> = None;
    for n in (30..=120).step_by(30) {
        let known = robot.first_poses(n);
        let c = condense_after(&known, n as u64, &options, previous.as_ref()).unwrap();
        assert_eq!(coverage(&known, &options, previous.as_ref()).unwrap(), c.covered, "{n} poses");
        assert!(c.covered < known.measurements.len(), "{n} poses: two segments held back");
        previous = Some(c);
    }
    for bad in [
        held_with(false, Keyframes::None),
        held_with(true, Keyframes::Auto),
        held_with(false, Keyframes::Every(0)),
    ] {
        let e = coverage(robot, &bad, None).unwrap_err().to_string();
        assert_eq!(condense_after(robot, 1, &bad, None).unwrap_err().to_string(), e);
    }
    let whole = LocalOptions::default();
    assert_eq!(coverage(robot, &whole, None).unwrap(), robot.measurements.len());
}
