//! The frame-of-reference constraint `T^r ⊕ l_j = l^r_j` (the paper's eq. 4).

use crate::geometry::{Point2, Pose2, frame_transform};
use factorgraph::{Key, Values};
use nalgebra::{DMatrix, DVector};
use sqp::Constraint;

/// The frame-of-reference constraint `T^r ⊕ l_j − l^r_j = 0` (paper, eq. 4).
#[derive(Debug, Clone)]
pub struct FrameConstraint {
    keys: [Key; 3],
}

impl FrameConstraint {
    /// Over `[T^r, l_j, l^r_j]`.
    pub fn new(base: Key, global: Key, local: Key) -> Self {
        FrameConstraint { keys: [base, global, local] }
    }
}

impl Constraint for FrameConstraint {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn dim(&self) -> usize {
        2
    }
    fn evaluate(
        &self,
        values: &Values,
        jacobians: bool,
    ) -> factorgraph::Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let t: &Pose2 = values.get(self.keys[0])?;
        let l: &Point2 = values.get(self.keys[1])?;
        let lr: &Point2 = values.get(self.keys[2])?;
        let (p, jt, jl) = frame_transform(t, l);
        let c = p - lr;
        let jac = if jacobians {
            vec![
                DMatrix::from_column_slice(2, 3, jt.as_slice()),
                DMatrix::from_column_slice(2, 2, jl.as_slice()),
                -DMatrix::identity(2, 2),
            ]
        } else {
            vec![]
        };
        Ok((DVector::from_column_slice(c.as_slice()), jac))
    }
}
