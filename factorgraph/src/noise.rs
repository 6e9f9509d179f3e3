//! Noise models: how a factor's residual is whitened, which rows are hard, and robust kernels.
//!
//! A Gaussian noise model with covariance `Σ = (RᵀR)⁻¹` whitens a residual `r` to `R r`, so that
//! the factor's error is `½‖R r‖²`. A *constrained* model (GTSAM's `noiseModel::Constrained`)
//! has rows with sigma 0: those rows are hard equalities `r_i = 0`, not probabilities; they are
//! passed on unwhitened and flagged, and elimination solves them exactly
//! ([`crate::elimination`]). A robust kernel `ρ` replaces `½e²` (with `e = ‖R r‖`) by `ρ(e)` and
//! is applied by iteratively reweighted least squares: the whitened rows are scaled by
//! `√w(e)`, `w(e) = ρ'(e)/e`.

use crate::{FactorGraphError, Result};
use nalgebra::{DMatrix, DVector};

/// A robust kernel `ρ(e)` on the whitened residual norm `e`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum RobustKernel {
    /// `ρ = e²/2` for `e ≤ k`, `k e − k²/2` beyond: quadratic near zero, linear in the tails.
    Huber {
        /// Threshold `k > 0` (in sigmas).
        k: f64,
    },
    /// `ρ = k²/2 · ln(1 + e²/k²)`: redescending influence, strong outlier rejection.
    Cauchy {
        /// Scale `k > 0` (in sigmas).
        k: f64,
    },
    /// Geman-McClure with a GNC control parameter `mu ≥ 1` (the scale is `k`):
    /// `ρ = (mu k² e² / 2) / (mu k² + e²)`, convex-like for large `mu`, Geman-McClure at `mu = 1`.
    GemanMcClure {
        /// Scale `k > 0`.
        k: f64,
        /// Graduated non-convexity parameter, `mu ≥ 1`.
        mu: f64,
    },
}

impl RobustKernel {
    /// Checks the parameters.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidNoise`] for a non-positive or non-finite scale.
    pub fn validate(&self) -> Result<()> {
        let (k, mu) = match *self {
            RobustKernel::Huber { k } | RobustKernel::Cauchy { k } => (k, 1.0),
            RobustKernel::GemanMcClure { k, mu } => (k, mu),
        };
        if !(k.is_finite() && k > 0.0) {
            return Err(FactorGraphError::InvalidNoise(format!(
                "robust kernel scale must be positive and finite, got {k}"
            )));
        }
        if !(mu.is_finite() && mu >= 1.0) {
            return Err(FactorGraphError::InvalidNoise(format!("GNC parameter mu must be >= 1, got {mu}")));
        }
        Ok(())
    }

    /// The loss `ρ(e)`, with `ρ(e) ≈ e²/2` near zero.
    pub fn rho(&self, e: f64) -> f64 {
        let e = e.abs();
        match *self {
            RobustKernel::Huber { k } => {
                if e <= k {
                    0.5 * e * e
                } else {
                    k * e - 0.5 * k * k
                }
            }
            RobustKernel::Cauchy { k } => 0.5 * k * k * (1.0 + (e / k).powi(2)).ln(),
            RobustKernel::GemanMcClure { k, mu } => {
                let c = mu * k * k;
                0.5 * c * e * e / (c + e * e)
            }
        }
    }

    /// The IRLS weight `w(e) = ρ'(e)/e` (1 at zero).
    pub fn weight(&self, e: f64) -> f64 {
        let e = e.abs();
        match *self {
            RobustKernel::Huber { k } => {
                if e <= k {
                    1.0
                } else {
                    k / e
                }
            }
            RobustKernel::Cauchy { k } => 1.0 / (1.0 + (e / k).powi(2)),
            RobustKernel::GemanMcClure { k, mu } => {
                let c = mu * k * k;
                (c / (c + e * e)).powi(2)
            }
        }
    }
}

/// How the rows of a residual are whitened.
#[derive(Debug, Clone, PartialEq)]
enum Whitening {
    /// Identity.
    Unit(usize),
    /// One sigma for every row.
    Isotropic { dim: usize, inv_sigma: f64 },
    /// One sigma per row.
    Diagonal { inv_sigmas: Vec<f64> },
    /// Upper-triangular square-root information `R`, `RᵀR = Σ⁻¹`.
    SqrtInformation { r: DMatrix<f64> },
    /// Rows with sigma 0 are hard; the others are divided by their sigma.
    Constrained { inv_sigmas: Vec<f64>, hard: Vec<bool> },
}

/// A noise model: whitening, hard rows, and an optional robust kernel.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseModel {
    whitening: Whitening,
    robust: Option<RobustKernel>,
}

fn check_sigmas(sigmas: &[f64], allow_zero: bool) -> Result<()> {
    if sigmas.is_empty() {
        return Err(FactorGraphError::InvalidNoise("no sigmas".into()));
    }
    for (i, &s) in sigmas.iter().enumerate() {
        let ok = s.is_finite() && (s > 0.0 || (allow_zero && s == 0.0));
        if !ok {
            return Err(FactorGraphError::InvalidNoise(format!(
                "sigma {i} is {s}; sigmas must be finite and {}",
                if allow_zero { ">= 0" } else { "> 0" }
            )));
        }
    }
    Ok(())
}

/// Upper-triangular `R` with `RᵀR = m`, checking symmetry and positive definiteness.
fn upper_cholesky(m: &DMatrix<f64>, what: &str) -> Result<DMatrix<f64>> {
    if m.nrows() != m.ncols() || m.nrows() == 0 {
        return Err(FactorGraphError::InvalidNoise(format!(
            "{what} must be square and non-empty, got {}x{}",
            m.nrows(),
            m.ncols()
        )));
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(FactorGraphError::NonFinite { what: what.into() });
    }
    let scale = m.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    if (m - m.transpose()).iter().any(|v| v.abs() > 1e-9 * scale.max(1e-300)) {
        return Err(FactorGraphError::NotPositiveDefinite(format!("{what} is not symmetric")));
    }
    let chol = nalgebra::Cholesky::new(m.clone())
        .ok_or_else(|| FactorGraphError::NotPositiveDefinite(format!("{what} {m:?}")))?;
    let l = chol.l();
    if l.diagonal().iter().any(|d| d.is_nan() || *d <= 1e-150) {
        return Err(FactorGraphError::NotPositiveDefinite(format!("{what} {m:?}")));
    }
    Ok(l.transpose())
}

impl NoiseModel {
    /// Unit noise (the residual is already whitened).
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidNoise`] for `dim == 0`.
    pub fn unit(dim: usize) -> Result<Self> {
        if dim == 0 {
            return Err(FactorGraphError::InvalidNoise("dimension 0".into()));
        }
        Ok(Self::plain(Whitening::Unit(dim)))
    }

    fn plain(whitening: Whitening) -> Self {
        NoiseModel { whitening, robust: None }
    }

    /// The same sigma on `dim` rows.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidNoise`] for `sigma ≤ 0`, non-finite, or `dim == 0`.
    pub fn isotropic(dim: usize, sigma: f64) -> Result<Self> {
        if dim == 0 {
            return Err(FactorGraphError::InvalidNoise("dimension 0".into()));
        }
        check_sigmas(&[sigma], false)?;
        Ok(Self::plain(Whitening::Isotropic { dim, inv_sigma: 1.0 / sigma }))
    }

    /// Independent rows with the given sigmas.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidNoise`] for a sigma ≤ 0 or non-finite (use
    /// [`NoiseModel::constrained_mixed`] for hard rows).
    pub fn from_sigmas(sigmas: &[f64]) -> Result<Self> {
        check_sigmas(sigmas, false)?;
        Ok(Self::plain(Whitening::Diagonal { inv_sigmas: sigmas.iter().map(|s| 1.0 / s).collect() }))
    }

    /// Gaussian with covariance `Σ` (whitening by `R = chol(Σ⁻¹)ᵀ`).
    ///
    /// # Errors
    /// [`FactorGraphError::NotPositiveDefinite`] if `Σ` is not symmetric positive definite.
    pub fn from_covariance(covariance: &DMatrix<f64>) -> Result<Self> {
        let r_cov = upper_cholesky(covariance, "covariance")?;
        // Σ = UᵀU with U upper ⇒ Σ⁻¹ = U⁻¹U⁻ᵀ; R = chol(Σ⁻¹) via the information matrix.
        let inv = r_cov
            .clone()
            .try_inverse()
            .ok_or_else(|| FactorGraphError::NotPositiveDefinite("covariance".into()))?;
        let info = &inv * inv.transpose();
        let info = (&info + info.transpose()) * 0.5;
        Self::from_information(&info)
    }

    /// Gaussian with information matrix `Λ = Σ⁻¹` (whitening by `R`, `RᵀR = Λ`).
    ///
    /// # Errors
    /// [`FactorGraphError::NotPositiveDefinite`] if `Λ` is not symmetric positive definite.
    pub fn from_information(information: &DMatrix<f64>) -> Result<Self> {
        let r = upper_cholesky(information, "information matrix")?;
        Ok(Self::plain(Whitening::SqrtInformation { r }))
    }

    /// Every row hard (sigma 0): the residual must vanish exactly.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidNoise`] for `dim == 0`.
    pub fn constrained(dim: usize) -> Result<Self> {
        Self::constrained_mixed(&vec![0.0; dim])
    }

    /// Hard rows where the sigma is 0, soft rows elsewhere (GTSAM's `Constrained::MixedSigmas`).
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidNoise`] for a negative or non-finite sigma.
    pub fn constrained_mixed(sigmas: &[f64]) -> Result<Self> {
        check_sigmas(sigmas, true)?;
        Ok(Self::plain(Whitening::Constrained {
            inv_sigmas: sigmas.iter().map(|&s| if s == 0.0 { 1.0 } else { 1.0 / s }).collect(),
            hard: sigmas.iter().map(|&s| s == 0.0).collect(),
        }))
    }

    /// The same model with a robust kernel.
    ///
    /// # Errors
    /// [`FactorGraphError::InvalidNoise`] for invalid kernel parameters, or for a model with
    /// hard rows (a constraint cannot be down-weighted).
    pub fn with_robust(mut self, kernel: RobustKernel) -> Result<Self> {
        kernel.validate()?;
        if self.has_hard_rows() {
            return Err(FactorGraphError::InvalidNoise(
                "a robust kernel cannot be applied to hard rows".into(),
            ));
        }
        self.robust = Some(kernel);
        Ok(self)
    }

    /// The robust kernel, if any.
    pub fn robust(&self) -> Option<RobustKernel> {
        self.robust
    }

    /// Number of rows.
    pub fn dim(&self) -> usize {
        match &self.whitening {
            Whitening::Unit(d) => *d,
            Whitening::Isotropic { dim, .. } => *dim,
            Whitening::Diagonal { inv_sigmas } => inv_sigmas.len(),
            Whitening::SqrtInformation { r } => r.nrows(),
            Whitening::Constrained { inv_sigmas, .. } => inv_sigmas.len(),
        }
    }

    /// Whether any row is hard.
    pub fn has_hard_rows(&self) -> bool {
        matches!(&self.whitening, Whitening::Constrained { hard, .. } if hard.iter().any(|h| *h))
    }

    /// Per-row hard flags.
    pub fn hard_rows(&self) -> Vec<bool> {
        match &self.whitening {
            Whitening::Constrained { hard, .. } => hard.clone(),
            _ => vec![false; self.dim()],
        }
    }

    /// The information matrix `Λ` of the soft rows (hard rows get 0).
    pub fn information(&self) -> DMatrix<f64> {
        let n = self.dim();
        let w = self.whiten_matrix(&DMatrix::identity(n, n));
        let hard = self.hard_rows();
        let mut w = w;
        for (i, h) in hard.iter().enumerate() {
            if *h {
                w.row_mut(i).fill(0.0);
            }
        }
        w.transpose() * w
    }

    /// `W v` for a residual `v` (hard rows unchanged).
    pub fn whiten(&self, v: &DVector<f64>) -> DVector<f64> {
        match &self.whitening {
            Whitening::Unit(_) => v.clone(),
            Whitening::Isotropic { inv_sigma, .. } => v * *inv_sigma,
            Whitening::Diagonal { inv_sigmas } | Whitening::Constrained { inv_sigmas, .. } => {
                DVector::from_iterator(v.len(), v.iter().zip(inv_sigmas).map(|(a, s)| a * s))
            }
            Whitening::SqrtInformation { r } => r * v,
        }
    }

    /// `W M` for a Jacobian `M` (hard rows unchanged).
    pub fn whiten_matrix(&self, m: &DMatrix<f64>) -> DMatrix<f64> {
        match &self.whitening {
            Whitening::Unit(_) => m.clone(),
            Whitening::Isotropic { inv_sigma, .. } => m * *inv_sigma,
            Whitening::Diagonal { inv_sigmas } | Whitening::Constrained { inv_sigmas, .. } => {
                let mut out = m.clone();
                for (i, s) in inv_sigmas.iter().enumerate() {
                    out.row_mut(i).scale_mut(*s);
                }
                out
            }
            Whitening::SqrtInformation { r } => r * m,
        }
    }

    /// `scale · W M` written into the columns of `out` from `offset` (no temporaries); the rows
    /// of `out` are `M`'s.
    pub(crate) fn whiten_matrix_into(
        &self,
        m: &DMatrix<f64>,
        scale: f64,
        mut out: faer::MatMut<'_, f64>,
        offset: usize,
    ) {
        let (rows, cols) = m.shape();
        match &self.whitening {
            Whitening::SqrtInformation { r: w } => {
                for c in 0..cols {
                    let mc = m.column(c);
                    for i in 0..rows {
                        let wi = w.row(i);
                        let v = (0..rows).fold(0.0, |acc, k| acc + wi[k] * mc[k]);
                        out[(i, offset + c)] = v * scale;
                    }
                }
            }
            whitening => {
                for c in 0..cols {
                    for i in 0..rows {
                        let v = match whitening {
                            Whitening::Isotropic { inv_sigma, .. } => m[(i, c)] * inv_sigma,
                            Whitening::Diagonal { inv_sigmas }
                            | Whitening::Constrained { inv_sigmas, .. } => m[(i, c)] * inv_sigmas[i],
                            _ => m[(i, c)],
                        };
                        out[(i, offset + c)] = v * scale;
                    }
                }
            }
        }
    }

    /// `−scale · W v` into `out` and each row's hard flag into `hard` (no temporaries).
    pub(crate) fn whiten_rhs_into(&self, v: &DVector<f64>, scale: f64, out: &mut [f64], hard: &mut [bool]) {
        for (i, o) in out.iter_mut().enumerate() {
            let w = match &self.whitening {
                Whitening::Unit(_) => v[i],
                Whitening::Isotropic { inv_sigma, .. } => v[i] * inv_sigma,
                Whitening::Diagonal { inv_sigmas } => v[i] * inv_sigmas[i],
                Whitening::Constrained { inv_sigmas, hard: h } => {
                    hard[i] = h[i];
                    v[i] * inv_sigmas[i]
                }
                Whitening::SqrtInformation { r } => (0..r.ncols()).fold(0.0, |acc, k| acc + r[(i, k)] * v[k]),
            };
            *o = -w * scale;
        }
    }

    /// Loss of a residual: `ρ(‖W r‖)` over the soft rows (`½‖W r‖²` without a kernel).
    pub fn loss(&self, residual: &DVector<f64>) -> f64 {
        let sq = self.soft_squared_norm(residual);
        match self.robust {
            None => 0.5 * sq,
            Some(k) => k.rho(sq.sqrt()),
        }
    }

    /// `‖W r‖²` over the soft rows, without allocating (the whitened rows summed in order).
    fn soft_squared_norm(&self, r: &DVector<f64>) -> f64 {
        match &self.whitening {
            Whitening::Unit(_) => r.iter().map(|v| v * v).sum(),
            Whitening::Isotropic { inv_sigma, .. } => {
                r.iter().map(|v| (v * inv_sigma) * (v * inv_sigma)).sum()
            }
            Whitening::Diagonal { inv_sigmas } => {
                r.iter().zip(inv_sigmas).map(|(v, s)| (v * s) * (v * s)).sum()
            }
            Whitening::Constrained { inv_sigmas, hard } => r
                .iter()
                .zip(inv_sigmas)
                .zip(hard)
                .filter(|(_, h)| !**h)
                .map(|((v, s), _)| (v * s) * (v * s))
                .sum(),
            Whitening::SqrtInformation { r: w } => (0..w.nrows())
                .map(|i| {
                    let wi = (0..w.ncols()).fold(0.0, |acc, j| acc + w[(i, j)] * r[j]);
                    wi * wi
                })
                .sum(),
        }
    }

    /// The IRLS row scale `√w(‖W r‖)` at a residual (1 without a kernel).
    pub fn robust_row_scale(&self, residual: &DVector<f64>) -> f64 {
        match self.robust {
            None => 1.0,
            Some(k) => k.weight(self.whiten(residual).norm()).sqrt(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whitening_matches_information() {
        let info = DMatrix::from_row_slice(2, 2, &[4.0, 1.0, 1.0, 3.0]);
        let n = NoiseModel::from_information(&info).unwrap();
        let back = n.information();
        assert!((back - &info).abs().max() < 1e-12);
        let cov = info.clone().try_inverse().unwrap();
        let n2 = NoiseModel::from_covariance(&cov).unwrap();
        assert!((n2.information() - &info).abs().max() < 1e-10);
        let r = DVector::from_vec(vec![0.3, -0.7]);
        let expected = 0.5 * (r.transpose() * &info * &r)[(0, 0)];
        assert!((n.loss(&r) - expected).abs() < 1e-14);
    }

    #[test]
    fn bad_matrices_are_errors() {
        let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(matches!(
            NoiseModel::from_information(&indefinite),
            Err(FactorGraphError::NotPositiveDefinite(_))
        ));
        let asym = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0]);
        assert!(NoiseModel::from_covariance(&asym).is_err());
        let nan = DMatrix::from_row_slice(1, 1, &[f64::NAN]);
        assert!(matches!(NoiseModel::from_covariance(&nan), Err(FactorGraphError::NonFinite { .. })));
        assert!(NoiseModel::from_sigmas(&[1.0, 0.0]).is_err());
        assert!(NoiseModel::from_sigmas(&[1.0, -1.0]).is_err());
        assert!(NoiseModel::isotropic(2, f64::INFINITY).is_err());
        assert!(NoiseModel::constrained_mixed(&[0.0, -1.0]).is_err());
        assert!(NoiseModel::constrained(2).unwrap().with_robust(RobustKernel::Huber { k: 1.0 }).is_err());
        assert!(NoiseModel::unit(2).unwrap().with_robust(RobustKernel::Cauchy { k: 0.0 }).is_err());
    }

    #[test]
    fn constrained_rows_are_flagged() {
        let n = NoiseModel::constrained_mixed(&[0.0, 0.5]).unwrap();
        assert_eq!(n.hard_rows(), vec![true, false]);
        let r = DVector::from_vec(vec![3.0, 1.0]);
        assert_eq!(n.whiten(&r).as_slice(), &[3.0, 2.0]);
        assert!((n.loss(&r) - 2.0).abs() < 1e-15);
    }

    /// Kernels: ρ'(e) = e w(e), checked by central differences, and ρ ≈ e²/2 near zero.
    #[test]
    fn robust_weights_are_derivatives_of_the_loss() {
        for k in [
            RobustKernel::Huber { k: 1.345 },
            RobustKernel::Cauchy { k: 0.8 },
            RobustKernel::GemanMcClure { k: 1.0, mu: 4.0 },
        ] {
            for &e in &[0.01, 0.5, 1.0, 2.0, 7.5] {
                let h = 1e-6;
                let d = (k.rho(e + h) - k.rho(e - h)) / (2.0 * h);
                assert!((d - e * k.weight(e)).abs() < 1e-7 * (1.0 + d.abs()), "{k:?} at {e}");
            }
            assert!((k.rho(1e-4) - 0.5e-8).abs() < 1e-15);
            assert_eq!(k.weight(0.0), 1.0);
        }
    }
}
