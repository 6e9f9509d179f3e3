//! Relinearisation with global feedback: a robot re-condenses its measurements at a point taken
//! from a global map.

use super::condensation::Condensation;
use super::density::{condense_at, refit_at, shared_key};
use super::kept_factors::keep_factors;
use super::kept_information::keep_information;
use super::keyframes::Keyframes;
use super::map::SharedVariable;
use super::options::LocalOptions;
use super::own_graph::OwnGraph;
use super::refit::{can_refit, keyframe_steps};
use super::sighting::Sighting;
use super::single_precision::round_information;
use crate::error::{Result, Slam2dError};
use crate::format::{GlobalMap, RobotFile};
use crate::geometry::Point2;
use crate::graph::landmark_key;
use factorgraph::{Key, LevenbergMarquardt};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// Relinearisation with global feedback: re-condenses the robot's own measurements at a better
/// linearisation point taken from a global map. Its landmarks are the global landmarks seen
/// through its base frame (`T^r ⊕ l_j`); its poses (and other private variables) follow from
/// back-substituting the Bayes net of the previous condensation with the landmarks' change. The
/// result is still the density of the robot's own measurements only, a new version that
/// replaces the old one. Merged by [`merge_step`](super::merge_step) from `global`, the maps give one Gauss-Newton
/// step of the whole team's problem through the Schur complement; iterated, the merged map
/// converges to the centralized optimum. Once `global` moves the robot's landmarks by at most
/// [`LocalOptions::refit_below`], the round refits `previous` instead (its information kept,
/// the gradient of the new point: a quasi-Newton step to the same fixed point), without the
/// local solve and the partial elimination ([`Condensation::refitted`]). Without
/// [`LocalOptions::resolve_poses`] and without a robust kernel, a round that condenses anew does
/// so at the back-substituted poses, without the local solve.
///
/// # Errors
/// [`Slam2dError::Unplaced`] if `global` has no base frame for this robot; factor-graph
/// errors.
pub fn recondense(
    robot: &RobotFile,
    previous: &Condensation,
    global: &GlobalMap,
    version: u64,
    options: &LocalOptions,
) -> Result<Condensation> {
    recondense_releasing(robot, previous, global, version, options, &BTreeSet::new())
}

/// [`recondense`] when the merge released some of this robot's copies as wrong associations
/// (`released`, landmark ids): the global landmark of that id is another one, so those copies
/// are not moved to it; they are solved with the robot's poses instead.
///
/// # Errors
/// As [`recondense`].
pub fn recondense_releasing(
    robot: &RobotFile,
    previous: &Condensation,
    global: &GlobalMap,
    version: u64,
    options: &LocalOptions,
    released: &BTreeSet<u64>,
) -> Result<Condensation> {
    let start = Instant::now();
    let base = global.bases.get(&robot.name).ok_or_else(|| Slam2dError::Unplaced {
        robot: robot.name.clone(),
        reason: "the global map has no base frame for it".into(),
    })?;
    let to_local = base.inverse();
    let mut delta = factorgraph::VectorValues::new();
    let mut landmarks = BTreeMap::new();
    let mut shift = 0.0f64;
    for (i, v) in previous.map.variables.iter().enumerate() {
        let k = shared_key(v)?;
        let d = match v {
            SharedVariable::Landmark(j) if released.contains(j) => vec![0.0; 2],
            SharedVariable::Landmark(j) => match global.landmarks.get(j) {
                Some(g) => {
                    let old: &Point2 = previous.point.get(k)?;
                    let new = to_local.transform_from(g);
                    landmarks.insert(i, [new.x - old.x, new.y - old.y]);
                    shift = shift.max((new - *old).norm());
                    vec![new.x - old.x, new.y - old.y]
                }
                None => vec![0.0; 2],
            },
            SharedVariable::Pose(_) => vec![0.0; 3],
        };
        delta.insert(k, d);
    }
    // The keyframes take the steps the merge gave them.
    let keyframes = keyframe_steps(&previous.map, &landmarks)?;
    if let Some(steps) = &keyframes {
        for (k, d) in steps.iter() {
            delta.insert(k, d.to_vec());
        }
    }
    let full = previous.bayes_net.back_substitute_given(delta)?;
    let start_point = previous.point.retract(&full)?;
    let own = OwnGraph::of(robot, &options.factors, previous.own_graph.as_ref())?;
    let graph = &own.graph;
    let fixed: BTreeSet<Key> = [own.fix].into();
    let sparse = options.partition.keyframes != Keyframes::None
        && previous.map.variables.iter().any(|v| matches!(v, SharedVariable::Pose(_)));
    // Sightings travel as measured, whatever the linearisation point.
    let raw = raw_landmarks(previous);
    // The shortcuts below need a plain round: the merge moved every copy, and no robust kernel,
    // whose weights change from round to round (the rounds then contract only linearly, and
    // with kept information or unsolved poses too slowly).
    // A windowed previous condensation has a Bayes net of its window only: the round solves.
    let plain = released.is_empty() && options.factors.kernel().is_none() && !previous.windowed;
    // Near the fixed point a round refits the previous condensation (quasi-Newton), where it
    // covers the same graph.
    let refitted = plain
        && options.refit_below.is_some_and(|t| shift <= t)
        && keyframes.is_some()
        && can_refit(previous, robot);
    // Without a robust kernel, the error at the point is that of the graph linearised there.
    let (point, local_error, (mut map, bayes_net, mut supports)) = if refitted {
        let (error, condensed) = own.linearized(&start_point, |linear| {
            Ok((linear.error_at_zero(), refit_at(robot, linear, &start_point, previous, version, &raw)?))
        })?;
        (start_point, error, condensed)
    } else if plain && !options.resolve_poses {
        // Linearised where the Bayes net puts the poses for the landmarks' move: the merge's
        // Gauss-Newton step starts from this point as well as from a solved one.
        let variables = &previous.map.variables;
        let (error, condensed) = own.linearized(&start_point, |linear| {
            Ok((
                linear.error_at_zero(),
                condense_at(robot, linear, &start_point, variables, version, sparse, &raw)?,
            ))
        })?;
        (start_point, error, condensed)
    } else {
        // With its landmarks held at the team's estimate, the robot's poses (keyframes too) are
        // solved exactly, not just stepped: the fixed point is the same, and the state is then
        // one the merge's Gauss-Newton step can start from.
        let mut held = fixed.clone();
        for v in &previous.map.variables {
            if let SharedVariable::Landmark(j) = v
                && !released.contains(j)
            {
                held.insert(shared_key(v)?);
            }
        }
        for j in &raw {
            held.insert(landmark_key(*j)?);
        }
        let point = LevenbergMarquardt::new(options.lm.clone())
            .optimize_with_fixed(graph, start_point, &held)?
            .values;
        let condensed = own.linearized(&point, |linear| {
            condense_at(robot, linear, &point, &previous.map.variables, version, sparse, &raw)
        })?;
        let error = graph.error(&point)?;
        (point, error, condensed)
    };
    // Segments that have barely moved since the previous round keep their factor (and travel
    // as nothing in a delta).
    if let Some(r) = options.feedback_keep {
        keep_factors(&mut map, &mut supports, previous, r);
    }
    // The others whose shape barely changed keep their information, with the new gradient.
    if let Some(r) = options.keep_information {
        keep_information(&mut map, &mut supports, &point, previous, r);
    }
    if options.single_precision {
        round_information(&mut map);
    }
    Ok(Condensation {
        map,
        local_error,
        point,
        optimum: previous.optimum.clone(),
        bayes_net,
        iterations: 0,
        seconds: start.elapsed().as_secs_f64(),
        raw_floats: robot.raw_floats(),
        covered: robot.measurements.len(),
        held_back: false,
        supports,
        fit: previous.fit,
        retried: false,
        refitted,
        windowed: false,
        own_graph: Some(own),
    })
}

/// `c` (a refitted condensation of `robot`) condensed anew at its own linearisation point: the
/// same map with the information of that point.
///
/// # Errors
/// Factor-graph errors.
pub(super) fn condense_in_place(
    robot: &RobotFile,
    c: &Condensation,
    options: &LocalOptions,
) -> Result<Condensation> {
    let own = OwnGraph::of(robot, &options.factors, c.own_graph.as_ref())?;
    let sparse = !c.supports.is_empty();
    let (map, bayes_net, supports) = own.linearized(&c.point, |linear| {
        condense_at(robot, linear, &c.point, &c.map.variables, c.map.version, sparse, &raw_landmarks(c))
    })?;
    Ok(Condensation { map, bayes_net, supports, refitted: false, own_graph: Some(own), ..c.clone() })
}

/// The landmarks `previous` sends as their sightings.
fn raw_landmarks(previous: &Condensation) -> BTreeSet<u64> {
    previous.map.sightings.iter().map(Sighting::landmark).collect()
}
