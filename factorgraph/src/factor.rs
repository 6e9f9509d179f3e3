//! Nonlinear factors and the nonlinear factor graph.
//!
//! A factor measures `z` through a model `h(x)`; it reports the unwhitened residual
//! `r(x) = h(x) ⊖ z` and its Jacobians with respect to each key's tangent space (perturbing
//! through `retract`). Its noise model turns that into the error `ρ(‖W r‖)` (`½‖W r‖²` without a
//! robust kernel) and the linear factor `W J δ = −W r`, scaled by `√w` under IRLS.

use crate::linear::{GaussianFactorGraph, JacobianFactor};
use crate::noise::NoiseModel;
use crate::threads;
use crate::values::Values;
use crate::{FactorGraphError, Key, Result};
use nalgebra::{DMatrix, DVector};
use std::collections::BTreeSet;

/// What a factor reports at a point.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Unwhitened residual `h(x) ⊖ z`.
    pub residual: DVector<f64>,
    /// One Jacobian per key (rows: residual dimension, columns: the key's tangent dimension);
    /// empty when not asked for.
    pub jacobians: Vec<DMatrix<f64>>,
}

/// A nonlinear factor. Implement [`Factor::keys`], [`Factor::noise_model`] and
/// [`Factor::evaluate`]; error and linearisation are provided.
pub trait Factor: Send + Sync {
    /// The variables, in the order of the Jacobians.
    fn keys(&self) -> &[Key];
    /// The noise model (its dimension is the residual's).
    fn noise_model(&self) -> &NoiseModel;
    /// Residual and, if `jacobians`, the Jacobians at `values`.
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] / [`FactorGraphError::WrongType`] for missing values.
    fn evaluate(&self, values: &Values, jacobians: bool) -> Result<Evaluation>;

    /// [`Factor::evaluate`] into the caller's storage, which a typed factor
    /// ([`crate::residual::Residual`]) reuses without allocating once it has its sizes. The
    /// default evaluates and moves the result in.
    ///
    /// # Errors
    /// As [`Factor::evaluate`].
    fn evaluate_into(&self, values: &Values, jacobians: bool, out: &mut Evaluation) -> Result<()> {
        *out = self.evaluate(values, jacobians)?;
        Ok(())
    }

    /// Residual dimension.
    fn dim(&self) -> usize {
        self.noise_model().dim()
    }

    /// The factor's error: `ρ(‖W r‖)` over soft rows (`½‖W r‖²` without a kernel).
    ///
    /// # Errors
    /// As [`Factor::evaluate`]; [`FactorGraphError::NonFinite`] for a non-finite residual.
    fn error(&self, values: &Values) -> Result<f64> {
        self.error_into(values, &mut Evaluation { residual: DVector::zeros(0), jacobians: Vec::new() })
    }

    /// [`Factor::error`] evaluated into `scratch`, which a caller reuses across factors to spare
    /// an allocation per factor ([`NonlinearFactorGraph::error`] sums these). A factor that
    /// overrides `error` overrides this too.
    ///
    /// # Errors
    /// As [`Factor::error`].
    fn error_into(&self, values: &Values, scratch: &mut Evaluation) -> Result<f64> {
        self.evaluate_into(values, false, scratch)?;
        check_residual(self.keys(), &scratch.residual, self.dim())?;
        Ok(self.noise_model().loss(&scratch.residual))
    }

    /// Linearises at `values`, dropping the blocks of `fixed` keys (held constant). Returns
    /// `None` if every key is fixed.
    ///
    /// # Errors
    /// As [`Factor::evaluate`]; [`FactorGraphError::DimensionMismatch`] for Jacobians of the
    /// wrong size; [`FactorGraphError::NonFinite`].
    fn linearize(&self, values: &Values, fixed: &BTreeSet<Key>) -> Result<Option<JacobianFactor>> {
        let mut scratch = Evaluation { residual: DVector::zeros(0), jacobians: Vec::new() };
        let mut out = JacobianFactor::empty();
        Ok(self.linearize_into(values, fixed, &mut scratch, &mut out)?.then_some(out))
    }

    /// [`Factor::linearize`] written into `out`, reusing its storage when its shape is the same
    /// (as it is from one iteration to the next), with `scratch` for the evaluation. Returns
    /// `false`, leaving `out` unspecified, if every key is fixed. A factor that overrides
    /// `linearize` overrides this too.
    ///
    /// # Errors
    /// As [`Factor::linearize`].
    fn linearize_into(
        &self,
        values: &Values,
        fixed: &BTreeSet<Key>,
        scratch: &mut Evaluation,
        out: &mut JacobianFactor,
    ) -> Result<bool> {
        let keys = self.keys();
        if keys.iter().all(|k| fixed.contains(k)) {
            return Ok(false);
        }
        self.evaluate_into(values, true, scratch)?;
        let e = &*scratch;
        check_residual(keys, &e.residual, self.dim())?;
        if e.jacobians.len() != keys.len() {
            return Err(FactorGraphError::DimensionMismatch {
                key: keys[0],
                expected: keys.len(),
                found: e.jacobians.len(),
            });
        }
        let noise = self.noise_model();
        let scale = noise.robust_row_scale(&e.residual);
        let rows = self.dim();
        let columns =
            keys.iter().zip(&e.jacobians).filter(|(k, _)| !fixed.contains(k)).map(|(k, j)| (*k, j.ncols()));
        // The Jacobians' shapes are checked against the variables when the factor's shape is
        // new; relinearised with the same shape, they were checked the first time.
        if out.reshape(columns, rows) {
            for (k, j) in keys.iter().zip(&e.jacobians) {
                let expected = values.dim(*k)?;
                if j.nrows() != rows || j.ncols() != expected {
                    return Err(FactorGraphError::DimensionMismatch { key: *k, expected, found: j.ncols() });
                }
            }
        }
        let (mut a, b, hard) = out.parts_mut();
        let mut offset = 0;
        for (k, j) in keys.iter().zip(&e.jacobians) {
            if fixed.contains(k) {
                continue;
            }
            noise.whiten_matrix_into(j, scale, a.as_mut(), offset);
            offset += j.ncols();
        }
        noise.whiten_rhs_into(&e.residual, scale, b, hard);
        out.check_finite()?;
        Ok(true)
    }

    /// [`Factor::linearize_into`] and [`Factor::error`] at the same `values`: whether there is a
    /// linear factor, and the error. The default evaluates once: the error is the loss of the
    /// residual the linearisation left in `scratch` (a factor whose every key is fixed is only
    /// evaluated for its error). A factor that overrides [`Factor::error_into`] or
    /// [`Factor::linearize_into`] overrides this too.
    ///
    /// # Errors
    /// As [`Factor::linearize`].
    fn linearize_with_error_into(
        &self,
        values: &Values,
        fixed: &BTreeSet<Key>,
        scratch: &mut Evaluation,
        out: &mut JacobianFactor,
    ) -> Result<(bool, f64)> {
        if !self.linearize_into(values, fixed, scratch, out)? {
            return Ok((false, self.error_into(values, scratch)?));
        }
        Ok((true, self.noise_model().loss(&scratch.residual)))
    }
}

fn check_residual(keys: &[Key], r: &DVector<f64>, dim: usize) -> Result<()> {
    let first = keys.first().copied().unwrap_or(Key::symbol('?', 0));
    if r.len() != dim {
        return Err(FactorGraphError::DimensionMismatch { key: first, expected: dim, found: r.len() });
    }
    if r.iter().any(|v| !v.is_finite()) {
        return Err(FactorGraphError::NonFinite { what: format!("residual of the factor on {keys:?}") });
    }
    Ok(())
}

/// A collection of nonlinear factors.
#[derive(Default)]
pub struct NonlinearFactorGraph {
    factors: Vec<Box<dyn Factor>>,
}

impl std::fmt::Debug for NonlinearFactorGraph {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "NonlinearFactorGraph({} factors)", self.factors.len())
    }
}

impl NonlinearFactorGraph {
    /// Empty.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a factor.
    pub fn add<F: Factor + 'static>(&mut self, factor: F) {
        self.factors.push(Box::new(factor));
    }

    /// Adds a boxed factor.
    pub fn add_boxed(&mut self, factor: Box<dyn Factor>) {
        self.factors.push(factor);
    }

    /// The factors.
    pub fn factors(&self) -> &[Box<dyn Factor>] {
        &self.factors
    }

    /// Number of factors.
    pub fn len(&self) -> usize {
        self.factors.len()
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.factors.is_empty()
    }

    /// Every key some factor involves.
    pub fn keys(&self) -> BTreeSet<Key> {
        self.factors.iter().flat_map(|f| f.keys().iter().copied()).collect()
    }

    /// Total error `Σ ρ_i(‖W_i r_i‖)` (GTSAM's graph error: `½ Σ ‖W r‖²` without kernels).
    ///
    /// # Errors
    /// As [`Factor::error`].
    pub fn error(&self, values: &Values) -> Result<f64> {
        // One scratch evaluation per chunk of factors: no allocation per factor.
        let sums = threads::map_chunks(&self.factors, |chunk| -> Result<f64> {
            let mut scratch = Evaluation { residual: DVector::zeros(0), jacobians: Vec::new() };
            let mut total = 0.0;
            for f in chunk {
                total += f.error_into(values, &mut scratch)?;
            }
            Ok(total)
        });
        sums.into_iter().sum()
    }

    /// Linearises every factor at `values`, holding `fixed` keys constant.
    ///
    /// # Errors
    /// As [`Factor::linearize`].
    pub fn linearize(&self, values: &Values, fixed: &BTreeSet<Key>) -> Result<GaussianFactorGraph> {
        let mut g = GaussianFactorGraph::new();
        self.linearize_into(values, fixed, &mut g)?;
        Ok(g)
    }

    /// [`NonlinearFactorGraph::linearize`] into `out`, reusing the storage of its factors: the
    /// same graph relinearised at new values allocates nothing but the evaluation scratch.
    ///
    /// # Errors
    /// As [`Factor::linearize`].
    pub fn linearize_into(
        &self,
        values: &Values,
        fixed: &BTreeSet<Key>,
        out: &mut GaussianFactorGraph,
    ) -> Result<()> {
        // A factor whose keys are all fixed has no linear factor; the others fill the slots in
        // order (the slots of the previous linearisation, whose storage is reused).
        let slots = out.factors_mut();
        let kept = self.factors.iter().filter(|f| !f.keys().iter().all(|k| fixed.contains(k))).count();
        slots.resize_with(kept, JacobianFactor::empty);
        fn linearize<F: std::ops::Deref<Target = dyn Factor>>(
            factors: &[F],
            slots: &mut [JacobianFactor],
            values: &Values,
            fixed: &BTreeSet<Key>,
        ) -> Result<()> {
            let mut scratch = Evaluation { residual: DVector::zeros(0), jacobians: Vec::new() };
            for (f, slot) in factors.iter().zip(slots) {
                f.linearize_into(values, fixed, &mut scratch, slot)?;
            }
            Ok(())
        }
        if kept == self.factors.len() {
            return threads::for_chunks(&self.factors, slots, |f, s| linearize(f, s, values, fixed))
                .into_iter()
                .collect();
        }
        let factors: Vec<&dyn Factor> = self
            .factors
            .iter()
            .map(|f| f.as_ref())
            .filter(|f| !f.keys().iter().all(|k| fixed.contains(k)))
            .collect();
        threads::for_chunks(&factors, slots, |f, s| linearize(f, s, values, fixed)).into_iter().collect()
    }

    /// [`NonlinearFactorGraph::linearize_into`] and [`NonlinearFactorGraph::error`] at the same
    /// `values`, evaluating each factor once: the error returned is the same bits as `error`'s
    /// (the same chunks, summed in the same order). An optimiser that linearises at the point it
    /// tries needs no separate error pass once the step is accepted.
    ///
    /// # Errors
    /// As [`Factor::linearize`].
    pub fn linearize_with_error_into(
        &self,
        values: &Values,
        fixed: &BTreeSet<Key>,
        out: &mut GaussianFactorGraph,
    ) -> Result<f64> {
        let all_fixed = |f: &dyn Factor| f.keys().iter().all(|k| fixed.contains(k));
        // Per chunk of factors, how many have a linear factor (a free key).
        let chunks = self.factors.chunks(threads::CHUNK);
        let kept: Vec<usize> =
            chunks.clone().map(|c| c.iter().filter(|f| !all_fixed(f.as_ref())).count()).collect();
        let slots = out.factors_mut();
        slots.resize_with(kept.iter().sum(), JacobianFactor::empty);
        // Each chunk of factors with the slots of its factors that have a linear factor.
        let mut parts = Vec::with_capacity(kept.len());
        let mut rest = &mut slots[..];
        for (chunk, &n) in chunks.zip(&kept) {
            let (mine, others) = std::mem::take(&mut rest).split_at_mut(n);
            parts.push((chunk, mine));
            rest = others;
        }
        let sums = threads::map_parts(parts, |(chunk, slots)| -> Result<f64> {
            let mut scratch = Evaluation { residual: DVector::zeros(0), jacobians: Vec::new() };
            let mut slots = slots.iter_mut();
            let mut total = 0.0;
            for f in chunk {
                total += if all_fixed(f.as_ref()) {
                    f.error_into(values, &mut scratch)?
                } else {
                    // The chunk has a slot for each of its factors with a free key.
                    let Some(slot) = slots.next() else {
                        return Err(FactorGraphError::InvalidParameter(
                            "fewer linear slots than factors".into(),
                        ));
                    };
                    f.linearize_with_error_into(values, fixed, &mut scratch, slot)?.1
                };
            }
            Ok(total)
        });
        sums.into_iter().sum()
    }
}

/// A linear (Gaussian) factor held at a linearisation point, used as a nonlinear factor:
/// `r(x) = Σ_k A_k local(x0_k, x_k) − b`, whitened already (unit noise).
///
/// For variables in vector spaces (points) this is exact: it is how a robot's contributed map
/// `‖R (l − l*) − d‖²` enters the global graph. For other manifolds the Jacobian `A_k` assumes
/// the chart's derivative is the identity at `x0`, which holds to first order near `x0`.
pub struct LinearizedFactor {
    keys: Vec<Key>,
    linear: JacobianFactor,
    point: Values,
    noise: NoiseModel,
}

impl std::fmt::Debug for LinearizedFactor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "LinearizedFactor({:?}, {} rows)", self.keys, self.linear.rows())
    }
}

impl LinearizedFactor {
    /// Holds `linear` at the linearisation point `point` (which must hold its keys).
    ///
    /// # Errors
    /// [`FactorGraphError::KeyNotFound`] / [`FactorGraphError::DimensionMismatch`] if `point`
    /// does not match the factor's blocks; [`FactorGraphError::Unsupported`] for hard rows.
    pub fn new(linear: JacobianFactor, point: &Values) -> Result<Self> {
        if linear.has_hard_rows() {
            return Err(FactorGraphError::Unsupported("a linearized factor cannot hold hard rows".into()));
        }
        if linear.rows() == 0 || linear.keys().is_empty() {
            return Err(FactorGraphError::InvalidParameter("a linearized factor needs rows and keys".into()));
        }
        let mut held = Values::new();
        for (i, k) in linear.keys().iter().enumerate() {
            let v = point.get_dyn(*k)?;
            if v.dim() != linear.block_dim(i) {
                return Err(FactorGraphError::DimensionMismatch {
                    key: *k,
                    expected: linear.block_dim(i),
                    found: v.dim(),
                });
            }
            held.insert_boxed(*k, v.clone_boxed());
        }
        let noise = NoiseModel::unit(linear.rows().max(1))?;
        Ok(LinearizedFactor { keys: linear.keys().to_vec(), linear, point: held, noise })
    }

    /// The linear factor.
    pub fn linear(&self) -> &JacobianFactor {
        &self.linear
    }

    /// The linearisation point.
    pub fn linearization_point(&self) -> &Values {
        &self.point
    }
}

impl Factor for LinearizedFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &NoiseModel {
        &self.noise
    }
    fn evaluate(&self, values: &Values, jacobians: bool) -> Result<Evaluation> {
        let mut delta = crate::values::VectorValues::new();
        for k in &self.keys {
            let x0 = self.point.get_dyn(*k)?;
            let x = values.get_dyn(*k)?;
            let d = x0.local_dyn(x).ok_or(FactorGraphError::WrongType {
                key: *k,
                expected: x0.type_name(),
                found: x.type_name(),
            })?;
            delta.insert(*k, d);
        }
        let r = self.linear.residual(&delta);
        let jac = if jacobians {
            (0..self.keys.len()).map(|i| crate::linalg::to_nalgebra(self.linear.block(i))).collect()
        } else {
            vec![]
        };
        Ok(Evaluation { residual: DVector::from_vec(r), jacobians: jac })
    }
}
