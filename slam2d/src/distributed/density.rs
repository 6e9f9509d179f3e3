//! The density on the shared variables: partial elimination of a robot's linearised graph,
//! packaged as one dense factor per component (dense maps) or per segment (sparse maps).

use super::condensation::{Condensation, Support};
use super::map::{ContributedMap, MapFactor, SharedVariable};
use super::refit::{PreviousParts, refit_dense};
use super::sighting::Sighting;
use crate::error::Result;
use crate::format::RobotFile;
use crate::geometry::{Point2, Pose2};
use crate::graph::{landmark_key, pose_key};
use factorgraph::{
    EliminationPlan, FrontFactorization, GaussianFactorGraph, JacobianFactor, Key, Values, eliminate_partial,
};
use std::collections::{BTreeMap, BTreeSet};

pub(super) fn shared_key(v: &SharedVariable) -> Result<Key> {
    match v {
        SharedVariable::Landmark(j) => landmark_key(*j),
        SharedVariable::Pose(i) => pose_key(0, *i),
    }
}

/// Takes the robot's graph linearised at `point`, partially eliminates every variable not in
/// `shared`, and packages the remaining density: one dense factor per connected component, or,
/// `sparse`, one dense factor per connected part of the private variables (a segment between
/// keyframes, over its boundary keyframes and the landmarks it saw) plus the measurements
/// between kept variables as they are, each with its [`Support`]. Also returns the Bayes net
/// over the eliminated variables, which gives them from the shared ones.
#[allow(clippy::too_many_arguments)]
pub(super) fn condense_at(
    robot: &RobotFile,
    linear: &GaussianFactorGraph,
    point: &Values,
    shared: &[SharedVariable],
    version: u64,
    sparse: bool,
    raw: &BTreeSet<u64>,
) -> Result<(ContributedMap, factorgraph::BayesNet, Vec<Support>)> {
    condense_or_refit(robot, linear, point, shared, version, sparse, raw, None)
}

/// [`condense_at`] by quasi-Newton ([`super::refit`]): each part of a sparse map, or each
/// component of a dense one, keeps the information of `previous` (a condensation of the same
/// graph, on the same shared variables) and takes the gradient of `linear`.
pub(super) fn refit_at(
    robot: &RobotFile,
    linear: &GaussianFactorGraph,
    point: &Values,
    previous: &Condensation,
    version: u64,
    raw: &BTreeSet<u64>,
) -> Result<(ContributedMap, factorgraph::BayesNet, Vec<Support>)> {
    let sparse = !previous.supports.is_empty();
    condense_or_refit(robot, linear, point, &previous.map.variables, version, sparse, raw, Some(previous))
}

#[allow(clippy::too_many_arguments)]
fn condense_or_refit(
    robot: &RobotFile,
    linear: &GaussianFactorGraph,
    point: &Values,
    shared: &[SharedVariable],
    version: u64,
    sparse: bool,
    raw: &BTreeSet<u64>,
    previous: Option<&Condensation>,
) -> Result<(ContributedMap, factorgraph::BayesNet, Vec<Support>)> {
    let shared_keys: Vec<Key> = shared.iter().map(shared_key).collect::<Result<_>>()?;
    let shared_set: BTreeSet<Key> = shared_keys.iter().copied().collect();
    // Landmarks sent as their sightings leave the density (their factors touch nothing else:
    // the FIX pose is held).
    let filtered;
    let linear = if raw.is_empty() {
        linear
    } else {
        let raw_keys: BTreeSet<Key> = raw.iter().map(|j| landmark_key(*j)).collect::<Result<_>>()?;
        let mut g = GaussianFactorGraph::new();
        for f in linear.factors() {
            if !f.keys().iter().any(|k| raw_keys.contains(k)) {
                g.add(f.clone());
            }
        }
        filtered = g;
        &filtered
    };
    let (sightings, origin) = sightings_of(robot, point, raw)?;
    let dims = linear.dims()?;
    let private: Vec<Key> = dims.keys().copied().filter(|k| !shared_set.contains(k)).collect();
    let index_of: BTreeMap<Key, usize> = shared_keys.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let mut map = ContributedMap {
        robot: robot.name.clone(),
        version,
        variables: shared.to_vec(),
        estimates: shared_estimates(&shared_keys, shared, point)?,
        factors: Vec::new(),
        sightings,
        origin,
    };
    let (net, supports) = if sparse {
        sparse_factors(linear, &private, &index_of, point, &mut map, previous)?
    } else if let Some(previous) = previous {
        let (net, left) = previous.bayes_net.refit(linear.factors())?;
        map.factors = refit_dense(previous, &left, &shared_keys)?;
        (net, Vec::new())
    } else {
        let (net, rest) = eliminate_partial(linear, &private)?;
        map.factors = dense_components(rest, &shared_keys, &index_of)?;
        (net, Vec::new())
    };
    Ok((map, net, supports))
}

/// The sparse density: each connected part of the `private` variables (linked by factors)
/// eliminated on its own into one dense factor over the shared variables it touches, and every
/// factor between shared variables only kept as it is; with their supports. A part is free
/// unless it holds a unary factor: in a robot's own graph only a measurement from the held
/// `FIX` pose or a prior gives one.
/// With `previous`, each part is refitted from it ([`PreviousParts::refit`]) instead of
/// eliminated. The factors go into `map` (whose estimates are set).
fn sparse_factors(
    linear: &GaussianFactorGraph,
    private: &[Key],
    index_of: &BTreeMap<Key, usize>,
    point: &Values,
    map: &mut ContributedMap,
    previous: Option<&Condensation>,
) -> Result<(factorgraph::BayesNet, Vec<Support>)> {
    let slot: BTreeMap<Key, usize> = private.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let root = factorgraph::components::linked_roots(linear.factors(), &slot);
    let support_point = |keys: &BTreeSet<Key>| -> Result<Values> {
        let mut out = Values::new();
        for k in keys {
            out.insert_boxed(*k, point.get_dyn(*k)?.clone_boxed());
        }
        Ok(out)
    };
    let mut parts: BTreeMap<usize, (Vec<&JacobianFactor>, bool)> = BTreeMap::new();
    let mut factors = Vec::new();
    let mut supports = Vec::new();
    for f in linear.factors() {
        match f.keys().iter().find_map(|k| slot.get(k).copied()) {
            Some(i) => {
                let part = parts.entry(root[i]).or_insert_with(|| (Vec::new(), true));
                part.0.push(f);
                part.1 &= f.keys().len() > 1;
            }
            None => {
                factors.push(MapFactor {
                    variables: f.keys().iter().map(|k| index_of[k]).collect(),
                    r: row_major(f.matrix()),
                    d: f.rhs().to_vec(),
                    free: f.keys().len() > 1,
                    point: None,
                    regauged: false,
                });
                supports.push(Support {
                    point: support_point(&f.keys().iter().copied().collect())?,
                    measurements: 1,
                    information: None,
                });
            }
        }
    }
    let mut previous = previous.map(|p| PreviousParts::new(p, factors.len()));
    let mut net = factorgraph::BayesNet::default();
    for (part, free) in parts.into_values() {
        let keys: BTreeSet<Key> = part.iter().flat_map(|f| f.keys().iter().copied()).collect();
        let eliminated: BTreeSet<Key> = keys.iter().copied().filter(|k| slot.contains_key(k)).collect();
        let (part_net, factor) = match &mut previous {
            Some(previous) => previous.refit(&part, &eliminated, index_of, map)?,
            None => {
                let mut graph = GaussianFactorGraph::new();
                for f in &part {
                    graph.add((*f).clone());
                }
                let eliminated: Vec<Key> = eliminated.into_iter().collect();
                // A segment's steps are wide and their factors few-rowed: Cholesky on their
                // normal equations does a fraction of the QR's work.
                let (part_net, rest) = EliminationPlan::partial(&graph, &eliminated)?
                    .with_factorization(FrontFactorization::Cholesky)
                    .eliminate_partial(&graph)?;
                let mut columns: Vec<Key> = rest.dims()?.into_keys().collect();
                columns.sort_by_key(|k| index_of[k]);
                let factor = if columns.is_empty() {
                    None
                } else {
                    let (r, d) = rest.to_trapezoidal_factor(&columns)?;
                    let variables = columns.iter().map(|k| index_of[k]).collect();
                    Some((
                        MapFactor {
                            variables,
                            r: row_major(r.as_ref()),
                            d,
                            free,
                            point: None,
                            regauged: false,
                        },
                        None,
                    ))
                };
                (part_net, factor)
            }
        };
        net.append(part_net);
        let Some((factor, information)) = factor else { continue };
        factors.push(factor);
        supports.push(Support { point: support_point(&keys)?, measurements: part.len(), information });
    }
    if let Some(previous) = previous {
        previous.finish()?;
    }
    map.factors = factors;
    Ok((net, supports))
}

/// A matrix's entries, row by row.
fn row_major(a: faer::MatRef<'_, f64>) -> Vec<f64> {
    (0..a.nrows()).flat_map(|i| (0..a.ncols()).map(move |j| a[(i, j)])).collect()
}

/// One dense factor per connected component of what elimination left: the density is block
/// diagonal across components (e.g. a stationary robot's independent sightings), and densifying
/// across them would only add zeros.
fn dense_components(
    rest: GaussianFactorGraph,
    shared_keys: &[Key],
    index_of: &BTreeMap<Key, usize>,
) -> Result<Vec<MapFactor>> {
    let root = factorgraph::components::linked_roots(rest.factors(), index_of);
    let mut components: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (i, r) in root.iter().enumerate() {
        components.entry(*r).or_default().push(i);
    }
    let mut by_component: BTreeMap<usize, GaussianFactorGraph> = BTreeMap::new();
    for f in rest.into_factors() {
        let Some(first) = f.keys().iter().find_map(|k| index_of.get(k).copied()) else { continue };
        by_component.entry(root[first]).or_default().add(f);
    }
    let mut factors = Vec::with_capacity(components.len());
    for (root, members) in &components {
        let keys: Vec<Key> = members.iter().map(|&i| shared_keys[i]).collect();
        let Some(graph) = by_component.get(root) else {
            return Err(factorgraph::FactorGraphError::RankDeficient { near: keys[0] }.into());
        };
        let dense = graph.to_dense_factor(&keys)?;
        factors.push(MapFactor {
            variables: members.clone(),
            r: row_major(dense.r.as_ref()),
            d: dense.d,
            free: false,
            point: None,
            regauged: false,
        });
    }
    Ok(factors)
}

/// Landmarks worth sending as measured: seen only from the robot's `FIX` pose, by sightings
/// smaller in all (5 numbers a `BR`, 6 an `EDGE_SE2_XY`) than the 9 numbers of a lone landmark's
/// density (id, estimate, 3 of `R`, 2 of `d`, its column).
pub(super) fn sighted_landmarks(robot: &RobotFile) -> BTreeSet<u64> {
    let mut size: BTreeMap<u64, Option<usize>> = BTreeMap::new();
    for m in &robot.measurements {
        let Some(j) = m.landmark() else { continue };
        let entry = size.entry(j).or_insert(Some(0));
        *entry = match (Sighting::of(m, robot.fix), *entry) {
            (Some(s), Some(n)) => Some(n + s.floats()),
            _ => None,
        };
    }
    size.into_iter().filter_map(|(j, n)| n.filter(|n| *n < 9).map(|_| j)).collect()
}

/// The sightings of the landmarks in `raw`, and the `FIX` pose they were taken from.
#[allow(clippy::type_complexity)]
fn sightings_of(
    robot: &RobotFile,
    point: &Values,
    raw: &BTreeSet<u64>,
) -> Result<(Vec<Sighting>, Option<(u64, [f64; 3])>)> {
    if raw.is_empty() {
        return Ok((Vec::new(), None));
    }
    let sightings: Vec<Sighting> = robot
        .measurements
        .iter()
        .filter_map(|m| Sighting::of(m, robot.fix))
        .filter(|s| raw.contains(&s.landmark()))
        .collect();
    let fix = match point.get::<Pose2>(pose_key(0, robot.fix)?) {
        Ok(x) => *x,
        Err(_) => robot.poses.get(&robot.fix).copied().unwrap_or_else(Pose2::identity),
    };
    Ok((sightings, Some((robot.fix, fix.coords()))))
}

/// The linearisation point of the shared variables, as a map stores it.
pub(super) fn shared_estimates(
    keys: &[Key],
    shared: &[SharedVariable],
    point: &Values,
) -> Result<Vec<Vec<f64>>> {
    Ok(keys
        .iter()
        .zip(shared)
        .map(|(k, v)| match v {
            SharedVariable::Landmark(_) => point.get::<Point2>(*k).map(|p| vec![p.x, p.y]),
            SharedVariable::Pose(_) => point.get::<Pose2>(*k).map(|p| p.coords().to_vec()),
        })
        .collect::<factorgraph::Result<Vec<_>>>()?)
}
