//! One solve of the global constrained factor graph (the paper's Fig. 3c): base frames, global
//! landmarks, each robot's copies under its contributed map, and the frame constraints between them.

use super::frame_constraint::FrameConstraint;
use super::map::{ContributedMap, SharedVariable};
use super::merge_result::{CopyTest, Marginals, MergeReport, MergeResult};
use super::options::MergeOptions;
use super::plan::MergePlan;
use super::sighting::Sighting;
use crate::error::Result;
use crate::format::{GlobalMap, SharedFile};
use crate::geometry::{Point2, Pose2};
use crate::graph::landmark_key;
use crate::graph::{SolutionCovariances, solution_covariances};
use factorgraph::{Factor, GaussianFactorGraph, JacobianFactor, Key, LinearizedFactor, Values};
use faer::Mat;
use sqp::{ConstrainedFactorGraph, Sqp};
use std::collections::BTreeSet;

/// How [`merge_releasing`] solves its problem.
#[derive(Clone, Copy)]
pub(super) enum Solve<'a> {
    /// SQP to convergence from the initial base frames.
    Converge,
    /// One full Gauss-Newton step from this global map.
    StepFrom(&'a GlobalMap),
}

/// One merge with the copies in `released` not tied to their global landmark; with `test` (the
/// maps' marginals), the statistic of every kept copy; with `with_covariances`, the landmarks' marginal covariances.
#[allow(clippy::too_many_arguments)]
pub(super) fn merge_releasing(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    released: &BTreeSet<(String, u64)>,
    test: Option<&Marginals>,
    with_covariances: bool,
    solve: Solve<'_>,
) -> Result<(MergeResult, Vec<CopyTest>)> {
    let plan = MergePlan::new(maps, shared, options)?;
    let (robots, frames) = (&plan.robots, &plan.frames);
    let mut problem = ConstrainedFactorGraph::new();
    let mut values = Values::new();
    for f in plan.shared_factors(shared)? {
        problem.soft.add_boxed(f);
    }
    for &r in &frames.order {
        let m = robots[r].at_estimates()?;
        let m = m.as_ref();
        let (label, t_key) = plan.insert_base(r, &mut values, &mut problem.fixed)?;
        for j in m.landmark_ids() {
            if !released.contains(&(m.robot.clone(), j)) {
                problem.add_constraint(FrameConstraint::new(
                    t_key,
                    landmark_key(j)?,
                    Key::try_labeled('l', label, j)?,
                ));
            }
        }
        let (_, point) = map_variables(m, label)?;
        for f in map_factors(m, label)? {
            problem.soft.add_boxed(f);
        }
        if let Some(k) = origin_key(m, label)? {
            problem.fixed.insert(k);
        }
        for (k, v) in point.iter() {
            values.insert_boxed(k, v.clone_boxed());
        }
    }
    plan.insert_landmarks(&mut values, &problem.keys())?;
    let report = match solve {
        Solve::Converge => Sqp::new(options.sqp.clone()).optimize(&problem, values)?,
        Solve::StepFrom(from) => {
            plan.insert_start(&mut values, from)?;
            Sqp::new(options.sqp.clone()).gauss_newton_step(&problem, values)?
        }
    };
    let (map, to_out) = plan.global_map(&report.values)?;
    let landmark_keys: Vec<(u64, Key)> =
        map.landmarks.keys().map(|j| landmark_key(*j).map(|k| (*j, k))).collect::<Result<_>>()?;
    let mut covariances = SolutionCovariances::default();
    if with_covariances && landmark_keys.len() <= options.covariance_limit {
        let mut linear = GaussianFactorGraph::new();
        for f in problem.soft.linearize(&report.values, &problem.fixed)?.into_factors() {
            linear.add(f);
        }
        for c in &problem.constraints {
            let (value, jac) = c.evaluate(&report.values, true)?;
            let blocks: Vec<(Key, Mat<f64>)> = c
                .keys()
                .iter()
                .zip(&jac)
                .filter(|(k, _)| !problem.fixed.contains(k))
                .map(|(k, j)| (*k, factorgraph::linalg::to_faer(j)))
                .collect();
            linear.add(JacobianFactor::new(
                blocks,
                value.iter().map(|v| -v).collect(),
                vec![true; value.len()],
            )?);
        }
        let base_keys = plan.base_keys(&report.values, &problem.fixed)?;
        covariances = solution_covariances(&linear, &landmark_keys, &base_keys, &to_out)?;
    }
    let tests = match test {
        Some(all) => plan.copy_tests(&report.values, all, released)?,
        None => Vec::new(),
    };
    let result = MergeResult {
        map,
        covariances: covariances.landmarks,
        base_covariances: covariances.bases,
        merged: frames.order.iter().map(|&r| (robots[r].robot.clone(), robots[r].version)).collect(),
        excluded: frames.unplaced().into_iter().map(|r| robots[r].robot.clone()).collect(),
        used_shared: plan.use_shared,
        report: MergeReport::Sqp(report),
        seconds: 0.0,
        rejected: Vec::new(),
        merges: 1,
    };
    Ok((result, tests))
}

/// A map's variables in robot `label`'s namespace of the global graph: their keys with
/// dimensions, and the linearisation point (the robot's local estimates).
pub(super) fn map_variables(map: &ContributedMap, label: u8) -> Result<(Vec<(Key, usize)>, Values)> {
    let mut point = Values::new();
    let mut keys = Vec::with_capacity(map.variables.len());
    for (v, e) in map.variables.iter().zip(&map.estimates) {
        let k = match v {
            SharedVariable::Landmark(j) => {
                let k = Key::try_labeled('l', label, *j)?;
                point.insert(k, Point2::new(e[0], e[1]));
                k
            }
            SharedVariable::Pose(i) => {
                let k = Key::try_labeled('x', label, *i)?;
                point.insert(k, Pose2::new(e[0], e[1], e[2]));
                k
            }
        };
        keys.push((k, v.dim()));
    }
    if let (Some(k), Some(x)) = (origin_key(map, label)?, map.origin_pose()) {
        point.insert(k, x);
        for j in map.sightings.iter().map(Sighting::landmark).collect::<BTreeSet<u64>>() {
            if let Some(p) = map.landmark_estimate(j) {
                point.insert(Key::try_labeled('l', label, j)?, p);
            }
        }
    }
    Ok((keys, point))
}

/// The key (in robot `label`'s namespace) of the pose a map's sightings were taken from: a
/// graph built from [`map_factors`] must hold it fixed at [`ContributedMap::origin`].
///
/// # Errors
/// An id that does not fit a key.
pub fn origin_key(map: &ContributedMap, label: u8) -> Result<Option<Key>> {
    match map.origin {
        Some((id, _)) if !map.sightings.is_empty() => Ok(Some(Key::try_labeled('x', label, id)?)),
        _ => Ok(None),
    }
}

/// The factors of a contributed map as nonlinear factors over its keys in robot `label`'s
/// namespace: `‖R (s ⊖ s*) − d‖²` held at the robot's estimates, and its sightings as the
/// measurement factors they are, from the pose at [`origin_key`].
///
/// # Errors
/// Inconsistent maps.
pub fn map_factors(map: &ContributedMap, label: u8) -> Result<Vec<Box<dyn Factor>>> {
    map.validate()?;
    let map = map.at_estimates()?;
    let map = map.as_ref();
    let (keys, point) = map_variables(map, label)?;
    let mut out: Vec<Box<dyn Factor>> = Vec::new();
    for f in &map.factors {
        let cols: usize = f.variables.iter().map(|&i| keys[i].1).sum();
        let a = Mat::from_fn(f.rows(), cols, |i, j| f.r[i * cols + j]);
        let fkeys: Vec<(Key, usize)> = f.variables.iter().map(|&i| keys[i]).collect();
        out.push(Box::new(LinearizedFactor::new(
            JacobianFactor::from_matrix(&fkeys, a, f.d.clone(), vec![])?,
            &point,
        )?));
    }
    if let Some(x) = origin_key(map, label)? {
        for sighting in &map.sightings {
            out.push(sighting.factor(x, Key::try_labeled('l', label, sighting.landmark())?)?);
        }
    }
    Ok(out)
}
