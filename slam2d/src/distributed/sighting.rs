//! A landmark measurement carried in a contributed map as it was measured.

use crate::error::Result;
use crate::factors::{BearingRange as BearingRangeFactor, PointInPose as PointInPoseFactor};
use crate::format::RobotMeasurement;
use crate::geometry::Point2;
use factorgraph::{Factor, Key, NoiseModel};
use nalgebra::DMatrix;

/// A landmark measurement taken from the robot's `FIX` pose, carried in a contributed map as it
/// was measured ([`ContributedMap::sightings`](super::ContributedMap::sightings)).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Sighting {
    /// A `BR` line.
    BearingRange {
        /// Landmark.
        landmark: u64,
        /// Bearing (radians).
        bearing: f64,
        /// Range.
        range: f64,
        /// Bearing sigma.
        bearing_sigma: f64,
        /// Range sigma.
        range_sigma: f64,
    },
    /// An `EDGE_SE2_XY` line.
    PointInPose {
        /// Landmark.
        landmark: u64,
        /// The point in the pose's frame.
        z: [f64; 2],
        /// Information matrix, upper triangle `[xx, xy, yy]`.
        information: [f64; 3],
    },
}

impl Sighting {
    /// The landmark seen.
    pub fn landmark(&self) -> u64 {
        match self {
            Sighting::BearingRange { landmark, .. } | Sighting::PointInPose { landmark, .. } => *landmark,
        }
    }

    /// Numbers that travel (the landmark id included).
    pub fn floats(&self) -> usize {
        match self {
            Sighting::BearingRange { .. } => 5,
            Sighting::PointInPose { .. } => 6,
        }
    }

    /// The landmark as measured, in the frame of the pose it was seen from.
    pub fn point(&self) -> Point2 {
        match self {
            Sighting::BearingRange { bearing, range, .. } => {
                Point2::new(range * bearing.cos(), range * bearing.sin())
            }
            Sighting::PointInPose { z, .. } => Point2::new(z[0], z[1]),
        }
    }

    /// The sighting of `m`, if it is a landmark observation from pose `from`.
    pub(super) fn of(m: &RobotMeasurement, from: u64) -> Option<Sighting> {
        match m {
            RobotMeasurement::BearingRange { i, l, bearing, range, bearing_sigma, range_sigma }
                if *i == from =>
            {
                Some(Sighting::BearingRange {
                    landmark: *l,
                    bearing: *bearing,
                    range: *range,
                    bearing_sigma: *bearing_sigma,
                    range_sigma: *range_sigma,
                })
            }
            RobotMeasurement::PointInPose { i, l, z, information } if *i == from => {
                Some(Sighting::PointInPose {
                    landmark: *l,
                    z: [z.x, z.y],
                    information: [information[(0, 0)], information[(0, 1)], information[(1, 1)]],
                })
            }
            _ => None,
        }
    }

    /// The measurement factor from pose `x` to landmark `l`.
    pub(super) fn factor(&self, x: Key, l: Key) -> Result<Box<dyn Factor>> {
        Ok(match self {
            Sighting::BearingRange { bearing, range, bearing_sigma, range_sigma, .. } => {
                Box::new(BearingRangeFactor::new(
                    x,
                    l,
                    *bearing,
                    *range,
                    NoiseModel::from_sigmas(&[*bearing_sigma, *range_sigma])?,
                ))
            }
            Sighting::PointInPose { z, information, .. } => {
                let info = DMatrix::from_row_slice(
                    2,
                    2,
                    &[information[0], information[1], information[1], information[2]],
                );
                Box::new(PointInPoseFactor::new(
                    x,
                    l,
                    Point2::new(z[0], z[1]),
                    NoiseModel::from_information(&info)?,
                ))
            }
        })
    }
}
