//! Reusing a previous version's factors: a segment whose linearisation point holds keeps its
//! factor bit for bit.

use super::condensation::{Condensation, Support};
use super::kept_information::kinds;
use super::map::{ContributedMap, MapFactor, SharedVariable};
use super::relinearise::Relinearise;
use std::collections::BTreeMap;

/// Keeps, in place of a new factor, the previous version's factor of the same segment (same
/// variables, same measurements) while the segment's linearisation point holds
/// ([`Relinearise::holds`]): the old factor stays bit for bit, with the point it was linearised
/// at ([`MapFactor::point`]), and so does its support.
pub(super) fn keep_factors(
    map: &mut ContributedMap,
    supports: &mut [Support],
    previous: &Condensation,
    r: Relinearise,
) {
    let old = &previous.map;
    if previous.supports.len() != old.factors.len() || supports.len() != map.factors.len() {
        return;
    }
    let mut by_variables: BTreeMap<Vec<SharedVariable>, Vec<usize>> = BTreeMap::new();
    for (k, f) in old.factors.iter().enumerate() {
        by_variables.entry(kinds(f, old)).or_default().push(k);
    }
    for (f, support) in map.factors.iter_mut().zip(supports.iter_mut()) {
        let vars: Vec<SharedVariable> = f.variables.iter().map(|&i| map.variables[i]).collect();
        let Some(candidates) = by_variables.get(&vars) else { continue };
        let same = candidates.iter().copied().find(|&k| {
            let (of, os) = (&old.factors[k], &previous.supports[k]);
            of.free == f.free
                && os.measurements == support.measurements
                && r.holds(&os.point, &support.point, f.free)
        });
        if let Some(k) = same {
            let of = &old.factors[k];
            *f = MapFactor {
                variables: f.variables.clone(),
                point: Some(of.linearised_at(old)),
                ..of.clone()
            };
            *support = previous.supports[k].clone();
        }
    }
}
