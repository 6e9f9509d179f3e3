//! Association rejection: copies of landmarks the merged map explains badly are released, one
//! at a time, while a release lowers the merge's χ² by more than a threshold.

use super::global_graph::{Marginals, Solve, merge_releasing};
use super::map::{ContributedMap, SharedVariable};
use super::merge_result::{CopyTest, MergeResult};
use super::options::MergeOptions;
use crate::error::{Result, Slam2dError};
use crate::format::SharedFile;
use nalgebra::{DMatrix, Matrix2};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// Landmarks (those with the largest screening statistics) whose copies are tried before each
/// release.
pub(super) const ASSOCIATION_CANDIDATES: usize = 2;

/// Marginal covariance of each landmark estimate of a contributed map, in the robot's frame:
/// the inverse of the information `RᵀR` of the factor (connected component) that holds it.
/// Landmarks carried as [`ContributedMap::sightings`] have none (association tests skip them).
///
/// # Errors
/// An inconsistent map, or a singular information (a landmark the robot does not determine).
pub fn landmark_marginals(map: &ContributedMap) -> Result<BTreeMap<u64, Matrix2<f64>>> {
    map.validate()?;
    let map = map.at_estimates()?;
    let dims: Vec<usize> = map.variables.iter().map(|v| v.dim()).collect();
    let mut out = BTreeMap::new();
    for f in &map.factors {
        let cols: usize = f.variables.iter().map(|&i| dims[i]).sum();
        let r = DMatrix::from_row_slice(f.rows(), cols, &f.r);
        let info = r.transpose() * &r;
        let cov = info.cholesky().map(|c| c.inverse()).ok_or_else(|| {
            Slam2dError::InvalidParameter(format!(
                "{}'s contributed map has a singular information",
                map.robot
            ))
        })?;
        let mut offset = 0;
        for &i in &f.variables {
            if let SharedVariable::Landmark(j) = map.variables[i] {
                out.insert(j, cov.fixed_view::<2, 2>(offset, offset).into_owned());
            }
            offset += dims[i];
        }
    }
    Ok(out)
}

/// [`super::merge`] with association rejection: after each merge, every robot's copy of the
/// [`ASSOCIATION_CANDIDATES`] landmarks worst explained ([`CopyTest::d2`]) is tried released;
/// the release that lowers the objective `χ²` most is kept if that drop exceeds `threshold`, and
/// so on until no release passes. `start` is when the caller's merge began (for its seconds).
pub(super) fn merge_rejecting(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    threshold: f64,
    start: Instant,
) -> Result<MergeResult> {
    let mut released: BTreeSet<(String, u64)> = BTreeSet::new();
    let mut rejected = Vec::new();
    // The marginals depend on the maps only: once, for every trial merge.
    let marginals: Marginals = maps
        .iter()
        .map(|m| Ok(((m.robot.clone(), m.version), landmark_marginals(m)?)))
        .collect::<Result<_>>()?;
    let (mut current, mut tests) =
        merge_releasing(maps, shared, options, &released, Some(&marginals), false, Solve::Converge)?;
    let mut merges = 1;
    loop {
        // Each robot keeps at least three associations, so its base frame stays determined.
        let mut kept: BTreeMap<&str, usize> = BTreeMap::new();
        for t in &tests {
            *kept.entry(t.robot.as_str()).or_default() += 1;
        }
        let mut screened: Vec<&CopyTest> = tests.iter().collect();
        screened.sort_by(|a, b| b.d2.total_cmp(&a.d2));
        let suspects: BTreeSet<u64> =
            screened.iter().take(ASSOCIATION_CANDIDATES).map(|t| t.landmark).collect();
        // The screen (d²) can blame a precise right copy that an imprecise wrong one bent, so
        // every copy of a suspect landmark is tried; the decision is the exact drop of the
        // objective when a copy is released.
        let candidates: Vec<&CopyTest> =
            tests.iter().filter(|t| suspects.contains(&t.landmark) && kept[t.robot.as_str()] > 3).collect();
        let mut best: Option<(f64, CopyTest, MergeResult, Vec<CopyTest>)> = None;
        for c in candidates {
            let mut trial = released.clone();
            trial.insert((c.robot.clone(), c.landmark));
            let (result, trial_tests) =
                merge_releasing(maps, shared, options, &trial, Some(&marginals), false, Solve::Converge)?;
            merges += 1;
            let drop = current.report.objective - result.report.objective;
            if best.as_ref().is_none_or(|b| drop > b.0) {
                best = Some((drop, CopyTest { drop, ..c.clone() }, result, trial_tests));
            }
        }
        match best {
            Some((drop, copy, result, trial_tests)) if drop > threshold => {
                released.insert((copy.robot.clone(), copy.landmark));
                rejected.push(copy);
                current = result;
                tests = trial_tests;
            }
            _ => {
                // Covariances were skipped in the trials; the final merge computes them.
                (current, _) =
                    merge_releasing(maps, shared, options, &released, None, true, Solve::Converge)?;
                current.rejected = rejected;
                current.merges = merges + 1;
                current.seconds = start.elapsed().as_secs_f64();
                return Ok(current);
            }
        }
    }
}
