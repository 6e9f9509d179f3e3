//! Conversions between nalgebra (small fixed-size geometry) and faer (factorisations), in one place.

use faer::{Mat, MatRef};
use nalgebra::DMatrix;

/// A nalgebra matrix as an owned faer matrix.
pub fn to_faer(m: &DMatrix<f64>) -> Mat<f64> {
    MatRef::from_column_major_slice(m.as_slice(), m.nrows(), m.ncols()).to_owned()
}

/// A faer matrix as a nalgebra matrix.
pub fn to_nalgebra(m: MatRef<'_, f64>) -> DMatrix<f64> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
}
