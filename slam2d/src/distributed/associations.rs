//! Association rejection: copies of landmarks the merged map explains badly are released, one
//! at a time, while a release lowers the merge's χ² by more than a threshold.

use super::global_graph::{Solve, merge_releasing};
use super::map::{ContributedMap, SharedVariable};
use super::merge_result::{CopyTest, Marginals, MergeResult};
use super::options::{MergeMethod, MergeOptions};
use super::substitution::merge_by_substitution_releasing;
use crate::error::{Result, Slam2dError};
use crate::format::SharedFile;
use nalgebra::{DMatrix, Matrix2};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// Landmarks (those with the largest screening statistics) whose copies are tried before each
/// release.
pub(super) const ASSOCIATION_CANDIDATES: usize = 2;

/// Marginal covariance of each landmark estimate of a contributed map, in the robot's frame:
/// the landmark's block of the inverse of the map's whole information `Σ_f R_fᵀ R_f` (every
/// factor, keyframes included). A sparse map's free segments are singular on their own (they do
/// not see the held `FIX` pose); together with the anchored one they determine every variable.
/// Landmarks carried as [`ContributedMap::sightings`] have none (association tests skip them).
///
/// # Errors
/// [`Slam2dError::InvalidMap`] for an inconsistent map; [`Slam2dError::SingularMap`] if the
/// information is singular (a landmark or keyframe the robot does not determine).
pub fn landmark_marginals(map: &ContributedMap) -> Result<BTreeMap<u64, Matrix2<f64>>> {
    map.validate()?;
    let map = map.at_estimates()?;
    let mut offsets = Vec::with_capacity(map.variables.len());
    let mut n = 0;
    for v in &map.variables {
        offsets.push(n);
        n += v.dim();
    }
    let mut information = DMatrix::<f64>::zeros(n, n);
    for f in &map.factors {
        let r = DMatrix::from_row_slice(f.rows(), f.cols(), &f.r);
        let block = r.transpose() * &r;
        let (mut row, mut col) = (0, 0);
        for &a in &f.variables {
            let da = map.variables[a].dim();
            for &b in &f.variables {
                let db = map.variables[b].dim();
                let mut target = information.view_mut((offsets[a], offsets[b]), (da, db));
                target += block.view((row, col), (da, db));
                col += db;
            }
            row += da;
            col = 0;
        }
    }
    let covariance = information
        .cholesky()
        .map(|c| c.inverse())
        .ok_or_else(|| Slam2dError::SingularMap { robot: map.robot.clone() })?;
    Ok(map
        .variables
        .iter()
        .zip(&offsets)
        .filter_map(|(v, &o)| match v {
            SharedVariable::Landmark(j) => Some((*j, covariance.fixed_view::<2, 2>(o, o).into_owned())),
            SharedVariable::Pose(_) => None,
        })
        .collect())
}

/// One merge with the copies in `released` not tied to their global landmark, and the statistic
/// of every kept copy, by the method of `options` (without covariances).
fn trial_merge(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    released: &BTreeSet<(String, u64)>,
    marginals: &Marginals,
) -> Result<(MergeResult, Vec<CopyTest>)> {
    match options.method {
        MergeMethod::Sqp => {
            merge_releasing(maps, shared, options, released, Some(marginals), false, Solve::Converge)
        }
        MergeMethod::Substitution { polish_step_tol } => {
            merge_by_substitution_releasing(maps, shared, options, released, Some(marginals), polish_step_tol)
        }
    }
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
    let (mut current, mut tests) = trial_merge(maps, shared, options, &released, &marginals)?;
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
            let (result, trial_tests) = trial_merge(maps, shared, options, &trial, &marginals)?;
            merges += 1;
            let drop = current.report.objective() - result.report.objective();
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
                let last = match options.method {
                    MergeMethod::Sqp => {
                        merges += 1;
                        merge_releasing(maps, shared, options, &released, None, true, Solve::Converge)?.0
                    }
                    MergeMethod::Substitution { polish_step_tol } => {
                        merges += 1;
                        merge_by_substitution_releasing(
                            maps,
                            shared,
                            options,
                            &released,
                            None,
                            polish_step_tol,
                        )?
                        .0
                    }
                };
                current = last;
                current.rejected = rejected;
                current.merges = merges;
                current.seconds = start.elapsed().as_secs_f64();
                return Ok(current);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distributed::{Keyframes, LocalOptions, condense};
    use crate::{ScenarioKind, SimParams, simulate};

    /// A sparse map is the same density as the dense one with keyframes kept, so every landmark's
    /// marginal covariance is the same, whichever keyframes: to round-off of the two
    /// eliminations (1e-9 of the largest entry, about 1e-6 m² on box).
    #[test]
    fn marginals_of_sparse_maps_equal_those_of_the_dense_map() {
        let kind = ScenarioKind::Box;
        let scenario = simulate(kind, &SimParams::for_kind(kind), 2).unwrap();
        for robot in &scenario.robots {
            let dense =
                landmark_marginals(&condense(robot, 1, &LocalOptions::default()).unwrap().map).unwrap();
            let scale = dense.values().map(|c| c.amax()).fold(0.0, f64::max);
            for keyframes in [Keyframes::Every(10), Keyframes::Every(25), Keyframes::Auto] {
                let mut options = LocalOptions::default();
                options.partition.keyframes = keyframes;
                let map = condense(robot, 1, &options).unwrap().map;
                assert!(map.factors.len() > 1 || keyframes == Keyframes::Auto, "{keyframes:?}: a sparse map");
                let sparse = landmark_marginals(&map).unwrap();
                let sighted: BTreeSet<u64> = map.sightings.iter().map(|s| s.landmark()).collect();
                for (j, c) in &dense {
                    if sighted.contains(j) {
                        assert!(!sparse.contains_key(j), "a sighted landmark has no marginal");
                        continue;
                    }
                    let d = (sparse[j] - c).amax();
                    assert!(d < 1e-9 * scale, "{} {keyframes:?}: landmark {j} differs by {d:e}", robot.name);
                }
            }
        }
    }
}
