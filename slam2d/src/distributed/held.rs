//! Held segments: a condensation that covers the measurements up to a keyframe only.

use super::condensation::Condensation;
use super::density::{condense_at, sighted_landmarks};
use super::kept_factors::keep_factors;
use super::kept_information::keep_information;
use super::keyframes::Keyframes;
use super::map::{ContributedMap, SharedVariable};
use super::options::LocalOptions;
use super::single_precision::round_information;
use crate::error::Result;
use crate::format::{RobotFile, RobotMeasurement};
use crate::graph::{Fit, landmark_key, pose_key};
use factorgraph::{GaussianFactorGraph, Key, NonlinearFactorGraph, Values};
use std::collections::BTreeSet;

/// The keyframes a new condensation keeps from `previous`: those of its map (the segments it
/// held back are cut anew) still in `robot`.
pub(super) fn kept_keyframes(robot: &RobotFile, previous: Option<&Condensation>) -> Vec<u64> {
    previous.map_or_else(Vec::new, |p| {
        pose_variables(&p.map).into_iter().filter(|id| robot.poses.contains_key(id)).collect()
    })
}

/// The pose variables of `map`, in id order.
pub(super) fn pose_variables(map: &ContributedMap) -> Vec<u64> {
    let mut ids: Vec<u64> = map
        .variables
        .iter()
        .filter_map(|v| if let SharedVariable::Pose(id) = v { Some(*id) } else { None })
        .collect();
    ids.sort_unstable();
    ids
}

/// While [`Keyframes::Auto`] keeps a robot's map dense, a version holding back segments covers
/// everything once the measurements added since the last version are at least this many times
/// the dense map's size: the team hears of the robot, and the dense versions cost at most a
/// quarter of the raw data.
const DENSE_GROWTH: f64 = 4.0;

/// The keyframes of a condensation of `robot` holding back segments
/// ([`LocalOptions::held_segments`] > 0) after `previous`, and the last keyframe its map covers
/// (`None`: none yet). They depend on the structure of the data only, not on its values.
pub(super) fn closed_keyframes(
    robot: &RobotFile,
    options: &LocalOptions,
    previous: Option<&Condensation>,
) -> Result<(Vec<u64>, Option<u64>)> {
    options.validate()?;
    // The keyframes published before stay; those of the segments held back are cut anew with
    // what the robot knows now, but a version never ends before the one it follows.
    let mut keyframes = kept_keyframes(robot, previous);
    // Where the previous version ended: the last pose it covered (its last keyframe, or, for a
    // dense map, its last pose).
    let published = previous.and_then(|p| {
        robot.poses.keys().rev().find(|id| pose_key(0, **id).is_ok_and(|k| p.point.contains(k))).copied()
    });
    let mut dense_pays = false;
    match options.partition.keyframes {
        // Refused by validate with held segments: no keyframes to cut.
        Keyframes::None | Keyframes::Every(0) => {}
        Keyframes::Every(n) => keyframes = Keyframes::ids(robot, n),
        Keyframes::Auto => {
            let (cut, _, dense) = Keyframes::smallest(robot, 1000, keyframes.iter().max().copied());
            let sent = previous.filter(|p| p.covered > 0).map_or(0, |p| p.raw_floats);
            let added = robot.raw_floats().saturating_sub(sent) as f64;
            dense_pays = keyframes.is_empty() && cut.is_empty() && added >= DENSE_GROWTH * dense;
            keyframes.extend(cut);
        }
    }
    keyframes.sort_unstable();
    keyframes.dedup();
    keyframes.retain(|id| *id != robot.fix);
    // Where the automatic choice keeps the map dense (it is smaller so: few landmarks, as in
    // MRCLAM's room, or a short trajectory) there are no segments to hold back, and a dense map
    // covering everything goes out once the data grew enough since the last one. Holding
    // nothing back, a version covers everything.
    let last = if dense_pays || options.held_segments == 0 {
        robot.poses.keys().next_back().copied()
    } else {
        keyframes.len().checked_sub(options.held_segments).map(|i| keyframes[i])
    };
    Ok((keyframes, last.max(published)))
}

/// Whether a map that covers the poses up to keyframe `last` covers `m` (all its poses are at
/// or before `last`; nothing when `last` is `None`).
pub(super) fn ends_by(m: &RobotMeasurement, last: Option<u64>) -> bool {
    m.poses().all(|i| Some(i) <= last)
}

/// How many of `robot`'s measurements [`condense_after`](super::condense_after) would cover ([`Condensation::covered`]),
/// without optimising: all of them, unless [`LocalOptions::held_segments`] holds the newest
/// segments back. The keyframes depend on the structure of the data only, so a robot can tell
/// cheaply whether a new condensation would publish anything new (one that covers what the last
/// version covered repeats it).
///
/// # Errors
/// [`LocalOptions::validate`]'s.
pub fn coverage(robot: &RobotFile, options: &LocalOptions, previous: Option<&Condensation>) -> Result<usize> {
    if options.held_segments == 0 {
        return Ok(robot.measurements.len());
    }
    let (_, last) = closed_keyframes(robot, options, previous)?;
    Ok(robot.measurements.iter().filter(|m| ends_by(m, last)).count())
}

/// [`condense_after`] holding back the newest segments: the keyframes (the previous ones, plus a
/// cut of the poses after them), then the density of the measurements up to the keyframe that
/// ends the last segment not held back ([`LocalOptions::held_segments`]), from the robot's
/// `graph` (with its fixed keys) linearised at `point`: only the measurements covered are
/// linearised. Its timing fields are left to the caller; with no keyframe yet, the map is empty
/// and covers nothing.
pub(super) fn condense_closed(
    robot: &RobotFile,
    (graph, fixed): (&NonlinearFactorGraph, &BTreeSet<Key>),
    point: Values,
    optimum: Values,
    version: u64,
    options: &LocalOptions,
    previous: Option<&Condensation>,
) -> Result<Condensation> {
    let (keyframes, last) = closed_keyframes(robot, options, previous)?;
    let closed = robot.with_measurements(
        &robot.poses.keys().copied().filter(|id| Some(*id) <= last).collect(),
        robot.measurements.iter().filter(|m| ends_by(m, last)).cloned().collect(),
    );
    let seen = closed.landmark_ids();
    let keys: BTreeSet<Key> = closed
        .poses
        .keys()
        .map(|i| pose_key(0, *i))
        .chain(seen.iter().map(|j| landmark_key(*j)))
        .collect::<Result<_>>()?;
    let point = restrict(&point, &keys);
    let covered = closed.measurements.len();
    let mut condensation = Condensation {
        map: ContributedMap {
            robot: robot.name.clone(),
            version,
            variables: vec![],
            estimates: vec![],
            factors: vec![],
            sightings: vec![],
            origin: None,
        },
        point,
        optimum,
        bayes_net: factorgraph::BayesNet::default(),
        local_error: 0.0,
        iterations: 0,
        seconds: 0.0,
        raw_floats: robot.raw_floats(),
        covered,
        held_back: covered < robot.measurements.len(),
        supports: Vec::new(),
        fit: Fit { error: 0.0, dof: 0 },
        retried: false,
        refitted: false,
        windowed: false,
        own_graph: None,
    };
    if last.is_none() || covered == 0 {
        return Ok(condensation);
    }
    let mut part = GaussianFactorGraph::new();
    for f in graph.factors().iter().filter(|f| f.keys().iter().all(|k| keys.contains(k))) {
        if let Some(l) = f.linearize(&condensation.point, fixed)? {
            part.add(l);
        }
    }
    let raw = sighted_landmarks(&closed);
    let mut shared: Vec<SharedVariable> =
        seen.iter().filter(|j| !raw.contains(j)).map(|j| SharedVariable::Landmark(*j)).collect();
    shared.extend(keyframes.iter().filter(|id| Some(**id) <= last).map(|id| SharedVariable::Pose(*id)));
    let (mut map, bayes_net, mut supports) =
        condense_at(&closed, &part, &condensation.point, &shared, version, true, &raw)?;
    if let (Some(r), Some(p)) = (options.relinearise, previous) {
        keep_factors(&mut map, &mut supports, p, r);
    }
    if let (Some(r), Some(p)) = (options.keep_information, previous) {
        keep_information(&mut map, &mut supports, &condensation.point, p, r);
    }
    if options.single_precision {
        round_information(&mut map);
    }
    condensation.map = map;
    condensation.bayes_net = bayes_net;
    condensation.supports = supports;
    Ok(condensation)
}

/// `values` at `keys` only.
pub(super) fn restrict(values: &Values, keys: &BTreeSet<Key>) -> Values {
    let mut out = Values::new();
    for (k, v) in values.iter().filter(|(k, _)| keys.contains(k)) {
        out.insert_boxed(k, v.clone_boxed());
    }
    out
}
