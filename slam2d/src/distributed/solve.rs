//! A whole distributed solve offline: every robot condensed, all maps merged, feedback rounds.

use super::condensation::Condensation;
use super::condense::condense;
use super::feedback::{condense_in_place, recondense_releasing};
use super::map::ContributedMap;
use super::merge::{merge_in, merge_step_in};
use super::merge_result::MergeResult;
use super::options::DistributedOptions;
use super::options::{COARSE_FIRST_MERGE, COARSE_FIRST_SOLVE, MergeMethod, MergeOptions};
use super::parallel;
use super::substitution::substituted_covariances;
use crate::error::{Result, Slam2dError};
use crate::format::{GlobalMap, Scenario};
use crate::geometry::Pose2;
use std::collections::BTreeMap;

/// Every robot's condensation and one merge of all of them.
#[derive(Debug, Clone)]
pub struct DistributedSolution {
    /// Per robot, in name order.
    pub condensations: Vec<Condensation>,
    /// The merge of all contributed maps (after the last feedback round).
    pub merged: MergeResult,
    /// The global map after the first merge and after each feedback round.
    pub history: Vec<GlobalMap>,
    /// The first condensations and merge, then each feedback round: the time a team would
    /// spend on it, each robot on its own machine.
    pub rounds: Vec<RoundTime>,
}

/// One round of a distributed solve as a team would spend it: the robots condense side by side,
/// then one merge.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RoundTime {
    /// Seconds of the slowest robot's condensation.
    pub slowest_condensation: f64,
    /// Seconds of the merge.
    pub merge: f64,
    /// How many robots refitted their previous condensation in the round instead of condensing
    /// anew ([`Condensation::refitted`]).
    pub refitted: usize,
}

impl DistributedSolution {
    /// Bytes of all contributed maps.
    pub fn contributed_bytes(&self) -> usize {
        self.condensations.iter().map(|c| c.map.size_bytes()).sum()
    }

    /// Bytes of all raw measurements (8 a number).
    pub fn raw_bytes(&self) -> usize {
        self.condensations.iter().map(|c| 8 * c.raw_floats).sum()
    }

    /// Every merged robot's trajectory in the global map's frame: its local optimum seen through
    /// its base frame (`B_r ∘ x`). The merge does not refine poses, so these are the robots' own
    /// estimates, placed.
    pub fn trajectories(&self) -> BTreeMap<String, BTreeMap<u64, Pose2>> {
        placed_trajectories(&self.condensations, &self.merged.map)
    }

    /// The team's critical path: over all rounds, the slowest robot's condensation plus the
    /// merge (s). Offline the robots share this machine's cores, so the wall time is longer.
    pub fn critical_path_seconds(&self) -> f64 {
        self.rounds.iter().map(|r| r.slowest_condensation + r.merge).sum()
    }
}

/// Every robot's trajectory (its condensation's linearisation point) placed in `map`'s frame by
/// its base frame (`B_r ∘ x`); robots `map` does not place are left out.
pub fn placed_trajectories(
    condensations: &[Condensation],
    map: &GlobalMap,
) -> BTreeMap<String, BTreeMap<u64, Pose2>> {
    let mut out = BTreeMap::new();
    for c in condensations {
        let Some(base) = map.bases.get(&c.map.robot) else { continue };
        let traj: BTreeMap<u64, Pose2> = c
            .point
            .keys()
            .filter(|k| k.chr() == 'x' && k.label() == 0)
            .filter_map(|k| c.point.get::<Pose2>(k).ok().map(|x| (k.index(), base.compose(x))))
            .collect();
        out.insert(c.map.robot.clone(), traj);
    }
    out
}

/// Condenses every robot and merges all maps (offline, as if every slot were full), then takes
/// up to [`DistributedOptions::feedback_rounds`] rounds of feedback: they stop once a round moves
/// the map by at most [`DistributedOptions::feedback_tol`], or when a round would move it more
/// than the one before (round-off or divergence; the map before that round is kept).
///
/// # Errors
/// As [`condense`] and [`merge`](super::merge()).
pub fn solve_distributed(scenario: &Scenario, options: &DistributedOptions) -> Result<DistributedSolution> {
    options.validate()?;
    let robots = &scenario.robots;
    if robots.iter().all(|r| r.landmark_ids().is_empty()) {
        return Err(Slam2dError::InvalidParameter(
            "the scenario has no landmarks, so the robots have no map to share (a pose graph): solve it \
             with the centralized method"
                .into(),
        ));
    }
    // The rounds relinearise every robot at the team's estimate: without robust kernels (whose
    // weights the local optimum sets), the robots' own solves need not converge tightly first.
    let mut first_local = options.local.clone();
    if options.feedback_rounds > 0 && first_local.factors.kernel().is_none() {
        first_local.lm.relative_error_tol = first_local.lm.relative_error_tol.max(COARSE_FIRST_SOLVE);
    }
    let condensations: Vec<Condensation> =
        parallel::each(robots.len(), options.threads, |i| condense(&robots[i], 1, &first_local))?;
    let maps: Vec<ContributedMap> = condensations.iter().map(|c| c.map.clone()).collect();
    let mut merge_options = options.merge.clone();
    if merge_options.shared_frame.is_none() {
        merge_options.shared_frame = scenario.robots.first().map(|r| r.name.clone());
    }
    // By substitution, the rounds before the last skip the landmarks' covariances (a dense
    // joint inverse); the last merge kept gets them at the end.
    let deferred =
        matches!(merge_options.method, MergeMethod::Substitution { .. }) && options.feedback_rounds > 0;
    let final_options = merge_options.clone();
    if deferred {
        merge_options.covariance_limit = 0;
    }
    // The rounds take the first merge the rest of the way: it need not converge tightly.
    let first_options = if deferred && merge_options.reject_associations.is_none() {
        MergeOptions {
            relative_tol: merge_options.relative_tol.max(COARSE_FIRST_MERGE),
            ..merge_options.clone()
        }
    } else {
        merge_options.clone()
    };
    // The first merge and the rounds' steps share one structure: one symbolic factorisation
    // serves them all.
    let mut workspace = factorgraph::Workspace::new();
    let mut merged = merge_in(&maps, scenario.shared.as_ref(), &first_options, &mut workspace)?;
    let mut history = vec![merged.map.clone()];
    let slowest = |cs: &[Condensation]| cs.iter().map(|c| c.seconds).fold(0.0, f64::max);
    let mut rounds =
        vec![RoundTime { slowest_condensation: slowest(&condensations), merge: merged.seconds, refitted: 0 }];
    let mut condensations = condensations;
    // How far the last round moved the map (none yet).
    let mut last_move: Option<f64> = None;
    for round in 0..options.feedback_rounds {
        // Stop once the last round moved the map by no more than the tolerance.
        if last_move.is_some_and(|m| m <= options.feedback_tol) {
            break;
        }
        let version = 2 + round as u64;
        let (previous, at) = (&condensations, &merged.map);
        let recondensed = parallel::each(robots.len(), options.threads, |i| {
            if at.bases.contains_key(&robots[i].name) {
                let released = merged.released_by(&robots[i].name);
                recondense_releasing(&robots[i], &previous[i], at, version, &options.local, &released)
            } else {
                Ok(previous[i].clone())
            }
        })?;
        let maps: Vec<ContributedMap> = recondensed.iter().map(|c| c.map.clone()).collect();
        let mut stepped = merge_step_in(
            &maps,
            scenario.shared.as_ref(),
            &merge_options,
            &merged.map,
            &merged.released(),
            &mut workspace,
        )?;
        stepped.rejected = merged.rejected.clone();
        // A round is spent even when its result is not kept.
        rounds.push(RoundTime {
            slowest_condensation: slowest(&recondensed),
            merge: stepped.seconds,
            refitted: recondensed.iter().filter(|c| c.refitted).count(),
        });
        // Gauss-Newton rounds contract near the optimum; a round that moves the map more than
        // the one before has reached round-off (far from the origin, 1e-9 m is below what the
        // arithmetic resolves) or diverges: the map before it stands.
        let moved = stepped.map.largest_change(&merged.map);
        if last_move.is_some_and(|m| moved > m) {
            break;
        }
        last_move = Some(moved);
        condensations = recondensed;
        merged = stepped;
        history.push(merged.map.clone());
    }
    if deferred {
        // Refitted maps carry an older information: the marginals take the robots' own at their
        // last linearisation point (within the feedback tolerance of the final map), where the
        // merge computes them at all.
        let exact = if condensations.iter().any(|c| c.refitted)
            && merged.map.landmarks.len() <= final_options.covariance_limit
        {
            parallel::each(robots.len(), options.threads, |i| {
                let c = &condensations[i];
                if c.refitted { condense_in_place(&robots[i], c, &options.local) } else { Ok(c.clone()) }
            })?
        } else {
            Vec::new()
        };
        let source = if exact.is_empty() { &condensations } else { &exact };
        let maps: Vec<ContributedMap> = source.iter().map(|c| c.map.clone()).collect();
        let values = merged.report.values();
        let covariances = substituted_covariances(
            &maps,
            scenario.shared.as_ref(),
            &final_options,
            &merged.released(),
            values,
        )?;
        merged.covariances = covariances.landmarks;
        merged.base_covariances = covariances.bases;
    }
    Ok(DistributedSolution { condensations, merged, history, rounds })
}
