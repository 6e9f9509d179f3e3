//! Contributed maps on the wire: packed factors, deltas that rebuild the new map exactly, and
//! relinearisation with thresholds that makes versions repeat.

use comms::{Body, Entry, Message, decode, encode};
use slam2d::agent::{AsyncOptions, SlotMap, run_scenario};
use slam2d::delta::{FactorItem, MapDelta};
use slam2d::distributed::{Condensation, Keyframes, LocalOptions, Relinearise, condense_after};
use slam2d::{RobotFile, RobotMeasurement, ScenarioKind, SimParams, simulate};

/// The part of `robot`'s data up to its `n`-th pose.
fn first_poses(robot: &RobotFile, n: usize) -> RobotFile {
    let keep: std::collections::BTreeSet<u64> = robot.poses.keys().take(n).copied().collect();
    let measurements: Vec<RobotMeasurement> = robot
        .measurements
        .iter()
        .filter(|m| match m {
            RobotMeasurement::Between { i, j, .. } => keep.contains(i) && keep.contains(j),
            RobotMeasurement::PointInPose { i, .. }
            | RobotMeasurement::BearingRange { i, .. }
            | RobotMeasurement::PosePrior { i, .. } => keep.contains(i),
        })
        .cloned()
        .collect();
    let seen: std::collections::BTreeSet<u64> = measurements.iter().filter_map(|m| m.landmark()).collect();
    RobotFile {
        name: robot.name.clone(),
        poses: robot.poses.iter().filter(|(k, _)| keep.contains(k)).map(|(k, v)| (*k, *v)).collect(),
        landmarks: robot.landmarks.iter().filter(|(k, _)| seen.contains(k)).map(|(k, v)| (*k, *v)).collect(),
        fix: robot.fix,
        measurements,
    }
}

/// One city robot condensed every 20 poses with keyframes every 20 and relinearisation at
/// 5 cm / 5 mrad: the versions.
fn versions(relinearise: Option<Relinearise>) -> Vec<Condensation> {
    let params =
        SimParams { robots: 1, steps: 200, landmarks: 80, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, 2).unwrap();
    let options = LocalOptions {
        relinearise,
        partition: slam2d::distributed::Partition { keyframes: Keyframes::Every(20), ..Default::default() },
        ..LocalOptions::default()
    };
    let mut out: Vec<Condensation> = Vec::new();
    for (k, n) in (40..=200).step_by(20).enumerate() {
        let known = first_poses(&scenario.robots[0], n);
        out.push(condense_after(&known, k as u64 + 1, &options, out.last()).unwrap());
    }
    out
}

#[test]
fn maps_travel_packed_and_arrive_equal() {
    for c in versions(None) {
        let payload = SlotMap { origin: 0, map: c.map.clone(), relinearised: false };
        let message = Message::Transfer {
            sender: 0,
            maps: vec![Entry { origin: 0, version: 1, body: Body::Full(payload.clone()) }],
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
    let mut options = AsyncOptions::default();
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
    let delta = MapDelta::between(new, old).map(|map| slam2d::agent::SlotDelta { map, relinearised: false });
    let base = SlotMap { origin: 0, map: old.clone(), relinearised: false };
    let mut bodies = vec![Body::Full(SlotMap { origin: 0, map: new.clone(), relinearised: false })];
    bodies.push(Body::Delta {
        base: old.version,
        delta: delta.expect("the second version is a delta of the first"),
    });
    for body in bodies {
        let bytes =
            encode(&Message::Transfer { sender: 0, maps: vec![Entry { origin: 0, version: 9, body }] })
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
