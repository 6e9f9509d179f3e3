//! The team's consensus on which copies of landmarks agree: every robot's frame placed by the
//! largest set of its copies that agree with the robots placed before it, and the copies that
//! disagree, released before the first merge of association rejection.
//!
//! A merge with every association tied bends the whole map towards the wrong ones, and a greedy
//! release from that bent map can blame right copies when a robot's wrong copies are nearly
//! half of its shared ones. A consensus of two-landmark alignments does not bend: a wrong copy
//! (a landmark more than its uncertainty away from where the others put it) only loses the vote.

use super::map::ContributedMap;
use super::merge_result::Marginals;
use crate::geometry::{Point2, Pose2, align};
use nalgebra::Matrix2;
use std::collections::{BTreeMap, BTreeSet};

/// Up to this many shared copies, every pair is tried as a minimal alignment; beyond, a
/// deterministic spread of about `PAIRS` pairs.
const ALL_PAIRS_UP_TO: usize = 40;

/// How many minimal alignments are tried for a robot with many shared copies.
const PAIRS: usize = 800;

/// Inlier set refinements (least squares on the inliers, then a recount).
const REFINEMENTS: usize = 3;

/// Each robot keeps at least this many associations, so its base frame stays determined.
pub(super) const KEPT_PER_ROBOT: usize = 3;

/// One robot's copy of a landmark: its estimate and marginal covariance in the robot's frame.
#[derive(Clone, Copy)]
struct LocalCopy {
    at: Point2,
    covariance: Matrix2<f64>,
}

/// A copy placed in the solve frame.
#[derive(Clone, Copy)]
struct Placed {
    robot: usize,
    at: Point2,
    covariance: Matrix2<f64>,
}

/// The copies (robot, landmark) that disagree with the consensus of `robots`' maps, placed
/// breadth-first from `anchor` ([`place_robots`]). Two copies agree when their difference, both
/// placed, is within `gate` (a χ²(2) quantile) under the sum of their marginal covariances
/// ([`Marginals`]; copies without one, such as sightings, take no part). Of a landmark whose
/// copies disagree, those outside the largest set that agrees with one of them lose (of sets as
/// large, the set of the robots whose copies disagree least often); of two copies alone, the
/// copy of the robot whose copies also disagree with third robots' more often loses. No robot
/// loses so many that fewer than [`KEPT_PER_ROBOT`] of its copies stay tied.
pub(super) fn disputed_copies(
    robots: &[&ContributedMap],
    marginals: &Marginals,
    anchor: usize,
    gate: f64,
) -> BTreeSet<(String, u64)> {
    let copies: Vec<BTreeMap<u64, LocalCopy>> = robots
        .iter()
        .map(|m| {
            let Some(cov) = marginals.get(&(m.robot.clone(), m.version)) else { return BTreeMap::new() };
            m.landmark_ids()
                .into_iter()
                .filter_map(|j| {
                    Some((j, LocalCopy { at: m.landmark_estimate(j)?, covariance: *cov.get(&j)? }))
                })
                .collect()
        })
        .collect();
    let n = robots.len();
    if anchor >= n {
        return BTreeSet::new();
    }
    let placed = place_robots(&copies, anchor, gate);
    let order = |r: usize| placed.iter().position(|(q, _)| *q == r).unwrap_or(usize::MAX);
    // Every placed copy, by landmark.
    let mut all: BTreeMap<u64, Vec<Placed>> = BTreeMap::new();
    for &(r, t) in &placed {
        let rot = t.rotation();
        for (j, c) in &copies[r] {
            all.entry(*j).or_default().push(Placed {
                robot: r,
                at: t.transform_from(&c.at),
                covariance: rot * c.covariance * rot.transpose(),
            });
        }
    }
    // How often each pair of robots' copies agree and disagree.
    let mut agree = vec![vec![0usize; n]; n];
    let mut disagree = vec![vec![0usize; n]; n];
    let agrees = |a: &Placed, b: &Placed| {
        let e = a.at - b.at;
        (a.covariance + b.covariance).cholesky().is_some_and(|c| e.dot(&c.solve(&e)) <= gate)
    };
    for copies in all.values() {
        for (i, a) in copies.iter().enumerate() {
            for b in &copies[i + 1..] {
                let counts = if agrees(a, b) { &mut agree } else { &mut disagree };
                counts[a.robot][b.robot] += 1;
                counts[b.robot][a.robot] += 1;
            }
        }
    }
    // The fraction of `r`'s comparisons with robots other than `except` that disagree.
    let rate = |r: usize, except: Option<usize>| {
        let (mut d, mut total) = (0, 0);
        for q in (0..n).filter(|&q| Some(q) != except) {
            d += disagree[r][q];
            total += disagree[r][q] + agree[r][q];
        }
        d as f64 / total.max(1) as f64
    };
    let mut losers: Vec<(usize, u64)> = Vec::new();
    for (j, copies) in &all {
        let k = copies.len();
        if k < 2 {
            continue;
        }
        let agreeing: Vec<Vec<usize>> =
            (0..k).map(|a| (0..k).filter(|&b| a == b || agrees(&copies[a], &copies[b])).collect()).collect();
        if agreeing.iter().all(|members| members.len() == k) {
            continue;
        }
        let kept: Vec<usize> = if k == 2 {
            // Two copies alone: the data cannot tell which is wrong. The robot whose copies also
            // disagree with third robots' more often loses; then the one more often wrong over
            // all; then the one placed later.
            let (a, b) = (copies[0].robot, copies[1].robot);
            let key = |r: usize, other: usize| (rate(r, Some(other)), rate(r, None), order(r));
            let (ka, kb) = (key(a, b), key(b, a));
            let a_loses = ka.0.total_cmp(&kb.0).then(ka.1.total_cmp(&kb.1)).then(ka.2.cmp(&kb.2)).is_gt();
            vec![usize::from(a_loses)]
        } else {
            // The largest set of copies that agree with one of them; of sets as large, that of
            // the robots wrong least often.
            let blame =
                |members: &Vec<usize>| members.iter().map(|&m| rate(copies[m].robot, None)).sum::<f64>();
            let best = (0..k).min_by(|&a, &b| {
                let (ma, mb) = (&agreeing[a], &agreeing[b]);
                mb.len().cmp(&ma.len()).then(blame(ma).total_cmp(&blame(mb))).then(a.cmp(&b))
            });
            let Some(best) = best else { continue };
            agreeing[best].clone()
        };
        losers.extend((0..k).filter(|i| !kept.contains(i)).map(|i| (copies[i].robot, *j)));
    }
    // The losses of the robots wrong most often first, each robot keeping its frame determined.
    let mut tied: Vec<usize> = (0..n).map(|r| copies[r].len()).collect();
    let mut out = BTreeSet::new();
    losers.sort_by(|a, b| rate(b.0, None).total_cmp(&rate(a.0, None)).then(a.cmp(b)));
    for (r, j) in losers {
        if tied[r] > KEPT_PER_ROBOT && out.insert((robots[r].robot.clone(), j)) {
            tied[r] -= 1;
        }
    }
    out
}

/// Every robot that can be placed, in the order placed, with its frame in the anchor's: from
/// `anchor`, breadth-first, each step places the robot sharing the most landmarks (two or more)
/// with those placed by [`consensus_alignment`] against the first placed copy of each.
fn place_robots(copies: &[BTreeMap<u64, LocalCopy>], anchor: usize, gate: f64) -> Vec<(usize, Pose2)> {
    let n = copies.len();
    let mut placed = vec![(anchor, Pose2::identity())];
    // The first placed copy of each landmark.
    let mut first: BTreeMap<u64, Placed> = BTreeMap::new();
    let mut done = vec![false; n];
    done[anchor] = true;
    let add = |r: usize, t: Pose2, first: &mut BTreeMap<u64, Placed>| {
        let rot = t.rotation();
        for (j, c) in &copies[r] {
            first.entry(*j).or_insert(Placed {
                robot: r,
                at: t.transform_from(&c.at),
                covariance: rot * c.covariance * rot.transpose(),
            });
        }
    };
    add(anchor, Pose2::identity(), &mut first);
    loop {
        let next = (0..n)
            .filter(|&r| !done[r])
            .map(|r| (r, copies[r].keys().filter(|j| first.contains_key(j)).count()))
            .filter(|&(_, s)| s >= 2)
            .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)));
        let Some((r, _)) = next else { break };
        done[r] = true;
        let common: Vec<(LocalCopy, Placed)> =
            copies[r].iter().filter_map(|(j, c)| first.get(j).map(|p| (*c, *p))).collect();
        if let Some(t) = consensus_alignment(&common, gate) {
            placed.push((r, t));
            add(r, t, &mut first);
        }
    }
    placed
}

/// The alignment of a robot's copies (`from`) onto the placed ones (`to`) that the most of them
/// agree with: the largest inlier set over the two-copy alignments, refined by least squares on
/// its inliers. `None` when no two copies give an alignment with two inliers.
fn consensus_alignment(common: &[(LocalCopy, Placed)], gate: f64) -> Option<Pose2> {
    let n = common.len();
    let inliers_of = |t: &Pose2| -> (usize, f64, Vec<bool>) {
        let rot = t.rotation();
        let mut count = 0;
        let mut sum = 0.0;
        let flags = common
            .iter()
            .map(|(c, p)| {
                let e = t.transform_from(&c.at) - p.at;
                let s = rot * c.covariance * rot.transpose() + p.covariance;
                let d2 = s.cholesky().map_or(f64::INFINITY, |ch| e.dot(&ch.solve(&e)));
                let inside = d2 <= gate;
                if inside {
                    count += 1;
                    sum += d2;
                }
                inside
            })
            .collect();
        (count, sum, flags)
    };
    let stride = if n <= ALL_PAIRS_UP_TO { 1 } else { n * (n - 1) / 2 / PAIRS + 1 };
    let mut best: Option<(usize, f64, Pose2, Vec<bool>)> = None;
    let mut count = 0usize;
    for i in 0..n {
        for k in (i + 1)..n {
            count += 1;
            let (a, b) = (&common[i], &common[k]);
            if !count.is_multiple_of(stride) || (a.0.at - b.0.at).norm() < 1e-9 {
                continue;
            }
            let Some(t) = align(&[a.0.at, b.0.at], &[a.1.at, b.1.at]) else { continue };
            let (c, s, flags) = inliers_of(&t);
            if best.as_ref().is_none_or(|b| c > b.0 || (c == b.0 && s < b.1)) {
                best = Some((c, s, t, flags));
            }
        }
    }
    let (mut c, _, mut t, mut flags) = best?;
    if c < 2 {
        return None;
    }
    for _ in 0..REFINEMENTS {
        let (from, to): (Vec<Point2>, Vec<Point2>) =
            common.iter().zip(&flags).filter(|(_, f)| **f).map(|((c, p), _)| (c.at, p.at)).unzip();
        let Some(refined) = align(&from, &to) else { break };
        let (c2, _, f2) = inliers_of(&refined);
        if c2 < c {
            break;
        }
        t = refined;
        if f2 == flags {
            break;
        }
        (c, flags) = (c2, f2);
    }
    Some(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distributed::{Keyframes, LocalOptions, association_threshold, condense, landmark_marginals};
    use crate::{ScenarioKind, SimParams, simulate};

    /// With wrong associations injected into the anchor's map or the last robot's, the
    /// consensus disputes only wrong copies, and all but at most one of them (a wrong copy
    /// within its uncertainty of the right place is left to the score test).
    #[test]
    fn the_consensus_disputes_only_wrong_copies() {
        let kind = ScenarioKind::Box;
        for seed in 1..=3 {
            let clean = simulate(kind, &SimParams::for_kind(kind), seed).unwrap();
            for robot in [0, clean.robots.len() - 1] {
                let mut scenario = clean.clone();
                let wrong = crate::sim::inject_wrong_associations(&mut scenario, robot, 0.3, seed).unwrap();
                let mut local = LocalOptions::default();
                local.partition.keyframes = Keyframes::Auto;
                let maps: Vec<ContributedMap> =
                    scenario.robots.iter().map(|r| condense(r, 1, &local).unwrap().map).collect();
                let marginals: Marginals = maps
                    .iter()
                    .map(|m| ((m.robot.clone(), m.version), landmark_marginals(m).unwrap()))
                    .collect();
                let refs: Vec<&ContributedMap> = maps.iter().collect();
                let found = disputed_copies(&refs, &marginals, 0, association_threshold(1e-6));
                let truth: BTreeSet<(String, u64)> =
                    wrong.iter().map(|w| (w.robot.clone(), w.written)).collect();
                assert!(found.is_subset(&truth), "seed {seed}, robot {robot}: {found:?} against {truth:?}");
                assert!(
                    found.len() + 1 >= truth.len(),
                    "seed {seed}, robot {robot}: {found:?} against {truth:?}"
                );
            }
        }
    }

    /// On clean maps nothing is disputed.
    #[test]
    fn clean_maps_have_no_disputes() {
        for kind in [ScenarioKind::Box, ScenarioKind::Hallway] {
            let scenario = simulate(kind, &SimParams::for_kind(kind), 1).unwrap();
            let maps: Vec<ContributedMap> = scenario
                .robots
                .iter()
                .map(|r| condense(r, 1, &LocalOptions::default()).unwrap().map)
                .collect();
            let marginals: Marginals =
                maps.iter().map(|m| ((m.robot.clone(), m.version), landmark_marginals(m).unwrap())).collect();
            let refs: Vec<&ContributedMap> = maps.iter().collect();
            assert!(
                disputed_copies(&refs, &marginals, 0, association_threshold(1e-6)).is_empty(),
                "{kind:?}"
            );
        }
    }
}
