//! Contributed maps sent as what changed: a [`MapDelta`] describes a map against an older version
//! of the same robot's map, reusing the factors, variables and estimates that are bit for bit
//! the same, and the receiver rebuilds the new map exactly ([`MapDelta::apply`]).
//!
//! What makes factors repeat from one version to the next is relinearisation with a threshold
//! ([`crate::distributed::LocalOptions::relinearise`]): a robot keeps a variable's linearisation
//! point while its estimate moves less than the threshold, so a segment of a sparse map whose
//! variables all kept theirs, and whose measurements did not change, gives the same factor, and
//! the robot sends it as its index.

use crate::distributed::{ContributedMap, MapFactor, SharedVariable, Sighting};
use crate::error::{Result, Slam2dError};
use std::collections::BTreeMap;

/// A contributed map described against an older version of the same robot's map.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapDelta {
    /// The new map's version.
    pub version: u64,
    /// Indices of the base's variables that are gone.
    pub removed: Vec<u32>,
    /// Variables that are new, with their index in the new map; the base's others keep their
    /// order around them.
    pub inserted: Vec<(u32, SharedVariable)>,
    /// Estimates that differ from the base's (by index in the new map); new variables' included.
    pub estimates: Vec<(u32, Vec<f64>)>,
    /// The new map's factors, in order.
    pub factors: Vec<FactorItem>,
    /// How many of the base's sightings the new map starts with.
    pub sightings_kept: u32,
    /// The sightings that follow them.
    pub sightings: Vec<Sighting>,
    /// The new map's origin pose.
    pub origin: Option<(u64, [f64; 3])>,
}

/// One factor of a [`MapDelta`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum FactorItem {
    /// The base's factor of this index, unchanged (its variables renumbered), linearised where
    /// it was in the base: the base's estimates, unless it says otherwise ([`MapFactor::point`]).
    Base(u32),
    /// The base's factor of this index with this right-hand side, linearised at the new map's
    /// estimates ([`MapFactor::regauged`] when free): a factor linearised anew that kept its
    /// information ([`crate::distributed::LocalOptions::keep_information`]).
    Information {
        /// The base's factor.
        base: u32,
        /// The new right-hand side.
        d: Vec<f64>,
    },
    /// A new factor.
    New(MapFactor),
}

impl MapDelta {
    /// `map` described against `base` (an older map of the same robot); `None` if the robots
    /// differ or the delta would not be smaller than the map.
    pub fn between(map: &ContributedMap, base: &ContributedMap) -> Option<MapDelta> {
        if map.robot != base.robot || map.version <= base.version {
            return None;
        }
        let base_index: BTreeMap<&SharedVariable, usize> =
            base.variables.iter().enumerate().map(|(i, v)| (v, i)).collect();
        // The base's variables that stay must keep their order; otherwise every one is new.
        let kept: Vec<usize> = map.variables.iter().filter_map(|v| base_index.get(v).copied()).collect();
        let in_order = kept.windows(2).all(|w| w[0] < w[1]);
        let (removed, inserted): (Vec<u32>, Vec<(u32, SharedVariable)>) = if in_order {
            let staying: std::collections::BTreeSet<usize> = kept.iter().copied().collect();
            (
                (0..base.variables.len()).filter(|i| !staying.contains(i)).map(|i| i as u32).collect(),
                map.variables
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| !base_index.contains_key(v))
                    .map(|(i, v)| (i as u32, *v))
                    .collect(),
            )
        } else {
            (
                (0..base.variables.len() as u32).collect(),
                map.variables.iter().enumerate().map(|(i, v)| (i as u32, *v)).collect(),
            )
        };
        let reused = |i: usize| -> Option<usize> {
            let b = *base_index.get(&map.variables[i])?;
            (in_order && base.estimates[b] == map.estimates[i]).then_some(b)
        };
        let estimates: Vec<(u32, Vec<f64>)> = (0..map.variables.len())
            .filter(|&i| reused(i).is_none())
            .map(|i| (i as u32, map.estimates[i].clone()))
            .collect();
        // Base factors by content, renumbered into the new map's variables.
        let new_index: BTreeMap<&SharedVariable, usize> =
            map.variables.iter().enumerate().map(|(i, v)| (v, i)).collect();
        let mut by_content: BTreeMap<Vec<usize>, Vec<usize>> = BTreeMap::new();
        if in_order {
            for (k, f) in base.factors.iter().enumerate() {
                let vars: Option<Vec<usize>> =
                    f.variables.iter().map(|&i| new_index.get(&base.variables[i]).copied()).collect();
                if let Some(vars) = vars {
                    by_content.entry(vars).or_default().push(k);
                }
            }
        }
        let factors: Vec<FactorItem> = map
            .factors
            .iter()
            .map(|f| {
                let same = by_content.get(&f.variables).and_then(|ks| {
                    ks.iter().copied().find(|&k| {
                        let b = &base.factors[k];
                        b.r == f.r
                            && b.d == f.d
                            && b.free == f.free
                            && b.regauged == f.regauged
                            && f.point.as_ref() == Some(&b.linearised_at(base))
                    })
                });
                if let Some(k) = same {
                    return FactorItem::Base(k as u32);
                }
                let kept = (f.point.is_none() && f.regauged == f.free)
                    .then(|| by_content.get(&f.variables))
                    .flatten()
                    .and_then(|ks| {
                        ks.iter()
                            .copied()
                            .find(|&k| base.factors[k].free == f.free && base.factors[k].r == f.r)
                    });
                match kept {
                    Some(k) => FactorItem::Information { base: k as u32, d: f.d.clone() },
                    None => FactorItem::New(f.clone()),
                }
            })
            .collect();
        let sightings_kept =
            if map.sightings.starts_with(&base.sightings) { base.sightings.len() } else { 0 };
        let delta = MapDelta {
            version: map.version,
            removed,
            inserted,
            estimates,
            factors,
            sightings_kept: sightings_kept as u32,
            sightings: map.sightings[sightings_kept..].to_vec(),
            origin: map.origin,
        };
        (delta.floats() < map.floats()).then_some(delta)
    }

    /// Numbers that travel, counted as [`ContributedMap::floats`] counts them.
    pub fn floats(&self) -> usize {
        let variables = self.removed.len() + 2 * self.inserted.len();
        let estimates: usize = self.estimates.iter().map(|(_, e)| 1 + e.len()).sum();
        let factors: usize = self
            .factors
            .iter()
            .map(|f| match f {
                FactorItem::Base(_) => 1,
                FactorItem::Information { d, .. } => 1 + d.len(),
                FactorItem::New(f) => f.floats(),
            })
            .sum();
        let sightings: usize = self.sightings.iter().map(Sighting::floats).sum::<usize>() + 1;
        variables + estimates + factors + sightings + if self.origin.is_some() { 4 } else { 0 } + 1
    }

    /// Rebuilds the new map from `base`, the map this delta was made against.
    ///
    /// # Errors
    /// [`Slam2dError::InvalidMap`] if the delta does not fit `base`.
    pub fn apply(&self, base: &ContributedMap) -> Result<ContributedMap> {
        let bad =
            |m: &str| Slam2dError::InvalidMap { robot: base.robot.clone(), reason: format!("delta: {m}") };
        if self.version <= base.version {
            return Err(bad("not newer than its base"));
        }
        let mut removed = vec![false; base.variables.len()];
        for &i in &self.removed {
            *removed.get_mut(i as usize).ok_or_else(|| bad("removes a variable out of range"))? = true;
        }
        // New order: the staying base variables, with the inserted ones at their indices.
        let staying: Vec<usize> = (0..base.variables.len()).filter(|&i| !removed[i]).collect();
        let n = staying.len() + self.inserted.len();
        let mut slots: Vec<Option<(SharedVariable, Option<usize>)>> = vec![None; n];
        for (i, v) in &self.inserted {
            let slot = slots.get_mut(*i as usize).ok_or_else(|| bad("inserts a variable out of range"))?;
            if slot.replace((*v, None)).is_some() {
                return Err(bad("inserts two variables at one index"));
            }
        }
        let mut next = staying.iter();
        for slot in slots.iter_mut().filter(|s| s.is_none()) {
            let &b = next.next().ok_or_else(|| bad("variable counts do not add up"))?;
            *slot = Some((base.variables[b], Some(b)));
        }
        let order: Vec<(SharedVariable, Option<usize>)> = slots.into_iter().flatten().collect();
        let mut estimates: Vec<Option<Vec<f64>>> =
            order.iter().map(|(_, b)| b.map(|b| base.estimates[b].clone())).collect();
        for (i, e) in &self.estimates {
            *estimates.get_mut(*i as usize).ok_or_else(|| bad("an estimate out of range"))? = Some(e.clone());
        }
        let estimates: Vec<Vec<f64>> = estimates
            .into_iter()
            .collect::<Option<_>>()
            .ok_or_else(|| bad("a new variable has no estimate"))?;
        let mut renumber = vec![None; base.variables.len()];
        for (i, (_, b)) in order.iter().enumerate() {
            if let Some(b) = b {
                renumber[*b] = Some(i);
            }
        }
        // The base's factor `k` with its variables renumbered into the new map.
        let reused = |k: u32| -> Result<(&MapFactor, Vec<usize>)> {
            let f = base.factors.get(k as usize).ok_or_else(|| bad("reuses a factor out of range"))?;
            let variables = f
                .variables
                .iter()
                .map(|&i| renumber[i].ok_or_else(|| bad("reuses a factor on a removed variable")))
                .collect::<Result<_>>()?;
            Ok((f, variables))
        };
        let factors: Vec<MapFactor> = self
            .factors
            .iter()
            .map(|item| match item {
                FactorItem::New(f) => Ok(f.clone()),
                FactorItem::Base(k) => {
                    let (f, variables) = reused(*k)?;
                    Ok(MapFactor { variables, point: Some(f.linearised_at(base)), ..f.clone() })
                }
                FactorItem::Information { base: k, d } => {
                    let (f, variables) = reused(*k)?;
                    if d.len() != f.rows() {
                        return Err(bad("a right-hand side does not fit its factor"));
                    }
                    Ok(MapFactor { variables, d: d.clone(), regauged: f.free, point: None, ..f.clone() })
                }
            })
            .collect::<Result<_>>()?;
        let kept = self.sightings_kept as usize;
        if kept > base.sightings.len() {
            return Err(bad("keeps more sightings than its base has"));
        }
        let mut sightings = base.sightings[..kept].to_vec();
        sightings.extend(self.sightings.iter().cloned());
        let map = ContributedMap {
            robot: base.robot.clone(),
            version: self.version,
            variables: order.into_iter().map(|(v, _)| v).collect(),
            estimates,
            factors,
            sightings,
            origin: self.origin,
        };
        map.validate()?;
        Ok(map)
    }
}
