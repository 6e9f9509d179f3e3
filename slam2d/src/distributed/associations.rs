//! Association rejection: copies of landmarks the consensus of the maps disputes are released
//! before the first merge, then copies the merged map explains badly, one at a time, while a
//! release lowers the merge's χ² by more than a threshold.

use super::consensus::{KEPT_PER_ROBOT, disputed_copies};
use super::global_graph::{Solve, merge_releasing};
use super::map::{ContributedMap, SharedVariable};
use super::merge_result::{CopyTest, Marginals, MergeResult};
use super::options::{MergeMethod, MergeOptions};
use super::plan::MergePlan;
use super::substitution::{
    merge_by_substitution_from, merge_by_substitution_releasing, release_drops, tie_increases,
};
use crate::error::{Result, Slam2dError};
use crate::format::SharedFile;
use nalgebra::{DMatrix, Matrix2};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// Landmarks (those with the largest screening statistics) whose copies are tried before each
/// release.
pub(super) const ASSOCIATION_CANDIDATES: usize = 2;

/// Candidates, best score first, tried in turn (by substitution) until one's drop passes.
const VERIFIED_CANDIDATES: usize = 3;

/// Scores closer than this (relative) are a tie.
const TIE: f64 = 1e-6;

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
/// of every kept copy, by the method of `options` (without covariances); from `from` (the
/// solution of the same maps with other copies released) where the method can start from one
/// (the merge by substitution).
fn trial_merge(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    released: &BTreeSet<(String, u64)>,
    marginals: &Marginals,
    from: Option<&factorgraph::Values>,
) -> Result<(MergeResult, Vec<CopyTest>)> {
    match (options.method, from) {
        (MergeMethod::Sqp, _) => {
            merge_releasing(maps, shared, options, released, Some(marginals), false, Solve::Converge)
        }
        (MergeMethod::Substitution { polish_step_tol }, None) => {
            merge_by_substitution_releasing(maps, shared, options, released, Some(marginals), polish_step_tol)
        }
        (MergeMethod::Substitution { polish_step_tol }, Some(from)) => merge_by_substitution_from(
            maps,
            shared,
            options,
            (released, Some(marginals)),
            polish_step_tol,
            from,
        ),
    }
}

/// [`super::merge`] with association rejection. First the consensus of the maps
/// ([`disputed_copies`]): the copies that disagree with where the other robots put their
/// landmark are released before the first merge, and each is tied back while the score test
/// of tying it ([`tie_increases`]) says the merge explains it (its `χ²` would rise by no more
/// than `threshold`). Then, after each merge, every robot's copy of the
/// [`ASSOCIATION_CANDIDATES`] landmarks worst explained ([`CopyTest::d2`]) is a candidate; the
/// release that lowers the objective `χ²` most is kept if that drop exceeds `threshold`, and so
/// on until no release passes. With the SQP merge every candidate is a trial merge; with the
/// merge by substitution the candidates are ranked by a score test from the current solution
/// ([`release_drops`]: two solves each with one factorisation) and only the best ones, whose
/// score passes, are merged (from the current solution) to confirm the exact drop. `start` is
/// when the caller's merge began (for its seconds).
pub(super) fn merge_rejecting(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    threshold: f64,
    start: Instant,
) -> Result<MergeResult> {
    let mut rejected = Vec::new();
    // The marginals depend on the maps only: once, for every trial merge.
    let marginals: Marginals = maps
        .iter()
        .map(|m| Ok(((m.robot.clone(), m.version), landmark_marginals(m)?)))
        .collect::<Result<_>>()?;
    // The copies the consensus of the maps disputes are released before the first merge, so
    // that it does not bend towards them; each is then tied back if the merge explains it.
    let plan = MergePlan::new(maps, shared, options)?;
    let mut released = disputed_copies(&plan.robots, &marginals, plan.solve_anchor, threshold);
    let (mut current, mut tests) = trial_merge(maps, shared, options, &released, &marginals, None)?;
    let mut merges = 1;
    // A disputed copy the merge explains (tying it back would raise χ² by no more than the
    // threshold) is tied back, until none is.
    let mut rises = Vec::new();
    while !released.is_empty() {
        let disputed: Vec<(String, u64)> = released.iter().cloned().collect();
        rises = tie_increases(maps, shared, options, &released, current.report.values(), &disputed)?;
        let explained: Vec<&(String, u64)> = disputed
            .iter()
            .zip(&rises)
            .filter(|(_, r)| r.is_none_or(|r| r <= threshold))
            .map(|(c, _)| c)
            .collect();
        if explained.is_empty() {
            break;
        }
        for c in explained {
            released.remove(c);
        }
        (current, tests) =
            trial_merge(maps, shared, options, &released, &marginals, Some(current.report.values()))?;
        merges += 1;
    }
    for ((robot, landmark), rise) in released.iter().zip(rises) {
        let d2 = plan.copy_statistic(current.report.values(), &marginals, robot, *landmark)?;
        rejected.push(CopyTest { robot: robot.clone(), landmark: *landmark, d2, drop: rise.unwrap_or(0.0) });
    }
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
        let candidates: Vec<&CopyTest> = tests
            .iter()
            .filter(|t| suspects.contains(&t.landmark) && kept[t.robot.as_str()] > KEPT_PER_ROBOT)
            .collect();
        let best = match options.method {
            MergeMethod::Sqp => {
                let mut best: Option<(f64, CopyTest, MergeResult, Vec<CopyTest>)> = None;
                for c in candidates {
                    let mut trial = released.clone();
                    trial.insert((c.robot.clone(), c.landmark));
                    let (result, trial_tests) = trial_merge(maps, shared, options, &trial, &marginals, None)?;
                    merges += 1;
                    let drop = current.report.objective() - result.report.objective();
                    if best.as_ref().is_none_or(|b| drop > b.0) {
                        best = Some((drop, CopyTest { drop, ..c.clone() }, result, trial_tests));
                    }
                }
                best
            }
            MergeMethod::Substitution { polish_step_tol } => {
                // The score test ranks the candidates from the current solution alone; the
                // best ones are then merged (from the current solution) until one's exact drop
                // passes; only those whose score could pass are tried.
                let pairs: Vec<(String, u64)> =
                    candidates.iter().map(|c| (c.robot.clone(), c.landmark)).collect();
                let from = current.report.values();
                let scores = release_drops(maps, shared, options, &released, from, &pairs)?;
                let mut ranked: Vec<(f64, &CopyTest)> = scores.into_iter().zip(candidates).collect();
                // A landmark with two copies scores the same whichever is released: the data
                // cannot tell which is wrong. Of copies that tie, the one of the robot with the
                // most copies released already is tried first (wrong associations come from one
                // robot's front end more often than from two), then that of the robot whose map
                // disagrees with the merge most (the sum of its copies' d²).
                let mut blame: BTreeMap<&str, (usize, f64)> = BTreeMap::new();
                for t in &tests {
                    blame.entry(t.robot.as_str()).or_default().1 += t.d2;
                }
                for (robot, _) in &released {
                    blame.entry(robot.as_str()).or_default().0 += 1;
                }
                let tie = |a: f64, b: f64| (a - b).abs() <= TIE * a.abs().max(b.abs());
                ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
                // Each run of scores that tie with its first, by blame (a total order, unlike a
                // comparison with a tolerance).
                let mut first = 0;
                while first < ranked.len() {
                    let end = (first + 1..ranked.len())
                        .find(|&i| !tie(ranked[first].0, ranked[i].0))
                        .unwrap_or(ranked.len());
                    ranked[first..end].sort_by(|a, b| {
                        let (x, y) = (blame[a.1.robot.as_str()], blame[b.1.robot.as_str()]);
                        y.0.cmp(&x.0).then(y.1.total_cmp(&x.1))
                    });
                    first = end;
                }
                let mut best = None;
                for (score, c) in ranked.into_iter().take(VERIFIED_CANDIDATES) {
                    if score <= threshold {
                        break;
                    }
                    let mut trial = released.clone();
                    trial.insert((c.robot.clone(), c.landmark));
                    let trial = (&trial, Some(&marginals));
                    let (result, trial_tests) =
                        merge_by_substitution_from(maps, shared, options, trial, polish_step_tol, from)?;
                    merges += 1;
                    let drop = current.report.objective() - result.report.objective();
                    if drop > threshold {
                        best = Some((drop, CopyTest { drop, ..c.clone() }, result, trial_tests));
                        break;
                    }
                }
                best
            }
        };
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
                        let start = current.report.values();
                        merge_by_substitution_from(
                            maps,
                            shared,
                            options,
                            (&released, None),
                            polish_step_tol,
                            start,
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
    use crate::distributed::{Keyframes, LocalOptions, association_threshold, condense};
    use crate::{ScenarioKind, SimParams, simulate};

    /// The score test against the exact drop of a trial merge, for every copy of every landmark
    /// the last robot shares, with wrong associations injected: the scores pick the same copy
    /// as the trial merges do, and each wrong copy's score is within 25% of its exact drop (the
    /// map it bends is not linear).
    #[test]
    fn release_scores_match_the_trial_merges() {
        let kind = ScenarioKind::Box;
        let mut scenario = simulate(kind, &SimParams::for_kind(kind), 2).unwrap();
        let last = scenario.robots.len() - 1;
        let wrong = crate::sim::inject_wrong_associations(&mut scenario, last, 0.3, 2).unwrap();
        let mut local = LocalOptions::default();
        local.partition.keyframes = Keyframes::Auto;
        let maps: Vec<ContributedMap> =
            scenario.robots.iter().map(|r| condense(r, 1, &local).unwrap().map).collect();
        let options =
            MergeOptions { method: MergeMethod::Substitution { polish_step_tol: 0.0 }, ..Default::default() };
        let marginals: Marginals =
            maps.iter().map(|m| ((m.robot.clone(), m.version), landmark_marginals(m).unwrap())).collect();
        let none = BTreeSet::new();
        let (merged, tests) = trial_merge(&maps, None, &options, &none, &marginals, None).unwrap();
        let robot = &scenario.robots[last].name;
        let shared: Vec<(String, u64)> = tests
            .iter()
            .filter(|t| scenario.robots.iter().filter(|r| r.landmark_ids().contains(&t.landmark)).count() > 1)
            .map(|t| (t.robot.clone(), t.landmark))
            .collect();
        let scores = release_drops(&maps, None, &options, &none, merged.report.values(), &shared).unwrap();
        let threshold = association_threshold(1e-6);
        let mut exact = Vec::new();
        for (copy, score) in shared.iter().zip(&scores) {
            let trial: BTreeSet<(String, u64)> = [copy.clone()].into();
            let from = merged.report.values();
            let (result, _) =
                merge_by_substitution_from(&maps, None, &options, (&trial, None), 0.0, from).unwrap();
            let drop = merged.report.objective() - result.report.objective();
            if &copy.0 == robot && wrong.iter().any(|w| w.written == copy.1) {
                assert!(
                    drop > threshold && (score - drop).abs() < 0.25 * drop,
                    "{copy:?}: score {score}, drop {drop}"
                );
            }
            exact.push(drop);
        }
        let argmax = |v: &[f64]| (0..v.len()).max_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap();
        assert_eq!(shared[argmax(&scores)].1, shared[argmax(&exact)].1, "the same landmark first");
    }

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
