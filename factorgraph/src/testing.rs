//! Test helpers shared by every crate: numerical Jacobians through `retract`, and manifold laws.
//!
//! `assert_jacobians_match(&factor, &values, 1e-6, 1e-7)` compares each analytic Jacobian with
//! central differences `(r(x ⊕ h e_i) − r(x ⊕ −h e_i)) / 2h` of the unwhitened residual and
//! names the key whose block differs.

use crate::factor::Factor;
use crate::manifold::Manifold;
use crate::values::{Values, VectorValues};
use crate::{Key, Result};
use nalgebra::DMatrix;

/// Central-difference Jacobian of `f`'s residual with respect to `key`, perturbing through
/// `retract` with step `h`.
///
/// # Errors
/// As [`Factor::evaluate`].
pub fn numerical_jacobian(f: &dyn Factor, values: &Values, key: Key, h: f64) -> Result<DMatrix<f64>> {
    let d = values.dim(key)?;
    let mut j = DMatrix::zeros(f.dim(), d);
    for i in 0..d {
        let mut plus = VectorValues::new();
        let mut e = vec![0.0; d];
        e[i] = h;
        plus.insert(key, e.clone());
        e[i] = -h;
        let mut minus = VectorValues::new();
        minus.insert(key, e);
        let rp = f.evaluate(&values.retract(&plus)?, false)?.residual;
        let rm = f.evaluate(&values.retract(&minus)?, false)?.residual;
        j.set_column(i, &((rp - rm) / (2.0 * h)));
    }
    Ok(j)
}

/// Largest absolute difference between the analytic and numerical Jacobians, per key.
///
/// # Errors
/// As [`Factor::evaluate`].
pub fn jacobian_differences(f: &dyn Factor, values: &Values, h: f64) -> Result<Vec<(Key, f64)>> {
    let analytic = f.evaluate(values, true)?.jacobians;
    let mut out = Vec::new();
    for (k, a) in f.keys().iter().zip(&analytic) {
        let n = numerical_jacobian(f, values, *k, h)?;
        let diff = if a.shape() == n.shape() { (a - &n).abs().max() } else { f64::INFINITY };
        out.push((*k, diff));
    }
    Ok(out)
}

/// Asserts that every analytic Jacobian of `f` matches central differences within `tol`
/// (absolute, on unwhitened residuals).
///
/// # Panics
/// Naming the key whose block differs, or if evaluation fails.
#[track_caller]
pub fn assert_jacobians_match(f: &dyn Factor, values: &Values, h: f64, tol: f64) {
    let analytic = f.evaluate(values, true).unwrap_or_else(|e| panic!("evaluate failed: {e}"));
    assert_eq!(analytic.jacobians.len(), f.keys().len(), "one Jacobian per key");
    for (k, a) in f.keys().iter().zip(&analytic.jacobians) {
        let n =
            numerical_jacobian(f, values, *k, h).unwrap_or_else(|e| panic!("numerical Jacobian failed: {e}"));
        assert_eq!(a.shape(), n.shape(), "Jacobian shape for {k}");
        let diff = (a - &n).abs().max();
        assert!(
            diff <= tol,
            "Jacobian for {k} differs by {diff:e} (tol {tol:e})\nanalytic {a}\nnumerical {n}"
        );
    }
}

/// Asserts that the linearisation of `f` at `values` has the gradient of the factor's own error
/// (`ρ(‖W r‖)`, robust kernel included): the gradient of `½‖Aδ − b‖²` at `δ = 0` equals the
/// central difference of `f.error(values ⊕ δ)`, each within `tol` relative to the gradient's
/// size. For a kernel this checks the weight (iteratively reweighted least squares scales the
/// whitened rows by `√w(e)`) together with the Jacobians.
///
/// # Panics
/// Naming the key and the coordinate that differ, or if evaluation fails.
#[track_caller]
pub fn assert_gradient_matches(f: &dyn Factor, values: &Values, h: f64, tol: f64) {
    let lin = f
        .linearize(values, &std::collections::BTreeSet::new())
        .unwrap_or_else(|e| panic!("linearize failed: {e}"))
        .unwrap_or_else(|| panic!("nothing to linearise"));
    let mut rows: Vec<(Key, usize, f64, f64)> = Vec::new();
    for &k in f.keys() {
        let d = values.dim(k).unwrap_or_else(|e| panic!("{e}"));
        for i in 0..d {
            let step = |s: f64| {
                let mut e = vec![0.0; d];
                e[i] = s;
                let mut v = VectorValues::new();
                v.insert(k, e);
                v
            };
            let (plus, minus) = (step(h), step(-h));
            let err = |v: &VectorValues| {
                f.error(&values.retract(v).unwrap_or_else(|e| panic!("{e}")))
                    .unwrap_or_else(|e| panic!("{e}"))
            };
            let numerical = (err(&plus) - err(&minus)) / (2.0 * h);
            // The linear model is quadratic, so its central difference is exact.
            let model = (lin.error(&plus) - lin.error(&minus)) / (2.0 * h);
            rows.push((k, i, numerical, model));
        }
    }
    let scale = rows.iter().fold(1e-12f64, |m, r| m.max(r.2.abs()));
    for (k, i, numerical, model) in rows {
        assert!(
            (numerical - model).abs() <= tol * scale,
            "gradient of {k}[{i}]: numerical {numerical:e}, linearisation {model:e} (scale {scale:e})"
        );
    }
}

/// Checks the manifold laws at each sample: `x.local(x) = 0`, `x.retract(x.local(y)) ≈ y` for
/// every pair, and `x.local(x.retract(v)) ≈ v` for small `v`.
///
/// # Panics
/// On the first law that fails, naming the sample.
#[track_caller]
pub fn check_manifold_laws<T: Manifold>(samples: &[T], tol: f64) {
    for (i, x) in samples.iter().enumerate() {
        let zero = x.local(x);
        assert!(zero.iter().all(|v| v.abs() < tol), "local(x, x) != 0 at sample {i}: {zero:?}");
        for (j, y) in samples.iter().enumerate() {
            let v = x.local(y);
            let back = x.retract(&v);
            let err = y.local(&back);
            assert!(err.iter().all(|e| e.abs() < tol), "retract(local) != id for samples {i},{j}: {err:?}");
        }
        let v: Vec<f64> =
            (0..T::DIM).map(|k| 0.1 * (k as f64 + 1.0) * if k % 2 == 0 { 1.0 } else { -1.0 }).collect();
        let back = x.local(&x.retract(&v));
        for (a, b) in back.iter().zip(&v) {
            assert!((a - b).abs() < tol, "local(retract) != id at sample {i}: {back:?} vs {v:?}");
        }
    }
}

/// Fixtures with known structure, shared by tests and benchmarks.
pub mod fixtures {
    use crate::factor::NonlinearFactorGraph;
    use crate::noise::NoiseModel;
    use crate::residual::{Out, Residual};
    use crate::values::Values;
    use crate::{Key, Result};
    use nalgebra::{SMatrix, SVector, Vector2};

    /// `q − p = z` between two vectors of dimension `N`.
    #[derive(Debug, Clone)]
    pub struct VectorOffset<const N: usize> {
        keys: [Key; 2],
        /// The measured offset.
        pub z: SVector<f64, N>,
        noise: NoiseModel,
    }

    impl<const N: usize> VectorOffset<N> {
        /// `q − p` is measured as `z`.
        pub fn new(p: Key, q: Key, z: SVector<f64, N>, noise: NoiseModel) -> Self {
            VectorOffset { keys: [p, q], z, noise }
        }
    }

    impl<const N: usize> Residual for VectorOffset<N> {
        type Variables = (SVector<f64, N>, SVector<f64, N>);
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn noise_model(&self) -> &NoiseModel {
            &self.noise
        }
        fn residual(&self, (p, q): (&SVector<f64, N>, &SVector<f64, N>), out: &mut Out<'_>) -> Result<()> {
            out.residual(&(q - p - self.z));
            out.jacobian(0, &-SMatrix::<f64, N, N>::identity());
            out.jacobian(1, &SMatrix::<f64, N, N>::identity());
            Ok(())
        }
    }

    /// `p = z` for a vector of dimension `N` (a prior, or a pull towards a target).
    #[derive(Debug, Clone)]
    pub struct VectorPrior<const N: usize> {
        keys: [Key; 1],
        /// The prior mean.
        pub z: SVector<f64, N>,
        noise: NoiseModel,
    }

    impl<const N: usize> VectorPrior<N> {
        /// `p` is measured as `z`.
        pub fn new(p: Key, z: SVector<f64, N>, noise: NoiseModel) -> Self {
            VectorPrior { keys: [p], z, noise }
        }
    }

    impl<const N: usize> Residual for VectorPrior<N> {
        type Variables = (SVector<f64, N>,);
        fn keys(&self) -> &[Key] {
            &self.keys
        }
        fn noise_model(&self) -> &NoiseModel {
            &self.noise
        }
        fn residual(&self, (p,): (&SVector<f64, N>,), out: &mut Out<'_>) -> Result<()> {
            out.residual(&(p - self.z));
            out.jacobian(0, &SMatrix::<f64, N, N>::identity());
            Ok(())
        }
    }

    /// A chain of `n` 2D points along a spiral, an offset between consecutive points, a loop
    /// closure from every 20th point to the one 10 before it, and a prior on the first point.
    /// Measurements carry deterministic pseudo-noise; the initial values are dead reckoning.
    pub fn point_chain(n: usize, seed: u64) -> (NonlinearFactorGraph, Values) {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let mut noise = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02
        };
        let truth = |i: usize| {
            let t = i as f64 * 0.05;
            Vector2::new((1.0 + 0.01 * t) * t.cos() * 10.0, (1.0 + 0.01 * t) * t.sin() * 10.0)
        };
        let key = |i: usize| Key::symbol('p', i as u64);
        let mut g = NonlinearFactorGraph::new();
        let odo = NoiseModel::isotropic(2, 0.01).unwrap_or_else(|_| unreachable!());
        g.add(VectorPrior::new(key(0), truth(0), odo.clone()));
        let mut values = Values::new();
        let mut pos = truth(0);
        values.insert(key(0), pos);
        for i in 1..n {
            let z = truth(i) - truth(i - 1) + Vector2::new(noise(), noise());
            pos += z;
            values.insert(key(i), pos);
            g.add(VectorOffset::new(key(i - 1), key(i), z, odo.clone()));
            if i % 20 == 0 && i >= 10 {
                let z = truth(i) - truth(i - 10) + Vector2::new(noise(), noise());
                g.add(VectorOffset::new(key(i - 10), key(i), z, odo.clone()));
            }
        }
        (g, values)
    }
}
