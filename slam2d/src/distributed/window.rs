//! The windowed condensation of a mission ([`LocalOptions::window`]): a version after the first
//! solves only the robot's measurements that are new since the previous version, and condenses
//! only the segments it adds.

use super::condensation::Condensation;
use super::density::{condense_at, shared_estimates, shared_key};
use super::held::{closed_keyframes, ends_by, restrict};
use super::map::{MapFactor, SharedVariable};
use super::options::LocalOptions;
use super::sighting::Sighting;
use super::single_precision::round_information;
use crate::error::Result;
use crate::format::RobotFile;
use crate::graph::{Fit, local_graph, optimize_graph, pose_key};
use factorgraph::{GaussianFactorGraph, Key};
use std::collections::{BTreeMap, BTreeSet};

/// The condensation of `robot` (its initial values the warm start from `previous`) that solves
/// and condenses only what is new since `previous`. The window is every measurement with a pose
/// after the last one `previous` covered (`P`), plus the older sightings of the landmarks those
/// see; the poses up to `P` are held at `previous`'s optimum. The segments from `P` to the last
/// keyframe this version covers are condensed at the window's optimum; `previous`'s factors
/// stay bit for bit (with the point they were linearised at), so the version's cost follows the
/// window, not the mission. `None` where the window does not apply: `previous` is not a sparse
/// map that held segments back, covers nothing new, sees a landmark `previous` sent as its
/// sightings, a new measurement reaches back to a pose before `P` (other than `FIX`), or the
/// window's fit says it stopped in a wrong basin; the caller then condenses the whole graph.
///
/// # Errors
/// The optimiser's and the elimination's errors.
pub(super) fn condense_window(
    robot: &RobotFile,
    version: u64,
    options: &LocalOptions,
    previous: &Condensation,
) -> Result<Option<Condensation>> {
    if !windowable(options, previous) {
        return Ok(None);
    }
    // `P`: the last pose the previous version covered (a keyframe, held from here on).
    let Some(&held_to) =
        robot.poses.keys().rev().find(|id| pose_key(0, **id).is_ok_and(|k| previous.point.contains(k)))
    else {
        return Ok(None);
    };
    // A keyframe of the previous map: its factors then hold all the old measurements say of it.
    if !previous.map.variables.contains(&SharedVariable::Pose(held_to)) {
        return Ok(None);
    }
    let (keyframes, last) = closed_keyframes(robot, options, Some(previous))?;
    let Some(last) = last.filter(|l| *l > held_to) else { return Ok(None) };
    let after = |m: &crate::format::RobotMeasurement| m.poses().any(|i| i > held_to);
    // A new measurement back to a pose the older factors eliminated (a loop closure) would tie
    // the new segments to it: the whole graph is condensed instead.
    let reaches_back = |m: &crate::format::RobotMeasurement| m.poses().any(|i| i < held_to && i != robot.fix);
    if robot.measurements.iter().any(|m| after(m) && reaches_back(m)) {
        return Ok(None);
    }
    let seen: BTreeSet<u64> =
        robot.measurements.iter().filter(|m| after(m)).filter_map(|m| m.landmark()).collect();
    let sighted: BTreeSet<u64> = previous.map.sightings.iter().map(Sighting::landmark).collect();
    if !seen.is_disjoint(&sighted) {
        return Ok(None);
    }
    // The window: what is new, and the older sightings of the landmarks it sees.
    let window = part(robot, |m| after(m) || m.landmark().is_some_and(|j| seen.contains(&j)));
    let (graph, values, fix) = local_graph(&window, &options.factors)?;
    let mut held: BTreeSet<Key> = [fix].into();
    for id in window.poses.keys().filter(|id| **id <= held_to) {
        held.insert(pose_key(0, *id)?);
    }
    let mut built = Some(graph);
    let (graph, report, iterations) = optimize_graph(
        |f| built.take().map_or_else(|| Ok(local_graph(&window, f)?.0), Ok),
        &options.factors,
        values,
        &held,
        &options.lm,
    )?;
    let fit = Fit::of(&graph, &report.values, &held, report.final_error)?;
    if options.factors.kernel().is_none() && fit.likely_wrong_basin() {
        return Ok(None);
    }
    let mut optimum = previous.optimum.clone();
    for (k, v) in report.values.iter() {
        optimum.insert_boxed(k, v.clone_boxed());
    }
    // The new segments, from `P` to the last keyframe covered, linearised at the window's optimum.
    let new = part(robot, |m| after(m) && ends_by(m, Some(last)));
    let (new_graph, _, fix) = local_graph(&new, &options.factors)?;
    let new_point = restrict(&optimum, &new_graph.keys());
    let fixed: BTreeSet<Key> = [fix].into();
    let mut linear = GaussianFactorGraph::new();
    for f in new_graph.factors() {
        if let Some(l) = f.linearize(&new_point, &fixed)? {
            linear.add(l);
        }
    }
    let mut shared: Vec<SharedVariable> =
        new.landmark_ids().into_iter().map(SharedVariable::Landmark).collect();
    shared.extend(
        keyframes.iter().filter(|id| (held_to..=last).contains(*id)).map(|id| SharedVariable::Pose(*id)),
    );
    let (added, bayes_net, supports) =
        condense_at(&new, &linear, &new_point, &shared, version, true, &BTreeSet::new())?;
    // The map: the previous factors as they were, then the new ones, on the union of the
    // variables in the order a whole condensation gives them (landmarks by id, then keyframes),
    // so that each factor's columns stay in the map's order and a later condensation of the
    // same segment matches it; every estimate the window's.
    let mut map = previous.map.clone();
    map.version = version;
    map.variables = previous
        .map
        .variables
        .iter()
        .chain(&added.variables)
        .copied()
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let index: BTreeMap<SharedVariable, usize> =
        map.variables.iter().enumerate().map(|(i, v)| (*v, i)).collect();
    for f in &mut map.factors {
        f.point = Some(f.linearised_at(&previous.map));
        f.variables = f.variables.iter().map(|&i| index[&previous.map.variables[i]]).collect();
    }
    let keys: Vec<Key> = map.variables.iter().map(shared_key).collect::<Result<_>>()?;
    map.estimates = shared_estimates(&keys, &map.variables, &optimum)?;
    map.factors.extend(added.factors.into_iter().map(|f| MapFactor {
        variables: f.variables.iter().map(|&i| index[&added.variables[i]]).collect(),
        ..f
    }));
    if options.single_precision {
        round_information(&mut map);
    }
    let mut all_supports = previous.supports.clone();
    all_supports.extend(supports);
    let covered = robot.measurements.iter().filter(|m| ends_by(m, Some(last))).count();
    // The point of what the map covers: the previous version's, moved where the window moved
    // it, and the new segments'.
    let mut point = restrict(&optimum, &previous.point.keys().collect());
    for (k, v) in new_point.iter() {
        point.insert_boxed(k, v.clone_boxed());
    }
    Ok(Some(Condensation {
        map,
        point,
        optimum,
        bayes_net,
        local_error: report.final_error,
        iterations,
        seconds: 0.0,
        raw_floats: robot.raw_floats(),
        covered,
        held_back: covered < robot.measurements.len(),
        supports: all_supports,
        // The fit of the last whole solve: a later one's optimum continues it (nested data).
        fit: previous.fit,
        retried: false,
        refitted: false,
        windowed: true,
        own_graph: None,
    }))
}

/// Whether a condensation after `previous` may be windowed: the option is on, warm-started, with
/// neither graduated non-convexity nor the latest pose shared, after a sparse map that covers
/// something.
fn windowable(options: &LocalOptions, previous: &Condensation) -> bool {
    options.window
        && options.warm_start
        && options.factors.gnc.is_none()
        && !options.partition.latest_pose
        && previous.covered > 0
        && !previous.supports.is_empty()
}

/// The part of `robot` made of the measurements `keep` picks (in file order), with the poses
/// they use and the `FIX` pose.
fn part(robot: &RobotFile, keep: impl Fn(&crate::format::RobotMeasurement) -> bool) -> RobotFile {
    let measurements: Vec<_> = robot.measurements.iter().filter(|m| keep(m)).cloned().collect();
    let used: BTreeSet<u64> =
        std::iter::once(robot.fix).chain(measurements.iter().flat_map(|m| m.poses())).collect();
    robot.with_measurements(&used, measurements)
}
