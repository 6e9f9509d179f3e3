//! The global module: merging the contributed maps a robot holds into a global map.

use super::associations::merge_rejecting;
use super::global_graph::{Solve, merge_releasing};
use super::map::ContributedMap;
use super::merge_result::MergeResult;
use super::options::{MergeMethod, MergeOptions};
use super::substitution::{
    merge_by_substitution_after, merge_by_substitution_in, step_by_substitution, substituted_covariances,
};
use crate::error::{Result, Slam2dError};
use crate::format::{GlobalMap, SharedFile};
use crate::graph::SolutionCovariances;
use factorgraph::Workspace;
use std::collections::BTreeSet;
use std::time::Instant;

/// The global module: merges contributed maps (the newest version per robot) into a global map.
///
/// # Errors
/// [`Slam2dError::NoMaps`], [`Slam2dError::InvalidMap`] for an inconsistent map,
/// [`Slam2dError::UnknownRobot`] for an anchor without a map, [`Slam2dError::Unplaced`] for an
/// anchor that cannot be placed; SQP errors.
pub fn merge(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
) -> Result<MergeResult> {
    merge_in(maps, shared, options, &mut Workspace::new())
}

/// [`merge`], keeping the linear back end's symbolic work in `workspace` for the next merge or
/// [`merge_step_in`] of the same structure, as feedback rounds take: the same result as
/// [`merge`]'s. Only the merge by substitution (without association rejection) uses it.
///
/// # Errors
/// As [`merge`].
pub fn merge_in(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    workspace: &mut Workspace,
) -> Result<MergeResult> {
    check(maps, options)?;
    let start = Instant::now();
    if let Some(threshold) = options.reject_associations {
        return merge_rejecting(maps, shared, options, threshold, start);
    }
    if let MergeMethod::Substitution { polish_step_tol } = options.method {
        return merge_by_substitution_in(maps, shared, options, polish_step_tol, workspace);
    }
    {
        let (mut result, _) =
            merge_releasing(maps, shared, options, &BTreeSet::new(), None, true, Solve::Converge)?;
        result.seconds = start.elapsed().as_secs_f64();
        Ok(result)
    }
}

/// [`merge`], started from `previous`, a merge of earlier versions of (some of) these maps: its
/// base frames and landmarks where it has them, its keyframes if it merged the same robots, the
/// rest where [`merge`] starts them. Between a mission's merges the maps change little, so the
/// solve takes fewer iterations to the same tolerance. Only the merge by substitution without
/// association rejection starts so; any other merges as [`merge`] does. (A local solve from
/// another start may end in another minimum: the merges after a mission, which the feedback
/// rounds start from, are [`merge`]s.)
///
/// # Errors
/// As [`merge`].
pub fn merge_after(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    previous: &MergeResult,
) -> Result<MergeResult> {
    match options.method {
        MergeMethod::Substitution { polish_step_tol }
            if options.reject_associations.is_none() && previous.released().is_empty() =>
        {
            check(maps, options)?;
            merge_by_substitution_after(maps, shared, options, polish_step_tol, previous)
        }
        _ => merge(maps, shared, options),
    }
}

/// One Gauss-Newton step of the global module from the global map `from`: the merge's QP with
/// the contributed maps and the frame-of-reference constraints linearised at `from` (base frames
/// and landmarks; each robot's copies at its map's estimates), taken in full. `from` is in the
/// output anchor's frame and must place the anchor; robots or landmarks it lacks start where
/// [`merge`] would start them. Copies released as wrong associations stay released
/// (`released`: robot and landmark).
///
/// This is the merge that relinearisation with global feedback needs: when every map was
/// re-condensed at `from` ([`recondense`](super::recondense)), the step is exactly one Gauss-Newton step of the
/// whole team's problem (the Schur complement of its linearisation at `from`), and rounds of it
/// converge as centralized Gauss-Newton does. A merge to convergence ([`merge`]) instead finds the
/// minimum of the linearised maps under the exact (nonlinear) constraints, which mixes orders and
/// converges, as rounds, only linearly.
///
/// # Errors
/// As [`merge`]; [`Slam2dError::Unplaced`] if `from` has no base frame for the anchor.
pub fn merge_step(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    from: &GlobalMap,
    released: &BTreeSet<(String, u64)>,
) -> Result<MergeResult> {
    merge_step_in(maps, shared, options, from, released, &mut Workspace::new())
}

/// [`merge_step`] keeping the symbolic work of the merge by substitution's linear solve in
/// `workspace` (unused by the SQP merge): the steps of successive feedback rounds, whose maps
/// have one structure, make it once. The result is the same as [`merge_step`]'s.
///
/// # Errors
/// As [`merge_step`].
pub fn merge_step_in(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    from: &GlobalMap,
    released: &BTreeSet<(String, u64)>,
    workspace: &mut Workspace,
) -> Result<MergeResult> {
    check(maps, options)?;
    if let MergeMethod::Substitution { .. } = options.method {
        return step_by_substitution(maps, shared, options, from, released, workspace);
    }
    let start = Instant::now();
    let (mut result, _) =
        merge_releasing(maps, shared, options, released, None, true, Solve::StepFrom(from))?;
    result.seconds = start.elapsed().as_secs_f64();
    Ok(result)
}

/// The landmark and base-frame marginals of `merged`, a merge of `maps` made without them (a
/// team's merges skip them, [`MergeOptions::covariance_limit`] 0), at its solution: what the
/// merge would have computed with `options`' limit. The map is left as it is.
///
/// # Errors
/// As [`merge`]; a singular linearisation.
pub fn merge_covariances(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    merged: &MergeResult,
) -> Result<SolutionCovariances> {
    options.validate()?;
    substituted_covariances(maps, shared, options, &merged.released(), merged.report.values())
}

/// The settings' own checks, and [`refuse_double_counting`] unless it is allowed.
fn check(maps: &[ContributedMap], options: &MergeOptions) -> Result<()> {
    options.validate()?;
    if !options.allow_double_counting {
        refuse_double_counting(maps)?;
    }
    Ok(())
}

/// Refuses two robots' maps that carry the same measurements (equal apart from the robot's name
/// and version: the same robot file given twice under two names). Versions of one robot are not
/// double counting: the merge takes the newest.
fn refuse_double_counting(maps: &[ContributedMap]) -> Result<()> {
    for (i, a) in maps.iter().enumerate() {
        for b in &maps[i + 1..] {
            let same = a.robot != b.robot
                && !a.factors.is_empty()
                && a.variables == b.variables
                && a.estimates == b.estimates
                && a.factors == b.factors
                && a.sightings == b.sightings;
            if same {
                return Err(Slam2dError::DoubleCounted {
                    first: a.robot.clone(),
                    second: b.robot.clone(),
                    what: "the same measurements under two names".into(),
                });
            }
        }
    }
    Ok(())
}
