//! Thresholds of relinearisation: when a segment of a sparse map may keep its old factor.

use crate::error::ParseError;
use crate::geometry::{Point2, Pose2};
use factorgraph::{Key, Values};

/// Thresholds of relinearisation (after iSAM2's fluid relinearisation): a segment of a sparse
/// map is relinearised when one of its variables (private poses included) has moved by more
/// than these since the segment's linearisation point, once the rigid motion of the whole
/// segment is taken out ([`Relinearise::holds`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relinearise {
    /// Largest translation kept (m).
    pub translation: f64,
    /// Largest rotation kept (rad).
    pub rotation: f64,
}

impl Default for Relinearise {
    /// 5 cm and 1.5 mrad of change of shape. The rotation is the tight one: 1.5 mrad turns a
    /// landmark 20 m away by 3 cm. With these the team's map ends as close to the centralized
    /// one as the paper's (docs/RESULTS.md; `cargo run --release -p tests --example thresholds`
    /// sweeps them).
    fn default() -> Self {
        Relinearise { translation: 0.05, rotation: 0.0015 }
    }
}

impl Relinearise {
    /// No thresholds: a segment, once linearised, keeps its factor for as long as its variables and
    /// measurements stay the same, however far it moves: the fewest bytes; the map keeps its
    /// shape, but as a whole it may turn about the anchor by a fraction of its own uncertainty
    /// (docs/RESULTS.md).
    pub fn never() -> Self {
        Relinearise { translation: f64::INFINITY, rotation: f64::INFINITY }
    }

    /// Whether a segment linearised at `old` may stay as it is at `new` (the same variables):
    /// every variable moved by less than the thresholds, after the rigid motion that best fits
    /// the positions of `old` to `new` when the segment is `free` (its density does not change
    /// under that motion, and a receiver carries the factor along, see
    /// [`ContributedMap::at_estimates`](super::ContributedMap::at_estimates)).
    pub fn holds(&self, old: &Values, new: &Values, free: bool) -> bool {
        if !old.keys().eq(new.keys()) {
            return false;
        }
        let position = |v: &Values, k: Key| -> Option<Point2> {
            v.get::<Point2>(k).ok().copied().or_else(|| v.get::<Pose2>(k).ok().map(Pose2::translation))
        };
        let (Some(from), Some(to)) = (
            old.keys().map(|k| position(old, k)).collect::<Option<Vec<_>>>(),
            new.keys().map(|k| position(new, k)).collect::<Option<Vec<_>>>(),
        ) else {
            return false;
        };
        let g = match (free, from.first(), to.first()) {
            (true, Some(a), Some(b)) => {
                crate::geometry::align(&from, &to).unwrap_or_else(|| Pose2::new(b.x - a.x, b.y - a.y, 0.0))
            }
            _ => Pose2::identity(),
        };
        old.keys().zip(from.iter().zip(&to)).all(|(k, (a, b))| {
            let turned = match (old.get::<Pose2>(k), new.get::<Pose2>(k)) {
                (Ok(x), Ok(y)) => crate::geometry::wrap_angle(g.theta + x.theta - y.theta).abs(),
                _ => 0.0,
            };
            (g.transform_from(a) - b).norm() <= self.translation && turned <= self.rotation
        })
    }
}

impl std::str::FromStr for Relinearise {
    type Err = ParseError;

    /// `METRES,RADIANS` (two positive numbers, e.g. `0.05,0.0015`) or `never`.
    fn from_str(text: &str) -> Result<Self, ParseError> {
        if text.trim() == "never" {
            return Ok(Relinearise::never());
        }
        let bad = || {
            ParseError(format!(
                "thresholds: expected METRES,RADIANS with two positive numbers (e.g. 0.05,0.0015) or never, got {text:?}"
            ))
        };
        let (t, r) = text.split_once(',').ok_or_else(bad)?;
        let (translation, rotation): (f64, f64) =
            (t.trim().parse().map_err(|_| bad())?, r.trim().parse().map_err(|_| bad())?);
        if !(translation.is_finite() && translation > 0.0 && rotation.is_finite() && rotation > 0.0) {
            return Err(bad());
        }
        Ok(Relinearise { translation, rotation })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distributed::density::condense_at;
    use crate::distributed::{Condensation, Keyframes, LocalOptions, MapFactor, condense, local_graph};
    use crate::format::RobotFile;
    use crate::graph::FactorOptions;
    use nalgebra::{DMatrix, DVector};
    use std::collections::BTreeSet;

    /// A segment's factor and support from the box scenario (keyframes every 10 poses): the
    /// first free factor over at least two landmarks and two keyframes.
    fn free_segment() -> (RobotFile, Condensation, usize) {
        let scenario = crate::simulate(
            crate::ScenarioKind::Box,
            &crate::SimParams::for_kind(crate::ScenarioKind::Box),
            3,
        )
        .unwrap();
        let robot = scenario.robots[0].clone();
        let mut options = LocalOptions::default();
        options.partition.keyframes = Keyframes::Every(10);
        let c = condense(&robot, 1, &options).unwrap();
        let i = c
            .map
            .factors
            .iter()
            .position(|f| {
                let poses = f.variables.iter().filter(|&&j| c.map.variables[j].dim() == 3).count();
                f.free && poses >= 2 && f.variables.len() >= poses + 2
            })
            .unwrap();
        (robot, c, i)
    }

    /// `RᵀR` and `Rᵀd` of a factor: what it says, whatever the rotation of its rows.
    fn normal_equations(f: &MapFactor) -> (DMatrix<f64>, DVector<f64>) {
        let r = DMatrix::from_row_slice(f.rows(), f.cols(), &f.r);
        let d = DVector::from_column_slice(&f.d);
        (r.transpose() * &r, r.transpose() * d)
    }

    /// Carrying a free segment's factor along a rigid motion of its variables gives the factor
    /// the robot would compute there: relinearise the whole segment (private poses too) at the
    /// moved point, and the two agree to round-off.
    #[test]
    fn a_free_factor_carried_rigidly_equals_the_one_relinearised_there() {
        let (robot, c, i) = free_segment();
        let g = Pose2::new(2.0, -1.0, 0.3);
        let mut moved = c.point.clone();
        for k in c.supports[i].point.keys() {
            if let Ok(p) = c.point.get::<Point2>(k) {
                moved.insert(k, g.transform_from(p));
            } else {
                moved.insert(k, g.compose(c.point.get::<Pose2>(k).unwrap()));
            }
        }
        let (graph, _, fix) = local_graph(&robot, &FactorOptions::default()).unwrap();
        let linear = graph.linearize(&moved, &[fix].into()).unwrap();
        let (fresh, _, _) =
            condense_at(&robot, &linear, &moved, &c.map.variables, 1, true, &BTreeSet::new()).unwrap();
        let there = fresh.factors.iter().find(|f| f.variables == c.map.factors[i].variables).unwrap();
        // The old factor with its point, in a map whose estimates are the moved point.
        let mut map = c.map.clone();
        map.factors[i].point = Some(
            c.map.factors[i].variables.iter().flat_map(|&j| c.map.estimates[j].iter().copied()).collect(),
        );
        map.estimates = fresh.estimates.clone();
        let carried = map.at_estimates().unwrap().factors[i].clone();
        let ((a, b), (a2, b2)) = (normal_equations(&carried), normal_equations(there));
        let scale = a.amax();
        assert!((&a - &a2).amax() < 1e-9 * scale, "information differs by {:e}", (&a - &a2).amax());
        assert!((&b - &b2).amax() < 1e-9 * scale.max(b.amax()), "Rᵀd differs by {:e}", (&b - &b2).amax());
        // Anchored factors are only shifted; the rest of the map is untouched.
        for (k, f) in map.factors.iter().enumerate().filter(|(k, _)| *k != i) {
            assert_eq!(f, &c.map.factors[k]);
        }
    }

    /// A segment's point holds under a rigid motion of all of it when it is free, and not when it
    /// is anchored; a change of its shape beyond the thresholds breaks it either way.
    #[test]
    fn a_segment_holds_under_rigid_motion_only_when_free() {
        let (_, c, i) = free_segment();
        let old = &c.supports[i].point;
        let g = Pose2::new(0.5, 0.2, 0.05);
        let mut rigid = Values::new();
        let mut bent = Values::new();
        for (n, k) in old.keys().enumerate() {
            let nudge = if n == 0 { 0.03 } else { 0.0 };
            if let Ok(p) = old.get::<Point2>(k) {
                rigid.insert(k, g.transform_from(p));
                bent.insert(k, g.transform_from(&(p + Point2::new(nudge, 0.0))));
            } else {
                let x = old.get::<Pose2>(k).unwrap();
                rigid.insert(k, g.compose(x));
                bent.insert(k, g.compose(&Pose2::new(x.x + nudge, x.y, x.theta)));
            }
        }
        let r = Relinearise { translation: 0.01, rotation: 0.001 };
        assert!(r.holds(old, old, false) && r.holds(old, &rigid, true));
        assert!(!r.holds(old, &rigid, false), "an anchored segment moved by 0.5 m");
        assert!(!r.holds(old, &bent, true), "a landmark moved 3 cm against the others");
        let never = Relinearise::never();
        assert!(never.holds(old, &bent, true) && never.holds(old, &bent, false));
        let mut fewer = old.clone();
        fewer.remove(old.keys().next().unwrap());
        assert!(!never.holds(old, &fewer, true), "the variables differ");
    }
}
