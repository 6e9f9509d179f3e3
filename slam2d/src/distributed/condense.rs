//! The local module (the paper's section II-C): optimise a robot's graph in its own frame,
//! relinearise at the optimum and eliminate the private variables.

use super::condensation::{Condensation, Support};
use super::density::{condense_at, sighted_landmarks};
use super::held::{condense_closed, kept_keyframes};
use super::kept_factors::keep_factors;
use super::kept_information::keep_information;
use super::keyframes::Keyframes;
use super::map::ContributedMap;
use super::map::SharedVariable;
use super::options::LocalOptions;
use super::own_graph::OwnGraph;
use super::single_precision::round_information;
use super::window::condense_window;
use crate::error::Result;
use crate::format::RobotFile;
use crate::geometry::{Point2, Pose2};
use crate::graph::{FactorOptions, Fit, landmark_key, local_graph, optimize_graph, pose_key};
use crate::incremental::{IncrementalOptions, Initialisation};
use factorgraph::{
    BayesNet, GaussianFactorGraph, Key, LevenbergMarquardt, LmParams, NonlinearFactorGraph, Stall, Status,
    Values,
};
use std::collections::BTreeSet;
use std::time::Instant;

/// The local module: optimise, relinearise at the optimum, partially eliminate the private
/// variables, and package the density on the shared ones.
///
/// # Errors
/// Optimiser errors; [`factorgraph::FactorGraphError::RankDeficient`] (wrapped) if a shared
/// landmark is not determined by the robot's measurements.
pub fn condense(robot: &RobotFile, version: u64, options: &LocalOptions) -> Result<Condensation> {
    condense_after(robot, version, options, None)
}

/// [`condense`] for a robot that condensed before (`previous`, of an older part of the same
/// data). The map is linearised at the robot's optimum, except that, with
/// [`LocalOptions::relinearise`] and a sparse map, a segment whose linearisation point holds
/// ([`Relinearise::holds`](super::Relinearise::holds): same variables, same measurements, shape within the thresholds)
/// keeps the previous version's factor bit for bit, with the point it was linearised at
/// ([`MapFactor::point`](super::MapFactor::point)); a receiver carries it to the map's estimates
/// ([`ContributedMap::at_estimates`](super::ContributedMap::at_estimates)). A new version then repeats most of the previous one,
/// and travels as a `delta::MapDelta` of the parts that changed. With
/// [`LocalOptions::held_segments`], the map covers only the measurements up to a keyframe
/// ([`Condensation::covered`]).
///
/// The optimiser starts from the robot's initialisation, or, with [`LocalOptions::warm_start`],
/// from `previous`'s optimum. If `previous`'s [`Fit`] does not admit the optimum reached (its
/// error rose far more than the added data explain: the optimiser stopped in a wrong basin),
/// the other start is solved too and the optimum of lower error kept. A first condensation from
/// the file's dead reckoning whose own fit says it stopped in a wrong basin
/// ([`Fit::likely_wrong_basin`], without robust kernels), or that crawls towards one (a stall:
/// five steps in a row that each lower the error by less than 1% while the fit says so), is
/// solved from the incremental start too ([`IncrementalOptions::second_start`]), and the lower
/// error kept; a stalled solve whose error is still the lower goes on from where it stopped.
///
/// # Errors
/// As [`condense`].
pub fn condense_after(
    robot: &RobotFile,
    version: u64,
    options: &LocalOptions,
    previous: Option<&Condensation>,
) -> Result<Condensation> {
    options.validate()?;
    let start = Instant::now();
    // Two starts: the initialisation (cold), and, after a previous condensation, its optimum
    // with the new part hung off it (warm). The option picks the first; the other is solved
    // too only if the previous fit does not admit the first one's optimum (a wrong basin).
    let cold = options.init.apply(robot)?;
    let warm = match previous {
        Some(p) => {
            let mut w = cold.clone();
            warm_start(&mut w, &p.optimum)?;
            Some(w)
        }
        None => None,
    };
    let (first, other) = match (options.warm_start, warm) {
        (true, Some(w)) => (w, Some(cold)),
        (_, w) => (cold, w),
    };
    if let Some(p) = previous
        && let Some(c) = condense_window(&first, version, options, p)?
    {
        return Ok(Condensation { seconds: start.elapsed().as_secs_f64(), ..c });
    }
    // A first condensation from dead reckoning may end in a wrong basin: it may stall, and then
    // takes the incremental start too (see the doc above).
    let second_start = previous.is_none()
        && options.retry
        && options.init == Initialisation::FromFile
        && options.factors.kernel().is_none();
    let mut solved = solve_local(&first, options, second_start)?;
    let mut initialised = first;
    let mut retried = false;
    if let (Some(p), Some(other), true) = (previous, other, options.retry)
        && !p.fit.admits(&solved.fit)
    {
        retried = true;
        solve_other(&mut solved, &mut initialised, other, options);
    }
    if second_start && (solved.report.status == Status::Stalled || solved.fit.likely_wrong_basin()) {
        retried = true;
        let incremental = Initialisation::Incremental(IncrementalOptions::second_start()).apply(robot)?;
        solve_other(&mut solved, &mut initialised, incremental, options);
        // Still the stalled solve (the incremental start's optimum was worse): it goes on.
        if solved.report.status == Status::Stalled {
            solve_on(&mut solved, &options.lm)?;
        }
    }
    let robot = &initialised;
    let LocalSolve { graph, report, iterations, fit, fixed } = solved;
    // Auto also sends the landmarks seen only from the FIX pose as measured, where smaller.
    let raw = if options.partition.keyframes == Keyframes::Auto {
        sighted_landmarks(robot)
    } else {
        BTreeSet::new()
    };
    let mut shared: Vec<SharedVariable> = robot
        .landmark_ids()
        .into_iter()
        .filter(|j| !raw.contains(j))
        .filter(|j| landmark_key(*j).map(|k| report.values.contains(k)).unwrap_or(false))
        .map(SharedVariable::Landmark)
        .collect();
    if options.partition.latest_pose
        && let Some((&last, _)) = robot.poses.iter().next_back()
        && last != robot.fix
    {
        shared.push(SharedVariable::Pose(last));
    }
    let point = report.values.clone();
    if options.held_segments > 0 {
        return condense_closed(robot, (&graph, &fixed), point, report.values, version, options, previous)
            .map(|c| Condensation {
                local_error: report.final_error,
                iterations,
                seconds: start.elapsed().as_secs_f64(),
                fit,
                retried,
                ..c
            });
    }
    // One linearisation serves every candidate partition, in the storage the graph keeps for
    // the feedback rounds.
    let own = OwnGraph::built(robot, &options.factors, graph)?;
    let (mut map, bayes_net, mut supports) = own.linearized(&point, |linear| {
        partition(robot, linear, &point, (&shared, &raw), version, options, previous)
    })?;
    if let (Some(r), Some(p)) = (options.relinearise, previous) {
        keep_factors(&mut map, &mut supports, p, r);
    }
    // A dense map's whole point changes with every new pose: only segments keep information.
    if let (Some(r), Some(p)) = (options.keep_information, previous)
        && !supports.is_empty()
    {
        keep_information(&mut map, &mut supports, &point, p, r);
    }
    if options.single_precision {
        round_information(&mut map);
    }
    Ok(Condensation {
        map,
        point,
        optimum: report.values,
        bayes_net,
        local_error: report.final_error,
        iterations,
        seconds: start.elapsed().as_secs_f64(),
        raw_floats: robot.raw_floats(),
        covered: robot.measurements.len(),
        held_back: false,
        supports,
        fit,
        retried,
        refitted: false,
        windowed: false,
        // Without graduated non-convexity the graph solved is the one the feedback rounds
        // linearise.
        own_graph: options.factors.gnc.is_none().then_some(own),
    })
}

/// The contributed map of `robot`'s graph linearised at `point` (`linear`), on its `shared`
/// variables (without the landmarks in `raw`, sent as sighted) and the keyframes that
/// [`LocalOptions::partition`] picks.
fn partition(
    robot: &RobotFile,
    linear: &GaussianFactorGraph,
    point: &Values,
    (shared, raw): (&[SharedVariable], &BTreeSet<u64>),
    version: u64,
    options: &LocalOptions,
    previous: Option<&Condensation>,
) -> Result<(ContributedMap, BayesNet, Vec<Support>)> {
    let with_keyframes = |ids: Vec<u64>| -> Vec<SharedVariable> {
        let mut s = shared.to_vec();
        for id in ids {
            if !s.contains(&SharedVariable::Pose(id)) {
                s.push(SharedVariable::Pose(id));
            }
        }
        s
    };
    Ok(match options.partition.keyframes {
        Keyframes::None => condense_at(robot, linear, point, shared, version, false, raw)?,
        Keyframes::Every(n) => {
            condense_at(robot, linear, point, &with_keyframes(Keyframes::ids(robot, n)), version, true, raw)?
        }
        Keyframes::Auto => {
            // With relinearisation the previous version's keyframes stay (so its segments can
            // repeat) and only the new part of the trajectory is cut.
            // So do those of a condensation that held back its open segment.
            let kept: Vec<u64> = match previous {
                Some(p)
                    if (options.relinearise.is_some() || p.held_back) && !options.partition.latest_pose =>
                {
                    kept_keyframes(robot, Some(p))
                }
                _ => Vec::new(),
            };
            if let Some(&last) = kept.last() {
                let mut ids = kept.clone();
                ids.extend(Keyframes::smallest(robot, 1000, Some(last)).0);
                condense_at(robot, linear, point, &with_keyframes(ids), version, true, raw)?
            } else {
                // The model of the size picks the keyframes (it agreed with the measured sizes
                // of every candidate tried: dense, the chosen cut, every 10 … 640 poses). The
                // dense map is computed too only in a close call (within 20%), as it costs O(m³).
                let (ids, cut, dense) = Keyframes::smallest(robot, 1000, None);
                if ids.is_empty() {
                    condense_at(robot, linear, point, shared, version, false, raw)?
                } else {
                    let sparse = condense_at(robot, linear, point, &with_keyframes(ids), version, true, raw)?;
                    if cut < 0.8 * dense {
                        sparse
                    } else {
                        let full = condense_at(robot, linear, point, shared, version, false, raw)?;
                        if full.0.floats() <= sparse.0.floats() { full } else { sparse }
                    }
                }
            }
        }
    })
}

/// The robot's graph solved from `robot`'s initial values.
struct LocalSolve {
    graph: NonlinearFactorGraph,
    report: factorgraph::OptimizationReport,
    iterations: usize,
    fit: Fit,
    fixed: BTreeSet<Key>,
}

/// Solves the start `other` too and keeps, in `solved` and `initialised`, whichever optimum has
/// the lower error (the first stands if `other` fails to solve), with both solves' iterations.
fn solve_other(
    solved: &mut LocalSolve,
    initialised: &mut RobotFile,
    other: RobotFile,
    options: &LocalOptions,
) {
    if let Ok(second) = solve_local(&other, options, false) {
        let iterations = solved.iterations + second.iterations;
        if second.fit.error < solved.fit.error {
            *solved = second;
            *initialised = other;
        }
        solved.iterations = iterations;
    }
}

/// Solves `robot`'s graph from its initial values. With `stall` (for a graph without robust
/// kernels), the solve gives up ([`Status::Stalled`]) after [`STALL_STEPS`] steps in a row that
/// each lowered the error by less than [`STALL_DECREASE`] of it while the fit stayed a likely
/// wrong basin ([`Fit::WRONG_BASIN_PER_DOF`]).
fn solve_local(robot: &RobotFile, options: &LocalOptions, stall: bool) -> Result<LocalSolve> {
    let (plain, values, fix) = local_graph(robot, &FactorOptions::default())?;
    let fixed: BTreeSet<Key> = [fix].into();
    let mut lm = options.lm.clone();
    if stall {
        let dof = Fit::of(&plain, &values, &fixed, 0.0)?.dof;
        let above = 0.5 * Fit::WRONG_BASIN_PER_DOF * dof as f64;
        lm = lm.with_stall(Stall { above, relative_tol: STALL_DECREASE, steps: STALL_STEPS });
    }
    // The graph built for the start is the one to solve, unless the factor options differ
    // (then, and for each stage of graduated non-convexity, a graph is built for them).
    let mut built = (options.factors == FactorOptions::default()).then_some(plain);
    let (graph, report, iterations) = optimize_graph(
        |f| built.take().map_or_else(|| Ok(local_graph(robot, f)?.0), Ok),
        &options.factors,
        values,
        &fixed,
        &lm,
    )?;
    let fit = Fit::of(&graph, &report.values, &fixed, report.final_error)?;
    Ok(LocalSolve { graph, report, iterations, fit, fixed })
}

/// The relative decrease below which a step far above a plausible optimum is slow.
const STALL_DECREASE: f64 = 0.01;

/// Slow steps in a row that make a stall. Measured on the 100 robots of ten simulated cities
/// (4 x 500 to 16 x 2000, seeds 1 to 5): the starts that end at a plausible fit took at most
/// three slow steps in a row on their way down; the two that end in a wrong basin (city
/// 16 x 2000 seed 3) crawl from their eighth or ninth step on, 16 and 27 slow steps in a row.
const STALL_STEPS: usize = 5;

/// Goes on with a solve that gave up as stalled, from where it stopped, to the usual tolerances.
fn solve_on(solved: &mut LocalSolve, lm: &LmParams) -> Result<()> {
    let start = solved.report.values.clone();
    let report =
        LevenbergMarquardt::new(lm.clone()).optimize_with_fixed(&solved.graph, start, &solved.fixed)?;
    solved.iterations += report.iterations.len();
    solved.fit = Fit::of(&solved.graph, &report.values, &solved.fixed, report.final_error)?;
    solved.report = report;
    Ok(())
}

/// Starts `robot`'s poses and landmarks from `optimum`, a previous condensation's optimum of an
/// older part of the same data. A pose or landmark it lacks keeps its initial value, moved
/// rigidly with the latest earlier pose it has (its offset from that pose is kept), so that a
/// new part of the trajectory hangs off the old part's optimum. The optimiser then only has to
/// take in the new measurements, not solve the whole trajectory again from dead reckoning.
fn warm_start(robot: &mut RobotFile, optimum: &Values) -> Result<()> {
    // The rigid correction of the latest pose seen so far that the optimum has.
    let mut correction: Option<Pose2> = None;
    for (id, pose) in robot.poses.iter_mut() {
        match optimum.get::<Pose2>(pose_key(0, *id)?) {
            Ok(best) => {
                correction = Some(best.compose(&pose.inverse()));
                *pose = *best;
            }
            Err(_) => {
                if let Some(c) = correction {
                    *pose = c.compose(pose);
                }
            }
        }
    }
    for (j, point) in robot.landmarks.iter_mut() {
        match optimum.get::<Point2>(landmark_key(*j)?) {
            Ok(best) => *point = *best,
            Err(_) => {
                if let Some(c) = correction {
                    *point = c.transform_from(point);
                }
            }
        }
    }
    Ok(())
}
