//! A feedback round by quasi-Newton: a robot relinearises its measurements at the team's new
//! estimate and keeps the information of its previous condensation, so that the round costs one
//! linearisation and one pass over the previous Bayes net instead of a local solve and a partial
//! elimination.
//!
//! Each segment's density keeps its square-root information `R` (and the Bayes net its `R` and
//! `S`); the right-hand sides are those for which the kept information has the new
//! linearisation's gradient ([`factorgraph::BayesNet::refit`]). A merge of such maps is a
//! quasi-Newton step of the centralized problem. Where the rounds stop moving, the new gradient
//! is zero on the robot's private variables (their step is zero) and each segment's factor then
//! carries its exact gradient, so the fixed point is the centralized optimum, as with
//! Gauss-Newton rounds.

use super::condensation::Condensation;
use super::density::shared_key;
use super::kept_information::{information_at, kinds, least_squares_rhs};
use super::map::{ContributedMap, MapFactor, SharedVariable};
use crate::error::{Result, Slam2dError};
use factorgraph::{BayesNet, GaussianConditional, GaussianFactorGraph, JacobianFactor, Key, VectorValues};
use std::collections::{BTreeMap, BTreeSet};

/// The steps of `map`'s poses (its keyframes) that minimise its density with its landmarks moved
/// by `landmarks` (by variable index, in the map's frame): what the merge gives them, since
/// only this map depends on them. Empty when the map has no poses; `None` when a factor on a
/// pose was linearised elsewhere than at the map's estimates ([`MapFactor::point`]) or the
/// poses are not determined.
pub(super) fn keyframe_steps(
    map: &ContributedMap,
    landmarks: &BTreeMap<usize, [f64; 2]>,
) -> Result<Option<VectorValues>> {
    let is_pose = |i: usize| matches!(map.variables[i], SharedVariable::Pose(_));
    let mut graph = GaussianFactorGraph::new();
    for f in &map.factors {
        if !f.variables.iter().any(|&i| is_pose(i)) {
            continue;
        }
        if f.point.is_some() {
            return Ok(None);
        }
        let (rows, cols) = (f.rows(), f.cols());
        let r = information_at(f, &kinds(f, map), &f.linearised_at(map));
        let mut b = f.d.clone();
        let mut blocks = Vec::new();
        let mut col = 0;
        for &i in &f.variables {
            let dim = map.variables[i].dim();
            if is_pose(i) {
                let block = faer::Mat::from_fn(rows, dim, |row, c| r[row * cols + col + c]);
                blocks.push((shared_key(&map.variables[i])?, block));
            } else if let Some(step) = landmarks.get(&i) {
                for (row, b) in b.iter_mut().enumerate() {
                    *b -= r[row * cols + col] * step[0] + r[row * cols + col + 1] * step[1];
                }
            }
            col += dim;
        }
        graph.add(JacobianFactor::new(blocks, b, vec![])?);
    }
    if graph.is_empty() {
        return Ok(Some(VectorValues::new()));
    }
    Ok(factorgraph::elimination::solve(&graph).ok())
}

/// The conditionals of `net` that eliminate `keys`, from `cursor` on (a net appended part by
/// part holds each part's conditionals together); `cursor` moves past them.
fn part_conditionals<'a>(
    net: &'a BayesNet,
    cursor: &mut usize,
    keys: &BTreeSet<Key>,
) -> &'a [GaussianConditional] {
    let begin = *cursor;
    let all = net.conditionals();
    while *cursor < all.len() && all[*cursor].frontals().iter().all(|(k, _)| keys.contains(k)) {
        *cursor += 1;
    }
    &all[begin..*cursor]
}

/// A part's factor on the shared variables, with where its information was computed
/// ([`Support::information`](super::Support::information)).
pub(super) type PartFactor = (MapFactor, Option<factorgraph::Values>);

/// Where a refit reads the previous condensation: the conditionals and factors of its parts in
/// the order [`sparse_factors`](super::density) visits them.
pub(super) struct PreviousParts<'a> {
    previous: &'a Condensation,
    conditional: usize,
    factor: usize,
}

impl<'a> PreviousParts<'a> {
    /// The parts of `previous`, whose map starts with `kept` factors between shared variables.
    pub(super) fn new(previous: &'a Condensation, kept: usize) -> Self {
        PreviousParts { previous, conditional: 0, factor: kept }
    }

    fn mismatch(&self, what: String) -> Slam2dError {
        Slam2dError::InvalidMap {
            robot: self.previous.map.robot.clone(),
            reason: format!("the previous condensation is not of this graph's parts: {what}"),
        }
    }

    /// One part, the factors `part` (a relinearisation of the previous condensation's part that
    /// eliminated `eliminated`): its Bayes net with the previous information and the new gradient, and its
    /// factor on the shared variables (`columns` in order; none when it has none) with the
    /// previous factor's information, [`MapFactor::regauged`] when free, and the right-hand side
    /// of the new gradient; with the factor's [`Support::information`].
    pub(super) fn refit(
        &mut self,
        part: &[&JacobianFactor],
        eliminated: &BTreeSet<Key>,
        index_of: &BTreeMap<Key, usize>,
        map: &ContributedMap,
    ) -> Result<(BayesNet, Option<PartFactor>)> {
        let old = part_conditionals(&self.previous.bayes_net, &mut self.conditional, eliminated);
        let solved: usize = old.iter().map(|c| c.frontals().len()).sum();
        if solved != eliminated.len() {
            return Err(self.mismatch(format!("{solved} conditionals for a part of {}", eliminated.len())));
        }
        let (net, left) = BayesNet::refit_conditionals(old, part.iter().copied())?;
        let mut columns: Vec<(usize, &[f64])> =
            left.iter().filter_map(|(k, g)| index_of.get(&k).map(|&i| (i, g))).collect();
        if columns.is_empty() {
            return Ok((net, None));
        }
        columns.sort_by_key(|(i, _)| *i);
        let Some(previous) = self.previous.map.factors.get(self.factor) else {
            return Err(self.mismatch("more parts than factors".into()));
        };
        let variables: Vec<usize> = columns.iter().map(|(i, _)| *i).collect();
        if previous.variables != variables {
            return Err(
                self.mismatch(format!("a part on {:?}, its factor on {:?}", variables, previous.variables))
            );
        }
        let information =
            self.previous.supports.get(self.factor).map(|s| s.information.clone().unwrap_or(s.point.clone()));
        self.factor += 1;
        let cols = previous.cols();
        let mut factor = MapFactor { point: None, regauged: previous.free, ..previous.clone() };
        let r = information_at(&factor, &kinds(&factor, map), &factor.linearised_at(map));
        let gradient: Vec<f64> = columns.iter().flat_map(|(_, g)| g.iter().copied()).collect();
        factor.d = least_squares_rhs(&r, cols, &gradient);
        Ok((net, Some((factor, information))))
    }

    /// Checks that every conditional and factor of the previous condensation was used.
    pub(super) fn finish(self) -> Result<()> {
        let (conditionals, factors) = (self.previous.bayes_net.len(), self.previous.map.factors.len());
        if self.conditional != conditionals || self.factor != factors {
            return Err(self.mismatch(format!(
                "{} of {conditionals} conditionals and {} of {factors} factors used",
                self.conditional, self.factor
            )));
        }
        Ok(())
    }
}

/// The factors of a dense map (one per component of its shared variables, `previous`'s) with
/// their information and the right-hand sides of `left`, the gradient a refit of the whole net
/// left on the shared variables (`keys`, in the map's order).
pub(super) fn refit_dense(
    previous: &Condensation,
    left: &VectorValues,
    keys: &[Key],
) -> Result<Vec<MapFactor>> {
    let mut factors = Vec::with_capacity(previous.map.factors.len());
    for f in &previous.map.factors {
        let mut gradient = Vec::with_capacity(f.cols());
        for &i in &f.variables {
            match left.get(keys[i]) {
                Some(g) => gradient.extend_from_slice(g),
                None => gradient.extend(std::iter::repeat_n(0.0, previous.map.variables[i].dim())),
            }
        }
        if gradient.len() != f.cols() {
            return Err(Slam2dError::InvalidMap {
                robot: previous.map.robot.clone(),
                reason: format!("a factor of {} columns on variables of {}", f.cols(), gradient.len()),
            });
        }
        let r = information_at(f, &kinds(f, &previous.map), &f.linearised_at(&previous.map));
        factors.push(MapFactor { d: least_squares_rhs(&r, f.cols(), &gradient), point: None, ..f.clone() });
    }
    Ok(factors)
}

/// Whether a round may refit `previous` instead of condensing `robot` anew: `previous` covers
/// all of the robot's measurements (the same graph), every factor of its map was linearised at
/// its estimates, and a sparse map has a support for each.
pub(super) fn can_refit(previous: &Condensation, robot: &crate::format::RobotFile) -> bool {
    previous.covered == robot.measurements.len()
        && !previous.held_back
        && (previous.supports.is_empty() || previous.supports.len() == previous.map.factors.len())
        && previous.map.factors.iter().all(|f| f.point.is_none())
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::distributed::density::refit_at;
    use crate::distributed::{Keyframes, LocalOptions, condense};
    use crate::graph::local_graph;

    /// The box scenario's first robot and its condensation with keyframes every 10 poses.
    pub(in crate::distributed) fn sparse_box() -> (crate::format::RobotFile, Condensation) {
        let scenario = crate::simulate(
            crate::ScenarioKind::Box,
            &crate::SimParams::for_kind(crate::ScenarioKind::Box),
            3,
        )
        .unwrap();
        let mut options = LocalOptions::default();
        options.partition.keyframes = Keyframes::Every(10);
        let c = condense(&scenario.robots[0], 1, &options).unwrap();
        (scenario.robots[0].clone(), c)
    }

    /// `Rᵀd` of a map factor with its information at the map's estimates.
    fn gradient(f: &MapFactor, map: &ContributedMap) -> Vec<f64> {
        let r = information_at(f, &kinds(f, map), &f.linearised_at(map));
        let cols = f.cols();
        (0..cols).map(|c| (0..f.rows()).map(|i| r[i * cols + c] * f.d[i]).sum()).collect()
    }

    /// Refitted at its own linearisation point, a condensation is itself: the same conditionals
    /// (to 1e-9 of their right-hand sides) and factors of the same gradient, free ones too.
    #[test]
    fn a_refit_at_the_same_point_is_the_condensation() {
        let (robot, c) = sparse_box();
        assert!(can_refit(&c, &robot));
        assert!(c.map.factors.iter().any(|f| f.free), "the box robot has free segments");
        let (graph, _, fix) = local_graph(&robot, &Default::default()).unwrap();
        let linear = graph.linearize(&c.point, &[fix].into()).unwrap();
        let raw = c.map.sightings.iter().map(|s| s.landmark()).collect();
        let (map, net, supports) = refit_at(&robot, &linear, &c.point, &c, 2, &raw).unwrap();
        assert_eq!(net.len(), c.bayes_net.len());
        for (a, b) in net.conditionals().iter().zip(c.bayes_net.conditionals()) {
            assert_eq!(a.r(), b.r());
            let off = a.d().iter().zip(b.d()).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
            assert!(off < 1e-9, "a conditional's d moved by {off:e}");
        }
        assert_eq!(map.factors.len(), c.map.factors.len());
        assert_eq!(supports.len(), c.supports.len());
        for (f, old) in map.factors.iter().zip(&c.map.factors) {
            assert_eq!(f.variables, old.variables);
            let (got, want) = (gradient(f, &map), gradient(old, &c.map));
            let scale = want.iter().fold(1.0f64, |m, x| m.max(x.abs()));
            let off = got.iter().zip(&want).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
            assert!(off < 1e-9 * scale, "a factor's gradient moved by {off:e} of {scale:e}");
        }
    }

    /// The keyframe steps minimise the map's density with its landmarks moved: its gradient on
    /// the keyframes is zero there.
    #[test]
    fn keyframe_steps_minimise_the_density_given_the_landmarks() {
        let (_, c) = sparse_box();
        let map = &c.map;
        let landmarks: BTreeMap<usize, [f64; 2]> = map
            .variables
            .iter()
            .enumerate()
            .filter(|(_, v)| matches!(v, SharedVariable::Landmark(_)))
            .map(|(i, _)| (i, [0.01 * (i % 5) as f64, -0.02 * (i % 3) as f64]))
            .collect();
        let steps = keyframe_steps(map, &landmarks).unwrap().expect("the keyframes are determined");
        assert!(!steps.is_empty());
        let mut gradient = vec![0.0; map.variables.len() * 3];
        let mut largest = 0.0f64;
        for f in &map.factors {
            let r = information_at(f, &kinds(f, map), &f.linearised_at(map));
            let cols = f.cols();
            let mut x = Vec::with_capacity(cols);
            for &i in &f.variables {
                match map.variables[i] {
                    SharedVariable::Landmark(_) => x.extend(landmarks[&i]),
                    v @ SharedVariable::Pose(_) => x.extend(steps.get(shared_key(&v).unwrap()).unwrap()),
                }
            }
            for row in 0..f.rows() {
                let e: f64 = (0..cols).map(|k| r[row * cols + k] * x[k]).sum::<f64>() - f.d[row];
                let mut col = 0;
                for &i in &f.variables {
                    let dim = map.variables[i].dim();
                    if dim == 3 {
                        for k in 0..3 {
                            gradient[i * 3 + k] += r[row * cols + col + k] * e;
                            largest = largest.max((r[row * cols + col + k] * e).abs());
                        }
                    }
                    col += dim;
                }
            }
        }
        let worst = gradient.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        assert!(largest > 1e-3, "the landmark moves pull on the keyframes");
        assert!(worst < 1e-9 * largest, "gradient {worst:e} on the keyframes, terms up to {largest:e}");
    }
}
