//! A robot's contributed map `M_r`: the exact Gaussian density of its measurements on the
//! variables it shares, as dense factors `‖R (s ⊖ s*) − d‖²`, and how it travels.

use super::kept_information::{information_at, kinds};
use super::sighting::Sighting;
use crate::error::{Result, Slam2dError};
use crate::geometry::{Point2, Pose2};
use std::collections::BTreeSet;

/// A variable a robot shares with the team.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
pub enum SharedVariable {
    /// Landmark `j` (ids are global).
    Landmark(u64),
    /// One of the robot's own poses, kept in its frame (e.g. the latest, for cooperative
    /// localisation); it belongs to that robot only, so the global graph needs no constraint for it.
    Pose(u64),
}

impl SharedVariable {
    /// Tangent dimension.
    pub fn dim(self) -> usize {
        match self {
            SharedVariable::Landmark(_) => 2,
            SharedVariable::Pose(_) => 3,
        }
    }
}

/// A dense Gaussian factor `‖R (s ⊖ s*) − d‖²` over some of a map's variables. On the wire an
/// upper-trapezoidal `R` (as the dense and segment factors are) travels without its zeros.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "WireFactor", try_from = "WireFactor")]
pub struct MapFactor {
    /// Indices into [`ContributedMap::variables`], in column order.
    pub variables: Vec<usize>,
    /// Row-major `rows × cols` square-root information (upper triangular for a dense map).
    pub r: Vec<f64>,
    /// Right-hand side (length `rows`).
    pub d: Vec<f64>,
    /// The density is unchanged when all its variables move rigidly together (it has no
    /// measurement from the held `FIX` pose and no prior), so it can be carried along with them.
    pub free: bool,
    /// Where the factor was linearised, when not at the map's estimates: the values of its
    /// variables in column order (2 numbers a landmark, 3 a pose). A factor kept from an older
    /// version has one; [`ContributedMap::at_estimates`] carries it to the map's estimates.
    pub point: Option<Vec<f64>>,
    /// `R` is the information of an earlier linearisation, kept with a right-hand side that
    /// gives this one's gradient ([`LocalOptions::keep_information`](super::LocalOptions::keep_information)). A free factor so
    /// has the rigid motions of its linearisation point for null space only once it is used
    /// there ([`ContributedMap::at_estimates`] makes it so); a factor that is not free is used as
    /// it is.
    pub regauged: bool,
}

impl MapFactor {
    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.d.len()
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        if self.d.is_empty() { 0 } else { self.r.len() / self.d.len() }
    }

    /// Whether `R` is upper trapezoidal (zero below the diagonal).
    pub fn is_upper(&self) -> bool {
        let cols = self.cols();
        (0..self.rows()).all(|i| (0..i.min(cols)).all(|j| self.r[i * cols + j] == 0.0))
    }

    /// Whether `R` travels in single precision: every entry is a 32-bit float
    /// ([`LocalOptions::single_precision`](super::LocalOptions::single_precision)).
    pub fn is_single(&self) -> bool {
        self.r.iter().all(|&x| f64::from(x as f32) == x)
    }

    /// Entries of `R` that travel: from the diagonal on when upper trapezoidal, else all.
    fn stored(&self) -> usize {
        let (rows, cols) = (self.rows(), self.cols());
        if self.is_upper() { (0..rows).map(|i| cols.saturating_sub(i)).sum() } else { rows * cols }
    }

    /// Numbers that travel, in 8-byte words: `R` (from the diagonal on when upper trapezoidal;
    /// two entries a word when [`single`](Self::is_single)), `d`, and the variable indices.
    pub fn floats(&self) -> usize {
        let stored = self.stored();
        let r = if self.is_single() { stored.div_ceil(2) } else { stored };
        r + self.rows() + self.variables.len() + self.point.as_ref().map_or(0, |p| 1 + p.len())
    }

    /// Where the factor, one of `map`'s, was linearised: its own [`MapFactor::point`], or else
    /// the map's estimates of its variables.
    pub fn linearised_at(&self, map: &ContributedMap) -> Vec<f64> {
        self.point.clone().unwrap_or_else(|| {
            self.variables.iter().flat_map(|&i| map.estimates[i].iter().copied()).collect()
        })
    }
}

/// `f`, linearised at `point`, carried to the estimates of its variables (see
/// [`ContributedMap::at_estimates`]).
fn carried(f: &MapFactor, point: &[f64], variables: &[SharedVariable], estimates: &[Vec<f64>]) -> MapFactor {
    let (rows, cols) = (f.rows(), f.cols());
    let mut from = Vec::with_capacity(f.variables.len());
    let mut to = Vec::with_capacity(f.variables.len());
    let mut offset = 0;
    for &i in &f.variables {
        from.push(Point2::new(point[offset], point[offset + 1]));
        to.push(Point2::new(estimates[i][0], estimates[i][1]));
        offset += variables[i].dim();
    }
    let g = match (f.free, &f.variables[..]) {
        (false, _) | (_, []) => Pose2::identity(),
        (true, &[i]) if variables[i].dim() == 3 => {
            let e = &estimates[i];
            Pose2::new(e[0], e[1], e[2]).compose(&Pose2::new(point[0], point[1], point[2]).inverse())
        }
        (true, _) => crate::geometry::align(&from, &to).unwrap_or_else(|| {
            let t = to[0] - from[0];
            Pose2::new(t.x, t.y, 0.0)
        }),
    };
    let (c, s) = (g.theta.cos(), g.theta.sin());
    let mut r = f.r.clone();
    let mut d = f.d.clone();
    let mut offset = 0;
    for &i in &f.variables {
        let e = &estimates[i];
        let shift: Vec<f64> = if variables[i].dim() == 2 {
            // δl = Rot(θ)ᵀ δl' for l = g l': the block's columns turn by θ.
            for row in 0..rows {
                let (a, b) = (r[row * cols + offset], r[row * cols + offset + 1]);
                r[row * cols + offset] = a * c - b * s;
                r[row * cols + offset + 1] = a * s + b * c;
            }
            let moved = g.transform_from(&Point2::new(point[offset], point[offset + 1]));
            vec![e[0] - moved.x, e[1] - moved.y]
        } else {
            // The chart is left-invariant: a pose block is unchanged by g.
            let moved = g.compose(&Pose2::new(point[offset], point[offset + 1], point[offset + 2]));
            moved.between(&Pose2::new(e[0], e[1], e[2])).coords().to_vec()
        };
        for row in 0..rows {
            d[row] -= shift.iter().enumerate().map(|(k, v)| r[row * cols + offset + k] * v).sum::<f64>();
        }
        offset += shift.len();
    }
    MapFactor { variables: f.variables.clone(), r, d, free: f.free, point: None, regauged: false }
}

/// A [`MapFactor`] as it travels: `R` row by row, from the diagonal on when `upper`.
#[derive(serde::Serialize, serde::Deserialize)]
struct WireFactor {
    variables: Vec<usize>,
    cols: usize,
    upper: bool,
    r: Entries,
    d: Vec<f64>,
    #[serde(default)]
    free: bool,
    #[serde(default)]
    point: Option<Vec<f64>>,
    #[serde(default)]
    regauged: bool,
}

/// The entries of `R` as they travel: in 4 bytes each when they are all 32-bit floats.
#[derive(serde::Serialize, serde::Deserialize)]
enum Entries {
    Double(Vec<f64>),
    Single(Vec<f32>),
}

impl Entries {
    fn len(&self) -> usize {
        match self {
            Entries::Double(r) => r.len(),
            Entries::Single(r) => r.len(),
        }
    }

    fn into_doubles(self) -> Vec<f64> {
        match self {
            Entries::Double(r) => r,
            Entries::Single(r) => r.into_iter().map(f64::from).collect(),
        }
    }
}

impl From<MapFactor> for WireFactor {
    fn from(f: MapFactor) -> Self {
        let (rows, cols, upper, single) = (f.rows(), f.cols(), f.is_upper(), f.is_single());
        let r: Vec<f64> = if upper {
            (0..rows).flat_map(|i| f.r[i * cols + i.min(cols)..(i + 1) * cols].iter().copied()).collect()
        } else {
            f.r
        };
        // Exact: every entry is a 32-bit float.
        let r = if single {
            Entries::Single(r.into_iter().map(|x| x as f32).collect())
        } else {
            Entries::Double(r)
        };
        WireFactor {
            variables: f.variables,
            cols,
            upper,
            r,
            d: f.d,
            free: f.free,
            point: f.point,
            regauged: f.regauged,
        }
    }
}

impl TryFrom<WireFactor> for MapFactor {
    type Error = String;
    fn try_from(w: WireFactor) -> std::result::Result<Self, String> {
        let rows = w.d.len();
        // Every row of R stores at least its last column (upper) or all of them: so a column
        // count beyond the numbers sent is malformed, and the sizes below cannot overflow.
        if rows > 0 && w.cols > w.r.len() {
            return Err(format!("a factor claims {} columns but sends {} numbers", w.cols, w.r.len()));
        }
        let stored: usize =
            if w.upper { (0..rows).map(|i| w.cols.saturating_sub(i)).sum() } else { rows * w.cols };
        if w.r.len() != stored {
            return Err(format!(
                "a factor of {rows} x {} stores {} numbers, expected {stored}",
                w.cols,
                w.r.len()
            ));
        }
        let stored = w.r.into_doubles();
        let r = if w.upper {
            let mut r = vec![0.0; rows * w.cols];
            let mut k = 0;
            for i in 0..rows {
                for j in i.min(w.cols)..w.cols {
                    r[i * w.cols + j] = stored[k];
                    k += 1;
                }
            }
            r
        } else {
            stored
        };
        Ok(MapFactor {
            variables: w.variables,
            r,
            d: w.d,
            free: w.free,
            point: w.point,
            regauged: w.regauged,
        })
    }
}

/// A robot's contributed map `M_r`: the exact density on its shared variables.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ContributedMap {
    /// The robot.
    pub robot: String,
    /// Monotone version (a timestamp); a newer one replaces an older one.
    pub version: u64,
    /// The shared variables, in a fixed order (landmarks by id, then poses).
    pub variables: Vec<SharedVariable>,
    /// Their local estimates `s*` (the linearisation point), in the robot's frame: 2 numbers per
    /// landmark, 3 per pose.
    pub estimates: Vec<Vec<f64>>,
    /// The factors: one dense factor per connected component of the density (the paper's method
    /// gives one for a robot that moves; a stationary robot's independent sightings give one each).
    pub factors: Vec<MapFactor>,
    /// Landmarks seen only from the robot's `FIX` pose, as measured, where that is smaller than
    /// their density ([`Keyframes::Auto`](super::Keyframes::Auto)): a single `BR` sighting is 5 numbers, its density 9.
    /// The merge uses them as the nonlinear factors they are, from [`ContributedMap::origin`].
    #[serde(default)]
    pub sightings: Vec<Sighting>,
    /// The `FIX` pose the sightings were taken from: its id and `[x, y, θ]` in the robot's frame.
    #[serde(default)]
    pub origin: Option<(u64, [f64; 3])>,
}

impl ContributedMap {
    /// Landmark ids in this map.
    pub fn landmark_ids(&self) -> Vec<u64> {
        let mut ids: Vec<u64> = self
            .variables
            .iter()
            .filter_map(|v| if let SharedVariable::Landmark(j) = v { Some(*j) } else { None })
            .collect();
        let seen: BTreeSet<u64> = self.sightings.iter().map(Sighting::landmark).collect();
        ids.extend(seen);
        ids
    }

    /// The local estimate of landmark `j` (for a sighted one, where its first sighting puts it).
    pub fn landmark_estimate(&self, j: u64) -> Option<Point2> {
        if let Some(i) = self.variables.iter().position(|v| *v == SharedVariable::Landmark(j)) {
            return Some(Point2::new(self.estimates[i][0], self.estimates[i][1]));
        }
        let s = self.sightings.iter().find(|s| s.landmark() == j)?;
        Some(self.origin_pose()?.transform_from(&s.point()))
    }

    /// The pose the sightings were taken from.
    pub(super) fn origin_pose(&self) -> Option<Pose2> {
        self.origin.map(|(_, x)| Pose2::new(x[0], x[1], x[2]))
    }

    /// Numbers that travel, in 8-byte words: the estimates and, per factor, its upper triangle (a
    /// dense factor's lower part is zero) and right-hand side ([`MapFactor::floats`]). Ids are
    /// counted too.
    pub fn floats(&self) -> usize {
        let est: usize = self.estimates.iter().map(|e| e.len()).sum();
        let fac: usize = self.factors.iter().map(MapFactor::floats).sum();
        let sightings: usize = self.sightings.iter().map(Sighting::floats).sum::<usize>()
            + if self.origin.is_some() { 4 } else { 0 };
        est + fac + self.variables.len() + sightings
    }

    /// Size in bytes as it would travel (8 bytes a word of [`floats`](Self::floats), plus name
    /// and version).
    pub fn size_bytes(&self) -> usize {
        8 * self.floats() + self.robot.len() + 16
    }

    /// The map with every factor expressed at the map's estimates. A factor kept from an older
    /// version ([`MapFactor::point`]) is carried there: first, when it is free, rigidly with its
    /// variables (by the rigid transform that best fits its point to the estimates, under which
    /// its density is unchanged), then by moving its linearisation point the rest of the way
    /// (exact for landmarks, to first order for poses). A [`MapFactor::regauged`] one first
    /// takes the null space of its own linearisation point. A map without such factors is
    /// returned as it is.
    ///
    /// # Errors
    /// An inconsistent map ([`Self::validate`]).
    pub fn at_estimates(&self) -> Result<std::borrow::Cow<'_, ContributedMap>> {
        if self.factors.iter().all(|f| f.point.is_none() && !f.regauged) {
            return Ok(std::borrow::Cow::Borrowed(self));
        }
        self.validate()?;
        let mut map = self.clone();
        for f in &mut map.factors {
            if f.regauged {
                f.r = information_at(f, &kinds(f, self), &f.linearised_at(self));
                f.regauged = false;
            }
            if let Some(point) = f.point.take() {
                *f = carried(f, &point, &self.variables, &self.estimates);
            }
        }
        Ok(std::borrow::Cow::Owned(map))
    }

    /// Checks internal consistency (sizes, finiteness).
    ///
    /// # Errors
    /// [`Slam2dError::InvalidMap`] naming what is inconsistent.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(Slam2dError::InvalidMap { robot: self.robot.clone(), reason: m.to_string() });
        if self.variables.len() != self.estimates.len() {
            return bad("variables and estimates differ in number");
        }
        for (v, e) in self.variables.iter().zip(&self.estimates) {
            if v.dim() != e.len() || e.iter().any(|x| !x.is_finite()) {
                return bad("an estimate has the wrong size or a non-finite number");
            }
        }
        for f in &self.factors {
            if f.variables.iter().any(|&i| i >= self.variables.len()) {
                return bad("a factor names a variable out of range");
            }
            let cols: usize = f.variables.iter().map(|&i| self.variables[i].dim()).sum();
            if f.r.len() != f.rows() * cols || f.r.iter().chain(&f.d).any(|x| !x.is_finite()) {
                return bad("a factor has the wrong size or a non-finite number");
            }
            if f.point.as_ref().is_some_and(|p| p.len() != cols || p.iter().any(|x| !x.is_finite())) {
                return bad("a factor's linearisation point has the wrong size or a non-finite number");
            }
        }
        if !self.sightings.is_empty() && self.origin.is_none_or(|(_, x)| x.iter().any(|v| !v.is_finite())) {
            return bad("sightings without a finite origin pose");
        }
        for sighting in &self.sightings {
            let ok = match sighting {
                Sighting::BearingRange { bearing, range, bearing_sigma, range_sigma, .. } => {
                    bearing.is_finite() && range.is_finite() && *bearing_sigma > 0.0 && *range_sigma > 0.0
                }
                Sighting::PointInPose { z, information, .. } => {
                    z.iter().all(|v| v.is_finite())
                        && information[0] > 0.0
                        && information[0] * information[2] - information[1] * information[1] > 0.0
                }
            };
            if !ok {
                return bad("a sighting has a non-finite number or a noise that is not positive definite");
            }
            if self.variables.contains(&SharedVariable::Landmark(sighting.landmark())) {
                return bad("a sighted landmark is also a variable of the density");
            }
        }
        Ok(())
    }
}
